//! The simulator: the actor, the drone and its trajectory tracking, per-frame camera metrics,
//! the shot-selection environment, baseline policies (random, fixed shots, the exhaustive
//! oracle) and evaluation. No I/O and no terminal: the CLI drives it.

pub mod actor;
pub mod camera;
pub mod config;
pub mod drone;
pub mod env;
pub mod eval;
pub mod policy;
pub mod safety;

pub use config::{Config, ConfigError};
pub use env::{Env, FrameRecord, Geometry, Observation, OwnedPlanRequest, Shot, StepInfo, StepOutcome};
pub use eval::{EvalRecord, evaluate, run_episode};
pub use policy::{BUILTIN_POLICIES, Policy, builtin_policy};
