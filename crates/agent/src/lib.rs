//! The DQN shot-selection agent of the paper (§III-B..D, Algorithm 1), in burn on the CPU:
//! every 6 s it picks the shot mode (back, front, left, right) from a height crop around the
//! actor, the current shot and its repetition count.
//!
//! Read top to bottom, as CleanRL's `dqn.py`:
//! - [`config`]: [`AgentConfig`] (the `[agent]` table) and [`TrainConfig`] (with the
//!   simulator's config);
//! - [`net`]: the three-lane Q-network and how observations become its inputs;
//! - [`dqn`]: the ε schedule and the loop — act, step, store, learn, log;
//! - [`fused`]: the default learner, the minibatch update written out for this network
//!   (burn's autodiff and Adam remain as `learner = "burn"`);
//! - [`replay`], [`checkpoint`], [`weights`]: experience replay, resumable checkpoints and
//!   SafeTensors weight files;
//! - [`policy`]: [`DqnPolicy`], the trained greedy policy for `cinedrone eval`;
//! - [`lookahead`]: [`LookaheadPolicy`], a trained network that first flies each shot
//!   through guesses of the next seconds (`--policy lookahead:DIR`);
//! - [`reward_source`]: where step rewards come from (hand-crafted, synthetic raters, or
//!   people through `cinedrone rate`);
//! - [`assist`]: a fitted reward model as the reward (`--reward model:RM`), and the loop that
//!   asks raters only where the model is unsure (`[assist]`);
//! - [`log`]: what each episode gave, `metrics.csv` and the reward curve's points;
//! - [`run`]: a whole training run in a directory, as `cinedrone train` does it;
//! - [`mix`]: training across many generated worlds (`[mix]`), drawn per slot of episodes;
//! - [`plot`]: the reward curve;
//! - [`denormals`]: flush-to-zero while training, so Adam's tiny moments cost nothing.
//!
//! Training runs on one thread (the fused learner, or burn's Flex CPU backend) and is
//! deterministic for a seed and learner. The lookahead director's search flies its guesses on
//! every core, and its choice does not depend on how many there are.

pub mod assist;
pub mod checkpoint;
pub mod config;
pub mod denormals;
pub mod dqn;
pub mod error;
pub mod fused;
pub mod log;
pub mod lookahead;
pub mod mix;
pub mod net;
pub mod plot;
pub mod policy;
pub mod replay;
pub mod reward_source;
pub mod run;
pub mod speed;
pub mod weights;

pub use config::{AgentConfig, TrainConfig};
pub use dqn::Dqn;
pub use error::AgentError;
pub use log::EpisodeLog;
pub use lookahead::LookaheadPolicy;
pub use net::{NetShape, QNet, State};
pub use policy::DqnPolicy;
pub use reward_source::{Rated, RewardSource};
pub use run::{SourceContext, TrainJob, TrainReport, train, train_stoppable, train_with};
