//! The ray walk: a pyramid of maximum heights over the grid, walked by Amanatides–Woo over
//! groups of cells and descended only where a ray dips below a group's maximum.

use super::*;

/// `a.min(b)` without the NaN handling, which costs in the ray walk (no NaN reaches it).
#[inline(always)]
pub(super) fn fmin(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// A ray in grid units (x, y in cells from the south-west corner, z in metres), with what
/// the walk needs at every level.
#[derive(Clone, Copy)]
pub(super) struct Ray {
    pub(super) oz: f64,
    pub(super) dz: f64,
    pub(super) ox: f64,
    pub(super) oy: f64,
    pub(super) dx: f64,
    pub(super) dy: f64,
    pub(super) sx: i64,
    pub(super) sy: i64,
    pub(super) idx: f64,
    pub(super) idy: f64,
    /// 1 where the ray runs toward +x (the next x boundary is the cell's upper one), else 0.
    pub(super) offx: i64,
    /// The same along y.
    pub(super) offy: i64,
}

/// The grid axis a ray last crossed a cell boundary along.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Axis {
    /// Not known: the ray started inside this cell.
    None,
    /// A boundary x = const.
    X,
    /// A boundary y = const.
    Y,
}

/// Sides of the cells of each level of the maximum pyramid, in fine cells: every level's
/// cell holds LEVEL_FACTOR × LEVEL_FACTOR cells of the level below.
pub(super) const LEVEL_FACTOR: usize = 4;
/// Levels of the pyramid above the cells: 4 and 16 cells a side. (A third, 64 cells a side,
/// measured no faster on the built-in worlds.)
pub(super) const LEVELS_ABOVE: usize = 2;
const _: () = assert!(LEVELS_ABOVE == 2, "the walk is written for two levels of groups (`Grid::walk`)");

/// One level of the pyramid: the maximum height of each group of cells, row-major from the
/// south-west corner (groups at the north and east edges may be partial).
pub(super) struct Level {
    pub(super) rows: usize,
    pub(super) cols: usize,
    /// Cell side in fine cells.
    pub(super) size: f64,
    pub(super) max: Vec<f32>,
}

/// The heights in the layout the ray walk wants: rows counted from the south (so y grows with
/// the row index), and above them the pyramid of maxima.
pub(super) struct Grid {
    pub(super) rows: usize,
    pub(super) cols: usize,
    pub(super) inv_cell: f64,
    /// Level 0 holds the heights themselves.
    pub(super) levels: Vec<Level>,
}

impl Grid {
    pub(super) fn new(map: &HeightMap) -> Grid {
        let (rows, cols) = (map.rows(), map.cols());
        let mut heights = vec![0.0f32; rows * cols];
        for ys in 0..rows {
            for c in 0..cols {
                heights[ys * cols + c] = map.h(rows - 1 - ys, c) as f32;
            }
        }
        let mut levels = vec![Level { rows, cols, size: 1.0, max: heights }];
        for _ in 0..LEVELS_ABOVE {
            let below = levels.last().expect("level 0 exists");
            let (r, c) = (below.rows.div_ceil(LEVEL_FACTOR), below.cols.div_ceil(LEVEL_FACTOR));
            let mut max = vec![0.0f32; r * c];
            for y in 0..below.rows {
                for x in 0..below.cols {
                    let i = (y / LEVEL_FACTOR) * c + x / LEVEL_FACTOR;
                    max[i] = max[i].max(below.max[y * below.cols + x]);
                }
            }
            levels.push(Level { rows: r, cols: c, size: below.size * LEVEL_FACTOR as f64, max });
        }
        Grid { rows, cols, inv_cell: 1.0 / map.cell(), levels }
    }

    /// Walks the groups of level `LVL` ≥ 1 inside the index range `(x_lo, x_hi, y_lo, y_hi)`
    /// that the ray crosses for t in [t_a, t_b], descending into a group wherever the ray
    /// dips below its maximum. Returns the hit as `(t, col, row from the south, wall axis
    /// or None for a top face)`. The level is a constant so that each level's walk is its
    /// own code with its group size folded in (a descent starts a walk: its division by the
    /// size was a sixth of a frame).
    pub(super) fn walk<const LVL: usize>(&self, ray: &Ray, t_a: f64, t_b: f64, axis: Axis, range: (i64, i64, i64, i64)) -> Option<(f64, i64, i64, Option<Axis>)> {
        const { assert!(LVL >= 1 && LVL <= LEVELS_ABOVE, "a level of groups") };
        let level = &self.levels[LVL];
        let (x_lo, x_hi, y_lo, y_hi) = range;
        let size = const { LEVEL_FACTOR.pow(LVL as u32) } as f64;
        debug_assert_eq!(size, level.size);
        let mut s = DdaState::new(ray, size, t_a, axis, range);
        let cols = level.cols as i64;
        let f = LEVEL_FACTOR as i64;
        let below = &self.levels[LVL - 1];
        let (bcols, brows) = (below.cols as i64, below.rows as i64);
        let mut z0 = ray.oz + ray.dz * t_a;
        loop {
            let tc1 = fmin(fmin(s.tmx, s.tmy), t_b);
            let top = level.max[(s.cy * cols + s.cx) as usize] as f64;
            let z1 = ray.oz + ray.dz * tc1;
            if fmin(z0, z1) < top {
                let sub = (s.cx * f, ((s.cx + 1) * f).min(bcols) - 1, s.cy * f, ((s.cy + 1) * f).min(brows) - 1);
                // Levels are constants: one below 2 is 1, below 1 the cells.
                let hit = if LVL == 1 { self.walk_cells(ray, s.t, tc1, s.axis, sub) } else { self.walk::<1>(ray, s.t, tc1, s.axis, sub) };
                if hit.is_some() {
                    return hit;
                }
            }
            if tc1 >= t_b || !s.step(ray, x_lo, x_hi, y_lo, y_hi) {
                return None;
            }
            z0 = z1;
        }
    }

    /// The cells (level 0) of one group the ray crosses for t in [t_a, t_b]: the first whose
    /// wall it enters below the top or whose top face it descends onto.
    #[inline(always)]
    pub(super) fn walk_cells(&self, ray: &Ray, t_a: f64, t_b: f64, axis: Axis, range: (i64, i64, i64, i64)) -> Option<(f64, i64, i64, Option<Axis>)> {
        let level = &self.levels[0];
        let (x_lo, x_hi, y_lo, y_hi) = range;
        let mut s = DdaState::new(ray, 1.0, t_a, axis, range);
        let cols = level.cols as i64;
        loop {
            let tc1 = fmin(fmin(s.tmx, s.tmy), t_b);
            let top = level.max[(s.cy * cols + s.cx) as usize] as f64;
            if ray.oz + ray.dz * s.t < top {
                // Entered through this cell's wall (or the camera is inside it).
                return Some((s.t, s.cx, s.cy, Some(s.axis)));
            }
            if ray.oz + ray.dz * tc1 < top {
                // Descends onto the top face inside this cell.
                return Some((fmax(s.t, (top - ray.oz) / ray.dz), s.cx, s.cy, None));
            }
            if tc1 >= t_b || !s.step(ray, x_lo, x_hi, y_lo, y_hi) {
                return None;
            }
        }
    }
}

/// What a capped walk over the cells found.
pub(super) enum Near {
    /// The hit, as [`Grid::walk`] returns it.
    Hit((f64, i64, i64, Option<Axis>)),
    /// The ray leaves the range (or passes `t_b`) without a hit.
    Clear,
    /// No hit in the cells walked: go on from this parameter, entering through this side.
    Resume(f64, Axis),
}

impl Grid {
    /// Walks at most `cap` cells (level 0) from `t_a`: for a ray whose walk starts at a
    /// bound close before its hit, cheaper than descending the pyramid. Finds what
    /// [`Grid::walk`] finds, since every boundary's parameter comes from its index.
    #[inline(always)]
    pub(super) fn walk_near(&self, ray: &Ray, t_a: f64, t_b: f64, axis: Axis, cap: usize) -> Near {
        let level = &self.levels[0];
        let (x_hi, y_hi) = (level.cols as i64 - 1, level.rows as i64 - 1);
        let mut s = DdaState::new(ray, 1.0, t_a, axis, (0, x_hi, 0, y_hi));
        let cols = level.cols as i64;
        for _ in 0..cap {
            let tc1 = fmin(fmin(s.tmx, s.tmy), t_b);
            let top = level.max[(s.cy * cols + s.cx) as usize] as f64;
            if ray.oz + ray.dz * s.t < top {
                return Near::Hit((s.t, s.cx, s.cy, Some(s.axis)));
            }
            if ray.oz + ray.dz * tc1 < top {
                return Near::Hit((fmax(s.t, (top - ray.oz) / ray.dz), s.cx, s.cy, None));
            }
            if tc1 >= t_b || !s.step(ray, 0, x_hi, 0, y_hi) {
                return Near::Clear;
            }
        }
        Near::Resume(s.t, s.axis)
    }
}

/// Where an Amanatides–Woo walk over one level stands: the current cell, the parameter at
/// which the ray entered it and through which side, and the parameters of the next
/// boundaries along x and y.
///
/// The parameter of a boundary is computed from its index every time, `(X − o)·(1/d)`, not
/// accumulated step by step: so the same boundary has the same parameter at every level and
/// wherever the walk started, and a walk started part-way along a ray (at a per-frame bound,
/// `horizon`) finds bit for bit what the walk from the ray's start finds.
pub(super) struct DdaState {
    pub(super) cx: i64,
    pub(super) cy: i64,
    pub(super) t: f64,
    pub(super) axis: Axis,
    pub(super) tmx: f64,
    pub(super) tmy: f64,
    size: f64,
}

impl DdaState {
    /// Starts at parameter `t`, in the cell of side `size` (fine cells) holding the ray's point
    /// there, clamped into `range` (the point may lie a rounding error outside it).
    #[inline(always)]
    pub(super) fn new(ray: &Ray, size: f64, t: f64, axis: Axis, (x_lo, x_hi, y_lo, y_hi): (i64, i64, i64, i64)) -> DdaState {
        let inv = 1.0 / size;
        let cx = (((ray.ox + ray.dx * t) * inv) as i64).clamp(x_lo, x_hi);
        let cy = (((ray.oy + ray.dy * t) * inv) as i64).clamp(y_lo, y_hi);
        let next = |c: i64, off: i64, o: f64, id: f64| if id.is_finite() { ((c + off) as f64 * size - o) * id } else { f64::INFINITY };
        DdaState { cx, cy, t, axis, tmx: next(cx, ray.offx, ray.ox, ray.idx), tmy: next(cy, ray.offy, ray.oy, ray.idy), size }
    }

    /// Steps into the next cell; `false` when that leaves the range. (A step is only taken
    /// along an axis whose boundary parameter is finite, so its `1/d` is finite too.)
    #[inline(always)]
    pub(super) fn step(&mut self, ray: &Ray, x_lo: i64, x_hi: i64, y_lo: i64, y_hi: i64) -> bool {
        if self.tmx < self.tmy {
            self.cx += ray.sx;
            self.t = self.tmx;
            self.tmx = ((self.cx + ray.offx) as f64 * self.size - ray.ox) * ray.idx;
            self.axis = Axis::X;
            self.cx >= x_lo && self.cx <= x_hi
        } else {
            self.cy += ray.sy;
            self.t = self.tmy;
            self.tmy = ((self.cy + ray.offy) as f64 * self.size - ray.oy) * ray.idy;
            self.axis = Axis::Y;
            self.cy >= y_lo && self.cy <= y_hi
        }
    }
}

/// `a.max(b)` without the NaN handling.
#[inline(always)]
pub(super) fn fmax(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}
