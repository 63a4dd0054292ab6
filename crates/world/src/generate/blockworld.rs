//! The paper's simple block world: a walking path with blocks alternating left and right of
//! it, of varying heights (2–15 m), lengths and distances from the path.

use std::collections::BTreeMap;

use rand::Rng;

use crate::{DVec2, HeightMap, ObjectClass, Route};

/// Map width (m), length (m), path half-width (m).
const WIDTH: f64 = 64.0;
const LENGTH: f64 = 220.0;
const PATH_HALF: f64 = 1.5;

/// x of the path centre at height `y` for a path with optional bends.
fn path_x(points: &[DVec2], y: f64) -> f64 {
    for w in points.windows(2) {
        if y >= w[0].y && y <= w[1].y {
            let t = (y - w[0].y) / (w[1].y - w[0].y);
            return w[0].x + (w[1].x - w[0].x) * t;
        }
    }
    points.last().unwrap().x
}

pub fn generate(rng: &mut impl Rng, bends: bool) -> (HeightMap, BTreeMap<String, Route>) {
    let mut map = HeightMap::flat(LENGTH as usize, WIDTH as usize, 1.0);
    let cx = WIDTH / 2.0;
    let points = if bends {
        let d1 = rng.random_range(5.0..8.0);
        let d2 = rng.random_range(5.0..8.0);
        vec![DVec2::new(cx, 4.0), DVec2::new(cx, 60.0), DVec2::new(cx + d1, 100.0), DVec2::new(cx + d1, 140.0), DVec2::new(cx + d1 - d2, 180.0), DVec2::new(cx + d1 - d2, LENGTH - 4.0)]
    } else {
        vec![DVec2::new(cx, 4.0), DVec2::new(cx, LENGTH - 4.0)]
    };
    let mut y = rng.random_range(6.0..14.0);
    let mut left = rng.random_bool(0.5);
    while y < LENGTH - 6.0 {
        let len = rng.random_range(5.0f64..20.0).min(LENGTH - 2.0 - y);
        let offset = rng.random_range(1.0..6.0);
        let depth = rng.random_range(4.0..12.0);
        let height = rng.random_range(2.0..15.0);
        let px = path_x(&points, y + len / 2.0);
        let (x0, x1) = if left { (px - PATH_HALF - offset - depth, px - PATH_HALF - offset) } else { (px + PATH_HALF + offset, px + PATH_HALF + offset + depth) };
        map.fill_rect(x0, y, x1, y + len, height, ObjectClass::Building);
        y += len + rng.random_range(2.0..10.0);
        left = !left;
    }
    // The path itself stays clear: blocks near a bend could otherwise reach it.
    for w in points.windows(2) {
        map.carve_segment(w[0], w[1], PATH_HALF, ObjectClass::Road);
    }
    let mut routes = BTreeMap::new();
    routes.insert("path".to_string(), Route { points });
    (map, routes)
}
