//! A world with everything the simulator derives from it once (the distance field, the
//! walkable components), and the geometric queries on it that the episode loop and the
//! safety layer share.

use cinedrone_world::{DVec3, DistanceField, HeightMap, World, obstacle_distance};

use crate::actor::Walkable;
use crate::config::Config;

/// A world with everything derived from it once: distance field and walkable components.
#[derive(Debug)]
pub struct Geometry {
    /// The world.
    pub world: World,
    /// Signed distance to obstacles.
    pub df: DistanceField,
    /// Walkable components for roaming.
    pub walk: Walkable,
}

/// Metres of headroom the distance field stores above the tallest obstacle.
const DF_HEADROOM_M: f64 = 10.0;

impl Geometry {
    /// Derives the geometry of `world` for actors configured by `cfg`.
    pub fn new(world: World, cfg: &Config) -> Geometry {
        let df = DistanceField::new(&world.map, DF_HEADROOM_M);
        let walk = Walkable::new(&world.map, cfg.actor.walkable_max_height);
        Geometry { world, df, walk }
    }
}

/// The highest obstacle top within `radius` (m) of `p` horizontally (0 over bare ground).
pub(crate) fn local_top(map: &HeightMap, p: DVec3, radius: f64) -> f64 {
    let s = map.cell();
    // Saturating casts give what `floor().max(0.0) as usize` gives, without the libm call.
    let (c0, c1) = (((p.x - radius) / s) as usize, (((p.x + radius) / s) as usize).min(map.cols() - 1));
    let (y0, y1) = (((p.y - radius) / s) as usize, (((p.y + radius) / s) as usize).min(map.rows() - 1));
    let mut top = 0.0f64;
    for ys in y0..=y1 {
        for c in c0..=c1 {
            top = top.max(map.h(map.rows() - 1 - ys, c));
        }
    }
    top
}

/// The exact clearance of the body at `p` from obstacles (ground and border excluded), in
/// m. The search for the nearest column is bounded by the distance field (it understates the
/// exact distance by less than two cells, a test in `distance.rs` holds it) and by 30 m;
/// farther frames read the field's value.
pub fn frame_clearance(map: &HeightMap, df: &DistanceField, p: DVec3, radius: f64) -> f64 {
    const FAR_M: f64 = 30.0;
    let approx = df.distance(p);
    if approx > FAR_M {
        return approx - radius;
    }
    let bound = (approx + 2.0 * map.cell()).clamp(map.cell(), FAR_M + 2.0 * map.cell());
    obstacle_distance(map, p, bound) - radius
}
