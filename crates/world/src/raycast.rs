//! Grid ray casting through the height map (Amanatides & Woo 1987): the cells a segment
//! crosses, in order, with the segment's parameter interval in each. Lines of sight, the
//! occlusion metric and the camera renderer are built on it.

use std::ops::ControlFlow;

use crate::{DVec2, DVec3, HeightMap, ObjectClass};

/// An Amanatides–Woo walk of the 2D segment a → a + d over the map's cells, clipped to the
/// map: the current cell (y counted from the south edge), the parameter at which the walk
/// entered it, and the parameters of the next boundaries. [`traverse`] and [`line_of_sight`]
/// both take its steps, so both see the same cells at the same parameters.
struct Walk {
    cx: i64,
    cy: i64,
    step_x: i64,
    step_y: i64,
    t: f64,
    t_max_x: f64,
    t_max_y: f64,
    t_delta_x: f64,
    t_delta_y: f64,
    /// The clipped parameter range.
    t_lo: f64,
    t_hi: f64,
}

impl Walk {
    /// The walk, or `None` if the segment misses the map.
    #[inline(always)]
    fn new(map: &HeightMap, a: DVec2, d: DVec2) -> Option<Walk> {
        let s = map.cell();
        let (w, h) = (map.width_m(), map.depth_m());
        // Clip the segment to the map rectangle (Liang–Barsky), so the walk starts on the map.
        let mut t_lo = 0.0f64;
        let mut t_hi = 1.0f64;
        for (p, q) in [(-d.x, a.x), (d.x, w - a.x), (-d.y, a.y), (d.y, h - a.y)] {
            if p == 0.0 {
                if q < 0.0 {
                    return None;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t_lo = t_lo.max(r);
                } else {
                    t_hi = t_hi.min(r);
                }
            }
        }
        if t_lo > t_hi {
            return None;
        }
        let start = a + d * t_lo;
        // Truncation, not `floor` (a libm call on the x86-64 baseline): after the clamp both
        // give the same cell for every input.
        let cx = ((start.x / s) as i64).clamp(0, map.cols() as i64 - 1);
        let cy = ((start.y / s) as i64).clamp(0, map.rows() as i64 - 1);
        let step_x: i64 = if d.x > 0.0 { 1 } else { -1 };
        let step_y: i64 = if d.y > 0.0 { 1 } else { -1 };
        let next_boundary = |c: i64, step: i64| if step > 0 { (c + 1) as f64 * s } else { c as f64 * s };
        Some(Walk {
            cx,
            cy,
            step_x,
            step_y,
            t: t_lo,
            t_max_x: if d.x != 0.0 { (next_boundary(cx, step_x) - a.x) / d.x } else { f64::INFINITY },
            t_max_y: if d.y != 0.0 { (next_boundary(cy, step_y) - a.y) / d.y } else { f64::INFINITY },
            t_delta_x: if d.x != 0.0 { s / d.x.abs() } else { f64::INFINITY },
            t_delta_y: if d.y != 0.0 { s / d.y.abs() } else { f64::INFINITY },
            t_lo,
            t_hi,
        })
    }

    /// Whether the whole segment lies on the map.
    fn on_map(&self) -> bool {
        self.t_lo <= 0.0 && self.t_hi >= 1.0
    }

    /// The parameter at which the walk leaves the current cell.
    #[inline(always)]
    fn t_next(&self) -> f64 {
        self.t_max_x.min(self.t_max_y).min(self.t_hi)
    }

    /// Steps into the next cell; `false` when that is off the map.
    #[inline(always)]
    fn step(&mut self, cols: i64, rows: i64) -> bool {
        if self.t_max_x < self.t_max_y {
            self.cx += self.step_x;
            self.t = self.t_max_x;
            self.t_max_x += self.t_delta_x;
        } else {
            self.cy += self.step_y;
            self.t = self.t_max_y;
            self.t_max_y += self.t_delta_y;
        }
        self.cx >= 0 && self.cy >= 0 && self.cx < cols && self.cy < rows
    }
}

/// Visits, in order, every cell the 2D segment a→b crosses, calling `f(row, col, t0, t1)`
/// with the parameter interval `[t0, t1] ⊆ [0, 1]` the segment spends in the cell. Stops
/// early when `f` breaks. Parts of the segment off the map are not visited; the return value
/// says whether the whole segment stayed on the map (`true`) or the walk was cut short or
/// left the map (`false`).
pub fn traverse(map: &HeightMap, a: DVec2, b: DVec2, mut f: impl FnMut(usize, usize, f64, f64) -> ControlFlow<()>) -> bool {
    let Some(mut walk) = Walk::new(map, a, b - a) else { return false };
    let on_map = walk.on_map();
    let (cols, rows) = (map.cols() as i64, map.rows() as i64);
    loop {
        let t_next = walk.t_next();
        let row = map.rows() - 1 - walk.cy as usize;
        if f(row, walk.cx as usize, walk.t, t_next).is_break() {
            return false;
        }
        if t_next >= walk.t_hi {
            return on_map;
        }
        if !walk.step(cols, rows) {
            return false;
        }
    }
}

/// Whether the 3D segment a→b passes above the surface everywhere (a free line of sight).
/// Cells off the map, or marked off-map, block. Being exactly on the surface does not block.
///
/// This is the occlusion metric's inner loop, so it is [`traverse`] written out for this one
/// test, on the same [`Walk`] (a test holds the two to the same answer on random segments): a
/// segment that leaves the map is blocked before any cell is read, and each cell costs two
/// loads.
pub fn line_of_sight(map: &HeightMap, a: DVec3, b: DVec3) -> bool {
    let Some(mut walk) = Walk::new(map, a.truncate(), b.truncate() - a.truncate()) else { return false };
    // A segment not wholly on the map is not a free line of sight, whatever its cells hold.
    if !walk.on_map() {
        return false;
    }
    let (rows, cols) = (map.rows() as i64, map.cols() as i64);
    let (heights, classes) = (map.heights(), map.classes());
    let dz = b.z - a.z;
    loop {
        let t_next = walk.t_next();
        let i = ((rows - 1 - walk.cy) * cols + walk.cx) as usize;
        let zmin = a.z + dz * if dz > 0.0 { walk.t } else { t_next };
        if classes[i] == ObjectClass::OffMap || zmin < heights[i] as f64 {
            return false;
        }
        if t_next >= walk.t_hi {
            return true;
        }
        if !walk.step(cols, rows) {
            return false;
        }
    }
}

/// [`line_of_sight`] from `a` to each of the points above one horizontal position `b`, at
/// the heights `zs`: `free[j]` is `line_of_sight(map, a, b.extend(zs[j]))`, bit for bit.
///
/// The segments share their horizontal projection, so they cross the same cells at the same
/// parameters: one walk reads each cell once for all of them, and each segment makes the
/// comparisons its own walk would. The walk stops once every segment is blocked. The
/// occlusion metric's samples stand in columns (the same point across, several heights), so
/// this replaces a walk per sample by a walk per column.
pub fn lines_of_sight_up(map: &HeightMap, a: DVec3, b: DVec2, zs: &[f64], free: &mut [bool]) {
    assert_eq!(zs.len(), free.len(), "one answer per height");
    free.iter_mut().for_each(|f| *f = false);
    let Some(mut walk) = Walk::new(map, a.truncate(), b - a.truncate()) else { return };
    if !walk.on_map() {
        return;
    }
    free.iter_mut().for_each(|f| *f = true);
    let mut open = zs.len();
    let (rows, cols) = (map.rows() as i64, map.cols() as i64);
    let (heights, classes) = (map.heights(), map.classes());
    loop {
        let t_next = walk.t_next();
        let i = ((rows - 1 - walk.cy) * cols + walk.cx) as usize;
        if classes[i] == ObjectClass::OffMap {
            free.iter_mut().for_each(|f| *f = false);
            return;
        }
        let h = heights[i] as f64;
        for (f, z) in free.iter_mut().zip(zs) {
            let dz = z - a.z;
            let zmin = a.z + dz * if dz > 0.0 { walk.t } else { t_next };
            if *f && zmin < h {
                *f = false;
                open -= 1;
            }
        }
        if open == 0 || t_next >= walk.t_hi {
            return;
        }
        if !walk.step(cols, rows) {
            free.iter_mut().for_each(|f| *f = false);
            return;
        }
    }
}

/// Sufficient test that every segment from `a` to one of `targets` is a free line of sight:
/// `true` proves [`line_of_sight`] true for each of them; `false` says nothing. One pass over
/// the cells under the whole bundle replaces a walk per segment, so a bundle that clears
/// everything (most of a shot's visibility samples) costs a fraction of walking it.
///
/// Why it is exact: the bundle is cut into bands of its parameter t (0 at `a`, 1 at the
/// targets). A segment's cell can block it only if the cell's height exceeds the segment's
/// height where it crosses the cell, and within a band every segment is at least as high as
/// the lowest of the band's end points over all targets (heights are linear in t). Every cell
/// a segment crosses in a band lies within one cell of the band's bounding box (the margin
/// covers the walk's rounding), so if no cell of the widened box is off the map, marked
/// off-map or higher than the band's lowest point (less a slack for rounding), no segment is
/// blocked there.
pub fn all_clear(map: &HeightMap, a: DVec3, targets: &[DVec3]) -> bool {
    let Some(first) = targets.first() else { return true };
    let (mut lo, mut hi) = (*first, *first);
    for p in &targets[1..] {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    all_clear_box(map, a, lo, hi)
}

/// [`all_clear`] for every target in the box `[lo, hi]`: the proof there reads only the
/// targets' bounding box, so `all_clear(map, a, targets)` is this with their bounding box
/// (component-wise `min` and `max`), and a caller that knows the box need not list them.
pub fn all_clear_box(map: &HeightMap, a: DVec3, lo: DVec3, hi: DVec3) -> bool {
    /// Bands of t: enough that the low end near the targets does not hold the high end near
    /// `a` down, few enough that the boxes' one-cell margins do not overlap much.
    const BANDS: usize = 4;
    /// Slack in m for the rounding of the walk's heights and parameters.
    const SLACK_M: f64 = 1e-6;
    if !(lo.is_finite() && hi.is_finite() && a.is_finite()) {
        return false;
    }
    let s = map.cell();
    let (rows, cols) = (map.rows() as i64, map.cols() as i64);
    let (heights, classes) = (map.heights(), map.classes());
    for band in 0..BANDS {
        // The band's parameters, widened a little for the walk's accumulated rounding.
        let t0 = (band as f64 / BANDS as f64 - 1e-6).max(0.0);
        let t1 = ((band + 1) as f64 / BANDS as f64 + 1e-6).min(1.0);
        let at = |b: f64, av: f64, t: f64| av + (b - av) * t;
        let zmin = [at(lo.z, a.z, t0), at(lo.z, a.z, t1), at(hi.z, a.z, t0), at(hi.z, a.z, t1)].into_iter().fold(f64::INFINITY, f64::min) - SLACK_M;
        let xs = [at(lo.x, a.x, t0), at(lo.x, a.x, t1), at(hi.x, a.x, t0), at(hi.x, a.x, t1)];
        let ys = [at(lo.y, a.y, t0), at(lo.y, a.y, t1), at(hi.y, a.y, t0), at(hi.y, a.y, t1)];
        // Truncation, not `floor`: they differ only below 0, where both boxes start off the
        // map and the test gives up alike.
        let cell = |v: f64| (v / s) as i64;
        let x0 = cell(xs.into_iter().fold(f64::INFINITY, f64::min)) - 1;
        let x1 = cell(xs.into_iter().fold(f64::NEG_INFINITY, f64::max)) + 1;
        let y0 = cell(ys.into_iter().fold(f64::INFINITY, f64::min)) - 1;
        let y1 = cell(ys.into_iter().fold(f64::NEG_INFINITY, f64::max)) + 1;
        if x0 < 0 || y0 < 0 || x1 >= cols || y1 >= rows {
            // Near the edge a segment may leave the map, which blocks it: walk instead.
            return false;
        }
        for cy in y0..=y1 {
            let row = (rows - 1 - cy) * cols;
            for i in (row + x0) as usize..=(row + x1) as usize {
                if classes[i] == ObjectClass::OffMap || heights[i] as f64 > zmin {
                    return false;
                }
            }
        }
    }
    true
}

/// First point where the ray `origin + t·dir` (t in [0, t_max]) meets the surface, as
/// `(t, row, col, side)`: `side` is `None` for a hit on a cell's top face and
/// `Some(normal)` for a hit on a cell's vertical wall (normal pointing back at the ray).
pub fn first_hit(map: &HeightMap, origin: DVec3, dir: DVec3, t_max: f64) -> Option<(f64, usize, usize, Option<DVec2>)> {
    let b = origin + dir * t_max;
    let mut hit = None;
    traverse(map, origin.truncate(), b.truncate(), |r, c, t0, t1| {
        let top = if map.class(r, c) == ObjectClass::OffMap { f64::INFINITY } else { map.h(r, c) };
        let z0 = origin.z + dir.z * t0 * t_max;
        let z1 = origin.z + dir.z * t1 * t_max;
        if z0 < top {
            // Entered through the wall of this cell (or started inside it).
            let normal = wall_normal(map, origin.truncate(), b.truncate(), t0, r, c);
            hit = Some((t0 * t_max, r, c, Some(normal)));
            return ControlFlow::Break(());
        }
        if z1 < top {
            // Descends onto the top face inside this cell.
            let t = if dir.z != 0.0 { (top - origin.z) / dir.z } else { t1 * t_max };
            hit = Some((t.max(t0 * t_max), r, c, None));
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    });
    hit
}

fn wall_normal(map: &HeightMap, a: DVec2, b: DVec2, t0: f64, _r: usize, _c: usize) -> DVec2 {
    // The entry point lies on a cell boundary: whichever grid line it is closer to is the
    // wall it came through; at a corner the ray's dominant direction decides.
    let s = map.cell();
    let d = b - a;
    let p = a + d * t0;
    let fx = (p.x / s - (p.x / s).round()).abs();
    let fy = (p.y / s - (p.y / s).round()).abs();
    let x_face = if (fx - fy).abs() < 1e-9 { d.x.abs() >= d.y.abs() } else { fx < fy };
    if x_face { DVec2::new(-d.x.signum(), 0.0) } else { DVec2::new(0.0, -d.y.signum()) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `line_of_sight` as it was first written, on [`traverse`]: the reference the written-out
    /// version must agree with.
    fn line_of_sight_by_traverse(map: &HeightMap, a: DVec3, b: DVec3) -> bool {
        let dz = b.z - a.z;
        traverse(map, a.truncate(), b.truncate(), |r, c, t0, t1| {
            let zmin = a.z + dz * if dz > 0.0 { t0 } else { t1 };
            if map.class(r, c) == ObjectClass::OffMap || zmin < map.h(r, c) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        })
    }

    /// Uniform numbers in [0, 1) from a fixed seed (a 64-bit LCG: enough for test cases).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A `rows × cols` map of 1 m cells with `blocks` random buildings up to `side` + 1 m a
    /// side and `height` m tall (whole metres, so some segments graze roofs exactly).
    fn city(rows: usize, cols: usize, blocks: usize, side: f64, height: f64, rand: &mut impl FnMut() -> f64) -> HeightMap {
        let mut m = HeightMap::flat(rows, cols, 1.0);
        for _ in 0..blocks {
            let (x, y) = (rand() * cols as f64, rand() * rows as f64);
            m.fill_rect(x, y, x + 1.0 + rand() * side, y + 1.0 + rand() * side, (rand() * height).round(), ObjectClass::Building);
        }
        m
    }

    #[test]
    fn written_out_line_of_sight_agrees_with_traverse() {
        // A small city of random blocks, an off-map corner, and segments of every kind: on
        // the map, leaving it, vertical, axis-aligned, grazing roofs exactly.
        let mut rand = uniform(12345);
        let mut m = city(40, 30, 40, 4.0, 12.0, &mut rand);
        m.fill_rect(0.0, 0.0, 3.0, 3.0, 0.0, ObjectClass::OffMap);
        let mut agree = 0;
        for k in 0..20_000 {
            let mut p = || DVec3::new(rand() * 36.0 - 3.0, rand() * 46.0 - 3.0, (rand() * 14.0).round() * if k % 3 == 0 { 1.0 } else { rand() });
            let (a, mut b) = (p(), p());
            match k % 7 {
                0 => b = DVec3::new(a.x, a.y, b.z),
                1 => b.y = a.y,
                2 => b.x = a.x.round(),
                _ => {}
            }
            assert_eq!(line_of_sight(&m, a, b), line_of_sight_by_traverse(&m, a, b), "{a:?} → {b:?}");
            agree += line_of_sight(&m, a, b) as usize;
        }
        // Both answers occur often.
        assert!(agree > 2_000 && agree < 18_000, "{agree} clear");
    }

    #[test]
    fn a_column_of_lines_of_sight_gives_each_line_of_sight() {
        let mut rand = uniform(11);
        let mut blocked = 0;
        for trial in 0..40 {
            let m = city(40, 50, 12, 3.0 + trial as f64 * 0.1, 6.0, &mut rand);
            for _ in 0..200 {
                // Points on, off and above the map; heights below, between and above the blocks.
                let a = DVec3::new(rand() * 34.0 - 4.0, rand() * 28.0 - 4.0, rand() * 12.0 - 1.0);
                let b = DVec2::new(rand() * 34.0 - 4.0, rand() * 28.0 - 4.0);
                let zs: Vec<f64> = (0..1 + (rand() * 9.0) as usize).map(|_| rand() * 12.0 - 1.0).collect();
                let mut free = vec![true; zs.len()];
                lines_of_sight_up(&m, a, b, &zs, &mut free);
                for (z, f) in zs.iter().zip(&free) {
                    assert_eq!(*f, line_of_sight(&m, a, b.extend(*z)), "{a:?} → {b:?} at {z}");
                    blocked += !*f as usize;
                }
            }
        }
        assert!(blocked > 1000, "the random segments must block often: {blocked}");
    }

    #[test]
    fn all_clear_never_claims_a_blocked_segment_and_often_proves_clear_ones() {
        // Bundles like the camera's: a point above, targets on a small body near the ground,
        // among random blocks, off-map cells and the map's edge.
        let mut rand = uniform(99);
        let mut m = city(60, 50, 30, 3.0, 8.0, &mut rand);
        m.fill_rect(40.0, 0.0, 50.0, 6.0, 0.0, ObjectClass::OffMap);
        let (mut proved, mut clear) = (0, 0);
        for _ in 0..5_000 {
            let feet = DVec3::new(rand() * 54.0 - 2.0, rand() * 64.0 - 2.0, 0.0);
            let az = rand() * std::f64::consts::TAU;
            let d = 4.0 + rand() * 10.0;
            let cam = feet + DVec3::new(d * az.cos(), d * az.sin(), 0.5 + rand() * 9.0);
            let targets: Vec<DVec3> = (0..8).map(|j| feet + DVec3::new(0.3 * (rand() - 0.5), 0.3 * (rand() - 0.5), 0.1 + 0.2 * j as f64)).collect();
            let all = targets.iter().all(|&t| line_of_sight(&m, cam, t));
            if all_clear(&m, cam, &targets) {
                assert!(all, "claimed clear: {cam:?} → {targets:?}");
                proved += 1;
            }
            clear += all as usize;
        }
        assert!(proved * 2 > clear, "proved {proved} of {clear} clear bundles");
        assert!(all_clear(&m, DVec3::new(10.0, 10.0, 5.0), &[]));
    }

    #[test]
    fn visits_cells_in_order_without_gaps() {
        let m = HeightMap::flat(10, 10, 1.0);
        let mut cells = vec![];
        let mut last_t = 0.0;
        let on = traverse(&m, DVec2::new(0.5, 0.5), DVec2::new(7.5, 3.2), |r, c, t0, t1| {
            assert!((t0 - last_t).abs() < 1e-9 && t1 >= t0);
            last_t = t1;
            cells.push((r, c));
            ControlFlow::Continue(())
        });
        assert!(on);
        assert!((last_t - 1.0).abs() < 1e-9);
        assert_eq!(cells.first(), Some(&(9, 0)));
        assert_eq!(cells.last(), Some(&(6, 7)));
        // Consecutive cells share an edge (4-connected walk).
        for w in cells.windows(2) {
            let dr = (w[0].0 as i64 - w[1].0 as i64).abs();
            let dc = (w[0].1 as i64 - w[1].1 as i64).abs();
            assert_eq!(dr + dc, 1);
        }
    }

    #[test]
    fn wall_blocks_line_of_sight_and_low_wall_does_not() {
        let mut m = HeightMap::flat(20, 20, 1.0);
        m.fill_rect(9.0, 0.0, 10.0, 20.0, 5.0, ObjectClass::Building);
        assert!(!line_of_sight(&m, DVec3::new(2.0, 10.0, 3.0), DVec3::new(18.0, 10.0, 1.0)));
        assert!(line_of_sight(&m, DVec3::new(2.0, 10.0, 12.0), DVec3::new(18.0, 10.0, 8.0)));
        assert!(line_of_sight(&m, DVec3::new(2.0, 2.0, 3.0), DVec3::new(8.0, 18.0, 1.0)));
    }

    #[test]
    fn first_hit_finds_the_wall() {
        let mut m = HeightMap::flat(20, 20, 1.0);
        m.fill_rect(9.0, 0.0, 10.0, 20.0, 5.0, ObjectClass::Building);
        let (t, _, c, side) = first_hit(&m, DVec3::new(2.0, 10.3, 3.0), DVec3::X, 30.0).unwrap();
        assert!((t - 7.0).abs() < 1e-9 && c == 9);
        assert_eq!(side, Some(DVec2::new(-1.0, 0.0)));
        // Straight down onto the ground.
        let (t, _, _, side) = first_hit(&m, DVec3::new(2.5, 2.5, 3.0), DVec3::NEG_Z, 30.0).unwrap();
        assert!((t - 3.0).abs() < 1e-9 && side.is_none());
    }
}
