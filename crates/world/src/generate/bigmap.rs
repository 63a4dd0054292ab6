//! The paper's large map: three sections side by side, west to east — a city-like block
//! section (a street grid of varying widths with several block shapes), a pillar section (two
//! rows of lean pillars of varying heights either side of a corridor) and a mountain section
//! (three rows of hills, height and shape random within a range, with two passes through
//! the middle row). Routes `block`, `pillar` (a slalom through gaps in the rows), `mountain`
//! (along a valley and through both passes) and `long` (through all three).

use std::collections::BTreeMap;

use rand::Rng;

use crate::heightmap::point_segment_distance;
use crate::{DVec2, HeightMap, ObjectClass, Route};

const COLS: usize = 480;
const ROWS: usize = 160;
/// East edge of the block section, of the pillar section (m).
const BLOCK_END: f64 = 180.0;
const PILLAR_START: f64 = 192.0;
const PILLAR_END: f64 = 300.0;
const MOUNTAIN_START: f64 = 312.0;
/// y of the pillar corridor and of the two mountain valleys (m).
const CORRIDOR_Y: f64 = 80.0;
const VALLEY_Y: [f64; 2] = [54.0, 106.0];

pub fn generate(rng: &mut impl Rng) -> (HeightMap, BTreeMap<String, Route>) {
    let mut map = HeightMap::flat(ROWS, COLS, 1.0);
    let (xs, ys) = city(&mut map, rng);
    pillars(&mut map, rng);
    mountains(&mut map, rng);

    // Block route: a staircase along street centre lines, turning at every junction between
    // the second street from the west and the last but one, then along the corridor's line
    // to the pillar section.
    let mut block = vec![DVec2::new(3.0, ys[0])];
    let (mut i, mut j) = (1usize, 0usize);
    while i + 1 < xs.len() {
        block.push(DVec2::new(xs[i], ys[j]));
        j = if j + 1 < ys.len() && ys[j + 1] <= CORRIDOR_Y + 20.0 { j + 1 } else { j.saturating_sub(1) };
        block.push(DVec2::new(xs[i], ys[j]));
        i += 1;
    }
    let xb = xs[xs.len() - 2];
    let yb = ys[j];
    block.push(DVec2::new(xb, CORRIDOR_Y));
    block.push(DVec2::new(BLOCK_END + 4.0, CORRIDOR_Y));
    let pillar = slalom();
    let mountain = valley_route(rng);
    let mut long = block.clone();
    long.extend(pillar.iter().skip(1).copied());
    long.push(DVec2::new(PILLAR_END + 6.0, VALLEY_Y[0]));
    long.extend(mountain.iter().skip(1).copied());
    // The joins between sections are open ground; make sure the street the block route uses
    // to reach the corridor is carved all the way.
    map.carve_segment(DVec2::new(xb, CORRIDOR_Y), DVec2::new(PILLAR_START - 4.0, CORRIDOR_Y), 3.0, ObjectClass::Road);
    map.carve_segment(DVec2::new(xb, yb), DVec2::new(xb, CORRIDOR_Y), 3.0, ObjectClass::Road);

    let mut routes = BTreeMap::new();
    routes.insert("block".to_string(), Route { points: block });
    routes.insert("pillar".to_string(), Route { points: pillar });
    routes.insert("mountain".to_string(), Route { points: mountain });
    routes.insert("long".to_string(), Route { points: long });
    (map, routes)
}

/// Street grid with buildings on every lot. Returns the street centre lines (x of N–S
/// streets, y of E–W streets).
fn city(map: &mut HeightMap, rng: &mut impl Rng) -> (Vec<f64>, Vec<f64>) {
    let (xs, xlots) = streets(BLOCK_END, rng);
    let (ys, ylots) = streets(ROWS as f64, rng);
    for &(x0, x1) in &xlots {
        for &(y0, y1) in &ylots {
            lot(map, rng, x0 + 0.5, y0 + 0.5, x1 - 0.5, y1 - 0.5);
        }
    }
    // Streets are roads (drawn after the lots so the last partial lot cannot overlap them).
    for x in &xs {
        map.carve_segment(DVec2::new(*x, 0.0), DVec2::new(*x, ROWS as f64), 2.0, ObjectClass::Road);
    }
    for y in &ys {
        map.carve_segment(DVec2::new(0.0, *y), DVec2::new(BLOCK_END, *y), 2.0, ObjectClass::Road);
    }
    (xs, ys)
}

/// Alternating street (4–10 m) and lot (14–30 m) widths from the section edge up to `limit`:
/// street centre lines and lot extents.
fn streets(limit: f64, rng: &mut impl Rng) -> (Vec<f64>, Vec<(f64, f64)>) {
    let mut centres = vec![];
    let mut lots = vec![];
    let mut p = 0.0;
    loop {
        let w = rng.random_range(4.0..10.0);
        centres.push(p + w / 2.0);
        p += w;
        let lot = rng.random_range(14.0..30.0);
        if p + lot + 6.0 > limit {
            break;
        }
        lots.push((p, p + lot));
        p += lot;
    }
    (centres, lots)
}

/// One city lot with a building of a random shape.
fn lot(map: &mut HeightMap, rng: &mut impl Rng, x0: f64, y0: f64, x1: f64, y1: f64) {
    let h = rng.random_range(5.0..30.0);
    let (w, d) = (x1 - x0, y1 - y0);
    match rng.random_range(0..4) {
        // Solid block.
        0 => map.fill_rect(x0, y0, x1, y1, h, ObjectClass::Building),
        // L shape: two wings.
        1 => {
            map.fill_rect(x0, y0, x1, y0 + d * 0.45, h, ObjectClass::Building);
            map.fill_rect(x0, y0, x0 + w * 0.45, y1, h * rng.random_range(0.6..1.0), ObjectClass::Building);
        }
        // Two towers of different heights.
        2 => {
            map.fill_rect(x0, y0, x0 + w * 0.45, y1, h, ObjectClass::Building);
            map.fill_rect(x0 + w * 0.55, y0, x1, y1, rng.random_range(5.0..30.0), ObjectClass::Building);
        }
        // Courtyard ring.
        _ => {
            map.fill_with(x0, y0, x1, y1, |p| {
                let inner = p.x > x0 + 4.0 && p.x < x1 - 4.0 && p.y > y0 + 4.0 && p.y < y1 - 4.0;
                (!inner).then_some((h, ObjectClass::Building))
            });
        }
    }
}

/// Half the distance between the two pillar rows, and how far the slalom swings out (m).
const ROW_HALF: f64 = 6.0;
const SWING: f64 = 8.5;
/// x spacing of the slalom's turning points (m).
const SLALOM_STEP: f64 = 18.0;

/// The slalom through the pillar section: turning points alternately south and north of both
/// rows, so every leg crosses both rows through a gap left for it.
fn slalom() -> Vec<DVec2> {
    let mut pts = vec![DVec2::new(PILLAR_START - 6.0, CORRIDOR_Y)];
    let mut x = PILLAR_START + 6.0;
    let mut south = true;
    while x < PILLAR_END - 4.0 {
        pts.push(DVec2::new(x, CORRIDOR_Y + if south { -SWING } else { SWING }));
        south = !south;
        x += SLALOM_STEP;
    }
    pts.push(DVec2::new(PILLAR_END + 6.0, CORRIDOR_Y));
    pts
}

/// Two rows of lean pillars of varying heights, with gaps where the slalom crosses.
fn pillars(map: &mut HeightMap, rng: &mut impl Rng) {
    let route = slalom();
    for side in [-1.0, 1.0] {
        let y_row = CORRIDOR_Y + side * ROW_HALF;
        let mut x = PILLAR_START + rng.random_range(0.0..3.0);
        while x < PILLAR_END {
            let r = rng.random_range(0.6..1.3);
            let h = rng.random_range(4.0..25.0);
            let y = y_row + rng.random_range(-1.0..1.0);
            let c = DVec2::new(x, y);
            // Leave a gap where the slalom passes: at least a metre between route and pillar.
            let clear = route.windows(2).map(|w| point_segment_distance(c, w[0], w[1])).fold(f64::INFINITY, f64::min);
            if clear > r + 1.0 {
                map.fill_with(x - r, y - r, x + r, y + r, |p| ((p - c).length() <= r).then_some((h, ObjectClass::Pillar)));
            }
            x += rng.random_range(3.0..5.5);
        }
    }
}

/// x of the two passes through the middle row of hills between the two valleys (m).
const PASSES: [f64; 2] = [372.0, 436.0];
/// Half-width of the pass at its floor (m).
const PASS_HALF: f64 = 2.5;

/// Three rows of hills, leaving the two valleys between them walkable, and a pass through
/// the middle row.
fn mountains(map: &mut HeightMap, rng: &mut impl Rng) {
    let row_y = [28.0, 80.0, 132.0];
    for (row, y_row) in row_y.into_iter().enumerate() {
        let mut x = MOUNTAIN_START + 18.0 + rng.random_range(0.0..6.0);
        while x < COLS as f64 - 12.0 {
            let rx = rng.random_range(10.0..20.0);
            let ry = rng.random_range(10.0..19.0);
            let h = rng.random_range(8.0..25.0);
            let peak = rng.random_range(1.2..2.2);
            let c = DVec2::new(x, y_row + rng.random_range(-2.0..2.0));
            map.fill_with(c.x - rx, c.y - ry, c.x + rx, c.y + ry, |p| {
                let q = DVec2::new((p.x - c.x) / rx, (p.y - c.y) / ry);
                let rho = q.length();
                if rho >= 1.0 {
                    return None;
                }
                // A peaked hill: steep near the top, flattening into the valley.
                let mut z = h * (1.0 - rho).powf(peak);
                // The pass cuts the middle row: its walls rise with the distance from its axis.
                if row == 1 {
                    let off = PASSES.iter().map(|x| (p.x - x).abs()).fold(f64::INFINITY, f64::min);
                    if off < PASS_HALF {
                        z = 0.0;
                    } else if off < PASS_HALF + 8.0 {
                        z = z.min((off - PASS_HALF) * 3.0);
                    }
                }
                (z >= 0.05).then_some((z, ObjectClass::Rock))
            });
            x += rx + rng.random_range(14.0..26.0);
        }
    }
}

/// The mountain route: along the first valley with a slight meander, north through the
/// first pass, east along the second valley, south through the second pass and east again.
fn valley_route(rng: &mut impl Rng) -> Vec<DVec2> {
    let (y0, y1) = (VALLEY_Y[0], VALLEY_Y[1]);
    let mut pts = vec![DVec2::new(MOUNTAIN_START - 6.0, y0)];
    let mut x = MOUNTAIN_START + 20.0;
    while x < PASSES[0] - 12.0 {
        pts.push(DVec2::new(x, y0 + rng.random_range(-1.0..1.0)));
        x += 25.0;
    }
    pts.extend([DVec2::new(PASSES[0], y0), DVec2::new(PASSES[0], y1), DVec2::new(PASSES[1], y1), DVec2::new(PASSES[1], y0), DVec2::new(COLS as f64 - 4.0, y0)]);
    pts
}
