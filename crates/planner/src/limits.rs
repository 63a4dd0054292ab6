//! The kinematic and spatial limits every plan is held to: the box the drone's centre must
//! stay in (the map, above the ground, below the distance field's top) and the pass that
//! holds a path within the drone's speed and acceleration limits and that box. CHOMP ends
//! every plan with it, and the simulator's safety layer builds its brake-and-climb plan
//! with it, so both obey the same limits.

use cinedrone_world::DVec3;

use crate::{PlanRequest, Scene};

/// An axis-aligned box the drone's centre must stay in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Lower corner.
    pub lo: DVec3,
    /// Upper corner.
    pub hi: DVec3,
}

/// Re-times `x` (free waypoints after `pos`) so that its finite-difference speeds and
/// accelerations, starting from velocity `vel`, stay within the limits and the drone stays
/// inside `bounds`: each waypoint is approached as closely as the limits allow, and the speed
/// toward a bound never exceeds what the drone can still brake from before reaching it.
pub fn within_limits(pos: DVec3, vel: DVec3, x: &[DVec3], dt: f64, max_speed: f64, max_accel: f64, bounds: Bounds) -> Vec<DVec3> {
    let mut out = Vec::with_capacity(x.len());
    let (mut p, mut v) = (pos, vel.clamp_length_max(max_speed));
    // Braking deceleration per axis: up to three axes may brake at once and share the
    // vector limit.
    let a_brake = max_accel * 0.5;
    for target in x {
        let mut v_want = (*target - p) / dt;
        let mut braking = [false; 3];
        // The fastest speed toward a bound from which the drone can still stop in time, and
        // that never passes it within one step.
        let cap = |axis: usize, toward_lo: bool| {
            let room = (if toward_lo { p[axis] - bounds.lo[axis] } else { bounds.hi[axis] - p[axis] }).max(0.0);
            // The discrete braking curve: v such that after one step at v the drone can
            // still stop within the room left, v² = 2·a·(room − v·dt).
            let ad = a_brake * dt;
            (-ad + (ad * ad + 2.0 * a_brake * room).sqrt()).min(room / dt)
        };
        for axis in 0..3 {
            let c = cap(axis, v_want[axis] < 0.0);
            if v_want[axis].abs() > c {
                v_want[axis] = c * v_want[axis].signum();
            }
            // Already too fast toward a bound: this axis must brake first.
            if v[axis].abs() > cap(axis, v[axis] < 0.0) {
                braking[axis] = true;
            }
        }
        // Braking axes get their acceleration first; the others share what is left.
        let a_all = (v_want - v) / dt;
        let (mut a_brk, mut a_free) = (DVec3::ZERO, a_all);
        for axis in 0..3 {
            if braking[axis] {
                a_brk[axis] = a_all[axis];
                a_free[axis] = 0.0;
            }
        }
        let a_brk = a_brk.clamp_length_max(max_accel);
        let budget = (max_accel * max_accel - a_brk.length_squared()).max(0.0).sqrt();
        let a = a_brk + a_free.clamp_length_max(budget);
        // Clamping the speed after the acceleration is a projection onto the speed ball,
        // which contains v, so the change in velocity (the acceleration) only shrinks.
        v = (v + a * dt).clamp_length_max(max_speed);
        let next = p + v * dt;
        // The braking cap keeps the drone inside; this clamp only guards the rare case the
        // drone starts outside (it then moves straight back in).
        let clamped = next.clamp(bounds.lo, bounds.hi);
        if clamped != next {
            v = (clamped - p) / dt;
        }
        p = clamped;
        out.push(p);
    }
    out
}

/// Where a plan may go: inside the map and above the ground with the body's radius and a
/// 0.2 m margin to spare, and no higher than the distance field's top.
pub fn plan_bounds(scene: &Scene, req: &PlanRequest) -> Bounds {
    let m = req.limits.radius + 0.2;
    let map = scene.map;
    let lo = DVec3::splat(m);
    let hi = DVec3::new(map.width_m() - m, map.depth_m() - m, scene.df.top().max(m + 1.0)).max(lo);
    Bounds { lo, hi }
}
