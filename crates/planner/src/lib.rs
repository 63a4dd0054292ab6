//! Camera trajectory planners. Given the drone's state and, over a horizon, the ideal shot
//! positions and the forecast actor, a planner returns a trajectory of waypoints that the
//! drone's controller then tracks. Two planners: [`DirectPlanner`], which flies straight at
//! the ideal shot within the drone's limits and is blind to obstacles (the baseline), and
//! CHOMP (see `chomp`), which optimises smoothness, clearance, line of sight and shot quality.

mod banded;
pub mod chomp;
mod direct;
pub mod limits;
pub mod retime;

use cinedrone_world::{DVec3, DistanceField, HeightMap, Range};
use serde::{Deserialize, Serialize};

pub use chomp::{Backtrack, ChompConfig, ChompPlanner};
pub use direct::{DirectConfig, DirectPlanner};

/// The geometry a planner may look at.
#[derive(Clone, Copy)]
pub struct Scene<'a> {
    /// The height map (bounds, surface heights).
    pub map: &'a HeightMap,
    /// Signed distance to obstacles (not the ground).
    pub df: &'a DistanceField,
}

/// Kinematic limits of the drone, from the simulator's drone config.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Max speed in m/s.
    pub max_speed: f64,
    /// Max acceleration in m/s².
    pub max_accel: f64,
    /// Body radius in m.
    pub radius: f64,
}

/// What to plan for.
#[derive(Clone, Copy, Debug)]
pub struct PlanRequest<'a> {
    /// Time of the first waypoint (s).
    pub t0: f64,
    /// Waypoint spacing (s).
    pub dt: f64,
    /// Drone position now.
    pub pos: DVec3,
    /// Drone velocity now.
    pub vel: DVec3,
    /// Ideal shot position at t0 + k·dt for k = 0..=n (n + 1 entries).
    pub shot: &'a [DVec3],
    /// Forecast actor centre at the same times.
    pub actor: &'a [DVec3],
    /// Drone limits.
    pub limits: Limits,
}

/// A planned trajectory: waypoints every `dt` seconds from `t0`, `points[0]` the start.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Time of `points[0]` (s).
    pub t0: f64,
    /// Waypoint spacing (s).
    pub dt: f64,
    /// Waypoints.
    pub points: Vec<DVec3>,
}

impl Plan {
    /// Reference position, velocity and acceleration at time `t`, from the piecewise-linear
    /// path through the waypoints; held at the last waypoint past the end.
    pub fn sample(&self, t: f64) -> (DVec3, DVec3, DVec3) {
        let n = self.points.len();
        if n < 2 {
            return (self.points.first().copied().unwrap_or(DVec3::ZERO), DVec3::ZERO, DVec3::ZERO);
        }
        let u = ((t - self.t0) / self.dt).max(0.0);
        let k = (u.floor() as usize).min(n - 2);
        let f = (u - k as f64).min(1.0);
        let p = self.points[k].lerp(self.points[k + 1], f);
        let v = (self.points[k + 1] - self.points[k]) / self.dt;
        let a = if k + 2 < n {
            let v1 = (self.points[k + 2] - self.points[k + 1]) / self.dt;
            (v1 - v) / self.dt
        } else {
            DVec3::ZERO
        };
        if u > (n - 1) as f64 {
            return (self.points[n - 1], DVec3::ZERO, DVec3::ZERO);
        }
        (p, v, a)
    }
}

/// A trajectory planner.
pub trait Planner {
    /// Name as given to `--planner`.
    fn name(&self) -> &'static str;
    /// Plans from the request's state over its horizon.
    fn plan(&mut self, scene: &Scene, req: &PlanRequest) -> Plan;
    /// Forgets any warm-start state (a new episode).
    fn reset(&mut self);
    /// The plan the drone actually flies, when it is not the one `plan` returned last (the
    /// safety layer rejected it): the next plan warm-starts from this one instead.
    fn flown(&mut self, _plan: &Plan) {}
}

/// Which planner to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    /// Straight at the ideal shot, blind to obstacles.
    Direct,
    /// CHOMP: smooth, clear of obstacles, line of sight kept, near the ideal shot.
    Chomp,
}

impl PlannerKind {
    /// Every planner name.
    pub const NAMES: [&'static str; 2] = ["chomp", "direct"];

    /// Parses a planner name.
    pub fn parse(name: &str) -> Result<PlannerKind, String> {
        match name {
            "direct" => Ok(PlannerKind::Direct),
            "chomp" => Ok(PlannerKind::Chomp),
            _ => Err(format!("unknown planner '{name}' (planners: {})", Self::NAMES.join(", "))),
        }
    }

    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Direct => "direct",
            PlannerKind::Chomp => "chomp",
        }
    }
}

/// Planner settings (the `[planner]` table of a config file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Which planner flies the drone (default "chomp").
    pub kind: PlannerKind,
    /// Planning horizon in s (default 8.0; valid [waypoint_dt_s, 120], at most 1000 waypoints).
    pub horizon_s: f64,
    /// Waypoint spacing in s (default 0.2; valid (0, 10]).
    pub waypoint_dt_s: f64,
    /// Replanning rate in Hz (default 2.0; valid (0, 100]).
    pub replan_hz: f64,
    /// The hard safety layer (default true): before the drone flies a plan, the simulator
    /// flies its tracker along it at the tick rate, to rest, and checks every position with
    /// the exact collision rule at the body radius plus `safety_margin_m`; a plan that fails
    /// is replaced by the last plan that passed (which continues in time) or by a braking or
    /// climbing plan checked clear. False: every plan is flown unchecked (for ablations).
    pub safety: bool,
    /// Tracking-error bound added to the body radius in the safety check, in m (default
    /// 0.1, valid 0–2). The check simulates the simulator's own tracker, whose error it
    /// therefore already contains; the bound is the margin left for anything else.
    pub safety_margin_m: f64,
    /// Shot targets are moved out of obstacles to a place near the ideal (at the shot's
    /// distance, or above) where the body has at least this clearance and which sees the
    /// actor, in m (default 1.0, valid 0–10). A clear ideal from which half the actor or
    /// more is hidden is moved to such a place too.
    pub target_clearance_m: f64,
    /// The shot's azimuth around the actor turns no faster than this fraction of the drone's
    /// max speed allows at the shot distance, after the actor's own speed (default 1.0,
    /// valid (0, 1]): 5 m/s − 1.4 m/s = 3.6 m/s around the actor at 8 m, 0.45 rad/s. (0.6
    /// was measured too: the back shot then lags the actor's turns and loses 0.02 reward
    /// per step on bigmap `block`.)
    /// Without it every target of the horizon swings with the forecast heading at each turn,
    /// faster than the drone can follow.
    pub target_speed_fraction: f64,
    /// Settings of the direct planner.
    pub direct: DirectConfig,
    /// Settings of CHOMP.
    pub chomp: ChompConfig,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            kind: PlannerKind::Chomp,
            horizon_s: 8.0,
            waypoint_dt_s: 0.2,
            replan_hz: 2.0,
            safety: true,
            safety_margin_m: 0.1,
            target_clearance_m: 1.0,
            target_speed_fraction: 1.0,
            direct: DirectConfig::default(),
            chomp: ChompConfig::default(),
        }
    }
}

/// A bad planner configuration value: the workspace's one config error shape, section
/// `planner` (nested fields dotted: `chomp.eta`).
pub type PlannerConfigError = cinedrone_world::FieldError;

impl PlannerConfig {
    /// Number of waypoint intervals over the horizon.
    pub fn intervals(&self) -> usize {
        (self.horizon_s / self.waypoint_dt_s).round().max(1.0) as usize
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), PlannerConfigError> {
        let err = |field: &str, reason: String| Err(PlannerConfigError::new("planner", field, reason));
        if !(self.waypoint_dt_s.is_finite() && self.waypoint_dt_s > 0.0) {
            return err("waypoint_dt_s", format!("must be > 0 s, got {}", self.waypoint_dt_s));
        }
        if !(self.horizon_s.is_finite() && self.horizon_s >= self.waypoint_dt_s) {
            return err("horizon_s", format!("must be >= waypoint_dt_s, got {}", self.horizon_s));
        }
        if self.horizon_s / self.waypoint_dt_s > 1000.0 {
            return err("horizon_s", format!("gives {} waypoints, at most 1000 are allowed", self.horizon_s / self.waypoint_dt_s));
        }
        Range::above(0.0, 100.0).unit("Hz").check(self.replan_hz).or_else(|why| err("replan_hz", why))?;
        if self.waypoint_dt_s > 10.0 {
            return err("waypoint_dt_s", format!("must be at most 10 s, got {}", self.waypoint_dt_s));
        }
        if self.horizon_s > 120.0 {
            return err("horizon_s", format!("must be at most 120 s, got {}", self.horizon_s));
        }
        Range::closed(0.0, 2.0).unit("m").check(self.safety_margin_m).or_else(|why| err("safety_margin_m", why))?;
        Range::closed(0.0, 10.0).unit("m").check(self.target_clearance_m).or_else(|why| err("target_clearance_m", why))?;
        Range::above(0.0, 1.0).check(self.target_speed_fraction).or_else(|why| err("target_speed_fraction", why))?;
        self.direct.validate()?;
        self.chomp.validate()?;
        Ok(())
    }
}

/// One planner of any kind, so the simulator can hold and clone it without dynamic dispatch.
#[derive(Clone, Debug)]
pub enum AnyPlanner {
    /// The direct planner.
    Direct(DirectPlanner),
    /// CHOMP.
    Chomp(ChompPlanner),
}

impl AnyPlanner {
    /// The planner a config asks for.
    pub fn from_config(cfg: &PlannerConfig) -> AnyPlanner {
        match cfg.kind {
            PlannerKind::Direct => AnyPlanner::Direct(DirectPlanner::new(cfg.direct.clone())),
            PlannerKind::Chomp => AnyPlanner::Chomp(ChompPlanner::new(cfg.chomp.clone())),
        }
    }
}

impl Planner for AnyPlanner {
    fn name(&self) -> &'static str {
        match self {
            AnyPlanner::Direct(p) => p.name(),
            AnyPlanner::Chomp(p) => p.name(),
        }
    }
    fn plan(&mut self, scene: &Scene, req: &PlanRequest) -> Plan {
        match self {
            AnyPlanner::Direct(p) => p.plan(scene, req),
            AnyPlanner::Chomp(p) => p.plan(scene, req),
        }
    }
    fn reset(&mut self) {
        match self {
            AnyPlanner::Direct(p) => p.reset(),
            AnyPlanner::Chomp(p) => p.reset(),
        }
    }
    fn flown(&mut self, plan: &Plan) {
        match self {
            AnyPlanner::Direct(p) => p.flown(plan),
            AnyPlanner::Chomp(p) => p.flown(plan),
        }
    }
}
