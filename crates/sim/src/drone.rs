//! The drone as a point mass that tracks the planner's trajectory within its speed and
//! acceleration limits, and the collision rule: the body sphere touching an obstacle or the
//! ground, or leaving the map.

use cinedrone_planner::Plan;
use cinedrone_world::{DVec2, DVec3, HeightMap, ObjectClass};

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
        let a = (a_ref + cfg.track_kp * (p_ref - self.pos) + cfg.track_kd * (v_ref - self.vel)).clamp_length_max(cfg.max_accel);
        let v_new = (self.vel + a * dt).clamp_length_max(cfg.max_speed);
        // Trapezoidal position update keeps the tracker's error small at 10 Hz.
        self.pos += (self.vel + v_new) * 0.5 * dt;
        self.vel = v_new;
    }
}

/// Whether a sphere of `radius` at `p` touches the ground, an obstacle column, an off-map
/// cell, or has left the map. Exact for the 2.5D box geometry of the height map.
pub fn collides(map: &HeightMap, p: DVec3, radius: f64) -> bool {
    if !p.is_finite() || !map.contains(p.truncate()) || p.z < radius {
        return true;
    }
    let s = map.cell();
    let x0 = ((p.x - radius) / s).floor().max(0.0) as usize;
    let x1 = (((p.x + radius) / s).floor() as usize).min(map.cols() - 1);
    let y0 = ((p.y - radius) / s).floor().max(0.0) as usize;
    let y1 = (((p.y + radius) / s).floor() as usize).min(map.rows() - 1);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collision_rule() {
        let mut map = HeightMap::flat(20, 20, 1.0);
        map.fill_rect(10.0, 10.0, 12.0, 12.0, 5.0, ObjectClass::Building);
        assert!(!collides(&map, DVec3::new(5.0, 5.0, 3.0), 0.5));
        assert!(collides(&map, DVec3::new(5.0, 5.0, 0.4), 0.5), "ground");
        assert!(collides(&map, DVec3::new(9.6, 11.0, 3.0), 0.5), "wall");
        assert!(!collides(&map, DVec3::new(9.4, 11.0, 3.0), 0.5));
        assert!(!collides(&map, DVec3::new(11.0, 11.0, 5.6), 0.5), "above the roof");
        assert!(collides(&map, DVec3::new(11.0, 11.0, 5.4), 0.5));
        assert!(collides(&map, DVec3::new(-0.1, 11.0, 5.0), 0.5), "off the map");
    }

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
