//! The 2.5D height map: a row-major grid of surface heights (metres above ground level) and
//! object classes, with the raster convention of `SPEC.md` (row 0 is the north edge).

use crate::limits::MAX_HEIGHT_M;
use crate::{DVec2, ObjectClass, WorldError};

/// A grid of surface heights with one object class per cell.
///
/// **Invariant:** `heights.len() == classes.len() == rows * cols`, every height is finite and
/// in [0, [`MAX_HEIGHT_M`]] (1000 m), and `cell > 0`. Constructors and loaders check it; the
/// rest of the code relies on it. Worlds from files and imports must also meet the size
/// limits of [`crate::limits`] (at least 5 m and 4 cells a side, at most 16 M cells).
#[derive(Clone, Debug, PartialEq)]
pub struct HeightMap {
    rows: usize,
    cols: usize,
    cell: f64,
    heights: Vec<f32>,
    classes: Vec<ObjectClass>,
}

impl HeightMap {
    /// A flat map of `rows × cols` cells of `cell` metres, all ground at height 0.
    pub fn flat(rows: usize, cols: usize, cell: f64) -> HeightMap {
        HeightMap { rows, cols, cell, heights: vec![0.0; rows * cols], classes: vec![ObjectClass::Ground; rows * cols] }
    }

    /// A map from raw rasters, checking the invariant.
    pub fn from_rasters(rows: usize, cols: usize, cell: f64, heights: Vec<f32>, classes: Vec<ObjectClass>) -> Result<HeightMap, WorldError> {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(WorldError::inconsistent("cell_size", format!("must be a positive number of metres, got {cell}")));
        }
        if rows == 0 || cols == 0 {
            return Err(WorldError::inconsistent("raster", format!("is empty ({rows} × {cols} cells)")));
        }
        if heights.len() != rows * cols {
            return Err(WorldError::inconsistent("heights", format!("has {} values, expected {rows} × {cols} = {}", heights.len(), rows * cols)));
        }
        if classes.len() != rows * cols {
            return Err(WorldError::inconsistent("classes", format!("has {} values, expected {rows} × {cols} = {}", classes.len(), rows * cols)));
        }
        if let Some(i) = heights.iter().position(|h| !h.is_finite() || *h < 0.0 || f64::from(*h) > MAX_HEIGHT_M) {
            return Err(WorldError::inconsistent("heights", format!("cell (row {}, col {}) has height {}, heights must be finite and in [0, {MAX_HEIGHT_M}] m", i / cols, i % cols, heights[i])));
        }
        Ok(HeightMap { rows, cols, cell, heights, classes })
    }

    /// Number of rows (north to south).
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns (west to east).
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// Cell size in metres.
    pub fn cell(&self) -> f64 {
        self.cell
    }
    /// Extent east–west in metres.
    pub fn width_m(&self) -> f64 {
        self.cols as f64 * self.cell
    }
    /// Extent south–north in metres.
    pub fn depth_m(&self) -> f64 {
        self.rows as f64 * self.cell
    }
    /// All heights, row-major from the north-west corner.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }
    /// All classes, row-major from the north-west corner.
    pub fn classes(&self) -> &[ObjectClass] {
        &self.classes
    }
    /// The tallest surface in metres.
    pub fn max_height(&self) -> f64 {
        self.heights.iter().copied().fold(0.0f32, f32::max) as f64
    }

    /// Height of cell (r, c).
    #[inline]
    pub fn h(&self, r: usize, c: usize) -> f64 {
        self.heights[r * self.cols + c] as f64
    }
    /// Class of cell (r, c).
    #[inline]
    pub fn class(&self, r: usize, c: usize) -> ObjectClass {
        self.classes[r * self.cols + c]
    }

    /// Sets cell (r, c). Heights below zero or not finite are clamped to 0, heights above
    /// [`MAX_HEIGHT_M`] to that, so the invariant holds.
    pub fn set(&mut self, r: usize, c: usize, h: f64, class: ObjectClass) {
        let h = if h.is_finite() { h.clamp(0.0, MAX_HEIGHT_M) } else { 0.0 };
        self.heights[r * self.cols + c] = h as f32;
        self.classes[r * self.cols + c] = class;
    }

    /// Raises cell (r, c) to at least `h`, taking `class` if it does. Generators stack shapes this way.
    pub fn raise(&mut self, r: usize, c: usize, h: f64, class: ObjectClass) {
        if h > self.h(r, c) {
            self.set(r, c, h, class);
        }
    }

    /// Whether the point lies on the map.
    #[inline]
    pub fn contains(&self, p: DVec2) -> bool {
        p.x >= 0.0 && p.y >= 0.0 && p.x < self.width_m() && p.y < self.depth_m()
    }

    /// Cell (row, col) holding the world point, or `None` off the map.
    #[inline]
    pub fn cell_of(&self, p: DVec2) -> Option<(usize, usize)> {
        if !self.contains(p) {
            return None;
        }
        let c = ((p.x / self.cell) as usize).min(self.cols - 1);
        let rs = ((p.y / self.cell) as usize).min(self.rows - 1); // row counted from the south
        Some((self.rows - 1 - rs, c))
    }

    /// Centre of cell (r, c) in world coordinates.
    #[inline]
    pub fn cell_center(&self, r: usize, c: usize) -> DVec2 {
        DVec2::new((c as f64 + 0.5) * self.cell, ((self.rows - 1 - r) as f64 + 0.5) * self.cell)
    }

    /// Surface height under a world point; off the map counts as `f64::INFINITY` (a wall).
    #[inline]
    pub fn height_at(&self, p: DVec2) -> f64 {
        match self.cell_of(p) {
            Some((r, c)) if self.class(r, c) != ObjectClass::OffMap => self.h(r, c),
            _ => f64::INFINITY,
        }
    }

    /// Whether a person can stand on cell (r, c): on the map and lower than `max_height`.
    #[inline]
    pub fn walkable(&self, r: usize, c: usize, max_height: f64) -> bool {
        self.h(r, c) < max_height && self.class(r, c) != ObjectClass::OffMap
    }

    /// Whether the world point is on a walkable cell.
    pub fn walkable_at(&self, p: DVec2, max_height: f64) -> bool {
        self.cell_of(p).is_some_and(|(r, c)| self.walkable(r, c, max_height))
    }

    /// Fills the axis-aligned box [x0,x1)×[y0,y1) (metres) up to height `h` with `class`.
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, h: f64, class: ObjectClass) {
        self.fill_with(x0, y0, x1, y1, |_| Some((h, class)));
    }

    /// Calls `f` with the centre of every cell whose centre lies in [x0,x1)×[y0,y1) and raises
    /// the cell to the height and class it returns.
    pub fn fill_with(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, mut f: impl FnMut(DVec2) -> Option<(f64, ObjectClass)>) {
        let s = self.cell;
        let c0 = ((x0 / s - 0.5).ceil().max(0.0)) as usize;
        let c1 = (((x1 / s) - 0.5).ceil().max(0.0) as usize).min(self.cols);
        let ys0 = ((y0 / s - 0.5).ceil().max(0.0)) as usize;
        let ys1 = (((y1 / s) - 0.5).ceil().max(0.0) as usize).min(self.rows);
        for ys in ys0..ys1 {
            let r = self.rows - 1 - ys;
            for c in c0..c1 {
                let p = self.cell_center(r, c);
                if let Some((h, class)) = f(p) {
                    self.raise(r, c, h, class);
                }
            }
        }
    }

    /// Lowers every cell whose centre lies within `half_width` of the segment a–b to height 0
    /// with `class` (roads and paths are carved this way).
    pub fn carve_segment(&mut self, a: DVec2, b: DVec2, half_width: f64, class: ObjectClass) {
        let lo = a.min(b) - DVec2::splat(half_width + self.cell);
        let hi = a.max(b) + DVec2::splat(half_width + self.cell);
        let s = self.cell;
        let c0 = ((lo.x / s).floor().max(0.0)) as usize;
        let c1 = ((hi.x / s).ceil().max(0.0) as usize).min(self.cols);
        let ys0 = ((lo.y / s).floor().max(0.0)) as usize;
        let ys1 = ((hi.y / s).ceil().max(0.0) as usize).min(self.rows);
        for ys in ys0..ys1 {
            let r = self.rows - 1 - ys;
            for c in c0..c1 {
                let p = self.cell_center(r, c);
                if point_segment_distance(p, a, b) <= half_width {
                    self.set(r, c, 0.0, class);
                }
            }
        }
    }
}

/// Euclidean distance from `p` to the segment a–b.
pub fn point_segment_distance(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * t - p).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raster_convention_rows_from_north() {
        let m = HeightMap::flat(10, 20, 0.5);
        // The north-west corner cell is row 0, col 0.
        assert_eq!(m.cell_of(DVec2::new(0.1, 4.9)), Some((0, 0)));
        // The south-east corner cell is the last row and column.
        assert_eq!(m.cell_of(DVec2::new(9.9, 0.1)), Some((9, 19)));
        assert_eq!(m.cell_of(DVec2::new(10.0, 1.0)), None);
        let c = m.cell_center(9, 0);
        assert!((c - DVec2::new(0.25, 0.25)).length() < 1e-12);
    }

    #[test]
    fn rejects_negative_and_nan_heights() {
        let mut h = vec![0.0f32; 4];
        h[3] = -1.0;
        let err = HeightMap::from_rasters(2, 2, 1.0, h, vec![ObjectClass::Ground; 4]).unwrap_err();
        assert!(err.to_string().contains("row 1, col 1"), "{err}");
        let mut h = vec![0.0f32; 4];
        h[0] = f32::NAN;
        assert!(HeightMap::from_rasters(2, 2, 1.0, h, vec![ObjectClass::Ground; 4]).is_err());
    }

    #[test]
    fn fill_rect_covers_cell_centres() {
        let mut m = HeightMap::flat(10, 10, 1.0);
        m.fill_rect(2.0, 3.0, 4.0, 5.0, 7.0, ObjectClass::Building);
        let n = m.heights().iter().filter(|h| **h == 7.0).count();
        assert_eq!(n, 4);
        assert_eq!(m.height_at(DVec2::new(2.5, 3.5)), 7.0);
        assert_eq!(m.height_at(DVec2::new(4.5, 3.5)), 0.0);
    }
}
