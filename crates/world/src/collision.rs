//! The one exact geometry of the 2.5D world that everything else is measured against: the
//! collision rule (`SPEC.md` "Planner", last point) and the exact distance from a point to
//! the nearest obstacle column.
//!
//! An obstacle is a cell whose height is above 0 or that is off the map (a wall of unbounded
//! height); its solid is the box `cell square × [0, h]` (off-map: `× [0, ∞)`). The flat ground
//! and the map border are not obstacles here; the collision rule adds them itself. The
//! distance field (`distance.rs`) approximates [`obstacle_distance`] on voxels, and the
//! planner plans against the field with its error bound subtracted (a test measures the
//! bound on every built-in world), while the simulator's safety layer and the evaluation's
//! clearance figures use these exact functions.

use crate::{DVec2, DVec3, HeightMap, ObjectClass};

/// Whether a sphere of `radius` at `p` touches the ground, an obstacle column, an off-map
/// cell, or has left the map. Exact for the 2.5D box geometry of the height map.
pub fn collides(map: &HeightMap, p: DVec3, radius: f64) -> bool {
    if !p.is_finite() || !map.contains(p.truncate()) || p.z < radius {
        return true;
    }
    let s = map.cell();
    // Truncating casts, not `floor` (a libm call on the x86-64 baseline, and this runs for
    // every candidate shot target): a negative value casts to 0 as `floor().max(0)` gives,
    // and the upper ends are positive on the map.
    let x0 = ((p.x - radius) / s) as usize;
    let x1 = (((p.x + radius) / s) as usize).min(map.cols() - 1);
    let y0 = ((p.y - radius) / s) as usize;
    let y1 = (((p.y + radius) / s) as usize).min(map.rows() - 1);
    for ys in y0..=y1 {
        let r = map.rows() - 1 - ys;
        for c in x0..=x1 {
            let class = map.class(r, c);
            let h = map.h(r, c);
            if class != ObjectClass::OffMap && p.z - h >= radius {
                continue;
            }
            // Horizontal distance from p to the cell's square.
            let lo = DVec2::new(c as f64 * s, ys as f64 * s);
            let hi = lo + DVec2::splat(s);
            let q = p.truncate().clamp(lo, hi);
            let dxy2 = (p.truncate() - q).length_squared();
            let dz = if class == ObjectClass::OffMap { 0.0 } else { (p.z - h).max(0.0) };
            if dxy2 + dz * dz < radius * radius {
                return true;
            }
        }
    }
    false
}

/// Exact Euclidean distance (m) from `p` to the nearest obstacle column (cells above the
/// ground or off the map; the ground and the map border excluded), 0 inside one, and
/// `max_m` when none lies within `max_m`. Cost grows with `(max_m / cell)²`, so callers
/// bound `max_m` (the distance field gives a good bound).
pub fn obstacle_distance(map: &HeightMap, p: DVec3, max_m: f64) -> f64 {
    if !p.is_finite() {
        return 0.0;
    }
    let s = map.cell();
    // Saturating truncation, not `floor` (a libm call on the x86-64 baseline): below 0 both
    // give cell 0, above the map both the last cell.
    let (last_c, last_r) = (map.cols() - 1, map.rows() - 1);
    let x0 = (((p.x - max_m) / s) as usize).min(last_c);
    let x1 = (((p.x + max_m) / s) as usize).min(last_c);
    let y0 = (((p.y - max_m) / s) as usize).min(last_r);
    let y1 = (((p.y + max_m) / s) as usize).min(last_r);
    let mut best2 = max_m * max_m;
    for ys in y0..=y1 {
        let r = map.rows() - 1 - ys;
        // The row's horizontal distance alone may already be too far.
        let ylo = ys as f64 * s;
        let dy = (ylo - p.y).max(p.y - (ylo + s)).max(0.0);
        if dy * dy >= best2 {
            continue;
        }
        for c in x0..=x1 {
            let class = map.class(r, c);
            let h = map.h(r, c);
            let off = class == ObjectClass::OffMap;
            if !off && h <= 0.0 {
                continue;
            }
            let xlo = c as f64 * s;
            let dx = (xlo - p.x).max(p.x - (xlo + s)).max(0.0);
            let dz = if off { 0.0 } else { (p.z - h).max(0.0) };
            let d2 = dx * dx + dy * dy + dz * dz;
            if d2 < best2 {
                best2 = d2;
            }
        }
    }
    best2.sqrt()
}

/// Exact clearance (m) of a body of `radius` at `p` from everything the collision rule
/// counts: the body's distance to obstacles and to the ground, and the centre's distance to
/// the map border (the rule counts leaving the map by the centre), whichever is least
/// (negative when it collides, at most `max_m − radius`). `body_clearance < 0` exactly when
/// [`collides`] says so, up to the touching case (a test holds them together).
pub fn body_clearance(map: &HeightMap, p: DVec3, radius: f64, max_m: f64) -> f64 {
    if !p.is_finite() || !map.contains(p.truncate()) {
        return -radius;
    }
    let border = p.x.min(p.y).min(map.width_m() - p.x).min(map.depth_m() - p.y);
    (obstacle_distance(map, p, max_m).min(p.z) - radius).min(border)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn block_map() -> HeightMap {
        let mut map = HeightMap::flat(20, 20, 1.0);
        map.fill_rect(10.0, 10.0, 12.0, 12.0, 5.0, ObjectClass::Building);
        map
    }

    #[test]
    fn collision_rule() {
        let map = block_map();
        assert!(!collides(&map, DVec3::new(5.0, 5.0, 3.0), 0.5));
        assert!(collides(&map, DVec3::new(5.0, 5.0, 0.4), 0.5), "ground");
        assert!(collides(&map, DVec3::new(9.6, 11.0, 3.0), 0.5), "wall");
        assert!(!collides(&map, DVec3::new(9.4, 11.0, 3.0), 0.5));
        assert!(!collides(&map, DVec3::new(11.0, 11.0, 5.6), 0.5), "above the roof");
        assert!(collides(&map, DVec3::new(11.0, 11.0, 5.4), 0.5));
        assert!(collides(&map, DVec3::new(-0.1, 11.0, 5.0), 0.5), "off the map");
    }

    #[test]
    fn obstacle_distance_is_the_box_distance() {
        let map = block_map();
        assert!((obstacle_distance(&map, DVec3::new(7.0, 11.0, 3.0), 10.0) - 3.0).abs() < 1e-12);
        // Diagonal from the roof edge (12, 12, 5): (3, 4, 0) away.
        assert!((obstacle_distance(&map, DVec3::new(15.0, 16.0, 5.0), 10.0) - 5.0).abs() < 1e-12);
        assert!((obstacle_distance(&map, DVec3::new(11.0, 11.0, 7.0), 10.0) - 2.0).abs() < 1e-12);
        assert_eq!(obstacle_distance(&map, DVec3::new(11.0, 11.0, 2.0), 10.0), 0.0);
        // Capped where nothing is near.
        assert_eq!(obstacle_distance(&map, DVec3::new(2.0, 2.0, 2.0), 3.0), 3.0);
    }

    #[test]
    fn body_clearance_agrees_with_the_collision_rule() {
        // Random points over a map with columns of random heights and off-map cells.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut map = HeightMap::flat(24, 24, 0.5);
        for _ in 0..40 {
            let (r, c) = (rng.random_range(0..24), rng.random_range(0..24));
            map.set(r, c, rng.random_range(0.0..4.0), if rng.random_bool(0.1) { ObjectClass::OffMap } else { ObjectClass::Building });
        }
        for _ in 0..20_000 {
            let p = DVec3::new(rng.random_range(-0.5..12.5), rng.random_range(-0.5..12.5), rng.random_range(0.0..6.0));
            let r = rng.random_range(0.1..1.0);
            let c = body_clearance(&map, p, r, 20.0);
            // Away from the touching boundary the two must agree exactly.
            if c.abs() > 1e-9 {
                assert_eq!(collides(&map, p, r), c < 0.0, "{p:?} r {r}: clearance {c}");
            }
        }
    }
}
