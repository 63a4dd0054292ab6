//! The simulator: the actor, the drone and its trajectory tracking, per-frame camera metrics,
//! the shot-selection environment, baseline policies (random, fixed shots, the exhaustive
//! oracle) and evaluation. No I/O and no terminal: the CLI drives it.

pub mod actor;
pub mod camera;
pub mod config;
pub mod drone;
pub mod env;
pub mod eval;
pub mod geometry;
pub mod policy;
pub mod safety;
pub mod shot;
mod target;

pub use actor::GuessKind;
pub use config::{Config, ConfigError};
pub use env::{Env, FrameRecord, MOTION_LATERAL, MOTION_LEN, Observation, OwnedPlanRequest, StepInfo, StepOutcome};
pub use eval::{EvalRecord, evaluate, run_episode};
pub use geometry::Geometry;
pub use policy::{BUILTIN_POLICIES, Forecast, Policy, builtin_policy};
pub use shot::{NotAShot, Shot};
