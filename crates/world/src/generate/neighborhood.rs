//! A suburban neighbourhood after Unreal Engine's "Neighborhood" scene: a grid of streets,
//! houses with gable roofs set back from the road, trees, bushes and cars parked at the
//! kerb, and rows of street trees. 0.5 m cells, 200 × 150 m. Routes `train` and `test` walk different streets.

use std::collections::BTreeMap;

use rand::Rng;

use crate::{DVec2, HeightMap, ObjectClass, Route};

const CELL: f64 = 0.5;
const W: f64 = 200.0;
const D: f64 = 150.0;
const ROAD_HALF: f64 = 4.5;
/// Street centre lines: N–S streets at these x, E–W streets at these y (m).
const NS: [f64; 3] = [30.0, 100.0, 170.0];
const EW: [f64; 2] = [40.0, 110.0];

#[derive(Clone, Copy)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn grown(self, m: f64) -> Rect {
        Rect { x0: self.x0 - m, y0: self.y0 - m, x1: self.x1 + m, y1: self.y1 + m }
    }
    fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.y0 < o.y1 && o.y0 < self.y1
    }
    /// Smallest distance from any point of the rectangle to a street centre line.
    fn street_clearance(&self) -> f64 {
        let a = NS.iter().map(|x| interval_distance(*x, self.x0, self.x1)).fold(f64::INFINITY, f64::min);
        let b = EW.iter().map(|y| interval_distance(*y, self.y0, self.y1)).fold(f64::INFINITY, f64::min);
        a.min(b)
    }
}

fn interval_distance(v: f64, a: f64, b: f64) -> f64 {
    if v < a {
        a - v
    } else if v > b {
        v - b
    } else {
        0.0
    }
}

pub fn generate(rng: &mut impl Rng) -> (HeightMap, BTreeMap<String, Route>) {
    let mut map = HeightMap::flat((D / CELL) as usize, (W / CELL) as usize, CELL);
    for x in NS {
        map.carve_segment(DVec2::new(x, 0.0), DVec2::new(x, D), ROAD_HALF, ObjectClass::Road);
    }
    for y in EW {
        map.carve_segment(DVec2::new(0.0, y), DVec2::new(W, y), ROAD_HALF, ObjectClass::Road);
    }
    // Houses: rejection sampling of axis-aligned footprints set back 2.5-10 m from the road.
    let mut houses: Vec<Rect> = vec![];
    for _ in 0..4000 {
        let (fw, fd) = if rng.random_bool(0.5) { (rng.random_range(9.0..15.0), rng.random_range(8.0..12.0)) } else { (rng.random_range(8.0..12.0), rng.random_range(9.0..15.0)) };
        let x0 = rng.random_range(2.0..W - 2.0 - fw);
        let y0 = rng.random_range(2.0..D - 2.0 - fd);
        let r = Rect { x0, y0, x1: x0 + fw, y1: y0 + fd };
        let clearance = r.street_clearance() - ROAD_HALF;
        if !(2.5..=10.0).contains(&clearance) || houses.iter().any(|h| h.grown(3.0).overlaps(&r)) {
            continue;
        }
        houses.push(r);
        house(&mut map, rng, r);
    }
    street_trees(&mut map, rng, &houses);
    // Trees and bushes in the yards, never on the road or touching a house.
    for i in 0..900 {
        let p = DVec2::new(rng.random_range(1.0..W - 1.0), rng.random_range(1.0..D - 1.0));
        let is_tree = i % 3 == 0;
        let radius = if is_tree { rng.random_range(1.8..3.5) } else { rng.random_range(0.6..1.3) };
        let footprint = Rect { x0: p.x - radius, y0: p.y - radius, x1: p.x + radius, y1: p.y + radius };
        if footprint.street_clearance() < ROAD_HALF + 1.0 || houses.iter().any(|h| h.grown(0.5).overlaps(&footprint)) {
            continue;
        }
        if is_tree {
            tree(&mut map, p, radius, rng.random_range(5.0..12.0));
        } else {
            let h = rng.random_range(0.8..1.6);
            map.fill_with(footprint.x0, footprint.y0, footprint.x1, footprint.y1, |q| {
                let rho = (q - p).length() / radius;
                (rho < 1.0).then(|| (h * (1.0 - rho * rho).sqrt().max(0.4), ObjectClass::Bush))
            });
        }
    }
    cars(&mut map, rng);
    let mut routes = BTreeMap::new();
    let train = [(30.0, 3.0), (30.0, 40.0), (100.0, 40.0), (100.0, 110.0), (170.0, 110.0), (170.0, 147.0)];
    let test = [(3.0, 110.0), (100.0, 110.0), (100.0, 147.0)];
    let pts = |v: &[(f64, f64)]| Route { points: v.iter().map(|(x, y)| DVec2::new(*x, *y)).collect() };
    routes.insert("train".to_string(), pts(&train));
    routes.insert("test".to_string(), pts(&test));
    (map, routes)
}

/// A tree: a dome of `radius` and height `h` (2.5D: the crown reaches down to the ground).
fn tree(map: &mut HeightMap, p: DVec2, radius: f64, h: f64) {
    map.fill_with(p.x - radius, p.y - radius, p.x + radius, p.y + radius, |q| {
        let rho = (q - p).length() / radius;
        (rho < 1.0).then(|| (h * (1.0 - rho * rho).sqrt().max(0.35), ObjectClass::Tree))
    });
}

/// Rows of street trees along both kerbs of every street, clear of junctions and houses.
fn street_trees(map: &mut HeightMap, rng: &mut impl Rng, houses: &[Rect]) {
    let place = |map: &mut HeightMap, rng: &mut dyn rand::RngCore, p: DVec2, radius: f64| {
        let fp = Rect { x0: p.x - radius, y0: p.y - radius, x1: p.x + radius, y1: p.y + radius };
        if fp.street_clearance() < ROAD_HALF + 0.2 || houses.iter().any(|h| h.grown(0.5).overlaps(&fp)) || !(0.0..W).contains(&p.x) || !(0.0..D).contains(&p.y) {
            return;
        }
        tree(map, p, radius, rng.random_range(6.0..11.0));
    };
    for side in [-1.0, 1.0] {
        for x in NS {
            let mut y = rng.random_range(3.0..9.0);
            while y < D - 2.0 {
                let r = rng.random_range(1.6..2.6);
                place(map, rng, DVec2::new(x + side * (ROAD_HALF + r + 0.3), y), r);
                y += rng.random_range(9.0..16.0);
            }
        }
        for y in EW {
            let mut x = rng.random_range(3.0..9.0);
            while x < W - 2.0 {
                let r = rng.random_range(1.6..2.6);
                place(map, rng, DVec2::new(x, y + side * (ROAD_HALF + r + 0.3)), r);
                x += rng.random_range(9.0..16.0);
            }
        }
    }
}

/// A house: walls 3–6 m, a gable roof 2–4 m high with its ridge along the longer side.
fn house(map: &mut HeightMap, rng: &mut impl Rng, r: Rect) {
    let wall = rng.random_range(3.0..6.0);
    let roof = rng.random_range(2.0..4.0);
    let ridge_along_x = (r.x1 - r.x0) >= (r.y1 - r.y0);
    map.fill_with(r.x0, r.y0, r.x1, r.y1, |p| {
        // Distance across the ridge, 0 at the eave and 1 at the ridge.
        let t = if ridge_along_x { 1.0 - ((p.y - (r.y0 + r.y1) / 2.0).abs() / ((r.y1 - r.y0) / 2.0)) } else { 1.0 - ((p.x - (r.x0 + r.x1) / 2.0).abs() / ((r.x1 - r.x0) / 2.0)) };
        Some((wall + roof * t.clamp(0.0, 1.0), ObjectClass::Roof))
    });
}

/// Cars parked at the kerb along every street, aligned with it.
fn cars(map: &mut HeightMap, rng: &mut impl Rng) {
    let kerb = ROAD_HALF - 1.2;
    for x in NS {
        let mut y = rng.random_range(2.0..10.0);
        while y < D - 6.0 {
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let cx = x + side * kerb;
            // Not in a junction.
            if EW.iter().all(|e| (y + 2.2 - e).abs() > ROAD_HALF + 4.0) && rng.random_bool(0.45) {
                car(map, cx - 0.9, y, cx + 0.9, y + 4.4, rng.random_range(1.4..1.7));
            }
            y += rng.random_range(6.0..14.0);
        }
    }
    for y in EW {
        let mut x = rng.random_range(2.0..10.0);
        while x < W - 6.0 {
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let cy = y + side * kerb;
            if NS.iter().all(|n| (x + 2.2 - n).abs() > ROAD_HALF + 4.0) && rng.random_bool(0.45) {
                car(map, x, cy - 0.9, x + 4.4, cy + 0.9, rng.random_range(1.4..1.7));
            }
            x += rng.random_range(6.0..14.0);
        }
    }
}

fn car(map: &mut HeightMap, x0: f64, y0: f64, x1: f64, y1: f64, h: f64) {
    map.fill_rect(x0, y0, x1, y1, h, ObjectClass::Car);
}
