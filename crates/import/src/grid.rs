//! From gridded samples to a height map, shared by the LiDAR and raster importers: estimate
//! the ground, take the height above it, guess each cell's object class, fill small holes and
//! mark the rest of the empty cells off-map.
//!
//! All values here are metres in the world frame; grids are row-major from the north edge
//! like [`HeightMap`].

use cinedrone_world::world::WALKABLE_MAX_HEIGHT;
use cinedrone_world::{HeightMap, ObjectClass};

/// Marks a raster sample: no LAS class, the cell comes from an elevation raster.
pub(crate) const RASTER: u8 = 255;

/// What a LiDAR cloud or a raster says about each cell of the target grid.
pub(crate) struct Samples {
    pub rows: usize,
    pub cols: usize,
    /// Cell size, metres.
    pub cell: f64,
    /// Highest surface elevation in the cell (metres, any datum), NaN where the cell has no data.
    pub top: Vec<f64>,
    /// What the ground filter sees of the cell, NaN where none: the lowest point of a cloud
    /// (the one most likely to be ground), the mean elevation of a raster's pooled pixels.
    pub low: Vec<f64>,
    /// Mean elevation of the cell's LAS class-2 (ground) points, NaN where it has none;
    /// `None` when the source is not ground-classified.
    pub class2: Option<Vec<f64>>,
    /// LAS class of the highest point of the cell, or [`RASTER`].
    pub top_class: Vec<u8>,
    /// Per cell: (points, points of multi-return pulses), for telling vegetation from roofs;
    /// empty for rasters.
    pub returns: Vec<(u32, u32)>,
}

/// How the ground under each cell was found.
#[derive(Clone, Debug, PartialEq)]
pub enum GroundMethod {
    /// From the LAS class-2 (ground) points, interpolated under buildings and trees.
    Class2,
    /// Unclassified data: robust plane fits to the lowest elevations over a square window
    /// (see [`crate::ImportOptions::ground_window_m`]).
    Filter {
        /// Half-width of the window, metres.
        radius_m: f64,
    },
}

impl std::fmt::Display for GroundMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GroundMethod::Class2 => f.write_str("ground from LAS class-2 points"),
            GroundMethod::Filter { radius_m } => write!(f, "ground from robust plane fits over ±{radius_m} m"),
        }
    }
}

/// The height map [`finish`] made, and what it did, for the import report.
pub(crate) struct Finished {
    pub map: HeightMap,
    pub ground: GroundMethod,
    pub filled_cells: usize,
    pub off_map_cells: usize,
}

/// Parameters of [`finish`] taken from the import options.
pub(crate) struct FinishParams {
    pub ground_radius_m: f64,
    pub max_fill_cells: usize,
}

/// Vegetation gives several returns per pulse; roofs and walls one. A neighbourhood where this
/// share of the points comes from multi-return pulses is taken to be vegetation.
const MULTI_RETURN_VEGETATION: f64 = 0.3;
/// Vegetation at least this tall (metres) is a tree, lower a bush.
const TREE_MIN_HEIGHT: f64 = 2.0;

/// Why [`finish`] failed.
#[derive(Debug)]
pub(crate) enum FinishError {
    /// A cell stands higher above its ground than `cinedrone_world::limits::MAX_HEIGHT_M`.
    TooHigh { row: usize, col: usize, height: f64 },
    /// The grid broke the height map's invariant (a bug).
    Inconsistent(String),
}

/// Turns samples into the height map.
pub(crate) fn finish(s: Samples, p: &FinishParams) -> Result<Finished, FinishError> {
    let (rows, cols) = (s.rows, s.cols);
    let n = rows * cols;
    let class2_cells = s.class2.as_ref().map_or(0, |g| g.iter().filter(|v| !v.is_nan()).count());
    let (ground, method) = match &s.class2 {
        Some(g) if class2_cells > 0 => {
            let mut g = g.clone();
            frontier_fill(&mut g, rows, cols, usize::MAX);
            (g, GroundMethod::Class2)
        }
        _ => {
            // A window narrower than a few cells sees no ground between obstacles.
            let radius_m = p.ground_radius_m.max(3.0 * s.cell);
            (plane_ground(&s.low, rows, cols, s.cell, radius_m), GroundMethod::Filter { radius_m })
        }
    };
    let mut heights = vec![f64::NAN; n];
    let mut classes = vec![ObjectClass::OffMap; n];
    for i in 0..n {
        if s.top[i].is_nan() {
            continue;
        }
        // Every data cell has a ground value: the fill reaches everywhere, and the opening's
        // window always holds the cell itself. Guard anyway rather than write NaN heights.
        let g = if ground[i].is_nan() { s.low[i] } else { ground[i] };
        let h = (s.top[i] - g).max(0.0);
        let (h, class) = classify(s.top_class[i], h, || multi_share(&s.returns, rows, cols, i));
        heights[i] = h;
        classes[i] = class;
    }
    let (filled_cells, off_map_cells) = fill_holes(&mut heights, &mut classes, rows, cols, p.max_fill_cells);
    // A surface higher than the world limit is the data's fault (a spike, an unmarked no-data
    // value), not a bug: say where it is and what the limit is.
    let max = cinedrone_world::limits::MAX_HEIGHT_M;
    if let Some(i) = heights.iter().position(|h| *h > max) {
        return Err(FinishError::TooHigh { row: i / cols, col: i % cols, height: heights[i] });
    }
    let heights: Vec<f32> = heights.iter().map(|h| if h.is_nan() { 0.0 } else { *h as f32 }).collect();
    // Every height is finite and >= 0 by construction; an error here would be a bug, but it
    // still reaches the user as an error rather than a panic.
    let map = HeightMap::from_rasters(rows, cols, s.cell, heights, classes).map_err(|e| FinishError::Inconsistent(e.to_string()))?;
    Ok(Finished { map, ground: method, filled_cells, off_map_cells })
}

/// Object class and final height of a cell from the LAS class of its highest point and its
/// height above ground. Ground-like classes are flat by definition: their top *is* the ground.
fn classify(las_class: u8, h: f64, multi: impl Fn() -> f64) -> (f64, ObjectClass) {
    let low = h < WALKABLE_MAX_HEIGHT;
    let vegetation = |h: f64| if h >= TREE_MIN_HEIGHT { ObjectClass::Tree } else { ObjectClass::Bush };
    match las_class {
        // Ground, model key-point (a ground subset), water.
        2 | 8 | 9 => (0.0, ObjectClass::Ground),
        // Rail and road surface.
        10 | 11 => (0.0, ObjectClass::Road),
        _ if low => (h, ObjectClass::Ground),
        RASTER => (h, ObjectClass::Rock),
        6 | 17 => (h, ObjectClass::Building),
        3..=5 => (h, vegetation(h)),
        15 => (h, ObjectClass::Pillar),
        // Unclassified and everything else: vegetation by its returns, else a solid structure.
        _ => {
            if multi() >= MULTI_RETURN_VEGETATION {
                (h, vegetation(h))
            } else if h >= TREE_MIN_HEIGHT {
                (h, ObjectClass::Building)
            } else {
                (h, ObjectClass::Bush)
            }
        }
    }
}

/// Share of multi-return points in the 3 × 3 cells around cell `i` (one cell holds one or two
/// points at typical densities, too few to judge alone).
fn multi_share(returns: &[(u32, u32)], rows: usize, cols: usize, i: usize) -> f64 {
    if returns.is_empty() {
        return 0.0;
    }
    let (r, c) = (i / cols, i % cols);
    let (mut all, mut multi) = (0u64, 0u64);
    for rr in r.saturating_sub(1)..(r + 2).min(rows) {
        for cc in c.saturating_sub(1)..(c + 2).min(cols) {
            let (a, m) = returns[rr * cols + cc];
            all += u64::from(a);
            multi += u64::from(m);
        }
    }
    if all == 0 { 0.0 } else { multi as f64 / all as f64 }
}

/// The 8 neighbours of cell `i` that lie on the grid.
fn neighbours(i: usize, rows: usize, cols: usize) -> impl Iterator<Item = usize> {
    let (r, c) = ((i / cols) as isize, (i % cols) as isize);
    (-1isize..=1).flat_map(move |dr| (-1isize..=1).map(move |dc| (dr, dc))).filter_map(move |(dr, dc)| {
        let (rr, cc) = (r + dr, c + dc);
        ((dr, dc) != (0, 0) && rr >= 0 && cc >= 0 && rr < rows as isize && cc < cols as isize).then(|| rr as usize * cols + cc as usize)
    })
}

/// Fills NaN cells ring by ring: each step gives every NaN cell next to a known one the mean
/// of its known 8-neighbours, for at most `max_steps` steps. Returns the step at which each
/// cell got its value (0 for the known ones, `u32::MAX` for those still NaN). Only the cells
/// next to the last ring are visited, so the cost is proportional to what gets filled.
pub(crate) fn frontier_fill(vals: &mut [f64], rows: usize, cols: usize, max_steps: usize) -> Vec<u32> {
    let n = rows * cols;
    let mut step: Vec<u32> = vals.iter().map(|v| if v.is_nan() { u32::MAX } else { 0 }).collect();
    let mut queued = vec![false; n];
    let mut frontier: Vec<usize> = (0..n).filter(|&i| step[i] == u32::MAX && neighbours(i, rows, cols).any(|j| step[j] == 0)).collect();
    for &i in &frontier {
        queued[i] = true;
    }
    let mut s: u32 = 0;
    let mut updates = Vec::new();
    while !frontier.is_empty() && (s as usize) < max_steps {
        s += 1;
        updates.clear();
        for &i in &frontier {
            let (mut sum, mut k) = (0.0, 0usize);
            for j in neighbours(i, rows, cols) {
                if step[j] < s {
                    sum += vals[j];
                    k += 1;
                }
            }
            updates.push((i, sum / k as f64));
        }
        let mut next = Vec::new();
        for &(i, v) in &updates {
            vals[i] = v;
            step[i] = s;
        }
        for &(i, _) in &updates {
            for j in neighbours(i, rows, cols) {
                if step[j] == u32::MAX && !queued[j] {
                    queued[j] = true;
                    next.push(j);
                }
            }
        }
        frontier = next;
    }
    step
}

/// Fills the empty (NaN) cells that form small holes inside the covered area and marks every
/// other empty cell off-map at height 0. A hole is an 8-connected region of empty cells that
/// does not touch the edge of the grid and whose every cell lies within `max_fill` cells of
/// data: a missing return or two. Larger or open regions are outside what was measured (or a
/// lake without returns), and inventing terrain there would let the actor and the drone go
/// where nobody knows what stands. A filled cell takes the mean height of its neighbours and
/// the class of the neighbour closest to that height. Returns (filled, off-map) counts.
fn fill_holes(heights: &mut [f64], classes: &mut [ObjectClass], rows: usize, cols: usize, max_fill: usize) -> (usize, usize) {
    let n = rows * cols;
    let mut filled = heights.to_vec();
    let step = frontier_fill(&mut filled, rows, cols, max_fill);
    let mut seen = vec![false; n];
    let (mut n_filled, mut n_off) = (0, 0);
    let mut accepted: Vec<usize> = vec![];
    let mut stack = vec![];
    for start in 0..n {
        if seen[start] || !heights[start].is_nan() {
            continue;
        }
        let mut comp = vec![];
        let mut is_hole = true;
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            comp.push(i);
            let (r, c) = (i / cols, i % cols);
            if r == 0 || c == 0 || r + 1 == rows || c + 1 == cols || step[i] == u32::MAX {
                is_hole = false;
            }
            for j in neighbours(i, rows, cols) {
                if !seen[j] && heights[j].is_nan() {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if is_hole {
            n_filled += comp.len();
            accepted.extend(comp);
        } else {
            n_off += comp.len();
            for i in comp {
                heights[i] = 0.0;
                classes[i] = ObjectClass::OffMap;
            }
        }
    }
    // Classes ring by ring, so each filled cell copies from a cell that already has one.
    accepted.sort_by_key(|&i| step[i]);
    for &i in &accepted {
        let h = filled[i];
        let best = neighbours(i, rows, cols).filter(|&j| step[j] < step[i]).min_by(|&a, &b| (filled[a] - h).abs().total_cmp(&(filled[b] - h).abs())).expect("a filled cell has a neighbour filled before it");
        heights[i] = h;
        classes[i] = classes[best];
    }
    (n_filled, n_off)
}

/// The median of `v`, which it reorders; NaN when empty.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let k = v.len() / 2;
    *v.select_nth_unstable_by(k, f64::total_cmp).1
}

/// Least-squares plane z = a + b·x + c·y through the points whose `keep` is true; returns
/// (a, b, c). A tiny ridge on the slopes keeps it solvable when the points are collinear (a
/// one-block-wide strip of data), where it falls back to the flattest plane.
fn fit_plane(pts: &[(f64, f64, f64)], keep: &[bool]) -> (f64, f64, f64) {
    let (mut n, mut sx, mut sy, mut sz, mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (&(x, y, z), _) in pts.iter().zip(keep).filter(|(_, k)| **k) {
        n += 1.0;
        sx += x;
        sy += y;
        sz += z;
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxz += x * z;
        syz += y * z;
    }
    let ridge = 1e-6 * (n + sxx + syy);
    let m = [[n, sx, sy], [sx, sxx + ridge, sxy], [sy, sxy, syy + ridge]];
    let rhs = [sz, sxz, syz];
    let det = |m: &[[f64; 3]; 3]| m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let d = det(&m);
    if n == 0.0 || d.abs() < 1e-12 {
        return (if n > 0.0 { sz / n } else { f64::NAN }, 0.0, 0.0);
    }
    // Cramer's rule: a 3 × 3 system per block, nothing to gain from anything cleverer.
    let solve = |col: usize| {
        let mut mm = m;
        for r in 0..3 {
            mm[r][col] = rhs[r];
        }
        det(&mm) / d
    };
    (solve(0), solve(1), solve(2))
}

/// A ground plane fitted around a block's centroid (x0, y0), metres.
#[derive(Clone, Copy)]
struct Plane {
    x0: f64,
    y0: f64,
    a: f64,
    bx: f64,
    cy: f64,
}

impl Plane {
    /// Elevation of the plane at (x, y).
    fn at(&self, x: f64, y: f64) -> f64 {
        self.a + self.bx * (x - self.x0) + self.cy * (y - self.y0)
    }
}

/// Points within this height (metres) above the fitted ground plane count as ground when
/// refitting: LiDAR and DEM noise, curbs, the roughness of a lawn.
const GROUND_TOLERANCE_M: f64 = 0.3;

/// Ground elevation of unclassified data (clouds without ground classes, rasters), by a
/// robust local plane fit: for each block of cells (about a fifth of the window radius, for
/// speed), a plane is fitted by least squares to the blocks within ±`radius_m`, then refitted
/// to the points at or below it, then to those within [`GROUND_TOLERANCE_M`] above it, which
/// drops buildings, trees and small hills (they stand above the ground plane) and keeps the
/// terrain. The ground is the plane at the block centre, interpolated bilinearly back to
/// every cell. Block values are the median of the cells' lowest elevations.
///
/// The textbook filter, a low percentile of the elevations over a window, reads a uniform
/// slope as lower than it is by about the window radius times the slope (1.35 m on a 10 %
/// slope at ±15 m, with the 5th percentile), which would turn every hillside into an
/// obstacle; rank openings fix that inside the data but not at its edges, where the window is
/// cut off on one side. A plane fit is exact on any planar slope, cut-off windows included,
/// so broad slopes are walkable ground and only what stands out of them is an obstacle.
pub(crate) fn plane_ground(low: &[f64], rows: usize, cols: usize, cell: f64, radius_m: f64) -> Vec<f64> {
    let b = ((radius_m / cell / 5.0).round() as usize).max(1); // block size in cells
    let (br, bc) = (rows.div_ceil(b), cols.div_ceil(b));
    // Per block: the median elevation and where its cells lie (centroid, in metres east of the
    // west edge and north of the south edge), which is off the nominal centre for blocks cut
    // by the grid edge or by missing data.
    let mut blocks: Vec<Option<(f64, f64, f64)>> = vec![None; br * bc];
    let mut buf = Vec::with_capacity(b * b);
    for i in 0..br {
        for j in 0..bc {
            buf.clear();
            let (mut sx, mut sy) = (0.0, 0.0);
            for r in i * b..((i + 1) * b).min(rows) {
                for c in j * b..((j + 1) * b).min(cols) {
                    let v = low[r * cols + c];
                    if !v.is_nan() {
                        buf.push(v);
                        sx += (c as f64 + 0.5) * cell;
                        sy += ((rows - r) as f64 - 0.5) * cell;
                    }
                }
            }
            if !buf.is_empty() {
                let k = buf.len() as f64;
                blocks[i * bc + j] = Some((sx / k, sy / k, median(&mut buf)));
            }
        }
    }
    let w = ((radius_m / (b as f64 * cell)).ceil() as usize).max(1); // window radius in blocks
    // Per block: the ground plane z = a + b·(x − x0) + c·(y − y0) around its centroid (x0, y0).
    let mut planes: Vec<Option<Plane>> = vec![None; br * bc];
    let mut pts = Vec::with_capacity((2 * w + 1) * (2 * w + 1));
    let mut keep = Vec::with_capacity(pts.capacity());
    for i in 0..br {
        for j in 0..bc {
            let Some((x0, y0, _)) = blocks[i * bc + j] else { continue };
            pts.clear();
            for ii in i.saturating_sub(w)..(i + w + 1).min(br) {
                for jj in j.saturating_sub(w)..(j + w + 1).min(bc) {
                    if let Some((x, y, z)) = blocks[ii * bc + jj] {
                        pts.push((x - x0, y - y0, z));
                    }
                }
            }
            keep.clear();
            keep.resize(pts.len(), true);
            let mut plane = fit_plane(&pts, &keep);
            for tol in [0.0, GROUND_TOLERANCE_M, GROUND_TOLERANCE_M, GROUND_TOLERANCE_M] {
                let (a, bx, cy) = plane;
                for (k, &(x, y, z)) in keep.iter_mut().zip(&pts) {
                    *k = z - (a + bx * x + cy * y) <= tol;
                }
                if !keep.iter().any(|k| *k) {
                    break;
                }
                plane = fit_plane(&pts, &keep);
            }
            planes[i * bc + j] = Some(Plane { x0, y0, a: plane.0, bx: plane.1, cy: plane.2 });
        }
    }
    // Each cell blends the planes of the four nearest blocks, each evaluated at the cell, with
    // bilinear weights: exact on planar terrain up to the edges, smooth across blocks.
    let mut out = vec![f64::NAN; rows * cols];
    for r in 0..rows {
        let fr = ((r as f64 + 0.5) / b as f64 - 0.5).clamp(0.0, (br - 1) as f64);
        let i0 = (fr.floor() as usize).min(br - 1);
        let i1 = (i0 + 1).min(br - 1);
        let tr = fr - i0 as f64;
        let y = ((rows - r) as f64 - 0.5) * cell;
        for c in 0..cols {
            let fc = ((c as f64 + 0.5) / b as f64 - 0.5).clamp(0.0, (bc - 1) as f64);
            let j0 = (fc.floor() as usize).min(bc - 1);
            let j1 = (j0 + 1).min(bc - 1);
            let tc = fc - j0 as f64;
            let x = (c as f64 + 0.5) * cell;
            let (mut sum, mut wsum) = (0.0, 0.0);
            for (ii, wi) in [(i0, 1.0 - tr), (i1, tr)] {
                for (jj, wj) in [(j0, 1.0 - tc), (j1, tc)] {
                    let wgt = wi * wj;
                    if let Some(p) = planes[ii * bc + jj].filter(|_| wgt > 0.0) {
                        sum += wgt * p.at(x, y);
                        wsum += wgt;
                    }
                }
            }
            out[r * cols + c] = if wsum > 0.0 {
                sum / wsum
            } else {
                // The blocks with a plane all have zero weight here: the cell's own block.
                planes[(r / b) * bc + c / b].map_or(f64::NAN, |p| p.at(x, y))
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_ground_keeps_slopes_and_removes_buildings() {
        let (rows, cols) = (80, 90);
        let mut low = vec![0.0; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                // A 10 % slope rising to the east and 4 % to the north, with a 10 × 10 m block
                // 8 m tall and a 6 × 3 m one 3 m tall on it; the eastern 20 m have no data, so
                // windows there are cut off on the uphill side.
                let mut z = 0.1 * c as f64 + 0.04 * (rows - r) as f64;
                if (30..40).contains(&r) && (30..40).contains(&c) {
                    z += 8.0;
                }
                if (60..66).contains(&r) && (10..13).contains(&c) {
                    z += 3.0;
                }
                low[r * cols + c] = if c >= 70 { f64::NAN } else { z };
            }
        }
        let g = plane_ground(&low, rows, cols, 1.0, 15.0);
        for r in 0..rows {
            for c in 0..70 {
                let want = 0.1 * c as f64 + 0.04 * (rows - r) as f64;
                let got = g[r * cols + c];
                assert!((got - want).abs() < 0.05, "cell ({r}, {c}): ground {got}, slope {want}");
            }
        }
    }

    #[test]
    fn fill_only_enclosed_small_holes() {
        let (rows, cols) = (20, 20);
        let mut h = vec![1.0; rows * cols];
        let mut k = vec![ObjectClass::Building; rows * cols];
        // A one-cell hole inside: filled.
        h[5 * cols + 5] = f64::NAN;
        // A 9 × 9 hole inside: its centre is 5 cells from data, so it stays off-map.
        for r in 8..17 {
            for c in 8..17 {
                h[r * cols + c] = f64::NAN;
            }
        }
        // A one-cell gap on the edge: open to the outside, off-map.
        h[cols - 1] = f64::NAN;
        let (filled, off) = fill_holes(&mut h, &mut k, rows, cols, 3);
        assert_eq!((filled, off), (1, 82));
        assert_eq!((h[5 * cols + 5], k[5 * cols + 5]), (1.0, ObjectClass::Building));
        assert_eq!(k[12 * cols + 12], ObjectClass::OffMap);
        assert_eq!(k[cols - 1], ObjectClass::OffMap);
        assert!(h.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn classes_from_las_codes() {
        let no = || 0.0;
        assert_eq!(classify(2, 3.0, no), (0.0, ObjectClass::Ground));
        assert_eq!(classify(9, 0.5, no), (0.0, ObjectClass::Ground));
        assert_eq!(classify(6, 7.0, no).1, ObjectClass::Building);
        assert_eq!(classify(5, 9.0, no).1, ObjectClass::Tree);
        assert_eq!(classify(3, 1.0, no).1, ObjectClass::Bush);
        assert_eq!(classify(1, 0.1, no).1, ObjectClass::Ground);
        assert_eq!(classify(1, 9.0, || 0.6).1, ObjectClass::Tree);
        assert_eq!(classify(1, 9.0, no).1, ObjectClass::Building);
        assert_eq!(classify(RASTER, 4.0, no).1, ObjectClass::Rock);
    }
}
