//! Learning from few ratings: a fitted reward model as a run's reward source, and the
//! assisted loop that asks raters only where the model is unsure.
//!
//! - [`load_model`] / [`save_model`]: a reward model file (`cinedrone reward fit --out RM`),
//!   JSON, written atomically, checked on load.
//! - [`ModelReward`]: `train --reward model:RM`, the model's mean as every step's reward.
//! - [`Assisted`]: `[assist]`. Every step the model predicts a reward and its doubt (the
//!   spread of its ensemble). A step is sent to the raters (a [`Labeller`]: the synthetic
//!   panel here, people in `cinedrone rate --assist`) while the budget lasts when either the
//!   model has fewer than `warmup` ratings, or its doubt is among the highest the run has
//!   seen lately, or a small random share picks it (so the model also sees steps it is sure
//!   of, and stays honest). A rated step takes the raters' reward, any other the model's. The
//!   model is refitted whenever the ratings have grown by `refit_growth` since the last fit.
//!   A crash is never asked: SPEC fixes its rating at 0 stars (−1).
//!
//! The doubt threshold spends the budget evenly: after each episode it is set to the
//! quantile of the last [`RECENT`] steps' doubts that, at the rate left (`budget − asked`
//! over the steps left), asks the right number of steps.
//!
//! **Invariant:** every choice the loop makes is a pure function of the run's seed, the
//! episode and step, and what the raters said before; so a run is reproducible from its
//! seed and config, whatever the raters' speed.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use cinedrone_reward::model::{self, FitData, ModelConfig, Prediction, RatedStep, RewardModel, StepInput};
use cinedrone_reward::{FrameMetrics, RewardConfig};
use cinedrone_sim::StepOutcome;
use cinedrone_sim::eval::mix_seed;
use serde::{Deserialize, Serialize};

use crate::config::RewardSourceKind;
use crate::error::AgentError;
use crate::log::EpisodeLog;
use crate::reward_source::{Rated, RewardSource};

/// Steps whose doubt sets the threshold.
pub const RECENT: usize = 250;

/// Which steps the assisted loop asks about.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Query {
    /// The steps the model doubts most (plus `random_share` at random).
    #[default]
    Uncertain,
    /// Steps at random, at the same rate: the baseline that shows what the doubt is worth.
    Random,
}

/// `[assist]`: ask only where the model is unsure.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssistConfig {
    /// Most steps the raters are asked to rate in the whole run (default 0: the loop is off;
    /// `--assist --budget N`).
    pub budget: usize,
    /// Which steps to ask (default "uncertain"; "random" is the baseline).
    pub query: Query,
    /// Share of the asked steps drawn at random even when `query = "uncertain"` (default
    /// 0.2; within [0, 1]).
    pub random_share: f64,
    /// Ratings asked before the first fit: every step is asked until then (default 20, at
    /// least 2).
    pub warmup: usize,
    /// Refit when the ratings have grown by this share since the last fit (default 0.25;
    /// within (0, 10]); at least 5 new ratings.
    pub refit_growth: f64,
    /// Seed of the model's fits and the random queries (default 0).
    pub seed: u64,
    /// After each fit, give every transition in the replay that the model rewarded the new
    /// model's reward (default true), as Christiano et al. recompute r̂; off, a transition
    /// keeps the reward of the model of its day.
    pub relabel: bool,
    /// How the model is fitted (`[assist.model]`).
    pub model: ModelConfig,
}

impl Default for AssistConfig {
    fn default() -> Self {
        AssistConfig { budget: 0, query: Query::Uncertain, random_share: 0.2, warmup: 20, refit_growth: 0.25, seed: 0, relabel: true, model: ModelConfig::default() }
    }
}

impl AssistConfig {
    /// Whether the loop is on.
    pub fn is_on(&self) -> bool {
        self.budget > 0
    }

    /// Checks every value; with the loop on, the reward must come from raters or people.
    pub fn validate(&self, source: RewardSourceKind) -> Result<(), cinedrone_sim::ConfigError> {
        if self.is_on() && !matches!(source, RewardSourceKind::Raters | RewardSourceKind::Human) {
            return Err(cinedrone_sim::ConfigError { path: None, field: "assist.budget".into(), reason: format!("asks raters, so the reward must come from raters or people (reward_source \"raters\" or \"human\"), not \"{}\"", source.name()) });
        }
        self.validate_values()
    }

    /// Checks every value but not the reward source (a file's `[assist]` may be meant for
    /// `--reward raters` or `cinedrone rate`, which set the source after it is read).
    pub fn validate_values(&self) -> Result<(), cinedrone_sim::ConfigError> {
        let err = |field: &str, reason: String| Err(cinedrone_sim::ConfigError { path: None, field: format!("assist.{field}"), reason });
        if !self.is_on() {
            return Ok(());
        }
        if self.budget > 10_000_000 {
            return err("budget", format!("must be at most 10000000 ratings, got {}", self.budget));
        }
        if !(0.0..=1.0).contains(&self.random_share) {
            return err("random_share", format!("must be within [0, 1], got {}", self.random_share));
        }
        if self.warmup < 2 {
            return err("warmup", format!("must be at least 2 ratings (the first fit needs them), got {}", self.warmup));
        }
        if !(self.refit_growth > 0.0 && self.refit_growth <= 10.0) {
            return err("refit_growth", format!("must be within (0, 10], got {}", self.refit_growth));
        }
        self.model.validate().map_err(|e| cinedrone_sim::ConfigError { path: None, field: format!("assist.model.{}", e.field), reason: e.reason })
    }
}

/// Reads and checks a reward model file.
pub fn load_model(path: &Path) -> Result<RewardModel, AgentError> {
    let bad = |reason: String| AgentError::Weights { path: path.to_path_buf(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io(path, e))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    let m: RewardModel = serde_path_to_error::deserialize(&mut de).map_err(|e| bad(format!("not a reward model file: {}: {}", e.path(), e.inner())))?;
    m.validate().map_err(|e| bad(format!("{}: {}", e.field, e.reason)))?;
    Ok(m)
}

/// Writes a reward model file atomically.
pub fn save_model(m: &RewardModel, path: &Path) -> Result<(), AgentError> {
    let text = serde_json::to_string(m).expect("a reward model serialises");
    crate::weights::atomic_write(path, text.as_bytes())
}

/// The frame metrics of a step, for [`StepInput`].
pub fn step_metrics(out: &StepOutcome) -> Vec<FrameMetrics> {
    out.info.frames.iter().map(|f| f.metrics).collect()
}

/// What a rater sees of step `out`, with `metrics` its [`step_metrics`].
pub fn step_input<'a>(out: &StepOutcome, metrics: &'a [FrameMetrics]) -> StepInput<'a> {
    StepInput { frames: metrics, shot: out.info.shot.index(), prev_shot: out.info.prev_shot.index(), count: out.info.count, switch_180: out.info.switch_180 }
}

/// `train --reward model:RM`: every step's reward is the model's mean.
pub struct ModelReward {
    model: RewardModel,
    path: PathBuf,
}

impl ModelReward {
    /// The source of the model in `path`.
    pub fn open(path: &Path) -> Result<ModelReward, AgentError> {
        Ok(ModelReward { model: load_model(path)?, path: path.to_path_buf() })
    }
}

impl RewardSource for ModelReward {
    fn name(&self) -> String {
        let name = self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("reward model {name} ({} ratings, {} preferences)", self.model.fitted_ratings, self.model.fitted_preferences)
    }
    fn reward(&mut self, _episode: u64, out: &StepOutcome) -> Result<Rated, AgentError> {
        let m = step_metrics(out);
        Ok(Rated::Reward(self.model.predict(&step_input(out, &m)).mean))
    }
}

/// What the loop tells whoever rates about a step: why it is asked (or not), what the model
/// thought, how much of the budget is spent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ask {
    /// Why the step is asked or not.
    pub why: Why,
    /// The model's prediction, if it has one.
    pub predicted: Option<f64>,
    /// Its doubt.
    pub spread: Option<f64>,
    /// Steps asked so far, this one included when it is asked.
    pub asked: usize,
    /// The budget.
    pub budget: usize,
}

/// Whoever rates the steps the assisted loop asks about.
pub trait Labeller {
    /// A short name ("raters (synthetic, 3)", "human ratings").
    fn name(&self) -> String;
    /// Episode `episode` (from 0) starts from `seed`.
    fn episode_start(&mut self, _episode: u64, _seed: u64) -> Result<(), AgentError> {
        Ok(())
    }
    /// The reward raters give step `out` of `episode`, asked for the reason in `ask`, or
    /// `None` if nobody did (a person walked away: the model rewards it instead).
    fn label(&mut self, episode: u64, out: &StepOutcome, ask: &Ask) -> Result<Option<f64>, AgentError>;
    /// Step `out` was not asked: the model (or, for a crash, the rule) gave it `reward`.
    fn not_asked(&mut self, _episode: u64, _out: &StepOutcome, _ask: &Ask, _reward: f64) -> Result<(), AgentError> {
        Ok(())
    }
    /// The episode has been learnt from and logged.
    fn episode_end(&mut self, _log: &EpisodeLog) -> Result<(), AgentError> {
        Ok(())
    }
}

impl Labeller for crate::reward_source::SyntheticRaters {
    fn name(&self) -> String {
        RewardSource::name(self)
    }
    fn label(&mut self, episode: u64, out: &StepOutcome, _ask: &Ask) -> Result<Option<f64>, AgentError> {
        match RewardSource::reward(self, episode, out)? {
            Rated::Reward(r) => Ok(Some(r)),
            Rated::Skip => Ok(None),
        }
    }
}

/// Why a step was or was not asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Why {
    /// Fewer than `warmup` ratings: no model yet.
    Warmup,
    /// The model's doubt was above the threshold.
    Doubt,
    /// Picked at random.
    Random,
    /// A crash: −1 by rule.
    Crash,
    /// The model rewarded it.
    Model,
}

/// What the loop did at one step, for the record.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// Episode (from 0).
    pub episode: u64,
    /// Step (from 1).
    pub step: u32,
    /// Why the step was asked or not.
    pub why: Why,
    /// The model's prediction, if it had one.
    pub predicted: Option<f64>,
    /// Its doubt.
    pub spread: Option<f64>,
    /// The raters' reward, if they were asked and answered.
    pub rated: Option<f64>,
    /// The reward the transition was stored with (`None`: not stored, nobody answered and
    /// there was no model yet).
    pub reward: Option<f64>,
}

/// The assisted loop as a reward source.
pub struct Assisted {
    cfg: AssistConfig,
    reward_cfg: RewardConfig,
    labeller: Box<dyn Labeller>,
    /// Steps a run has in all, to spend the budget evenly.
    total_steps: u64,
    steps_seen: u64,
    data: FitData,
    fitted_at: usize,
    model: Option<RewardModel>,
    recent: VecDeque<model::Features>,
    threshold: f64,
    /// Every decision, in order.
    pub decisions: Vec<Decision>,
    /// (episode, ratings) at each fit.
    pub fits: Vec<(u64, usize)>,
    /// Every reward given, in order: the raters' (or a crash's), fixed, or the model's, from
    /// these features.
    given: Vec<Given>,
    /// Whether a fit since the last [`RewardSource::relabeled`] changed the model's rewards.
    refitted: bool,
    /// Where the run's record goes (`DIR/reward_model.json`, `DIR/assist.csv`), if anywhere.
    out: Option<PathBuf>,
    episodes: u64,
    /// Episodes between the learner's checkpoints: the loop's state is saved at the same
    /// episodes, so a resumed run resumes both.
    checkpoint_every: u64,
}

/// The loop's whole state after some episodes (`DIR/assist-state-N.json`).
#[derive(Serialize, Deserialize)]
struct State {
    version: u32,
    episodes_done: u64,
    steps_seen: u64,
    ratings: Vec<(model::Features, f64, u64)>,
    fitted_at: usize,
    model: Option<RewardModel>,
    recent: Vec<model::Features>,
    /// `None`: ask nobody by doubt (an infinite threshold, which JSON cannot hold).
    threshold: Option<f64>,
    decisions: Vec<Decision>,
    fits: Vec<(u64, usize)>,
    given: Vec<Given>,
    refitted: bool,
}

const STATE_VERSION: u32 = 1;

/// The state file after `n` episodes.
pub fn state_file(dir: &Path, n: u64) -> PathBuf {
    dir.join(format!("assist-state-{n}.json"))
}

/// What an assisted run's `assist.csv` says it did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AskCounts {
    /// Steps in the record.
    pub steps: usize,
    /// Steps the raters were asked about (warmup, doubt, random).
    pub asked: usize,
    /// Steps the model rewarded.
    pub model: usize,
}

/// Reads the counts of the run in `dir` from its `assist.csv`.
pub fn read_counts(dir: &Path) -> Result<AskCounts, AgentError> {
    let path = dir.join(files::DECISIONS);
    let text = std::fs::read_to_string(&path).map_err(|e| AgentError::io(&path, e))?;
    let mut c = AskCounts::default();
    for why in text.lines().skip(1).filter_map(|l| l.split(',').nth(2)) {
        c.steps += 1;
        match why {
            "warmup" | "doubt" | "random" => c.asked += 1,
            "model" => c.model += 1,
            _ => {}
        }
    }
    Ok(c)
}

/// A reward the loop gave, as it can be recomputed.
#[derive(Clone, Debug, Serialize, Deserialize)]
enum Given {
    Fixed(f32),
    Model(model::Features),
}

/// The files of an assisted run, in its directory.
pub mod files {
    /// The last fitted reward model (`train --reward model:DIR/reward_model.json` reuses it).
    pub const MODEL: &str = "reward_model.json";
    /// One row per step: why it was asked or not, the model's prediction and doubt, the
    /// raters' reward, the reward stored.
    pub const DECISIONS: &str = "assist.csv";
}

impl Assisted {
    /// A loop asking `labeller`, for a run of `episodes` episodes of `steps_per_episode`
    /// steps, judging features against `reward`.
    pub fn new(cfg: &AssistConfig, reward: &RewardConfig, labeller: Box<dyn Labeller>, episodes: u64, steps_per_episode: u32) -> Assisted {
        Assisted {
            cfg: cfg.clone(),
            reward_cfg: reward.clone(),
            labeller,
            total_steps: episodes * steps_per_episode as u64,
            steps_seen: 0,
            data: FitData::default(),
            fitted_at: 0,
            model: None,
            recent: VecDeque::new(),
            threshold: 0.0,
            decisions: vec![],
            fits: vec![],
            given: vec![],
            refitted: false,
            out: None,
            episodes,
            checkpoint_every: u64::MAX,
        }
    }

    /// Also write the model and the decisions into `dir` after every fit and at the end,
    /// and the loop's state every `checkpoint_every` episodes (the learner's checkpoints).
    pub fn recording_into(mut self, dir: &Path, checkpoint_every: u64) -> Assisted {
        self.out = Some(dir.to_path_buf());
        self.checkpoint_every = checkpoint_every.max(1);
        self
    }

    /// Continues from the state saved after `episodes_done` episodes in the recording
    /// directory (a resumed run; nothing to load at 0).
    pub fn resume(mut self, episodes_done: u64) -> Result<Assisted, AgentError> {
        let Some(dir) = self.out.clone() else { return Ok(self) };
        if episodes_done == 0 {
            return Ok(self);
        }
        let path = state_file(&dir, episodes_done);
        let bad = |reason: String| AgentError::Checkpoint { path: path.clone(), reason };
        let text = std::fs::read_to_string(&path).map_err(|e| bad(format!("the assisted loop's state at the checkpoint (episode {episodes_done}) cannot be read: {e}")))?;
        let st: State = serde_json::from_str(&text).map_err(|e| bad(format!("not an assisted loop's state: {e}")))?;
        if st.version != STATE_VERSION || st.episodes_done != episodes_done {
            return Err(bad(format!("holds version {} after {} episodes; the checkpoint is at {episodes_done}", st.version, st.episodes_done)));
        }
        if let Some(m) = &st.model {
            m.validate().map_err(|e| bad(format!("model: {}: {}", e.field, e.reason)))?;
        }
        self.steps_seen = st.steps_seen;
        self.data = FitData { ratings: st.ratings.into_iter().map(|(x, reward, group)| RatedStep { x, reward, group }).collect(), preferences: vec![] };
        self.fitted_at = st.fitted_at;
        self.model = st.model;
        self.recent = st.recent.into();
        self.threshold = st.threshold.unwrap_or(f64::INFINITY);
        self.decisions = st.decisions;
        self.fits = st.fits;
        self.given = st.given;
        self.refitted = st.refitted;
        Ok(self)
    }

    fn save_state(&self, done: u64) -> Result<(), AgentError> {
        let Some(dir) = &self.out else { return Ok(()) };
        let st = State {
            version: STATE_VERSION,
            episodes_done: done,
            steps_seen: self.steps_seen,
            ratings: self.data.ratings.iter().map(|r| (r.x, r.reward, r.group)).collect(),
            fitted_at: self.fitted_at,
            model: self.model.clone(),
            recent: self.recent.iter().copied().collect(),
            threshold: (self.threshold != f64::INFINITY).then_some(self.threshold.max(-1e300)),
            decisions: self.decisions.clone(),
            fits: self.fits.clone(),
            given: self.given.clone(),
            refitted: self.refitted,
        };
        crate::weights::atomic_write(&state_file(dir, done), serde_json::to_string(&st).expect("the state serialises").as_bytes())?;
        // Keep this state and the one before (the checkpoint on disk may still be that one
        // if the run dies before it writes the next).
        let prev = done.saturating_sub(self.checkpoint_every);
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(n) = name.strip_prefix("assist-state-").and_then(|n| n.strip_suffix(".json")).and_then(|n| n.parse::<u64>().ok())
                    && n != done
                    && n != prev
                {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        Ok(())
    }

    /// The decisions as CSV.
    pub fn decisions_csv(&self) -> String {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        let mut s = String::from("episode,step,why,predicted,spread,rated,reward\n");
        for d in &self.decisions {
            let why = serde_json::to_value(d.why).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
            s.push_str(&format!("{},{},{why},{},{},{},{}\n", d.episode, d.step, opt(d.predicted), opt(d.spread), opt(d.rated), opt(d.reward)));
        }
        s
    }

    fn write_record(&self) -> Result<(), AgentError> {
        let Some(dir) = &self.out else { return Ok(()) };
        if let Some(m) = &self.model {
            save_model(m, &dir.join(files::MODEL))?;
        }
        crate::weights::atomic_write(&dir.join(files::DECISIONS), self.decisions_csv().as_bytes())
    }

    /// Steps the raters were asked about.
    pub fn asked(&self) -> usize {
        self.decisions.iter().filter(|d| matches!(d.why, Why::Warmup | Why::Doubt | Why::Random)).count()
    }

    /// The current model, if one was fitted.
    pub fn model(&self) -> Option<&RewardModel> {
        self.model.as_ref()
    }

    /// The ratings gathered so far.
    pub fn data(&self) -> &FitData {
        &self.data
    }

    /// A uniform draw in [0, 1) for (episode, step, salt): stateless, so resuming or
    /// re-flying never changes a choice.
    fn uniform(&self, episode: u64, step: u32, salt: u64) -> f64 {
        (mix_seed(self.cfg.seed ^ mix_seed(episode << 20 ^ step as u64 ^ salt << 56)) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The rate at which steps must be asked to spend what is left of the budget.
    fn rate_left(&self) -> f64 {
        let left = self.total_steps.saturating_sub(self.steps_seen).max(1) as f64;
        (self.cfg.budget.saturating_sub(self.asked()) as f64 / left).min(1.0)
    }

    /// Resets the doubt threshold from the recent steps, at the rate left.
    fn set_threshold(&mut self) {
        let Some(m) = &self.model else { return };
        // Random picks come first at r·s; the doubt threshold takes the share q of the rest
        // that makes the total r: r·s + (1 − r·s)·q = r. At r = 1 every step is asked.
        let (r, share) = (self.rate_left(), self.cfg.random_share);
        let doubt_rate = match self.cfg.query {
            Query::Uncertain if r * share < 1.0 => r * (1.0 - share) / (1.0 - r * share),
            Query::Uncertain => 1.0,
            Query::Random => 0.0,
        };
        if doubt_rate <= 0.0 || self.recent.is_empty() {
            self.threshold = f64::INFINITY;
            return;
        }
        if doubt_rate >= 1.0 {
            self.threshold = f64::NEG_INFINITY;
            return;
        }
        let mut spreads: Vec<f64> = self.recent.iter().map(|x| m.predict_features(x).spread).collect();
        spreads.sort_by(f64::total_cmp);
        let k = ((1.0 - doubt_rate) * spreads.len() as f64).floor() as usize;
        self.threshold = spreads[k.min(spreads.len() - 1)];
    }

    fn refit(&mut self, episode: u64) -> Result<(), AgentError> {
        let m = model::fit(&self.data, &self.reward_cfg, &self.cfg.model, self.cfg.seed ^ self.data.ratings.len() as u64).map_err(|e| AgentError::Interrupted { reason: format!("the reward model could not be fitted: {}: {}", e.field, e.reason) })?;
        self.model = Some(m);
        self.fitted_at = self.data.ratings.len();
        self.fits.push((episode, self.fitted_at));
        self.refitted = true;
        Ok(())
    }
}

impl RewardSource for Assisted {
    fn episode_start(&mut self, episode: u64, seed: u64) -> Result<(), AgentError> {
        self.labeller.episode_start(episode, seed)
    }

    fn name(&self) -> String {
        format!("{} assisted by a reward model ({} budget {})", self.labeller.name(), if self.cfg.query == Query::Uncertain { "uncertain" } else { "random" }, self.cfg.budget)
    }

    fn reward(&mut self, episode: u64, out: &StepOutcome) -> Result<Rated, AgentError> {
        let metrics = step_metrics(out);
        let input = step_input(out, &metrics);
        self.steps_seen += 1;
        let step = out.info.step;
        if input.collided() {
            let d = Decision { episode, step, why: Why::Crash, predicted: None, spread: None, rated: None, reward: Some(-1.0) };
            self.decisions.push(d);
            self.given.push(Given::Fixed(-1.0));
            let ask = Ask { why: Why::Crash, predicted: None, spread: None, asked: self.asked(), budget: self.cfg.budget };
            self.labeller.not_asked(episode, out, &ask, -1.0)?;
            return Ok(Rated::Reward(-1.0));
        }
        let x = model::features(&self.reward_cfg, &input);
        let prediction: Option<Prediction> = self.model.as_ref().map(|m| m.predict_features(&x));
        let has_budget = self.asked() < self.cfg.budget;
        let why = match prediction {
            _ if !has_budget => Why::Model,
            None => Why::Warmup,
            Some(_) if self.data.ratings.len() < self.cfg.warmup => Why::Warmup,
            Some(p) => {
                let rate = self.rate_left();
                let random_rate = match self.cfg.query {
                    Query::Uncertain => rate * self.cfg.random_share,
                    Query::Random => rate,
                };
                if self.uniform(episode, step, 1) < random_rate {
                    Why::Random
                } else if self.cfg.query == Query::Uncertain && p.spread >= self.threshold {
                    Why::Doubt
                } else {
                    Why::Model
                }
            }
        };
        self.recent.push_back(x);
        if self.recent.len() > RECENT {
            self.recent.pop_front();
        }
        let asked_now = self.asked() + (why != Why::Model) as usize;
        let ask = Ask { why, predicted: prediction.map(|p| p.mean), spread: prediction.map(|p| p.spread), asked: asked_now, budget: self.cfg.budget };
        let rated = if why == Why::Model { None } else { self.labeller.label(episode, out, &ask)? };
        if let Some(r) = rated {
            self.data.ratings.push(RatedStep { x, reward: r.clamp(model::REWARD_RANGE.0, model::REWARD_RANGE.1), group: episode });
        }
        // Nobody answered and there is no model yet: the transition is not stored.
        let reward = match (rated, prediction) {
            (Some(r), _) => r,
            (None, Some(p)) => p.mean,
            (None, None) => {
                self.decisions.push(Decision { episode, step, why, predicted: None, spread: None, rated: None, reward: None });
                return Ok(Rated::Skip);
            }
        };
        self.decisions.push(Decision { episode, step, why, predicted: prediction.map(|p| p.mean), spread: prediction.map(|p| p.spread), rated, reward: Some(reward) });
        self.given.push(if rated.is_some() { Given::Fixed(reward as f32) } else { Given::Model(x) });
        if rated.is_none() {
            self.labeller.not_asked(episode, out, &ask, reward)?;
        }
        Ok(Rated::Reward(reward))
    }

    fn relabeled(&mut self) -> Option<Vec<f32>> {
        if !(self.cfg.relabel && std::mem::take(&mut self.refitted)) {
            return None;
        }
        let m = self.model.as_ref()?;
        Some(
            self.given
                .iter()
                .map(|g| match g {
                    Given::Fixed(r) => *r,
                    Given::Model(x) => m.predict_features(x).mean as f32,
                })
                .collect(),
        )
    }

    fn episode_end(&mut self, log: &EpisodeLog) -> Result<(), AgentError> {
        let n = self.data.ratings.len();
        // The first fit once the warmup's ratings are in; then whenever they have grown by
        // `refit_growth` (and at least 5).
        let grown = if self.fitted_at == 0 { n >= self.cfg.warmup.min(self.cfg.budget).max(2) } else { n >= self.fitted_at + 5.max((self.fitted_at as f64 * self.cfg.refit_growth).ceil() as usize) };
        let last = self.asked() >= self.cfg.budget && n > self.fitted_at && n >= 2;
        if grown || last {
            self.refit(log.episode)?;
        }
        self.set_threshold();
        if grown || last || log.episode + 1 >= self.episodes {
            self.write_record()?;
        }
        let done = log.episode + 1;
        if self.out.is_some() && (done.is_multiple_of(self.checkpoint_every) || done >= self.episodes) {
            self.save_state(done)?;
        }
        self.labeller.episode_end(log)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_needs_raters_or_people() {
        let cfg = AssistConfig { budget: 10, ..Default::default() };
        assert!(cfg.validate(RewardSourceKind::Raters).is_ok());
        let e = cfg.validate(RewardSourceKind::Handcrafted).unwrap_err();
        assert_eq!(e.field, "assist.budget");
        let e = AssistConfig { budget: 10, warmup: 1, ..Default::default() }.validate(RewardSourceKind::Human).unwrap_err();
        assert_eq!(e.field, "assist.warmup");
        assert!(AssistConfig::default().validate(RewardSourceKind::Handcrafted).is_ok(), "off, it checks nothing");
    }
}
