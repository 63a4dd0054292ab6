//! A learnt reward: a small ensemble of neural networks that predicts the reward people would
//! give a decision step (SPEC "Human reward": 1–5 stars → −0.5 … +1.0) from what a rater sees
//! of it, fitted to absolute star ratings and to pairwise preferences between episodes (a
//! ranking of a scene's clips), with the spread of its members as its own uncertainty.
//!
//! After Christiano et al. 2017 (a reward model fitted to people's judgements, an ensemble
//! whose disagreement picks what to ask) and rating-based RL (White et al. 2024: absolute
//! ratings). Preferences follow Bradley–Terry on the sum of step rewards: episode A is
//! preferred to B with probability σ((R_A − R_B)/τ).
//!
//! What the model sees ([`FEATURES`]): generic statistics of the step's frames (tilt,
//! presence ratio, occlusion; their means, spreads and shares within the reward's bounds),
//! the repetition count, whether it cut and by how much, the shot and the previous shot. The
//! features do not contain any rater panel's formula, so a model that fits a panel has
//! learnt it.
//!
//! A step with a collision is not the model's to judge: SPEC fixes its rating at 0 stars, so
//! [`RewardModel::predict`] gives −1 with no uncertainty and the fit leaves such steps out.
//!
//! **Invariant:** a fitted model's prediction is a pure function of the step's frame metrics,
//! its shot fields, the [`RewardConfig`] and the model's parameters; a fit is a pure function
//! of its data, [`ModelConfig`] and seed (its members train on threads, each from its own
//! seed, so the result does not depend on scheduling).

use serde::{Deserialize, Serialize};

use crate::{FrameMetrics, RewardConfig};

/// The version of the model layout this build reads and writes.
pub const MODEL_VERSION: u32 = 1;

/// Names of the model's inputs, in order.
pub const FEATURES: [&str; 26] = [
    "tilt_mean",
    "tilt_std",
    "tilt_dev_from_opt",
    "tilt_in_bounds_share",
    "log_presence_mean",
    "log_presence_std",
    "presence_in_bounds_share",
    "actor_out_of_view_share",
    "occlusion_mean",
    "occlusion_max",
    "occluded_share",
    "count_1",
    "count_2",
    "count_3",
    "count_4",
    "count_5_or_more",
    "switched",
    "switch_180",
    "shot_back",
    "shot_front",
    "shot_left",
    "shot_right",
    "prev_back",
    "prev_front",
    "prev_left",
    "prev_right",
];

/// Number of inputs.
pub const N_FEATURES: usize = FEATURES.len();

/// The lowest and highest reward of a rated step without a crash (1 and 5 stars).
pub const REWARD_RANGE: (f64, f64) = (-0.5, 1.0);

/// What a rater sees of one decision step.
#[derive(Clone, Copy, Debug)]
pub struct StepInput<'a> {
    /// The step's frames, in order.
    pub frames: &'a [FrameMetrics],
    /// Action index of the step's shot (0 back, 1 front, 2 left, 3 right).
    pub shot: usize,
    /// Action index of the shot before it.
    pub prev_shot: usize,
    /// Repetition count c (this step included).
    pub count: u32,
    /// Whether the shot changed by 180°.
    pub switch_180: bool,
}

impl StepInput<'_> {
    /// Whether the drone crashed in the step (its rating is fixed at 0 stars).
    pub fn collided(&self) -> bool {
        self.frames.iter().any(|f| f.collision)
    }
}

/// A step's inputs to the model ([`FEATURES`]), unscaled.
pub type Features = [f32; N_FEATURES];

/// The features of `step`, judged against `cfg`'s bounds.
pub fn features(cfg: &RewardConfig, step: &StepInput) -> Features {
    let mut x = [0f32; N_FEATURES];
    let n = step.frames.len().max(1) as f64;
    let mean = |f: &dyn Fn(&FrameMetrics) -> f64| step.frames.iter().map(f).sum::<f64>() / n;
    let std = |f: &dyn Fn(&FrameMetrics) -> f64| {
        let m = mean(f);
        (step.frames.iter().map(|v| (f(v) - m).powi(2)).sum::<f64>() / n).sqrt()
    };
    let tilt = |m: &FrameMetrics| m.tilt.to_degrees() / 45.0;
    let log_pr = |m: &FrameMetrics| (m.presence.max(1e-5).log10() + 2.0) / 2.0;
    let tol = cfg.theta_tol_deg.to_radians();
    let share = |f: &dyn Fn(&FrameMetrics) -> bool| step.frames.iter().filter(|m| f(m)).count() as f64 / n;
    let values = [
        mean(&tilt),
        std(&tilt),
        mean(&|m| (m.tilt - cfg.theta_opt()).abs() / tol),
        share(&|m| cfg.tilt_in_bounds(m.tilt)),
        mean(&log_pr),
        std(&log_pr),
        share(&|m| cfg.presence_in_bounds(m.presence)),
        share(&|m| m.presence <= 0.0),
        mean(&|m| m.occlusion),
        step.frames.iter().map(|m| m.occlusion).fold(0.0, f64::max),
        share(&|m| m.occlusion > 0.5),
    ];
    for (i, v) in values.into_iter().enumerate() {
        x[i] = v as f32;
    }
    x[11 + (step.count.clamp(1, 5) - 1) as usize] = 1.0;
    x[16] = (step.shot != step.prev_shot) as u8 as f32;
    x[17] = step.switch_180 as u8 as f32;
    x[18 + step.shot.min(3)] = 1.0;
    x[22 + step.prev_shot.min(3)] = 1.0;
    x
}

/// How a model is fitted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Members of the ensemble (default 5; 2–16). Each trains on its own bootstrap resample
    /// of the ratings from its own initial weights; their spread is the model's uncertainty.
    pub members: usize,
    /// Units of the hidden layer (default 32; 4–256).
    pub hidden: usize,
    /// Adam's step size (default 0.003).
    pub learning_rate: f64,
    /// L2 weight decay added to the loss (default 1e-4).
    pub weight_decay: f64,
    /// Ratings per minibatch (default 64).
    pub batch: usize,
    /// Passes over the ratings (default 40); the number of updates is clamped to
    /// [`min_updates`, `max_updates`].
    pub epochs: usize,
    /// Fewest updates of a fit (default 300), so a few ratings still train the model.
    pub min_updates: usize,
    /// Most updates of a fit (default 2500), so a fit's cost stays bounded.
    pub max_updates: usize,
    /// Weight of the preference loss against the rating loss (default 1.0).
    pub preference_weight: f64,
    /// Temperature τ of Bradley–Terry, in reward units (default 0.5): a difference of τ in
    /// the summed step rewards of two episodes is odds of e to 1.
    pub temperature: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig { members: 5, hidden: 32, learning_rate: 0.003, weight_decay: 1e-4, batch: 64, epochs: 40, min_updates: 300, max_updates: 2500, preference_weight: 1.0, temperature: 0.5 }
    }
}

/// A bad model config value: the workspace's config error shape, section `model`.
pub type ModelConfigError = cinedrone_world::FieldError;

impl ModelConfig {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ModelConfigError> {
        let err = |field: &str, reason: String| Err(ModelConfigError::new("model", field, reason));
        if !(2..=16).contains(&self.members) {
            return err("members", format!("must be 2-16, got {}", self.members));
        }
        if !(4..=256).contains(&self.hidden) {
            return err("hidden", format!("must be 4-256, got {}", self.hidden));
        }
        for (f, v, lo, hi) in [("learning_rate", self.learning_rate, 1e-6, 1.0), ("weight_decay", self.weight_decay, 0.0, 1.0), ("preference_weight", self.preference_weight, 0.0, 100.0), ("temperature", self.temperature, 1e-3, 100.0)] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return err(f, format!("must be within [{lo}, {hi}], got {v}"));
            }
        }
        if !(1..=4096).contains(&self.batch) {
            return err("batch", format!("must be 1-4096, got {}", self.batch));
        }
        if self.epochs == 0 || self.min_updates == 0 || self.max_updates < self.min_updates {
            return err("max_updates", format!("need epochs > 0 and 0 < min_updates <= max_updates, got {}, {}, {}", self.epochs, self.min_updates, self.max_updates));
        }
        Ok(())
    }
}

/// One rated step: its features and the reward of one rating (or of the mean of several).
#[derive(Clone, Debug, PartialEq)]
pub struct RatedStep {
    /// The step's features.
    pub x: Features,
    /// The rating's reward, in [−0.5, 1] (crashes are left out).
    pub reward: f64,
    /// Which episode the step belongs to (any key that groups steps), for held-out splits.
    pub group: u64,
}

/// One preference: episode `better` was ranked above episode `worse` (their steps'
/// features, crashes included as steps whose reward is fixed at −1).
#[derive(Clone, Debug, PartialEq)]
pub struct Preference {
    /// Steps of the preferred episode.
    pub better: Vec<StepX>,
    /// Steps of the other.
    pub worse: Vec<StepX>,
    /// Which scene (or other group) it belongs to, for held-out splits.
    pub group: u64,
}

/// A step of an episode in a preference: its features, or a crash.
#[derive(Clone, Debug, PartialEq)]
pub enum StepX {
    /// A step the model judges.
    Judged(Features),
    /// A crash: −1 whatever the model.
    Crash,
}

/// What a model is fitted to.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FitData {
    /// Absolute ratings.
    pub ratings: Vec<RatedStep>,
    /// Pairwise preferences between episodes.
    pub preferences: Vec<Preference>,
}

/// One member: a network `N_FEATURES → hidden (ReLU) → 1`, row-major weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Member {
    /// Hidden weights, `hidden × N_FEATURES`.
    pub w1: Vec<f32>,
    /// Hidden biases.
    pub b1: Vec<f32>,
    /// Output weights.
    pub w2: Vec<f32>,
    /// Output bias.
    pub b2: f32,
}

/// A fitted reward model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardModel {
    /// Layout version ([`MODEL_VERSION`]).
    pub version: u32,
    /// The input names ([`FEATURES`]), so a file from another feature set is refused.
    pub features: Vec<String>,
    /// The reward config the features were judged against.
    pub reward: RewardConfig,
    /// How it was fitted.
    pub config: ModelConfig,
    /// Seed of the fit.
    pub seed: u64,
    /// Per-feature offset subtracted before scaling.
    pub offset: Vec<f32>,
    /// Per-feature scale (1 / standard deviation, 0 for a constant feature).
    pub scale: Vec<f32>,
    /// The ensemble.
    pub members: Vec<Member>,
    /// Standard deviation of the ratings around the ensemble's mean on its training data,
    /// in reward units: the raters' own noise as the model sees it.
    pub rating_noise: f64,
    /// Ratings and preferences it was fitted to.
    pub fitted_ratings: usize,
    /// Preferences it was fitted to.
    pub fitted_preferences: usize,
}

/// A prediction: the ensemble's mean and spread.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// Mean of the members, clamped to [−0.5, 1] (−1 for a crash).
    pub mean: f64,
    /// Standard deviation of the members (0 for a crash): the model's doubt.
    pub spread: f64,
}

/// A model file that does not fit this build.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct ModelError {
    /// The field at fault.
    pub field: String,
    /// Why.
    pub reason: String,
}

/// A small deterministic generator (SplitMix64) for initial weights, resampling and batches.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn uniform(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

impl Member {
    fn init(hidden: usize, rng: &mut Rng) -> Member {
        // He-uniform for the ReLU layer, small output weights so a fresh member predicts
        // near its bias (set to the ratings' mean).
        let a1 = (6.0 / N_FEATURES as f32).sqrt();
        let a2 = (1.0 / hidden as f32).sqrt();
        Member { w1: (0..hidden * N_FEATURES).map(|_| (rng.uniform() * 2.0 - 1.0) * a1).collect(), b1: vec![0.0; hidden], w2: (0..hidden).map(|_| (rng.uniform() * 2.0 - 1.0) * a2).collect(), b2: 0.0 }
    }

    /// The output and its derivative in the pre-activation, with the hidden activations in
    /// `h`. The output is squashed into the rated range, `−0.5 + 1.5·σ(z)`, so a model
    /// fitted to preferences alone (which fix no level) still predicts rewards a rater could
    /// give, and a crash (−1) stays the worst step.
    fn forward(&self, x: &[f32; N_FEATURES], h: &mut [f32]) -> (f32, f32) {
        let mut z = self.b2;
        for (j, hj) in h.iter_mut().enumerate() {
            let row = &self.w1[j * N_FEATURES..(j + 1) * N_FEATURES];
            let a = self.b1[j] + row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>();
            *hj = a.max(0.0);
            z += self.w2[j] * *hj;
        }
        let (lo, hi) = (REWARD_RANGE.0 as f32, REWARD_RANGE.1 as f32);
        let s = 1.0 / (1.0 + (-z).exp());
        (lo + (hi - lo) * s, (hi - lo) * s * (1.0 - s))
    }

    /// Adds `g · ∂z/∂θ` at input `x` (hidden activations `h`) to `grad`, z the output's
    /// pre-activation (the caller multiplies by ∂y/∂z).
    fn backward(&self, x: &[f32; N_FEATURES], h: &[f32], g: f32, grad: &mut Member) {
        grad.b2 += g;
        for (j, &hj) in h.iter().enumerate() {
            grad.w2[j] += g * hj;
            if hj > 0.0 {
                let dz = g * self.w2[j];
                grad.b1[j] += dz;
                for (gw, v) in grad.w1[j * N_FEATURES..(j + 1) * N_FEATURES].iter_mut().zip(x) {
                    *gw += dz * v;
                }
            }
        }
    }

    fn zeros_like(&self) -> Member {
        Member { w1: vec![0.0; self.w1.len()], b1: vec![0.0; self.b1.len()], w2: vec![0.0; self.w2.len()], b2: 0.0 }
    }

    fn params_mut(&mut self) -> impl Iterator<Item = &mut f32> {
        self.w1.iter_mut().chain(self.b1.iter_mut()).chain(self.w2.iter_mut()).chain(std::iter::once(&mut self.b2))
    }
}

/// Scales raw features with a model's offset and scale.
fn scaled(x: &Features, offset: &[f32], scale: &[f32]) -> Features {
    let mut out = [0f32; N_FEATURES];
    for i in 0..N_FEATURES {
        out[i] = (x[i] - offset[i]) * scale[i];
    }
    out
}

/// An episode's steps, scaled: `None` for a crash.
type ScaledEpisode = Vec<Option<Features>>;

/// Trains one member on `data` (already scaled), ratings resampled with `rng`.
fn train_member(cfg: &ModelConfig, ratings: &[(Features, f32)], prefs: &[(ScaledEpisode, ScaledEpisode)], mean_reward: f32, seed: u64) -> Member {
    let mut rng = Rng(seed);
    let mut m = Member::init(cfg.hidden, &mut rng);
    // Start at the ratings' mean: σ⁻¹ of its place in the rated range.
    let u = ((mean_reward - REWARD_RANGE.0 as f32) / (REWARD_RANGE.1 - REWARD_RANGE.0) as f32).clamp(0.02, 0.98);
    m.b2 = (u / (1.0 - u)).ln();
    // The bootstrap: each member sees its own resample of the ratings and preferences.
    let boot: Vec<usize> = (0..ratings.len()).map(|_| rng.below(ratings.len())).collect();
    let boot_p: Vec<usize> = (0..prefs.len()).map(|_| rng.below(prefs.len())).collect();
    let n = ratings.len().max(prefs.len() * 4).max(1);
    let updates = (cfg.epochs * n).div_ceil(cfg.batch).clamp(cfg.min_updates, cfg.max_updates);
    let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
    let mut m1 = m.zeros_like();
    let mut m2 = m.zeros_like();
    let mut h = vec![0f32; cfg.hidden];
    let mut h2 = vec![0f32; cfg.hidden];
    let pref_batch = cfg.batch.div_ceil(8).max(1);
    let tau = cfg.temperature as f32;
    for t in 1..=updates {
        let mut grad = m.zeros_like();
        if !boot.is_empty() {
            let k = cfg.batch.min(boot.len());
            for _ in 0..k {
                let (x, y) = &ratings[boot[rng.below(boot.len())]];
                let (p, dp) = m.forward(x, &mut h);
                m.backward(x, &h, 2.0 * (p - y) / k as f32 * dp, &mut grad);
            }
        }
        if !boot_p.is_empty() && cfg.preference_weight > 0.0 {
            let k = pref_batch.min(boot_p.len());
            let w = cfg.preference_weight as f32 / k as f32;
            for _ in 0..k {
                let (better, worse) = &prefs[boot_p[rng.below(boot_p.len())]];
                let sum = |steps: &ScaledEpisode, h: &mut Vec<f32>| steps.iter().map(|s| s.as_ref().map_or(-1.0, |x| m.forward(x, h).0)).sum::<f32>();
                let d = (sum(better, &mut h) - sum(worse, &mut h2)) / tau;
                // −log σ(d): its derivative in d is −σ(−d).
                let g = -w / (1.0 + d.exp()) / tau;
                for (steps, sign) in [(better, 1.0f32), (worse, -1.0)] {
                    for x in steps.iter().flatten() {
                        let (_, dp) = m.forward(x, &mut h);
                        m.backward(x, &h, sign * g * dp, &mut grad);
                    }
                }
            }
        }
        let lr = cfg.learning_rate as f32 * (1.0 - 0.9 * (t - 1) as f32 / updates as f32);
        let wd = cfg.weight_decay as f32;
        let (c1, c2) = (1.0 - b1.powi(t as i32), 1.0 - b2.powi(t as i32));
        for (((p, g), a), v) in m.params_mut().zip(grad.params_mut()).zip(m1.params_mut()).zip(m2.params_mut()) {
            let g = *g + 2.0 * wd * *p;
            *a = b1 * *a + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr * (*a / c1) / ((*v / c2).sqrt() + eps);
        }
    }
    m
}

/// Fits a model to `data`.
///
/// Errors: no data, a config that fails [`ModelConfig::validate`], or a rating outside
/// [−0.5, 1] (crashes belong out of the ratings).
pub fn fit(data: &FitData, reward: &RewardConfig, cfg: &ModelConfig, seed: u64) -> Result<RewardModel, ModelError> {
    cfg.validate().map_err(|e| ModelError { field: format!("model.{}", e.field), reason: e.reason })?;
    if data.ratings.is_empty() && data.preferences.is_empty() {
        return Err(ModelError { field: "data".into(), reason: "no ratings and no preferences to fit".into() });
    }
    if let Some(r) = data.ratings.iter().find(|r| !(r.reward.is_finite() && r.reward >= REWARD_RANGE.0 - 1e-9 && r.reward <= REWARD_RANGE.1 + 1e-9)) {
        return Err(ModelError { field: "ratings".into(), reason: format!("a rating's reward must be within [-0.5, 1] (crashes are left out), got {}", r.reward) });
    }
    // Standardise on every step the data holds, rated or in a preference.
    let all: Vec<&Features> = data.ratings.iter().map(|r| &r.x).chain(data.preferences.iter().flat_map(|p| p.better.iter().chain(&p.worse)).filter_map(|s| if let StepX::Judged(x) = s { Some(x) } else { None })).collect();
    let mut offset = vec![0f32; N_FEATURES];
    let mut scale = vec![0f32; N_FEATURES];
    if !all.is_empty() {
        for i in 0..N_FEATURES {
            let m = all.iter().map(|x| x[i] as f64).sum::<f64>() / all.len() as f64;
            let v = all.iter().map(|x| (x[i] as f64 - m).powi(2)).sum::<f64>() / all.len() as f64;
            offset[i] = m as f32;
            scale[i] = if v > 1e-12 { (1.0 / v.sqrt()) as f32 } else { 0.0 };
        }
    }
    let ratings: Vec<(Features, f32)> = data.ratings.iter().map(|r| (scaled(&r.x, &offset, &scale), r.reward as f32)).collect();
    let conv = |steps: &Vec<StepX>| steps.iter().map(|s| if let StepX::Judged(x) = s { Some(scaled(x, &offset, &scale)) } else { None }).collect::<Vec<_>>();
    let prefs: Vec<_> = data.preferences.iter().map(|p| (conv(&p.better), conv(&p.worse))).collect();
    let mean_reward = if ratings.is_empty() { 0.25 } else { ratings.iter().map(|r| r.1).sum::<f32>() / ratings.len() as f32 };
    let seeds: Vec<u64> = (0..cfg.members as u64).map(|k| Rng(seed ^ (k + 1).wrapping_mul(0xa076_1d64_78bd_642f)).next()).collect();
    let (ratings, prefs) = (&ratings, &prefs);
    let members: Vec<Member> = std::thread::scope(|s| {
        let handles: Vec<_> = seeds.iter().map(|&sd| s.spawn(move || train_member(cfg, ratings, prefs, mean_reward, sd))).collect();
        handles.into_iter().map(|h| h.join().expect("a member's fit does not panic")).collect()
    });
    let mut model = RewardModel {
        version: MODEL_VERSION,
        features: FEATURES.iter().map(|s| s.to_string()).collect(),
        reward: reward.clone(),
        config: cfg.clone(),
        seed,
        offset,
        scale,
        members,
        rating_noise: 0.0,
        fitted_ratings: data.ratings.len(),
        fitted_preferences: data.preferences.len(),
    };
    if !data.ratings.is_empty() {
        let sse: f64 = data.ratings.iter().map(|r| (model.predict_features(&r.x).mean - r.reward).powi(2)).sum();
        model.rating_noise = (sse / data.ratings.len() as f64).sqrt();
    }
    Ok(model)
}

impl RewardModel {
    /// Checks a loaded model against this build: version, features, shapes, finite numbers.
    pub fn validate(&self) -> Result<(), ModelError> {
        let err = |field: &str, reason: String| Err(ModelError { field: field.into(), reason });
        if self.version != MODEL_VERSION {
            return err("version", format!("this build reads reward models of version {MODEL_VERSION}, not {}", self.version));
        }
        if self.features != FEATURES {
            return err("features", format!("must be this build's {} features ({}, ...)", N_FEATURES, FEATURES[0]));
        }
        self.config.validate().map_err(|e| ModelError { field: format!("config.{}", e.field), reason: e.reason })?;
        self.reward.validate().map_err(|e| ModelError { field: format!("reward.{}", e.field), reason: e.reason })?;
        if self.offset.len() != N_FEATURES || self.scale.len() != N_FEATURES {
            return err("offset", format!("offset and scale need {N_FEATURES} values each"));
        }
        if self.members.len() < 2 {
            return err("members", "an ensemble needs at least 2 members".into());
        }
        let hidden = self.members[0].b1.len();
        for (k, m) in self.members.iter().enumerate() {
            if m.b1.len() != hidden || m.w2.len() != hidden || m.w1.len() != hidden * N_FEATURES || hidden == 0 {
                return err(&format!("members[{k}]"), format!("weights of the wrong shape for {hidden} hidden units"));
            }
            if !m.w1.iter().chain(&m.b1).chain(&m.w2).chain([&m.b2]).all(|v| v.is_finite()) {
                return err(&format!("members[{k}]"), "a weight is not a finite number".into());
            }
        }
        if !self.offset.iter().chain(&self.scale).all(|v| v.is_finite()) || !self.rating_noise.is_finite() {
            return err("offset", "not a finite number".into());
        }
        Ok(())
    }

    /// The model's verdict on a step.
    pub fn predict(&self, step: &StepInput) -> Prediction {
        if step.collided() {
            return Prediction { mean: -1.0, spread: 0.0 };
        }
        self.predict_features(&features(&self.reward, step))
    }

    /// The verdict on a step's features (not a crash).
    pub fn predict_features(&self, x: &Features) -> Prediction {
        let xs = scaled(x, &self.offset, &self.scale);
        let mut h = vec![0f32; self.members[0].b1.len()];
        let ys: Vec<f64> = self.members.iter().map(|m| m.forward(&xs, &mut h).0 as f64).collect();
        let mean = ys.iter().sum::<f64>() / ys.len() as f64;
        let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / (ys.len() - 1) as f64;
        Prediction { mean: mean.clamp(REWARD_RANGE.0, REWARD_RANGE.1), spread: var.sqrt() }
    }
}

/// How well a model predicts ratings it was not fitted to.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// Held-out ratings.
    pub ratings: usize,
    /// Root-mean-square error in reward units.
    pub rmse: f64,
    /// The RMSE of always predicting the training ratings' mean, for scale.
    pub rmse_of_mean: f64,
    /// Share of held-out ratings within one predictive standard deviation (the members'
    /// spread and the rating noise together) of the mean; 0.68 for a calibrated model.
    pub within_1_sd: f64,
    /// Within two (0.95 if calibrated).
    pub within_2_sd: f64,
    /// Pearson correlation of spread and absolute error: whether the model knows where it is
    /// wrong.
    pub spread_error_correlation: f64,
    /// Held-out preferences.
    pub preferences: usize,
    /// Share of held-out preferences the model orders the same way.
    pub preference_accuracy: f64,
}

/// Scores `model` on ratings and preferences it was not fitted to.
pub fn held_out(model: &RewardModel, data: &FitData, train_mean: f64) -> HeldOut {
    let mut out = HeldOut { ratings: data.ratings.len(), preferences: data.preferences.len(), ..Default::default() };
    if !data.ratings.is_empty() {
        let n = data.ratings.len() as f64;
        let preds: Vec<Prediction> = data.ratings.iter().map(|r| model.predict_features(&r.x)).collect();
        let errs: Vec<f64> = preds.iter().zip(&data.ratings).map(|(p, r)| r.reward - p.mean).collect();
        out.rmse = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        out.rmse_of_mean = (data.ratings.iter().map(|r| (r.reward - train_mean).powi(2)).sum::<f64>() / n).sqrt();
        let sd: Vec<f64> = preds.iter().map(|p| (p.spread.powi(2) + model.rating_noise.powi(2)).sqrt().max(1e-9)).collect();
        out.within_1_sd = errs.iter().zip(&sd).filter(|(e, s)| e.abs() <= **s).count() as f64 / n;
        out.within_2_sd = errs.iter().zip(&sd).filter(|(e, s)| e.abs() <= 2.0 * **s).count() as f64 / n;
        let a: Vec<f64> = preds.iter().map(|p| p.spread).collect();
        let b: Vec<f64> = errs.iter().map(|e| e.abs()).collect();
        out.spread_error_correlation = pearson(&a, &b);
    }
    if !data.preferences.is_empty() {
        let sum = |steps: &Vec<StepX>| steps.iter().map(|s| if let StepX::Judged(x) = s { model.predict_features(x).mean } else { -1.0 }).sum::<f64>();
        let right = data.preferences.iter().filter(|p| sum(&p.better) > sum(&p.worse)).count();
        out.preference_accuracy = right as f64 / data.preferences.len() as f64;
    }
    out
}

/// Pearson's correlation; 0 where either side is constant.
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    if va <= 0.0 || vb <= 0.0 { 0.0 } else { cov / (va * vb).sqrt() }
}

/// Splits `data` by group into a fitting part and a held-out part of about `share` of the
/// groups (the ratings' and the preferences' separately; at least one of each kind when
/// there are two or more), so a held-out episode or scene is held out whole. Which groups
/// is a pure function of the groups and `seed`.
pub fn split(data: &FitData, share: f64, seed: u64) -> (FitData, FitData) {
    let hash = |g: u64| Rng(g ^ seed.wrapping_mul(0x9e37_79b9)).next();
    let held_groups = |groups: Vec<u64>| -> std::collections::HashSet<u64> {
        let mut gs = groups;
        gs.sort_unstable();
        gs.dedup();
        gs.sort_by_key(|&g| (hash(g), g));
        let mut k = (share * gs.len() as f64).round() as usize;
        if share > 0.0 && gs.len() >= 2 {
            k = k.clamp(1, gs.len() - 1);
        }
        gs.into_iter().take(k).collect()
    };
    let held_r = held_groups(data.ratings.iter().map(|r| r.group).collect());
    let held_p = held_groups(data.preferences.iter().map(|p| p.group).collect());
    let (mut a, mut b) = (FitData::default(), FitData::default());
    for r in &data.ratings {
        if held_r.contains(&r.group) { b.ratings.push(r.clone()) } else { a.ratings.push(r.clone()) }
    }
    for p in &data.preferences {
        if held_p.contains(&p.group) { b.preferences.push(p.clone()) } else { a.preferences.push(p.clone()) }
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(tilt_deg: f64, presence: f64, occlusion: f64) -> FrameMetrics {
        FrameMetrics { tilt: tilt_deg.to_radians(), presence, occlusion, collision: false }
    }

    /// A known reward of the features: good tilt and a 2-step hold are liked.
    fn truth(tilt: f64, count: u32) -> f64 {
        let framing = (1.0 - (tilt - 20.0).abs() / 30.0).max(0.0);
        let hold = if count == 2 { 1.0 } else { 0.6 };
        -0.5 + 1.5 * framing * hold
    }

    fn synthetic(n: usize, seed: u64, noise: f64) -> FitData {
        let cfg = RewardConfig::default();
        let mut rng = Rng(seed);
        let ratings = (0..n)
            .map(|i| {
                let tilt = rng.uniform() as f64 * 60.0 - 5.0;
                let count = 1 + rng.below(4) as u32;
                let frames = vec![frame(tilt, 0.01, 0.0); 10];
                let x = features(&cfg, &StepInput { frames: &frames, shot: rng.below(4), prev_shot: rng.below(4), count, switch_180: false });
                let e = (rng.uniform() as f64 - 0.5) * 2.0 * noise;
                RatedStep { x, reward: (truth(tilt, count) + e).clamp(-0.5, 1.0), group: i as u64 / 5 }
            })
            .collect();
        FitData { ratings, preferences: vec![] }
    }

    #[test]
    fn the_fit_recovers_a_known_reward() {
        let data = synthetic(800, 1, 0.1);
        let model = fit(&data, &RewardConfig::default(), &ModelConfig::default(), 7).unwrap();
        let test = synthetic(300, 2, 0.0);
        let h = held_out(&model, &test, 0.0);
        assert!(h.rmse < 0.08, "rmse {} of a reward ranging over 1.5", h.rmse);
        let seen = vec![frame(25.0, 0.01, 0.0); 10];
        let p = model.predict(&StepInput { frames: &seen, shot: 0, prev_shot: 0, count: 2, switch_180: false });
        assert!((p.mean - truth(25.0, 2)).abs() < 0.1, "{p:?}");
        // A model of 30 ratings doubts more than one of 800, on the same steps.
        let few = fit(&synthetic(30, 1, 0.1), &RewardConfig::default(), &ModelConfig::default(), 7).unwrap();
        let spread = |m: &RewardModel| test.ratings.iter().map(|r| m.predict_features(&r.x).spread).sum::<f64>() / test.ratings.len() as f64;
        assert!(spread(&few) > 2.0 * spread(&model), "{} vs {}", spread(&few), spread(&model));
    }

    #[test]
    fn a_fit_is_deterministic_and_crashes_are_minus_one() {
        let data = synthetic(100, 3, 0.2);
        let cfg = ModelConfig { max_updates: 300, ..Default::default() };
        let a = fit(&data, &RewardConfig::default(), &cfg, 5).unwrap();
        let b = fit(&data, &RewardConfig::default(), &cfg, 5).unwrap();
        assert_eq!(a, b);
        let mut frames = vec![frame(20.0, 0.01, 0.0); 10];
        frames[9].collision = true;
        assert_eq!(a.predict(&StepInput { frames: &frames, shot: 0, prev_shot: 1, count: 1, switch_180: true }), Prediction { mean: -1.0, spread: 0.0 });
        a.validate().unwrap();
    }

    #[test]
    fn preferences_alone_order_episodes() {
        // Episodes of 5 steps at one tilt each; the better has the tilt nearer 20°.
        let cfg = RewardConfig::default();
        let mut rng = Rng(11);
        let episode = |rng: &mut Rng| {
            let tilt = rng.uniform() as f64 * 60.0 - 5.0;
            let frames = vec![frame(tilt, 0.01, 0.0); 10];
            let x = features(&cfg, &StepInput { frames: &frames, shot: 0, prev_shot: 0, count: 2, switch_180: false });
            (truth(tilt, 2) * 5.0, vec![StepX::Judged(x); 5])
        };
        let prefs = |n: usize, rng: &mut Rng| {
            (0..n)
                .map(|i| {
                    let (ra, a) = episode(rng);
                    let (rb, b) = episode(rng);
                    if ra >= rb { Preference { better: a, worse: b, group: i as u64 } } else { Preference { better: b, worse: a, group: i as u64 } }
                })
                .collect::<Vec<_>>()
        };
        let data = FitData { ratings: vec![], preferences: prefs(300, &mut rng) };
        let model = fit(&data, &cfg, &ModelConfig::default(), 1).unwrap();
        let test = FitData { ratings: vec![], preferences: prefs(200, &mut rng) };
        let h = held_out(&model, &test, 0.0);
        assert!(h.preference_accuracy > 0.9, "{h:?}");
    }

    #[test]
    fn bad_inputs_are_refused() {
        let cfg = RewardConfig::default();
        assert_eq!(fit(&FitData::default(), &cfg, &ModelConfig::default(), 0).unwrap_err().field, "data");
        let mut data = synthetic(10, 1, 0.0);
        data.ratings[3].reward = -1.0;
        assert!(fit(&data, &cfg, &ModelConfig::default(), 0).unwrap_err().reason.contains("crashes are left out"));
        let e = fit(&synthetic(10, 1, 0.0), &cfg, &ModelConfig { members: 1, ..Default::default() }, 0).unwrap_err();
        assert_eq!(e.field, "model.members");
        let mut m = fit(&synthetic(20, 1, 0.0), &cfg, &ModelConfig { max_updates: 300, ..Default::default() }, 0).unwrap();
        m.members[1].w2.pop();
        assert_eq!(m.validate().unwrap_err().field, "members[1]");
    }

    #[test]
    fn split_keeps_groups_whole() {
        let data = synthetic(500, 4, 0.0);
        let (a, b) = split(&data, 0.2, 9);
        assert_eq!(a.ratings.len() + b.ratings.len(), 500);
        assert_eq!(b.ratings.len(), 100, "20 of the 100 groups of 5");
        let ga: std::collections::HashSet<u64> = a.ratings.iter().map(|r| r.group).collect();
        assert!(b.ratings.iter().all(|r| !ga.contains(&r.group)));
    }
}
