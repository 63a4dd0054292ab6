//! Grid ray casting through the height map (Amanatides & Woo 1987): the cells a segment
//! crosses, in order, with the segment's parameter interval in each. Lines of sight, the
//! occlusion metric and the camera renderer are built on it.

use std::ops::ControlFlow;

use crate::{DVec2, DVec3, HeightMap, ObjectClass};

/// Visits, in order, every cell the 2D segment a→b crosses, calling `f(row, col, t0, t1)`
/// with the parameter interval `[t0, t1] ⊆ [0, 1]` the segment spends in the cell. Stops
/// early when `f` breaks. Parts of the segment off the map are not visited; the return value
/// says whether the whole segment stayed on the map (`true`) or the walk was cut short or
/// left the map (`false`).
pub fn traverse(map: &HeightMap, a: DVec2, b: DVec2, mut f: impl FnMut(usize, usize, f64, f64) -> ControlFlow<()>) -> bool {
    let s = map.cell();
    let (w, h) = (map.width_m(), map.depth_m());
    let d = b - a;
    // Clip the segment to the map rectangle (Liang–Barsky), so the walk starts on the map.
    let mut t_lo = 0.0f64;
    let mut t_hi = 1.0f64;
    for (p, q) in [(-d.x, a.x), (d.x, w - a.x), (-d.y, a.y), (d.y, h - a.y)] {
        if p == 0.0 {
            if q < 0.0 {
                return false;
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
        return false;
    }
    let on_map = t_lo <= 0.0 && t_hi >= 1.0;
    let start = a + d * t_lo;
    // Grid coordinates with y counted from the south edge.
    let mut cx = ((start.x / s).floor() as i64).clamp(0, map.cols() as i64 - 1);
    let mut cy = ((start.y / s).floor() as i64).clamp(0, map.rows() as i64 - 1);
    let step_x: i64 = if d.x > 0.0 { 1 } else { -1 };
    let step_y: i64 = if d.y > 0.0 { 1 } else { -1 };
    let next_boundary = |c: i64, step: i64| if step > 0 { (c + 1) as f64 * s } else { c as f64 * s };
    let mut t_max_x = if d.x != 0.0 { (next_boundary(cx, step_x) - a.x) / d.x } else { f64::INFINITY };
    let mut t_max_y = if d.y != 0.0 { (next_boundary(cy, step_y) - a.y) / d.y } else { f64::INFINITY };
    let t_delta_x = if d.x != 0.0 { s / d.x.abs() } else { f64::INFINITY };
    let t_delta_y = if d.y != 0.0 { s / d.y.abs() } else { f64::INFINITY };
    let mut t = t_lo;
    loop {
        let t_next = t_max_x.min(t_max_y).min(t_hi);
        let row = map.rows() - 1 - cy as usize;
        if f(row, cx as usize, t, t_next).is_break() {
            return false;
        }
        if t_next >= t_hi {
            return on_map;
        }
        if t_max_x < t_max_y {
            cx += step_x;
            t = t_max_x;
            t_max_x += t_delta_x;
        } else {
            cy += step_y;
            t = t_max_y;
            t_max_y += t_delta_y;
        }
        if cx < 0 || cy < 0 || cx >= map.cols() as i64 || cy >= map.rows() as i64 {
            return false;
        }
    }
}

/// Whether the 3D segment a→b passes above the surface everywhere (a free line of sight).
/// Cells off the map, or marked off-map, block. Being exactly on the surface does not block.
pub fn line_of_sight(map: &HeightMap, a: DVec3, b: DVec3) -> bool {
    let dz = b.z - a.z;
    traverse(map, a.truncate(), b.truncate(), |r, c, t0, t1| {
        let zmin = a.z + dz * if dz > 0.0 { t0 } else { t1 };
        if map.class(r, c) == ObjectClass::OffMap || zmin < map.h(r, c) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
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
