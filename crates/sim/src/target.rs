//! Where the drone is sent: the target rules that move a shot's ideal camera place to one
//! with room for the drone and a view of the actor, the drone's start, and the turn of the
//! shot's azimuth.

use cinedrone_world::{DVec2, DVec3, HeightMap};

use crate::camera::{Body, occlusion_below};
use crate::config::Config;
use crate::drone::collides;
use crate::shot::{Shot, ground_under, ideal_shot};

/// Where the drone starts: the back shot's target by `rules` (the ideal back shot, or a
/// place near it with room and a view of the actor) where the body has room there with the
/// safety margin; else the ideal back shot raised until it is clear of obstacles. Where
/// that is impossible (over off-map cells, which are walls of unbounded height, or inside a
/// tree row), the nearest clear place on the way from there toward the actor, then the same
/// for the other shots; the raised back shot if nothing is clear.
pub(crate) fn start_position(cfg: &Config, rules: &TargetRules, feet: DVec2, heading: f64) -> DVec3 {
    let map = rules.map;
    // With the safety layer the start must pass its check (radius plus margin) too.
    let r = cfg.drone.radius + if cfg.planner.safety { cfg.planner.safety_margin_m } else { 0.0 };
    // The drone starts where the back shot's targets will be, so that the first frames film
    // the actor. (Raising the ideal alone could park it on a roof edge that hides the
    // actor until it has flown to its first target.)
    let centre = ideal_shot(cfg, map, feet, heading, Shot::Back);
    let body = Body { feet, base: ground_under(map, feet) };
    let target = rules.target(&body, |p, bound| occlusion_below(map, p, &body, &cfg.actor, &cfg.camera, bound), centre, heading + Shot::Back.azimuth_offset());
    let fits = |v: f64, size: f64| v >= r + 0.1 && v <= size - r - 0.1;
    if fits(target.x, map.width_m()) && fits(target.y, map.depth_m()) && !collides(map, target, r) {
        return target;
    }
    let ceiling = map.max_height() + 10.0;
    let raised = |mut p: DVec3| {
        // Inside the map by the body's radius where the map is wide enough; its middle
        // where it is not (the collision rule then ends the episode at once).
        let inside = |v: f64, size: f64| if size > 2.0 * (r + 0.1) { v.clamp(r + 0.1, size - r - 0.1) } else { size * 0.5 };
        p.x = inside(p.x, map.width_m());
        p.y = inside(p.y, map.depth_m());
        while collides(map, p, r) && p.z < ceiling {
            p.z += 0.5;
        }
        p
    };
    let first = raised(centre);
    if !collides(map, first, r) {
        return first;
    }
    for shot in [Shot::Back, Shot::Left, Shot::Right, Shot::Front] {
        let ideal = ideal_shot(cfg, map, feet, heading, shot);
        for frac in [1.0, 0.8, 0.6, 0.45] {
            let p = raised(DVec3::new(feet.x + (ideal.x - feet.x) * frac, feet.y + (ideal.y - feet.y) * frac, ideal.z));
            if !collides(map, p, r) {
                return p;
            }
        }
    }
    first
}

/// `from` turned toward `to` (radians) by at most `max`, the short way round.
pub(crate) fn turn_toward(from: f64, to: f64, max: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let diff = (to - from + PI).rem_euclid(TAU) - PI;
    let out = if diff.abs() <= max { from + diff } else { from + max * diff.signum() };
    // Keep the angle bounded so long episodes do not lose precision.
    (out + PI).rem_euclid(TAU) - PI
}

/// How many metres of turn round the actor one metre of climb weighs in the order of a
/// moved target's places. Climbing changes the tilt, which the reward scores, and a turn at
/// the shot distance does not, so a turn is preferred: 1 m of climb weighs as much as 16 m
/// of arc (115° at 8 m). (Ordering by plain displacement preferred climbing over a block to
/// turning past it and cost the side shots a third of their in-bounds tilt on the block
/// worlds. On the validation seed 777, `back` on neighborhood `roam`: weights 4 and 8 left
/// more occluded frames than 16, 0.049 and 0.045 against 0.039, at about the same in-bounds
/// tilt; a strict height-first order left fewer, 0.033, but lost 0.012 of in-bounds tilt.)
const CLIMB_COST: f64 = 16.0;

/// How many clear places the search for a moved target examines for the least occluded
/// view (it stops early at a view with nothing hidden).
const TARGET_VIEWS: usize = 24;

/// Moves of a blocked target, nearest first: azimuth offsets every 7.5° round the actor at
/// the shot distance `d`, and height offsets every 0.5 m up to `max_up`, ordered by the arc
/// length of the turn plus `CLIMB_COST` times the climb.
pub(crate) fn target_moves(max_up: f64, d: f64) -> Vec<(f64, f64)> {
    let mut v = vec![];
    let steps_up = (max_up / 0.5).ceil().max(0.0) as usize;
    for j in -24i32..24 {
        let daz = j as f64 * 7.5f64.to_radians();
        for i in 0..=steps_up {
            let dz = i as f64 * 0.5;
            v.push((d * daz.abs() + CLIMB_COST * dz, dz, daz));
        }
    }
    // A total order keeps the choice deterministic.
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.total_cmp(&b.2)));
    v.into_iter().map(|(_, z, a)| (a, z)).collect()
}

/// Where shot targets go: the map, the candidate moves, and the rules a target must meet.
pub(crate) struct TargetRules<'a> {
    /// The terrain.
    pub map: &'a HeightMap,
    /// The candidate moves of `target_moves`.
    pub moves: &'a [(f64, f64)],
    /// Shot distance in m.
    pub d: f64,
    /// Room the drone must have at a target, in m (body radius plus the target clearance).
    pub clear_r: f64,
    /// Hidden fraction of the actor from which a frame counts as occluded.
    pub occluded: f64,
}

impl TargetRules<'_> {
    /// The shot target for the ideal place `ideal` (at azimuth `az` from the body's feet).
    /// The ideal itself where the drone has `clear_r` of room and less than `occluded` of
    /// the actor is hidden from it (`hidden` gives the hidden fraction of the camera's
    /// visibility samples). Otherwise, of the first `TARGET_VIEWS` places with room at the
    /// same distance or above on the map, in the order of `moves`, the first from which
    /// nothing is hidden, else the one that hides least; a clear but occluded ideal is
    /// kept unless one of them hides less. `ideal` itself if no place has room.
    ///
    /// `hidden(p, bound)` may stop counting once the fraction reaches `bound` (see
    /// [`crate::camera::occlusion_below`]): a candidate that hides at least as much as the
    /// best so far can be neither chosen nor returned.
    pub(crate) fn target(&self, body: &Body, hidden: impl Fn(DVec3, f64) -> f64, ideal: DVec3, az: f64) -> DVec3 {
        let (map, clear_r) = (self.map, self.clear_r);
        let inside = |p: DVec3| p.x >= clear_r && p.y >= clear_r && p.x <= map.width_m() - clear_r && p.y <= map.depth_m() - clear_r;
        let mut best: Option<(f64, DVec3)> = None;
        if inside(ideal) && !collides(map, ideal, clear_r) {
            let h = hidden(ideal, f64::INFINITY);
            if h < self.occluded {
                return ideal;
            }
            best = Some((h, ideal));
        }
        // The search goes on past the first clear place for one that also sees the actor:
        // a target turned round a corner behind another building films a wall. (The
        // nearest clear place alone raised the occluded-frame rate of the roaming routes;
        // looking for a view from a clear but occluded ideal too brought it below the rate
        // before the targets were moved at all.)
        let mut seen = 0;
        for &(daz, dz) in self.moves {
            let a = az + daz;
            let p = DVec3::new(body.feet.x + self.d * a.cos(), body.feet.y + self.d * a.sin(), ideal.z + dz);
            if inside(p) && !collides(map, p, clear_r) {
                let h = hidden(p, best.map_or(f64::INFINITY, |(b, _)| b));
                if h == 0.0 {
                    return p;
                }
                if best.is_none_or(|(b, _)| h < b) {
                    best = Some((h, p));
                }
                seen += 1;
                if seen == TARGET_VIEWS {
                    break;
                }
            }
        }
        best.map_or(ideal, |(_, p)| p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::occlusion;
    use crate::shot::shot_at;
    use cinedrone_world::ObjectClass;

    /// The target rules on a 40 m × 40 m flat map with `blocks` (x0, y0, x1, y1, height)
    /// for an actor at (20, 20) filmed from the west (azimuth π): the ideal is (12, 20).
    fn target_on(blocks: &[(f64, f64, f64, f64, f64)]) -> (HeightMap, DVec3, DVec3) {
        let cfg = Config::default();
        let mut map = HeightMap::flat(40, 40, 1.0);
        for &(x0, y0, x1, y1, h) in blocks {
            map.fill_rect(x0, y0, x1, y1, h, ObjectClass::Building);
        }
        let feet = DVec2::new(20.0, 20.0);
        let az = std::f64::consts::PI;
        let ideal = shot_at(&cfg, &map, feet, az);
        let moves = target_moves(map.max_height() + 3.0, cfg.shot.distance);
        let body = Body { feet, base: 0.0 };
        let clear_r = cfg.drone.radius + cfg.planner.target_clearance_m;
        let rules = TargetRules { map: &map, moves: &moves, d: cfg.shot.distance, clear_r, occluded: cfg.camera.occluded_threshold };
        let target = rules.target(&body, |p, _| hidden(&map, p), ideal, az);
        assert!(!collides(&map, target, clear_r), "target {target:?} has no room");
        let horizontal = (target.truncate() - feet).length();
        assert!((horizontal - cfg.shot.distance).abs() < 1e-9 && target.z >= ideal.z - 1e-9, "target {target:?} is not at the shot distance or above");
        (map, ideal, target)
    }

    /// The hidden fraction of the actor at (20, 20) from `p`.
    fn hidden(map: &HeightMap, p: DVec3) -> f64 {
        let cfg = Config::default();
        occlusion(map, p, &Body { feet: DVec2::new(20.0, 20.0), base: 0.0 }, &cfg.actor, &cfg.camera)
    }

    #[test]
    fn a_clear_target_in_view_is_the_ideal_itself() {
        let (_, ideal, target) = target_on(&[(30.0, 30.0, 34.0, 34.0, 6.0)]);
        assert_eq!(target, ideal);
    }

    #[test]
    fn a_clear_target_behind_a_wall_moves_to_a_view_of_the_actor() {
        // A 4 m wall 3 m east of the ideal hides the actor from it, though the drone has room.
        let (map, ideal, target) = target_on(&[(15.0, 17.0, 16.0, 23.0, 4.0)]);
        assert!(hidden(&map, ideal) >= 0.5, "the test needs an occluded ideal");
        assert_ne!(target, ideal);
        assert_eq!(hidden(&map, target), 0.0, "target {target:?}");
    }

    #[test]
    fn a_blocked_target_passes_a_clear_place_without_a_view_for_one_with_it() {
        // A tall block covers the ideal. The nearest places with room are 30° either way;
        // the northern one (first in the order) is hidden from the actor by a wall.
        let blocks = [(9.0, 18.0, 15.0, 22.0, 30.0), (16.0, 21.0, 17.0, 25.0, 5.0)];
        let (map, _, target) = target_on(&blocks);
        let north = DVec3::new(20.0 + 8.0 * (std::f64::consts::PI - 30f64.to_radians()).cos(), 20.0 + 8.0 * (std::f64::consts::PI - 30f64.to_radians()).sin(), target.z);
        assert!(!collides(&map, north, 1.5) && hidden(&map, north) >= 0.5, "the test needs a clear but occluded first place");
        assert!(target.y < 20.0, "target {target:?} should be the southern place");
        assert_eq!(hidden(&map, target), 0.0, "target {target:?}");
    }
}
