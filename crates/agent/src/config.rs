//! Training configuration: the `[agent]` table of a config file, beside the simulator's tables.
//!
//! A training config file is a simulator config file (`[time]`, `[actor]`, `[drone]`,
//! `[camera]`, `[shot]`, `[reward]`, `[planner]`, see `cinedrone_sim::Config`) that may also
//! hold an `[agent]` table. [`TrainConfig::from_toml`] splits the document in two: the
//! `[agent]` table is read into [`AgentConfig`] (unknown keys refused), everything else is
//! handed to `cinedrone_sim::Config::from_toml` unchanged in meaning (unknown keys refused
//! there too). [`TrainConfig::to_toml`] writes both back as one document, which is what
//! `cinedrone train` leaves in `DIR/config.toml`.

use std::path::{Path, PathBuf};

use cinedrone_sim::{Config, ConfigError};
use serde::{Deserialize, Serialize};

/// Everything the DQN agent and its training are configured by (`SPEC.md` "Agent"). The
/// defaults learn the block world within 300 episodes (see `docs/results.md`): the paper's
/// network, Adam with PyTorch's defaults, Huber loss, and Algorithm 1 with an update round
/// (one pass over the whole replay in minibatches of 32) after every episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    // --- network (paper Fig. 3) -------------------------------------------------------
    /// Hidden layer widths of the map lane, fed the 24×24 crop / 255 (default [256, 128]).
    pub map_hidden: Vec<usize>,
    /// Hidden layer widths of the shot lane, fed the one-hot current shot (default [16]).
    pub shot_hidden: Vec<usize>,
    /// Hidden layer widths of the count lane, fed c / steps per episode (default [8]).
    pub count_hidden: Vec<usize>,
    /// Hidden layer widths of the joint lane after the concatenation; a last layer to the 4
    /// Q-values follows (default [128, 64]).
    pub joint_hidden: Vec<usize>,

    // --- optimiser (Adam with PyTorch's defaults) ------------------------------------
    /// Adam learning rate (default 1e-3, PyTorch's default).
    pub learning_rate: f64,
    /// Adam β₁ (default 0.9).
    pub adam_beta1: f32,
    /// Adam β₂ (default 0.999).
    pub adam_beta2: f32,
    /// Adam ε (default 1e-8, PyTorch's default; burn's own default is 1e-5).
    pub adam_epsilon: f32,
    /// Huber loss δ: quadratic for |y − Q| ≤ δ, linear beyond (default 1.0, PyTorch's
    /// `smooth_l1_loss`).
    pub huber_delta: f32,

    // --- Algorithm 1 ------------------------------------------------------------------
    /// Discount factor γ of the target y = R + γ·max_a' Q(s', a') (default 0.3). The paper
    /// does not give it. An episode is only 5 steps and its end is a time limit the state
    /// does not show (c is the count of the current shot, not the step), so with γ near 1
    /// the targets of one state disagree with the steps left; 0.3 looks one or two steps
    /// ahead (worth it: staying at c = 1 pays at c = 2); it did best on test map 1 and within
    /// 0.01 of the best γ on the training map and test map 2 (see `docs/results.md`).
    pub gamma: f32,
    /// ε of the ε-greedy policy at the first episode (default 1.0).
    pub epsilon_start: f64,
    /// ε after the decay, held from then on (default 0.05).
    pub epsilon_end: f64,
    /// Episodes over which ε falls linearly from `epsilon_start` to `epsilon_end`
    /// (default 150).
    pub epsilon_decay_episodes: u64,
    /// Experience replay capacity in transitions (decision steps); the oldest are dropped
    /// first (default 10000, 2000 episodes of 5 steps).
    pub replay_capacity: usize,
    /// "Min episodes for update" K: after every K-th episode the replay is cut into random
    /// minibatches and each one makes one update (default 1).
    pub update_every_episodes: u64,
    /// Minibatch size n (default 32).
    pub batch_size: usize,
    /// Passes over the replay per update round (default 1, as Algorithm 1).
    pub epochs_per_update: u32,
    /// At most this many minibatches per update round, the first ones of the shuffled replay;
    /// 0 for no limit (default 0).
    pub max_batches_per_update: usize,
    /// Also store every transition mirrored left–right: the crop's columns reversed and the
    /// left and right shots swapped (in the state and the action), the reward kept. A world
    /// mirrored about the actor's path films the same, so this doubles the data the network
    /// sees for free (default false, as Algorithm 1).
    pub mirror_replay: bool,

    // --- bookkeeping ------------------------------------------------------------------
    /// A resumable checkpoint is written after every this many episodes (default 25).
    pub checkpoint_every_episodes: u64,
    /// Episodes per point of the reward curve (default 30, as the paper's Fig. 6).
    pub curve_episodes_per_point: u64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            map_hidden: vec![256, 128],
            shot_hidden: vec![16],
            count_hidden: vec![8],
            joint_hidden: vec![128, 64],
            learning_rate: 1e-3,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_epsilon: 1e-8,
            huber_delta: 1.0,
            gamma: 0.3,
            epsilon_start: 1.0,
            epsilon_end: 0.05,
            epsilon_decay_episodes: 150,
            replay_capacity: 10_000,
            update_every_episodes: 1,
            batch_size: 32,
            epochs_per_update: 1,
            max_batches_per_update: 0,
            mirror_replay: false,
            checkpoint_every_episodes: 25,
            curve_episodes_per_point: 30,
        }
    }
}

impl AgentConfig {
    /// Checks every value; the error names the field (as `agent.FIELD`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| Err(ConfigError { path: None, field: format!("agent.{field}"), reason });
        for (field, lane) in [("map_hidden", &self.map_hidden), ("shot_hidden", &self.shot_hidden), ("count_hidden", &self.count_hidden), ("joint_hidden", &self.joint_hidden)] {
            if lane.iter().any(|&w| w == 0 || w > 65_536) {
                return err(field, format!("layer widths must be 1-65536, got {lane:?}"));
            }
        }
        for (field, v) in [("learning_rate", self.learning_rate), ("adam_epsilon", self.adam_epsilon as f64), ("huber_delta", self.huber_delta as f64)] {
            if !(v.is_finite() && v > 0.0) {
                return err(field, format!("must be a number > 0, got {v}"));
            }
        }
        for (field, v) in [("adam_beta1", self.adam_beta1), ("adam_beta2", self.adam_beta2), ("gamma", self.gamma)] {
            if !(0.0..1.0).contains(&v) {
                return err(field, format!("must be in [0, 1), got {v}"));
            }
        }
        for (field, v) in [("epsilon_start", self.epsilon_start), ("epsilon_end", self.epsilon_end)] {
            if !(0.0..=1.0).contains(&v) {
                return err(field, format!("must be in [0, 1], got {v}"));
            }
        }
        for (field, v) in [
            ("replay_capacity", self.replay_capacity as u64),
            ("update_every_episodes", self.update_every_episodes),
            ("batch_size", self.batch_size as u64),
            ("epochs_per_update", self.epochs_per_update as u64),
            ("checkpoint_every_episodes", self.checkpoint_every_episodes),
            ("curve_episodes_per_point", self.curve_episodes_per_point),
        ] {
            if v == 0 {
                return err(field, "must be at least 1".into());
            }
        }
        if self.replay_capacity > 10_000_000 {
            return err("replay_capacity", format!("must be at most 10000000, got {}", self.replay_capacity));
        }
        Ok(())
    }

    /// ε of the ε-greedy policy in episode `episode` (from 0): linear from `epsilon_start`
    /// to `epsilon_end` over `epsilon_decay_episodes`, then constant.
    pub fn epsilon(&self, episode: u64) -> f64 {
        if self.epsilon_decay_episodes == 0 {
            return self.epsilon_end;
        }
        let f = (episode as f64 / self.epsilon_decay_episodes as f64).min(1.0);
        self.epsilon_start + f * (self.epsilon_end - self.epsilon_start)
    }
}

/// A training run's whole configuration: the simulator's and the agent's.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct TrainConfig {
    /// The simulator (world-independent tables).
    pub sim: Config,
    /// The agent and its training (`[agent]`).
    pub agent: AgentConfig,
}

impl TrainConfig {
    /// Parses a TOML document with an optional `[agent]` table beside the simulator's tables.
    pub fn from_toml(text: &str, path: Option<&Path>) -> Result<TrainConfig, ConfigError> {
        let with_path = |mut e: ConfigError| {
            e.path = path.map(Path::to_path_buf);
            e
        };
        let mut table: toml::Table = toml::from_str(text).map_err(|e| ConfigError { path: path.map(Path::to_path_buf), field: "toml".into(), reason: e.message().replace('\n', " ") })?;
        let agent = match table.remove("agent") {
            None => AgentConfig::default(),
            Some(toml::Value::Table(t)) => {
                let agent_text = toml::to_string(&t).expect("a TOML table serialises");
                toml::from_str::<AgentConfig>(&agent_text).map_err(|e| {
                    // The key on the line where the error starts.
                    let key = e.span().and_then(|s| {
                        let start = s.start.min(agent_text.len());
                        let line_start = agent_text[..start].rfind('\n').map(|i| i + 1).unwrap_or(0);
                        Some(agent_text[line_start..].lines().next()?.split('=').next()?.trim().to_string())
                    });
                    ConfigError {
                        path: path.map(Path::to_path_buf),
                        field: key.filter(|k| !k.is_empty()).map(|k| format!("agent.{k}")).unwrap_or_else(|| "agent".into()),
                        reason: e.message().replace('\n', " "),
                    }
                })?
            }
            Some(_) => return Err(ConfigError { path: path.map(Path::to_path_buf), field: "agent".into(), reason: "must be a table".into() }),
        };
        agent.validate().map_err(with_path)?;
        let sim = if table.is_empty() { Config::default() } else { Config::from_toml(&toml::to_string(&table).expect("a TOML table serialises"), path)? };
        Ok(TrainConfig { sim, agent })
    }

    /// Reads and checks a training config file.
    pub fn from_file(path: &Path) -> Result<TrainConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError { path: Some(path.to_path_buf()), field: "file".into(), reason: e.to_string() })?;
        Self::from_toml(&text, Some(path))
    }

    /// Both parts as one TOML document (the simulator's tables, then `[agent]`).
    pub fn to_toml(&self) -> String {
        let agent = toml::to_string(&self.agent).expect("an agent config always serialises");
        format!("{}\n[agent]\n{agent}", self.sim.to_toml())
    }

    /// Checks both parts.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.sim.validate()?;
        self.agent.validate()
    }
}

/// Where a training run's files live, relative to its output directory.
pub mod files {
    /// Trained weights (PyTorch tensor names and layouts).
    pub const MODEL: &str = "model.safetensors";
    /// The resolved config.
    pub const CONFIG: &str = "config.toml";
    /// Per-episode metrics.
    pub const METRICS: &str = "metrics.csv";
    /// The resumable checkpoint.
    pub const CHECKPOINT: &str = "checkpoint.bin";
    /// The reward curve (SVG).
    pub const CURVE_SVG: &str = "reward_curve.svg";
    /// The reward curve (PNG).
    pub const CURVE_PNG: &str = "reward_curve.png";
}

/// `dir/name`.
pub fn file_in(dir: &Path, name: &str) -> PathBuf {
    dir.join(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_with_agent_table() {
        let mut c = TrainConfig::default();
        c.agent.batch_size = 7;
        c.sim.time.steps_per_episode = 4;
        let back = TrainConfig::from_toml(&c.to_toml(), None).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn plain_sim_file_and_empty_file_parse() {
        let c = TrainConfig::from_toml("[time]\nsteps_per_episode = 3\n", None).unwrap();
        assert_eq!(c.sim.time.steps_per_episode, 3);
        assert_eq!(c.agent, AgentConfig::default());
        assert_eq!(TrainConfig::from_toml("", None).unwrap(), TrainConfig::default());
    }

    #[test]
    fn unknown_agent_key_is_named() {
        let e = TrainConfig::from_toml("[agent]\nbatch_sise = 3\n", Some(Path::new("t.toml"))).unwrap_err();
        let s = e.to_string();
        assert!(s.starts_with("t.toml: agent.batch_sise:") && s.contains("unknown field"), "{s}");
        let e = TrainConfig::from_toml("[agent]\ngamma = 1.5\n", None).unwrap_err();
        assert_eq!(e.field, "agent.gamma");
        let e = TrainConfig::from_toml("[drone]\nmax_sped = 1\n", None).unwrap_err();
        assert_eq!(e.field, "drone.max_sped");
    }

    #[test]
    fn epsilon_decays_linearly() {
        let a = AgentConfig { epsilon_start: 1.0, epsilon_end: 0.1, epsilon_decay_episodes: 10, ..Default::default() };
        assert_eq!(a.epsilon(0), 1.0);
        assert!((a.epsilon(5) - 0.55).abs() < 1e-12);
        assert!((a.epsilon(10) - 0.1).abs() < 1e-12);
        assert!((a.epsilon(1000) - 0.1).abs() < 1e-12);
    }
}
