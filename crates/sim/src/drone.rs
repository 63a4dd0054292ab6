//! The drone as a point mass that tracks the planner's trajectory within its speed and
//! acceleration limits. The collision rule (the body sphere touching an obstacle or the
//! ground, or leaving the map) lives in `cinedrone_world::collision`, beside the exact
//! clearance, and is re-exported here.

use cinedrone_planner::Plan;
use cinedrone_world::DVec3;

use crate::config::DroneConfig;

/// Position and velocity of the drone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drone {
    /// Position of the body centre (m).
    pub pos: DVec3,
    /// Velocity (m/s).
    pub vel: DVec3,
}

impl Drone {
    /// Advances one tick of `dt` seconds following `plan` at time `t` (the start of the
    /// tick): feed-forward acceleration plus a PD correction toward the reference, clamped to
    /// the acceleration limit, then the speed limit.
    pub fn track(&mut self, plan: &Plan, t: f64, dt: f64, cfg: &DroneConfig) {
        let (p_ref, v_ref, a_ref) = plan.sample(t + dt);
        self.track_reference(p_ref, v_ref, a_ref, dt, cfg);
    }

    /// Advances one tick of `dt` seconds toward the reference position, velocity and
    /// acceleration (a flight controller's setpoint), with the law and limits of
    /// [`Drone::track`].
    pub fn track_reference(&mut self, p_ref: DVec3, v_ref: DVec3, a_ref: DVec3, dt: f64, cfg: &DroneConfig) {
        let a = (a_ref + cfg.track_kp * (p_ref - self.pos) + cfg.track_kd * (v_ref - self.vel)).clamp_length_max(cfg.max_accel);
        let v_new = (self.vel + a * dt).clamp_length_max(cfg.max_speed);
        // Trapezoidal position update keeps the tracker's error small at 10 Hz.
        self.pos += (self.vel + v_new) * 0.5 * dt;
        self.vel = v_new;
    }
}

pub use cinedrone_world::collides;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracking_respects_limits() {
        let cfg = DroneConfig::default();
        let plan = Plan { t0: 0.0, dt: 0.2, points: (0..41).map(|k| DVec3::new(k as f64 * 2.0, 0.0, 5.0)).collect() };
        let mut d = Drone { pos: DVec3::new(0.0, 0.0, 5.0), vel: DVec3::ZERO };
        let mut last_v = d.vel;
        for i in 0..80 {
            d.track(&plan, i as f64 * 0.1, 0.1, &cfg);
            assert!(d.vel.length() <= cfg.max_speed + 1e-9);
            assert!(((d.vel - last_v) / 0.1).length() <= cfg.max_accel + 1e-9);
            last_v = d.vel;
        }
        assert!(d.pos.x > 20.0);
    }
}
