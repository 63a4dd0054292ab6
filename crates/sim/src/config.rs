//! The simulator's configuration: every tunable of the pipeline with its unit and default,
//! read from TOML (`[time]`, `[actor]`, `[drone]`, `[camera]`, `[shot]`, `[reward]`,
//! `[planner]`), unknown keys refused. The CLI resolves flags and files into a [`Config`] and
//! writes the resolved one beside its outputs.

use std::path::{Path, PathBuf};

use cinedrone_planner::PlannerConfig;
use cinedrone_reward::RewardConfig;
use cinedrone_world::Range;
use serde::{Deserialize, Serialize};

/// Decision and simulation timing (`SPEC.md` "Time").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeConfig {
    /// Simulation tick (one camera frame) in s (default 0.1; valid (0, 1]).
    pub tick_s: f64,
    /// Decision step in s (default 6.0; valid [tick_s, 600]).
    pub step_s: f64,
    /// Decision steps per episode (default 5; valid 1–12).
    pub steps_per_episode: u32,
}

impl Default for TimeConfig {
    fn default() -> Self {
        TimeConfig { tick_s: 0.1, step_s: 6.0, steps_per_episode: 5 }
    }
}

impl TimeConfig {
    /// Frames per decision step (N).
    pub fn frames_per_step(&self) -> usize {
        (self.step_s / self.tick_s).round().max(1.0) as usize
    }
}

/// The actor (`SPEC.md` "Actor").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// Walking speed in m/s (default 1.4; valid (0, 10]).
    pub speed: f64,
    /// Body height in m (default 1.8; valid (0, 10]).
    pub height: f64,
    /// Body radius in m (default 0.3; valid (0, 5]).
    pub radius: f64,
    /// How far ahead on its path the actor aims, in m; larger gives wider, smoother turns
    /// (default 2.0; valid (0, 50]).
    pub lookahead_m: f64,
    /// Time constant of the heading smoothing in s (default 0.5; valid (0, 30]).
    pub heading_tau_s: f64,
    /// Window of observed positions the constant-velocity forecast uses, in s (default 1.0;
    /// valid (0, 30]).
    pub forecast_window_s: f64,
    /// Cells lower than this are walkable, in m (default 0.3; valid (0, 10]).
    pub walkable_max_height: f64,
    /// A roaming goal lies at most this far from the actor, in m (default 80; valid (0, 10000]).
    pub roam_max_goal_m: f64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig { speed: 1.4, height: 1.8, radius: 0.3, lookahead_m: 2.0, heading_tau_s: 0.5, forecast_window_s: 1.0, walkable_max_height: cinedrone_world::world::WALKABLE_MAX_HEIGHT, roam_max_goal_m: 80.0 }
    }
}

/// The drone (`SPEC.md` "Planner", last point).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DroneConfig {
    /// Max speed in m/s (default 5.0; valid (0, 50]).
    pub max_speed: f64,
    /// Max acceleration in m/s² (default 3.0; valid (0, 50]).
    pub max_accel: f64,
    /// Body radius in m (default 0.5; valid (0, 5]).
    pub radius: f64,
    /// Position gain of the trajectory tracker in 1/s² (default 4.0; valid (0, 1000]).
    pub track_kp: f64,
    /// Velocity gain of the trajectory tracker in 1/s (default 3.0; valid (0, 1000]).
    pub track_kd: f64,
}

impl Default for DroneConfig {
    fn default() -> Self {
        DroneConfig { max_speed: 5.0, max_accel: 3.0, radius: 0.5, track_kp: 4.0, track_kd: 3.0 }
    }
}

/// The camera (`SPEC.md` "Camera").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width in pixels (default 640; valid 16–8192).
    pub width: u32,
    /// Image height in pixels (default 360; valid 16–8192).
    pub height: u32,
    /// Horizontal field of view in degrees (default 90; valid (1, 179)).
    pub hfov_deg: f64,
    /// Visibility samples across the actor's silhouette (default 4; valid ≥ 1, at most 4096
    /// samples in all).
    pub samples_across: u32,
    /// Visibility samples up the actor's body (default 8; 4 × 8 = 32 in all).
    pub samples_up: u32,
    /// A frame counts as occluded in evaluations when at least this fraction of the actor
    /// is hidden (default 0.5; valid [0, 1]).
    pub occluded_threshold: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig { width: 640, height: 360, hfov_deg: 90.0, samples_across: 4, samples_up: 8, occluded_threshold: 0.5 }
    }
}

impl CameraConfig {
    /// Focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        self.width as f64 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }
}

/// Shot geometry (`SPEC.md` "Shot modes"). The elevation is the reward's θ_opt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShotConfig {
    /// Horizontal distance of the ideal camera position from the actor in m (default 8.0;
    /// valid (0, 100]).
    pub distance: f64,
}

impl Default for ShotConfig {
    fn default() -> Self {
        ShotConfig { distance: 8.0 }
    }
}

/// Everything a simulation run is configured by.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Timing.
    pub time: TimeConfig,
    /// The actor.
    pub actor: ActorConfig,
    /// The drone.
    pub drone: DroneConfig,
    /// The camera.
    pub camera: CameraConfig,
    /// Shot geometry.
    pub shot: ShotConfig,
    /// The hand-crafted reward.
    pub reward: RewardConfig,
    /// The planner.
    pub planner: PlannerConfig,
}

/// A configuration that could not be read or is invalid.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{}: {field}: {reason}", path.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "config".into()))]
pub struct ConfigError {
    /// The file, if the config came from one.
    pub path: Option<PathBuf>,
    /// The field (dotted path).
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

impl From<cinedrone_world::FieldError> for ConfigError {
    fn from(e: cinedrone_world::FieldError) -> ConfigError {
        ConfigError { path: None, field: e.path(), reason: e.reason }
    }
}

impl Config {
    /// Parses a TOML document (absent tables and keys take their defaults).
    pub fn from_toml(text: &str, path: Option<&Path>) -> Result<Config, ConfigError> {
        let cfg: Config = cinedrone_world::file::from_toml(text).map_err(|(field, reason)| ConfigError { path: path.map(Path::to_path_buf), field, reason })?;
        cfg.validate().map_err(|mut e| {
            e.path = path.map(Path::to_path_buf);
            e
        })?;
        Ok(cfg)
    }

    /// Reads and checks a TOML config file.
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError { path: Some(path.to_path_buf()), field: "file".into(), reason: e.to_string() })?;
        Self::from_toml(&text, Some(path))
    }

    /// The config as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| Err(ConfigError { path: None, field: field.to_string(), reason });
        // Every number has a range a filming drone and a walking person can have; values
        // outside it are refused rather than simulated into panics or memory bombs.
        let ranges = [
            ("time.tick_s", self.time.tick_s, 1.0),
            ("time.step_s", self.time.step_s, 600.0),
            ("actor.speed", self.actor.speed, 10.0),
            ("actor.height", self.actor.height, 10.0),
            ("actor.radius", self.actor.radius, 5.0),
            ("actor.lookahead_m", self.actor.lookahead_m, 50.0),
            ("actor.heading_tau_s", self.actor.heading_tau_s, 30.0),
            ("actor.forecast_window_s", self.actor.forecast_window_s, 30.0),
            ("actor.walkable_max_height", self.actor.walkable_max_height, 10.0),
            ("actor.roam_max_goal_m", self.actor.roam_max_goal_m, 10_000.0),
            ("drone.max_speed", self.drone.max_speed, 50.0),
            ("drone.max_accel", self.drone.max_accel, 50.0),
            ("drone.radius", self.drone.radius, 5.0),
            ("drone.track_kp", self.drone.track_kp, 1000.0),
            ("drone.track_kd", self.drone.track_kd, 1000.0),
            ("shot.distance", self.shot.distance, 100.0),
        ];
        for (field, v, max) in ranges {
            Range::above(0.0, max).check(v).or_else(|why| err(field, why))?;
        }
        if self.time.step_s < self.time.tick_s {
            return err("time.step_s", format!("must be at least one tick ({} s), got {}", self.time.tick_s, self.time.step_s));
        }
        if self.time.step_s / self.time.tick_s > 100_000.0 {
            return err("time.tick_s", "gives more than 100000 frames per step".into());
        }
        if !(1..=12).contains(&self.time.steps_per_episode) {
            return err("time.steps_per_episode", format!("must be 1-12, got {}", self.time.steps_per_episode));
        }
        if self.camera.width < 16 || self.camera.height < 16 || self.camera.width > 8192 || self.camera.height > 8192 {
            return err("camera.width", format!("image must be 16-8192 pixels a side, got {}x{}", self.camera.width, self.camera.height));
        }
        if !(self.camera.hfov_deg > 1.0 && self.camera.hfov_deg < 179.0) {
            return err("camera.hfov_deg", format!("must be in (1, 179) degrees, got {}", self.camera.hfov_deg));
        }
        if self.camera.samples_across == 0 || self.camera.samples_up == 0 || self.camera.samples_across * self.camera.samples_up > 4096 {
            return err("camera.samples_across", "samples_across and samples_up must be >= 1 (at most 4096 in all)".into());
        }
        Range::closed(0.0, 1.0).check(self.camera.occluded_threshold).or_else(|why| err("camera.occluded_threshold", why))?;
        self.reward.validate()?;
        self.planner.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = Config::default();
        let back = Config::from_toml(&c.to_toml(), None).unwrap();
        assert_eq!(back, c);
        assert_eq!(c.time.frames_per_step(), 60);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::from_toml("[drone]\nmax_sped = 4.0\n", Some(Path::new("c.toml"))).unwrap_err();
        let s = e.to_string();
        assert!(s.starts_with("c.toml: drone.max_sped:") && s.contains("unknown field"), "{s}");
    }

    #[test]
    fn zero_tick_and_negative_tolerance_are_refused() {
        let e = Config::from_toml("[time]\ntick_s = 0.0\n", None).unwrap_err();
        assert_eq!(e.field, "time.tick_s");
        let e = Config::from_toml("[reward]\ntheta_tol_deg = -3\n", None).unwrap_err();
        assert!(e.to_string().contains("reward.theta_tol_deg"), "{e}");
    }

    #[test]
    fn safety_fields_are_validated_by_name() {
        let c = Config::default();
        assert!(c.planner.safety && !c.reward.clamp_step, "safety on, clamp_step off by default");
        for (toml, field) in [
            ("[planner]\nsafety_margin_m = -0.1\n", "planner.safety_margin_m"),
            ("[planner]\ntarget_clearance_m = 11.0\n", "planner.target_clearance_m"),
            ("[planner]\ntarget_speed_fraction = 0.0\n", "planner.target_speed_fraction"),
            ("[planner.chomp]\nlimit_fraction = 1.5\n", "planner.chomp.limit_fraction"),
            ("[planner]\nsafety = 1\n", "planner.safety"),
            ("[reward]\nclamp_step = \"yes\"\n", "reward.clamp_step"),
        ] {
            let e = Config::from_toml(toml, None).unwrap_err();
            assert!(e.to_string().contains(field), "{toml}: {e}");
        }
        let c = Config::from_toml("[planner]\nsafety = false\n[reward]\nclamp_step = true\n", None).unwrap();
        assert!(!c.planner.safety && c.reward.clamp_step);
    }
}
