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

use cinedrone_reward::raters::Panel;
use cinedrone_sim::{Config, ConfigError};
use cinedrone_world::Range;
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
    /// Also feed the network how the drone and the actor move (the observation's `motion`:
    /// the drone's offset and velocity and the actor's velocity in the crop's frame, and how
    /// far the camera still has to swing), in the count lane after the count (default false:
    /// the paper's state).
    pub motion_state: bool,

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

    // --- reward -----------------------------------------------------------------------
    /// Where the step reward comes from (default "handcrafted"): "handcrafted" (the paper's
    /// Eq. 1–5), "raters" (the synthetic rater panel of `[raters]`, `train --reward raters`)
    /// or "human" (live star ratings, set by `cinedrone rate`). Algorithm 1 and every other
    /// value here are the same whichever it is. "model" is a fitted reward model
    /// (`reward_model`, `train --reward model:RM`).
    pub reward_source: RewardSourceKind,
    /// The reward model file of `reward_source = "model"` (`cinedrone reward fit --out RM`);
    /// absent otherwise (default absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward_model: Option<String>,

    // --- bookkeeping ------------------------------------------------------------------
    /// A resumable checkpoint is written after every this many episodes (default 25).
    pub checkpoint_every_episodes: u64,
    /// Episodes per point of the reward curve (default 30, as the paper's Fig. 6).
    pub curve_episodes_per_point: u64,

    // --- arithmetic -------------------------------------------------------------------
    /// Flush denormal floats to zero on the training thread (default true). Adam's moments
    /// of rarely-active weights decay into the denormal range, where the CPU is ~100× slower;
    /// flushing them halved a 300-episode run and left the model byte-identical in every run
    /// measured. Off gives strict IEEE arithmetic.
    pub flush_denormals: bool,
    /// Which code computes the minibatch updates (default "fused"): "fused", the update
    /// written out by hand for this network (`cinedrone_agent::fused`, 3–4× faster than
    /// burn's on this network), or "burn", burn's autodiff and Adam, which the models of
    /// before the fused learner were trained with and which it reproduces bit for bit. The
    /// two do the same arithmetic in a different order of sums, so their runs agree to
    /// float rounding at first and then drift apart like runs of two seeds.
    pub learner: LearnerKind,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            map_hidden: vec![256, 128],
            shot_hidden: vec![16],
            count_hidden: vec![8],
            joint_hidden: vec![128, 64],
            motion_state: false,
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
            reward_source: RewardSourceKind::Handcrafted,
            reward_model: None,
            checkpoint_every_episodes: 25,
            curve_episodes_per_point: 30,
            flush_denormals: true,
            learner: LearnerKind::Fused,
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
        match (self.reward_source, &self.reward_model) {
            (RewardSourceKind::Model, None) => return err("reward_model", "reward_source = \"model\" needs the model's file (reward_model = \"RM\", or --reward model:RM)".into()),
            (RewardSourceKind::Model, Some(p)) if p.trim().is_empty() => return err("reward_model", "must name a file".into()),
            (k, Some(_)) if k != RewardSourceKind::Model => return err("reward_model", format!("is only read with reward_source = \"model\", not \"{}\"", k.name())),
            _ => {}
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

/// Which code computes a run's minibatch updates (`[agent] learner`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LearnerKind {
    /// The hand-written update of `cinedrone_agent::fused`.
    #[default]
    Fused,
    /// burn's autodiff and Adam.
    Burn,
}

/// Where a training run's step rewards come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardSourceKind {
    /// The hand-crafted reward of the paper's Eq. 1–5.
    #[default]
    Handcrafted,
    /// The synthetic rater panel (`[raters]`).
    Raters,
    /// Live ratings from people (`cinedrone rate`).
    Human,
    /// A fitted reward model (`[agent] reward_model`).
    Model,
}

impl RewardSourceKind {
    /// The name used in config files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RewardSourceKind::Handcrafted => "handcrafted",
            RewardSourceKind::Raters => "raters",
            RewardSourceKind::Human => "human",
            RewardSourceKind::Model => "model",
        }
    }
    /// Parses a name.
    pub fn parse(s: &str) -> Result<RewardSourceKind, String> {
        match s {
            "handcrafted" => Ok(RewardSourceKind::Handcrafted),
            "raters" => Ok(RewardSourceKind::Raters),
            "human" => Ok(RewardSourceKind::Human),
            "model" => Ok(RewardSourceKind::Model),
            _ => Err(format!("unknown reward source '{s}' (handcrafted, raters, human, model)")),
        }
    }
}

/// The synthetic rater panel (`[raters]`): emulated people who rate every step 1–5 stars (0
/// for a crash) from its frame metrics; the model is `cinedrone_reward::raters`. Used when
/// `[agent] reward_source = "raters"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RatersConfig {
    /// Number of raters (default 3; 1–64). A step's reward is the mean of their mapped stars.
    pub count: usize,
    /// Each rater's bias in stars, added before rounding: one value per rater, or one value
    /// for all (default [0.0, 0.4, -0.4]; each within [-4, 4]).
    pub bias: Vec<f64>,
    /// Each rater's noise, the standard deviation of a Gaussian in stars: one value per rater,
    /// or one for all (default [0.5]; each within [0, 4]).
    pub noise: Vec<f64>,
    /// The formula the panel judges by (default "a"; "b" is the second panel of
    /// `cinedrone_reward::raters::quality_b`, with other preferences). Written only when not
    /// "a", so older runs' configs keep their bytes.
    #[serde(skip_serializing_if = "is_panel_a")]
    pub panel: Panel,
    /// Seed of the raters' noise (default 0); the draws of rater k at a step are seeded from
    /// it, k, the episode and the step, so they do not depend on anything else in the run.
    pub seed: u64,
}

impl Default for RatersConfig {
    fn default() -> Self {
        RatersConfig { count: 3, bias: vec![0.0, 0.4, -0.4], noise: vec![0.5], panel: Panel::A, seed: 0 }
    }
}

fn is_panel_a(p: &Panel) -> bool {
    *p == Panel::A
}

impl RatersConfig {
    /// Checks every value; errors name the field as `raters.FIELD`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| Err(ConfigError { path: None, field: format!("raters.{field}"), reason });
        if !(1..=64).contains(&self.count) {
            return err("count", format!("must be 1-64 raters, got {}", self.count));
        }
        for (field, list, max) in [("bias", &self.bias, 4.0), ("noise", &self.noise, 4.0)] {
            if list.len() != 1 && list.len() != self.count {
                return err(field, format!("needs one value per rater ({}) or one for all, got {}", self.count, list.len()));
            }
            let lo = if field == "noise" { 0.0 } else { -max };
            for &v in list {
                Range::closed(lo, max).unit("stars").check(v).or_else(|why| err(field, format!("every value {why}")))?;
            }
        }
        Ok(())
    }

    /// Rater `k`'s bias and noise.
    pub fn rater(&self, k: usize) -> cinedrone_reward::raters::Rater {
        let pick = |l: &Vec<f64>| if l.len() == 1 { l[0] } else { l[k] };
        cinedrone_reward::raters::Rater { panel: self.panel, bias: pick(&self.bias), noise: pick(&self.noise) }
    }
}

/// A training run's whole configuration: the simulator's and the agent's.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct TrainConfig {
    /// The simulator (world-independent tables).
    pub sim: Config,
    /// The agent and its training (`[agent]`).
    pub agent: AgentConfig,
    /// The synthetic rater panel (`[raters]`), used with `reward_source = "raters"`.
    pub raters: RatersConfig,
    /// The `[rate]` table as written: the live rating app's settings (`cinedrone rate`),
    /// which `cinedrone_web::rate::RateConfig` reads and checks; the agent does not look
    /// inside. A rating run writes it back resolved; empty otherwise.
    pub rate: toml::Table,
    /// Training across many worlds (`[mix]`); off by default.
    pub mix: crate::mix::MixConfig,
    /// Asking raters only where a reward model is unsure (`[assist]`); off by default.
    pub assist: crate::assist::AssistConfig,
}

/// Reads table `name` of `table` (removing it) into `T`, with errors that name the key.
fn take_table<T: serde::de::DeserializeOwned + Default>(table: &mut toml::Table, name: &str, path: Option<&Path>) -> Result<T, ConfigError> {
    match table.remove(name) {
        None => Ok(T::default()),
        Some(toml::Value::Table(t)) => table_into(t, name, path),
        Some(_) => Err(ConfigError { path: path.map(Path::to_path_buf), field: name.into(), reason: "must be a table".into() }),
    }
}

/// Reads the TOML table `[name]` into `T`; errors name the key as `name.KEY` (the path of a
/// nested key, `name.a.b[2]`, as `serde_path_to_error` tracks it).
pub fn table_into<T: serde::de::DeserializeOwned>(t: toml::Table, name: &str, path: Option<&Path>) -> Result<T, ConfigError> {
    {
        {
            serde_path_to_error::deserialize(toml::Value::Table(t)).map_err(|e| {
                let key = e.path().to_string();
                let inner = e.into_inner();
                let reason = inner.message().replace('\n', " ");
                // A missing or unknown field's error is raised by its table: name the field.
                let named = ["missing field `", "unknown field `"].iter().find_map(|p| reason.strip_prefix(p).and_then(|r| r.split('`').next()).map(str::to_string));
                let field = match (key.as_str(), named) {
                    (".", Some(n)) => format!("{name}.{n}"),
                    (".", None) => name.to_string(),
                    (k, Some(n)) if !k.ends_with(&n) => format!("{name}.{k}.{n}"),
                    (k, _) => format!("{name}.{k}"),
                };
                ConfigError { path: path.map(Path::to_path_buf), field, reason }
            })
        }
    }
}

impl TrainConfig {
    /// Parses a TOML document with an optional `[agent]` table beside the simulator's tables.
    pub fn from_toml(text: &str, path: Option<&Path>) -> Result<TrainConfig, ConfigError> {
        let with_path = |mut e: ConfigError| {
            e.path = path.map(Path::to_path_buf);
            e
        };
        let mut table: toml::Table = cinedrone_world::file::from_toml(text).map_err(|(field, reason)| ConfigError { path: path.map(Path::to_path_buf), field, reason })?;
        let agent: AgentConfig = take_table(&mut table, "agent", path)?;
        let raters: RatersConfig = take_table(&mut table, "raters", path)?;
        let rate: toml::Table = take_table(&mut table, "rate", path)?;
        let mix: crate::mix::MixConfig = take_table(&mut table, "mix", path)?;
        let assist: crate::assist::AssistConfig = take_table(&mut table, "assist", path)?;
        agent.validate().map_err(with_path)?;
        assist.validate_values().map_err(with_path)?;
        raters.validate().map_err(with_path)?;
        mix.validate().map_err(with_path)?;
        let sim = if table.is_empty() { Config::default() } else { Config::from_toml(&toml::to_string(&table).expect("a TOML table serialises"), path)? };
        Ok(TrainConfig { sim, agent, raters, rate, mix, assist })
    }

    /// Reads and checks a training config file.
    pub fn from_file(path: &Path) -> Result<TrainConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError { path: Some(path.to_path_buf()), field: "file".into(), reason: e.to_string() })?;
        Self::from_toml(&text, Some(path))
    }

    /// Every part as one TOML document (the simulator's tables, then `[agent]`, `[raters]`,
    /// and `[rate]` and `[mix]` when they are used).
    pub fn to_toml(&self) -> String {
        let agent = toml::to_string(&self.agent).expect("an agent config always serialises");
        let raters = toml::to_string(&self.raters).expect("a raters config always serialises");
        let mut text = format!("{}\n[agent]\n{agent}\n[raters]\n{raters}", self.sim.to_toml());
        if !self.rate.is_empty() {
            text.push_str(&format!("\n[rate]\n{}", toml::to_string(&self.rate).expect("a TOML table serialises")));
        }
        if self.mix.is_on() {
            text.push_str(&format!("\n[mix]\n{}", toml::to_string(&self.mix).expect("a mix config always serialises")));
        }
        if self.assist.is_on() {
            text.push_str(&format!("\n{}", toml::to_string(&AssistTable { assist: &self.assist }).expect("an assist config always serialises")));
        }
        text
    }

    /// Checks every part.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.sim.validate()?;
        self.agent.validate()?;
        self.raters.validate()?;
        self.assist.validate(self.agent.reward_source)?;
        self.mix.validate()
    }
}

/// `[assist]` with its nested `[assist.model]`, for `to_toml`.
#[derive(Serialize)]
struct AssistTable<'a> {
    assist: &'a crate::assist::AssistConfig,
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
    /// The run directory's lock: a run holds an OS advisory lock on it (`flock`/`LockFileEx`)
    /// while it runs, so a second run into the same directory is refused, not interleaved.
    pub const LOCK: &str = ".lock";
    /// The files a run writes atomically, whose `.NAME.PID.tmp` scratch files a run killed
    /// mid-write leaves behind (the next run removes them).
    pub const WRITTEN: [&str; 8] = [MODEL, CONFIG, METRICS, CHECKPOINT, CURVE_SVG, CURVE_PNG, crate::assist::files::MODEL, crate::assist::files::DECISIONS];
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
    fn raters_and_rate_tables_round_trip_and_validate() {
        let mut c = TrainConfig::default();
        c.agent.reward_source = RewardSourceKind::Raters;
        c.raters.count = 2;
        c.raters.bias = vec![0.5, -0.5];
        // The [rate] table is kept as written (the web crate reads it).
        c.rate.insert("timeout_s".into(), toml::Value::Float(12.0));
        let back = TrainConfig::from_toml(&c.to_toml(), None).unwrap();
        assert_eq!(back, c);
        assert!(TrainConfig::from_toml(&TrainConfig::default().to_toml(), None).unwrap().rate.is_empty());
        let e = TrainConfig::from_toml("[raters]\ncount = 2\nbias = [1.0, 2.0, 3.0]\n", Some(Path::new("r.toml"))).unwrap_err();
        assert_eq!(e.field, "raters.bias");
        assert!(e.to_string().starts_with("r.toml: raters.bias:"), "{e}");
        assert_eq!(TrainConfig::from_toml("[raters]\nnoise = [-1.0]\n", None).unwrap_err().field, "raters.noise");
        assert_eq!(TrainConfig::from_toml("rate = 1\n", None).unwrap_err().field, "rate");
        assert_eq!(TrainConfig::from_toml("[agent]\nreward_source = \"crowd\"\n", None).unwrap_err().field, "agent.reward_source");
    }

    #[test]
    fn the_mix_table_round_trips_and_is_checked() {
        let mut c = TrainConfig::default();
        assert!(!c.to_toml().contains("[mix]"), "a one-world run's config says nothing of a mix");
        c.mix.worlds = vec!["bigmap@0-899".into(), "neighborhood@3:roam".into()];
        c.mix.switch_every_episodes = 25;
        assert_eq!(TrainConfig::from_toml(&c.to_toml(), None).unwrap(), c);
        let e = TrainConfig::from_toml("[mix]\nworlds = [\"bigmap@1200\"]\n", Some(Path::new("m.toml"))).unwrap_err();
        assert!(e.to_string().starts_with("m.toml: mix.worlds[0]:") && e.reason.contains("held out"), "{e}");
        assert_eq!(TrainConfig::from_toml("[mix]\nswitch_every_episodes = 0\n", None).unwrap_err().field, "mix.switch_every_episodes");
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
