//! The direct planner: the drone flies toward the moving ideal shot position as a critically
//! damped point mass within its speed and acceleration limits, ignoring obstacles and lines
//! of sight. It is the baseline CHOMP is measured against.

use serde::{Deserialize, Serialize};

use crate::{Plan, PlanRequest, Planner, Scene};

/// Settings of the direct planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DirectConfig {
    /// Natural frequency of the approach to the ideal shot, rad/s (default 0.8; valid (0, 100]).
    pub omega: f64,
}

impl Default for DirectConfig {
    fn default() -> Self {
        DirectConfig { omega: 0.8 }
    }
}

impl DirectConfig {
    /// Checks every value; errors name the field as `planner.direct.FIELD`.
    pub fn validate(&self) -> Result<(), cinedrone_world::FieldError> {
        cinedrone_world::Range::above(0.0, 100.0).unit("rad/s").check(self.omega).map_err(|why| cinedrone_world::FieldError::new("planner", "direct.omega", why))
    }
}

/// See the module docs.
#[derive(Clone, Debug)]
pub struct DirectPlanner {
    cfg: DirectConfig,
}

impl DirectPlanner {
    /// A direct planner with these settings.
    pub fn new(cfg: DirectConfig) -> Self {
        DirectPlanner { cfg }
    }
}

impl Planner for DirectPlanner {
    fn name(&self) -> &'static str {
        "direct"
    }

    fn plan(&mut self, _scene: &Scene, req: &PlanRequest) -> Plan {
        let (kp, kd) = (self.cfg.omega * self.cfg.omega, 2.0 * self.cfg.omega);
        let dt = req.dt;
        let mut p = req.pos;
        let mut v = req.vel;
        let mut points = Vec::with_capacity(req.shot.len());
        points.push(p);
        for k in 1..req.shot.len() {
            let target = req.shot[k];
            let target_v = (req.shot[k] - req.shot[k - 1]) / dt;
            let a = (kp * (target - p) + kd * (target_v - v)).clamp_length_max(req.limits.max_accel);
            v = (v + a * dt).clamp_length_max(req.limits.max_speed);
            p += v * dt;
            points.push(p);
        }
        Plan { t0: req.t0, dt, points }
    }

    fn reset(&mut self) {}
}
