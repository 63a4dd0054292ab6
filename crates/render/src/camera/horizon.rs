//! Per-frame lower bounds on where a pixel's ray can first meet the terrain, so that its
//! walk starts close to the hit instead of at the camera.
//!
//! Split the horizontal directions the image covers into narrow *wedges* by `a`, the tangent
//! of a direction's angle to the camera's horizontal heading. A wedge narrower than a cell
//! at every distance walked can hold no cell that neither of its two boundary rays crosses
//! (a cell wholly between them would need a gap of a cell's width). So a ray of horizontal
//! direction inside the wedge and of slope `m` (rise per horizontal metre) is clear of every
//! cell whose box, seen from the eye, stays below slope `m`, up to the nearest cell of either
//! boundary ray whose box reaches `m`. Each boundary ray is walked once per frame band,
//! lazily (only as far as the slopes asked for need), keeping its running maximum slope and,
//! where that grows, how far the ray is surely clear: the clear distance of a slope is the
//! first such record at or above it. The walk of a pixel then starts at the lesser of the two
//! boundary rays' clear distances, and finds bit for bit what a walk from the eye finds
//! (`DdaState` computes every boundary from its index); a pixel whose slope no cell of the
//! wedge reaches, across the whole map, misses the terrain without a walk.
//!
//! Every estimate is on the safe side: a cell's box is first taken nearer and farther than it
//! is by the cell's diagonal (its nearest point is at most a diagonal before where the
//! boundary ray enters it), and only a cell that may raise the maximum by that estimate is
//! measured exactly (its box's nearest and farthest points, a hair widened for rounding);
//! records close together are merged into the nearer one; and a pixel within a hair of a
//! wedge's edge (or looking more than sideways, or straight down) gets no bound.

use super::*;

/// A cell's diagonal in cells.
const DIAGONAL: f64 = std::f64::consts::SQRT_2;

/// Records of a boundary ray closer together than this (in cells), or than [`MERGE_SHARE`]
/// of their distance, are merged into one, the nearer one's clear distance with the farther
/// one's slope: fewer records to search, at the price of walks starting that much earlier.
const MERGE_CELLS: f64 = 0.5;
/// See [`MERGE_CELLS`].
const MERGE_SHARE: f64 = 0.01;

/// The wedges of one frame: the camera's horizontal heading and the split of `a`.
pub(super) struct Horizon {
    /// Eye position (m).
    eye: DVec3,
    /// Unit horizontal heading and the unit horizontal right of it.
    f: DVec2,
    r: DVec2,
    /// `a` of the first wedge boundary and the wedge width in `a`.
    a0: f64,
    da: f64,
    inv_da: f64,
    /// Number of wedges.
    wedges: usize,
    /// How far (m, horizontally) a boundary ray is walked: the wedges are narrower than a
    /// cell up to there.
    reach: f64,
}

/// Where a pixel's walk starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Start {
    /// The ray meets no cell of the map: the walk can be skipped.
    Miss,
    /// The ray is clear of the terrain before this parameter (m along the ray).
    At(f64),
}

impl Horizon {
    /// The wedges for `view`, or `None` if some ray of the image looks sideways or behind the
    /// heading (or the view looks straight up or down), where `a` does not order directions.
    /// About one wedge per column of the image.
    pub(super) fn new(view: &View, cell: f64) -> Option<Horizon> {
        let f = DVec2::new(view.forward.x, view.forward.y).try_normalize()?;
        let r = DVec2::new(f.y, -f.x);
        // `a` is a ratio of two linear functions of the image position, so over the image
        // rectangle its extremes lie at the corners (where the heading term stays positive).
        let (w, h) = (view.width as f64, view.height as f64);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (x, y) in [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)] {
            let d = view.ray(x, y);
            let along = d.x * f.x + d.y * f.y;
            if along < 0.05 * (d.x * d.x + d.y * d.y).sqrt() || along <= 0.0 {
                return None;
            }
            let a = (d.x * r.x + d.y * r.y) / along;
            lo = lo.min(a);
            hi = hi.max(a);
        }
        let pad = 1e-3 * (hi - lo) + 1e-9;
        let (a0, a1) = (lo - pad, hi + pad);
        let wedges = (view.width as usize).max(16);
        let da = (a1 - a0) / wedges as f64;
        // A wedge's angle is at most its width in `a` (d(atan a)/da ≤ 1).
        let reach = cell / da;
        Some(Horizon { eye: view.eye, f, r, a0, da, inv_da: 1.0 / da, wedges, reach })
    }

    /// The range of boundary rays a band of columns `[x0, x1)` of `view` can ask for.
    pub(super) fn boundaries(&self, view: &View, x0: usize, x1: usize) -> (usize, usize) {
        let h = view.height as f64;
        let (mut lo, mut hi) = (usize::MAX, 0);
        for (x, y) in [(x0 as f64, 0.0), (x1 as f64, 0.0), (x0 as f64, h), (x1 as f64, h)] {
            let d = view.ray(x, y);
            let a = (d.x * self.r.x + d.y * self.r.y) / (d.x * self.f.x + d.y * self.f.y);
            let k = (((a - self.a0) * self.inv_da).floor().max(0.0) as usize).min(self.wedges - 1);
            lo = lo.min(k);
            hi = hi.max(k + 1);
        }
        (lo.saturating_sub(1), (hi + 1).min(self.wedges))
    }
}

/// What the bounds need of a row of rays, computed for the whole row in one loop of
/// independent arithmetic: the wedge coordinate `q` (wedge `⌊q⌋`; NaN for a ray with no
/// bound), the slope `m` and 1 / the horizontal length of the unit direction.
#[derive(Default)]
pub(super) struct Keys {
    pub(super) q: Vec<f64>,
    pub(super) m: Vec<f64>,
    pub(super) inv_dh: Vec<f64>,
}

impl Horizon {
    /// The [`Keys`] of unit directions given by components.
    pub(super) fn keys(&self, dx: &[f64], dy: &[f64], dz: &[f64], keys: &mut Keys) {
        let n = dx.len();
        keys.q.resize(n, 0.0);
        keys.m.resize(n, 0.0);
        keys.inv_dh.resize(n, 0.0);
        let (f, r, a0, inv_da) = (self.f, self.r, self.a0, self.inv_da);
        for i in 0..n {
            let (x, y, z) = (dx[i], dy[i], dz[i]);
            let dh2 = x * x + y * y;
            let along = x * f.x + y * f.y;
            let q = ((x * r.x + y * r.y) / along - a0) * inv_da;
            // Looking sideways or behind the heading, or straight up or down: no bound.
            keys.q[i] = if along > 0.0 && dh2 >= 1e-12 { q } else { f64::NAN };
            let dh = dh2.sqrt();
            keys.m[i] = z / dh;
            keys.inv_dh[i] = 1.0 / dh;
        }
    }
}

/// One boundary ray of the wedges, walked lazily over the cells.
struct Boundary {
    // The 2D walk in grid units (x, y in cells from the south-west corner), parameter s in
    // metres of horizontal distance from the eye.
    cx: i64,
    cy: i64,
    sx: i64,
    sy: i64,
    offx: i64,
    offy: i64,
    ex: f64,
    ey: f64,
    /// Metres of s per cell along x and y (signed), or infinite along an axis not crossed.
    isx: f64,
    isy: f64,
    smx: f64,
    smy: f64,
    /// Where the walk entered the current cell.
    s_in: f64,
    /// Where it leaves the map or reaches the wedge's reach.
    s_end: f64,
    /// Whether `s_end` is where the ray leaves the map (beyond it: no cells).
    leaves_map: bool,
    done: bool,
}

/// What a search needs of a boundary ray, kept apart from its walk's state so that a band's
/// searches read a small array.
#[derive(Clone, Copy)]
struct Hot {
    /// Running maximum slope of the cells walked.
    run: f64,
    /// What a slope above `run` gets once the walk is done: infinite if the ray left the
    /// map, else the clear distance up to the wedge's reach.
    tail: f64,
    /// The record the last query ended at: neighbouring pixels ask for nearby slopes, so the
    /// next search starts here.
    hint: usize,
    done: bool,
}

/// The boundary rays of one band of columns, walked as its pixels need them.
pub(super) struct Bands<'a> {
    hz: &'a Horizon,
    grid: &'a Grid,
    cell: f64,
    first: usize,
    hot: Vec<Hot>,
    /// Per boundary ray, records `(running maximum slope, clear distance in m)`, both
    /// increasing.
    recs: Vec<Vec<(f64, f64)>>,
    rays: Vec<Option<Boundary>>,
}

impl<'a> Bands<'a> {
    pub(super) fn new(hz: &'a Horizon, grid: &'a Grid, cell: f64, (first, last): (usize, usize)) -> Bands<'a> {
        let n = last + 1 - first;
        let hot = Hot { run: f64::NEG_INFINITY, tail: 0.0, hint: 0, done: false };
        Bands { hz, grid, cell, first, hot: vec![hot; n], recs: vec![Vec::new(); n], rays: (0..n).map(|_| None).collect() }
    }

    /// Where the walk of the unit ray `d` from the eye may start.
    #[cfg(test)]
    pub(super) fn start(&mut self, d: DVec3) -> Start {
        let mut keys = Keys::default();
        self.hz.keys(&[d.x], &[d.y], &[d.z], &mut keys);
        self.start_at(keys.q[0], keys.m[0], keys.inv_dh[0])
    }

    /// [`Bands::start`] from a ray's [`Keys`].
    #[inline]
    pub(super) fn start_at(&mut self, q: f64, m: f64, inv_dh: f64) -> Start {
        // (Fails for NaN, the mark of a ray with no bound, and for an infinite q.)
        if !(q >= self.first as f64 && q < (self.first + self.rays.len() - 1) as f64) {
            return Start::At(0.0);
        }
        let k = q as usize;
        // Within a hair of a wedge's edge the boundary ray's cells may differ from the pixel
        // ray's by a rounding error at a cell's corner: no bound there.
        let frac = q - k as f64;
        if !(1e-6..=1.0 - 1e-6).contains(&frac) {
            return Start::At(0.0);
        }
        let s = self.clear(k, m).min(self.clear(k + 1, m));
        if s == f64::INFINITY {
            return Start::Miss;
        }
        // Any start at or before the bound finds the same hit: the product is as good as the
        // quotient.
        Start::At(((s - 0.01 * self.cell) * inv_dh).max(0.0))
    }

    /// How far (m, horizontally) boundary ray `k` is clear of every cell whose box reaches
    /// slope `m`: infinite if it leaves the map before meeting one.
    #[inline]
    fn clear(&mut self, k: usize, m: f64) -> f64 {
        let j = k - self.first;
        if self.hot[j].run < m {
            if !self.hot[j].done {
                self.extend(j, m);
            }
            if self.hot[j].run < m {
                return self.hot[j].tail;
            }
        }
        // The first record whose slope is at least `m` (one exists): a linear scan from the
        // last query's record, since the pixels come in rows from the bottom up, each asking
        // for a slope a little above the last.
        let (recs, hot) = (&self.recs[j], &mut self.hot[j]);
        let mut i = hot.hint.min(recs.len() - 1);
        while recs[i].0 < m {
            i += 1;
        }
        while i > 0 && recs[i - 1].0 >= m {
            i -= 1;
        }
        hot.hint = i;
        recs[i].1
    }

    /// Walks boundary ray `first + j` on (starting it if new) until its running maximum
    /// reaches `m` or its walk ends.
    #[cold]
    fn extend(&mut self, j: usize, m: f64) {
        let (hz, grid, cell) = (self.hz, self.grid, self.cell);
        let b = self.rays[j].get_or_insert_with(|| Boundary::new(hz, grid, cell, self.first + j));
        let hot = &mut self.hot[j];
        if !b.done {
            b.walk(grid, cell, hz.eye.z, m, &mut hot.run, &mut self.recs[j]);
        }
        hot.done = b.done;
        hot.tail = if b.leaves_map { f64::INFINITY } else { (b.s_end - 2.0 * cell).max(0.0) };
    }
}

impl Boundary {
    fn new(hz: &Horizon, grid: &Grid, cell: f64, k: usize) -> Boundary {
        let a = hz.a0 + k as f64 * hz.da;
        let u = (hz.f + hz.r * a).normalize();
        let (ex, ey) = (hz.eye.x * grid.inv_cell, hz.eye.y * grid.inv_cell);
        // Clip to the map rectangle (grid units).
        let (mut s0, mut s1) = (0.0f64, hz.reach);
        let mut inside = true;
        for (e, du, max) in [(ex, u.x, grid.cols as f64), (ey, u.y, grid.rows as f64)] {
            if du == 0.0 {
                inside &= e >= 0.0 && e < max;
            } else {
                let (ta, tb) = ((0.0 - e) * cell / du, (max - e) * cell / du);
                s0 = s0.max(ta.min(tb));
                s1 = s1.min(ta.max(tb));
            }
        }
        let leaves_map = s1 < hz.reach;
        let (sx, sy) = (if u.x > 0.0 { 1 } else { -1 }, if u.y > 0.0 { 1 } else { -1 });
        let (offx, offy) = ((u.x > 0.0) as i64, (u.y > 0.0) as i64);
        let (isx, isy) = (if u.x != 0.0 { cell / u.x } else { f64::INFINITY }, if u.y != 0.0 { cell / u.y } else { f64::INFINITY });
        let mut b = Boundary { cx: 0, cy: 0, sx, sy, offx, offy, ex, ey, isx, isy, smx: f64::INFINITY, smy: f64::INFINITY, s_in: s0, s_end: s1, leaves_map, done: !inside || s0 >= s1 };
        if !b.done {
            let (px, py) = (ex + u.x * s0 / cell, ey + u.y * s0 / cell);
            b.cx = (px as i64).clamp(0, grid.cols as i64 - 1);
            b.cy = (py as i64).clamp(0, grid.rows as i64 - 1);
            b.smx = if isx.is_finite() { ((b.cx + offx) as f64 - ex) * isx } else { f64::INFINITY };
            b.smy = if isy.is_finite() { ((b.cy + offy) as f64 - ey) * isy } else { f64::INFINITY };
        }
        b
    }

    /// Walks on until the running maximum slope reaches `m` or the walk ends.
    fn walk(&mut self, grid: &Grid, cell: f64, z: f64, m: f64, run: &mut f64, recs: &mut Vec<(f64, f64)>) {
        let heights = &grid.levels[0].max;
        let cols = grid.cols as i64;
        let diag = DIAGONAL * cell;
        while *run < m {
            let s_out = fmin(fmin(self.smx, self.smy), self.s_end);
            let rise = heights[(self.cy * cols + self.cx) as usize] as f64 - z;
            // The steepest slope of the cell's box seen from the eye: its top at its nearest
            // point if the top is above the eye, else at its farthest.
            let near = self.s_in - diag;
            let steep = if rise >= 0.0 { if near > 0.0 { rise / near } else { f64::INFINITY } } else { rise / (s_out + diag) };
            if steep > *run {
                // The cheap estimate says the cell may raise the maximum: measure the box's
                // nearest and farthest points exactly (a hair nearer and farther, for the
                // rounding), which tightens the bound by up to a diagonal.
                let (x0, y0) = (self.cx as f64, self.cy as f64);
                let (nx, ny) = (fmax(fmax(x0 - self.ex, self.ex - (x0 + 1.0)), 0.0), fmax(fmax(y0 - self.ey, self.ey - (y0 + 1.0)), 0.0));
                let near = (nx * nx + ny * ny).sqrt() * cell * (1.0 - 1e-9);
                let steep = if rise >= 0.0 {
                    if near > 0.0 { rise / near } else { f64::INFINITY }
                } else {
                    let (fx, fy) = (fmax((self.ex - x0).abs(), (x0 + 1.0 - self.ex).abs()), fmax((self.ey - y0).abs(), (y0 + 1.0 - self.ey).abs()));
                    rise / ((fx * fx + fy * fy).sqrt() * cell * (1.0 + 1e-9))
                };
                if steep > *run {
                    *run = steep;
                    match recs.last_mut() {
                        Some(last) if near - last.1 < fmax(MERGE_CELLS * cell, MERGE_SHARE * last.1) => last.0 = steep,
                        _ => recs.push((steep, near)),
                    }
                }
            }
            if s_out >= self.s_end {
                self.done = true;
                return;
            }
            if self.smx < self.smy {
                self.cx += self.sx;
                self.smx = ((self.cx + self.offx) as f64 - self.ex) * self.isx;
            } else {
                self.cy += self.sy;
                self.smy = ((self.cy + self.offy) as f64 - self.ey) * self.isy;
            }
            self.s_in = s_out;
            if self.cx < 0 || self.cy < 0 || self.cx >= cols || self.cy >= grid.rows as i64 {
                // Left the map a rounding error before the clip said so.
                self.done = true;
                self.leaves_map = true;
                return;
            }
        }
    }
}
