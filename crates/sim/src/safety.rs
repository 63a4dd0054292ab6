//! The hard safety layer (`SPEC.md` "Safety"): a plan is flown only after the drone's own
//! tracker has been flown along it, tick by tick, until it comes to rest, and every position
//! passed the exact collision rule at the body radius plus a tracking-error margin.
//!
//! Why this is a guarantee and not a heuristic: the simulator is deterministic and the
//! check runs the very tracker the drone runs (`Drone::track`, same inputs, same order), so
//! the checked trajectory *is* the one flown until the next replan. Every plan the planner
//! re-times ends at rest (`cinedrone_planner::retime`), and after its last waypoint the
//! tracker holds that point; the check follows the drone until it has settled there. So a
//! plan that passed is clear for ever if nothing replaces it, and replacing it only happens
//! with another plan that passed from the drone's state at that moment. A plan that fails
//! is discarded and the last plan that passed keeps flying (its time base is absolute, so it
//! is "shifted in time" by construction); once that plan has ended, a braking and climbing
//! plan is tried (it leaves the hover for open air above the obstacles nearby) and used if
//! it passes, else the drone keeps hovering where the last plan left it.

use cinedrone_planner::Plan;
use cinedrone_planner::limits::{Bounds, within_limits};
use cinedrone_world::{DVec3, HeightMap, collides};

use crate::config::DroneConfig;
use crate::drone::Drone;

/// Seconds the check follows the drone past the plan's end while it settles.
const SETTLE_S: f64 = 6.0;
/// Settled: within this distance (m) of the plan's last point and slower than this (m/s).
const SETTLED: f64 = 1e-3;

/// Whether flying `plan` from `drone` at time `t`, in ticks of `dt`, keeps the body of
/// `cfg.radius + margin` clear under the collision rule until the drone has settled at the
/// plan's last point. Time advances exactly as the simulator advances it (`t += dt`).
pub fn plan_is_clear(map: &HeightMap, drone: Drone, plan: &Plan, t: f64, dt: f64, cfg: &DroneConfig, margin: f64) -> bool {
    let r = cfg.radius + margin;
    let end = plan.t0 + plan.dt * plan.points.len().saturating_sub(1) as f64;
    let last = *plan.points.last().unwrap_or(&drone.pos);
    let max_ticks = (((end - t).max(0.0) + SETTLE_S) / dt).ceil() as usize + 1;
    let (mut d, mut tt) = (drone, t);
    for _ in 0..max_ticks {
        d.track(plan, tt, dt, cfg);
        tt += dt;
        if collides(map, d.pos, r) {
            return false;
        }
        if tt > end && d.vel.length() < SETTLED && (d.pos - last).length() < SETTLED {
            // Settled: from here the tracker holds a point whose neighbourhood is clear.
            return !collides(map, last, r + 2.0 * SETTLED);
        }
    }
    // Not settled within the allowance: not verified.
    false
}

/// A plan that brakes to rest while climbing to `z_safe` above the drone's position, within
/// the given (reduced) limits, over `n` waypoints of `dt` from time `t0`.
#[allow(clippy::too_many_arguments)]
pub fn brake_and_climb(pos: DVec3, vel: DVec3, z_safe: f64, t0: f64, dt: f64, n: usize, max_speed: f64, max_accel: f64, bounds: Bounds) -> Plan {
    let target = DVec3::new(pos.x, pos.y, z_safe.max(pos.z));
    let mut points = Vec::with_capacity(n + 1);
    points.push(pos);
    points.extend(within_limits(pos, vel, &vec![target; n], dt, max_speed, max_accel, bounds));
    Plan { t0, dt, points }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_world::ObjectClass;

    #[test]
    fn a_plan_through_a_wall_fails_and_one_beside_it_passes() {
        let mut map = HeightMap::flat(40, 40, 1.0);
        map.fill_rect(20.0, 0.0, 22.0, 40.0, 8.0, ObjectClass::Building);
        let cfg = DroneConfig::default();
        let drone = Drone { pos: DVec3::new(10.0, 20.0, 3.0), vel: DVec3::ZERO };
        let line = |x1: f64| Plan { t0: 0.0, dt: 0.2, points: (0..=40).map(|k| DVec3::new(10.0 + (x1 - 10.0) * (k as f64 / 40.0), 20.0, 3.0)).collect() };
        assert!(!plan_is_clear(&map, drone, &line(30.0), 0.0, 0.1, &cfg, 0.1));
        assert!(plan_is_clear(&map, drone, &line(18.0), 0.0, 0.1, &cfg, 0.1));
        // Hovering 0.55 m from the wall passes without margin but not with 0.1 m.
        let near = DVec3::new(19.45, 20.0, 3.0);
        let hover = Plan { t0: 0.0, dt: 0.2, points: vec![near; 41] };
        let still = Drone { pos: near, vel: DVec3::ZERO };
        assert!(plan_is_clear(&map, still, &hover, 0.0, 0.1, &cfg, 0.0));
        assert!(!plan_is_clear(&map, still, &hover, 0.0, 0.1, &cfg, 0.1));
    }

    #[test]
    fn overshoot_past_the_end_is_checked() {
        // A plan that ends at full speed 1 m short of a wall: the tracker overshoots into it.
        let mut map = HeightMap::flat(40, 40, 1.0);
        map.fill_rect(20.0, 0.0, 22.0, 40.0, 8.0, ObjectClass::Building);
        let cfg = DroneConfig::default();
        let drone = Drone { pos: DVec3::new(9.0, 20.0, 3.0), vel: DVec3::new(5.0, 0.0, 0.0) };
        let plan = Plan { t0: 0.0, dt: 0.2, points: (0..=10).map(|k| DVec3::new(9.0 + k as f64, 20.0, 3.0)).collect() };
        assert!(!plan_is_clear(&map, drone, &plan, 0.0, 0.1, &cfg, 0.0));
    }
}
