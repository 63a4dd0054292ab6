//! The reward seam: where the reward of every decision step comes from. Algorithm 1 is the
//! same whatever the source (the paper trains from people "with the same training pipeline
//! with the same hyperparameters"); only the number stored with the transition changes.
//!
//! - [`Handcrafted`]: the paper's Eq. 1–5, computed by the environment (the default).
//! - [`SyntheticRaters`]: the emulated panel of `[raters]` (model: `cinedrone_reward::raters`),
//!   each rater's stars mapped per SPEC "Human reward" and averaged.
//! - live human ratings: `cinedrone_web::rate` implements [`RewardSource`] on a web server.
//!
//! Whatever the source, the environment's hand-crafted reward and its parts stay in the
//! step's `info`, and the episode log keeps their sum, so a run trained from people and one
//! trained from the formula can be compared on one metric.

use cinedrone_reward::raters::{StepView, stars};
use cinedrone_reward::{RewardConfig, mean_rating_reward};
use cinedrone_sim::StepOutcome;
use cinedrone_sim::eval::mix_seed;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::RatersConfig;
use crate::error::AgentError;
use crate::log::EpisodeLog;

/// A source's verdict on one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rated {
    /// Store the transition with this reward.
    Reward(f64),
    /// Do not store the transition (nobody rated it and the fallback is to skip).
    Skip,
}

/// Where step rewards come from.
pub trait RewardSource {
    /// A short name for logs and plots ("handcrafted", "raters (synthetic)", "human").
    fn name(&self) -> String;

    /// Called when episode `episode` (from 0) starts from `seed`, before its first step.
    fn episode_start(&mut self, _episode: u64, _seed: u64) -> Result<(), AgentError> {
        Ok(())
    }

    /// The reward of the step just flown, `out`, in episode `episode` (from 0); `out.info`
    /// holds its frames and hand-crafted reward. May block (a person is watching).
    fn reward(&mut self, episode: u64, out: &StepOutcome) -> Result<Rated, AgentError>;

    /// Called after the episode has been learnt from and logged.
    fn episode_end(&mut self, _log: &EpisodeLog) -> Result<(), AgentError> {
        Ok(())
    }

    /// The rewards of every step this source has rewarded so far (in the order it gave
    /// them), when they have changed since they were given: a reward model refitted since,
    /// say. The learner then rewrites the rewards its replay holds before it learns. `None`
    /// (the default) when nothing changed.
    fn relabeled(&mut self) -> Option<Vec<f32>> {
        None
    }
}

/// The paper's hand-crafted reward, as the environment computes it.
#[derive(Clone, Copy, Debug, Default)]
pub struct Handcrafted;

impl RewardSource for Handcrafted {
    fn name(&self) -> String {
        "handcrafted".into()
    }
    fn reward(&mut self, _episode: u64, out: &StepOutcome) -> Result<Rated, AgentError> {
        Ok(Rated::Reward(out.reward))
    }
}

/// The synthetic rater panel: every step each rater gives stars (`cinedrone_reward::raters`)
/// with noise drawn from a generator seeded from (panel seed, rater, episode, step), and the
/// step's reward is the mean of the mapped ratings. Labelled synthetic wherever it appears.
#[derive(Clone, Debug)]
pub struct SyntheticRaters {
    cfg: RatersConfig,
    reward: RewardConfig,
}

impl SyntheticRaters {
    /// A panel configured by `cfg`, judging framing against `reward`'s θ_opt, θ_tol and
    /// presence bounds.
    pub fn new(cfg: &RatersConfig, reward: &RewardConfig) -> SyntheticRaters {
        SyntheticRaters { cfg: cfg.clone(), reward: reward.clone() }
    }

    /// The stars of every rater for step `out` of `episode`.
    pub fn ratings(&self, episode: u64, out: &StepOutcome) -> Vec<u8> {
        let metrics: Vec<_> = out.info.frames.iter().map(|f| f.metrics).collect();
        let view = StepView { frames: &metrics, count: out.info.count, switch_180: out.info.switch_180 };
        (0..self.cfg.count)
            .map(|k| {
                let seed = mix_seed(self.cfg.seed ^ mix_seed((k as u64) << 40 ^ episode << 8 ^ out.info.step as u64));
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                stars(&self.reward, &view, &self.cfg.rater(k), standard_normal(&mut rng))
            })
            .collect()
    }
}

/// A standard normal draw by Box–Muller (deterministic for the generator's state).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    cinedrone_reward::raters::box_muller(rng.random::<f64>(), rng.random::<f64>())
}

impl RewardSource for SyntheticRaters {
    fn name(&self) -> String {
        format!("raters (synthetic, {})", self.cfg.count)
    }
    fn reward(&mut self, episode: u64, out: &StepOutcome) -> Result<Rated, AgentError> {
        // The panel draws 0-5 stars from at least one rater (its config is validated).
        Ok(Rated::Reward(mean_rating_reward(&self.ratings(episode, out)).ok().flatten().expect("at least one rater, 0-5 stars")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_draws_look_standard() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let xs: Vec<f64> = (0..20_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    }
}
