//! DQN training per the paper's Algorithm 1, in the order of CleanRL's `dqn.py`:
//! config → network → ε schedule → loop (act → step → store → learn → log).
//!
//! ```text
//! for i in episodes:
//!     observe s
//!     for t in steps:
//!         a ← ε-greedy(Q(s, ·; θ))          act
//!         s', R ← env.step(a)               step
//!         ER ← ER ∪ {(s, a, R, s', done)}   store
//!         s ← s'
//!     if (i + 1) % K == 0:                  learn
//!         θ_i ← θ   (the targets use the weights of this episode, fixed for the round)
//!         for each random minibatch of size n of ER:
//!             y = R + γ·max_a' Q(s', a'; θ_i)   (y = R where the episode ended)
//!             θ ← Adam step on mean Huber(y − Q(s, a; θ))
//!     log (episode, mean reward per step, ε, loss)
//! ```
//!
//! One thread, no clock, no global state: the run is a pure function of the config, the
//! environment and the seed. Episode `i` starts from `episode_seed(seed, i)`; the
//! exploration draws and the minibatch shuffles come from one ChaCha8 generator seeded from
//! the seed, whose state a checkpoint keeps, so a resumed run continues bit for bit.

use burn::module::Module;
use burn::nn::loss::{HuberLoss, HuberLossConfig, Reduction};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use cinedrone_sim::Env;
use cinedrone_sim::Shot;
use cinedrone_sim::eval::{episode_seed, mix_seed};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{AgentConfig, LearnerKind, TrainConfig};
use crate::error::AgentError;
use crate::fused::{Adam, Fused};
use crate::log::EpisodeLog;
use crate::net::{ACTIONS, FastNet, NetShape, QNet, State, greedy};
use crate::replay::{Replay, Transition};
use crate::reward_source::{Handcrafted, Rated, RewardSource};

/// Seed of the initial weights, derived from the run's seed.
pub fn init_seed(seed: u64) -> u64 {
    mix_seed(seed ^ 0x0D0E_5EED_1417)
}

/// Seed of the exploration and shuffling generator, derived from the run's seed.
pub fn rng_seed(seed: u64) -> u64 {
    mix_seed(seed ^ 0x00E9_5EED_0FE9_5EED)
}

/// The CPU device the network trains on (Flex, one thread, with autodiff).
pub fn train_device() -> Device {
    Device::flex().autodiff()
}

/// The CPU device for inference (Flex, one thread).
pub fn infer_device() -> Device {
    Device::flex()
}

/// The Adam optimiser of `cfg` (PyTorch's defaults unless configured).
pub fn optimizer(cfg: &AgentConfig) -> ModuleOptimizer {
    AdamConfig::new().with_beta_1(cfg.adam_beta1).with_beta_2(cfg.adam_beta2).with_epsilon(cfg.adam_epsilon).init()
}

/// The TD targets y = R + γ·max_a' Q(s', a'), or y = R where `done`.
pub fn td_targets(rewards: &[f32], max_next_q: &[f32], done: &[bool], gamma: f32) -> Vec<f32> {
    rewards.iter().zip(max_next_q).zip(done).map(|((&r, &q), &d)| if d { r } else { r + gamma * q }).collect()
}

/// The mean Huber loss of `predictions` against `targets` with threshold `delta`, computed
/// by the same burn loss the training uses.
pub fn huber_loss(predictions: &[f32], targets: &[f32], delta: f32) -> f32 {
    let dev = infer_device();
    let n = predictions.len();
    let p = Tensor::<1>::from_data(TensorData::new(predictions.to_vec(), [n]), &dev);
    let t = Tensor::<1>::from_data(TensorData::new(targets.to_vec(), [n]), &dev);
    HuberLossConfig::new(delta).init().forward(p, t, Reduction::Mean).into_scalar::<f32>()
}

/// The online network θ and its optimiser, kept by one of the two learners
/// (`[agent] learner`).
#[derive(Clone)]
pub enum Learner {
    /// burn's autodiff and Adam on its Flex backend.
    Burn {
        /// θ, on the autodiff device.
        net: QNet,
        /// Adam and its moments.
        optim: ModuleOptimizer,
    },
    /// The hand-written update (`crate::fused`).
    Fused(Box<Fused>),
}

/// The weights an update round's targets are computed with (θ_i, fixed for the round), in
/// the form the learner reads them.
pub enum Target {
    /// For [`Learner::Burn`].
    Burn(QNet),
    /// For [`Learner::Fused`].
    Fused(FastNet),
}

/// The learner's whole state: everything a checkpoint keeps.
pub struct Dqn {
    /// The configuration.
    pub cfg: AgentConfig,
    /// The run's seed.
    pub seed: u64,
    /// The online network θ and its optimiser.
    pub learner: Learner,
    /// Experience replay.
    pub replay: Replay,
    /// Exploration and shuffling generator.
    pub rng: ChaCha8Rng,
    /// Episodes finished.
    pub episode: u64,
    /// One entry per finished episode.
    pub log: Vec<EpisodeLog>,
    loss: HuberLoss,
    device: Device,
    plain: Device,
}

impl Dqn {
    /// A fresh learner: network initialised from `seed` (the same weights for either
    /// learner), empty replay.
    pub fn new(cfg: &TrainConfig, seed: u64) -> Dqn {
        let shape = NetShape::of(&cfg.agent);
        let learner = match cfg.agent.learner {
            LearnerKind::Burn => Learner::Burn { net: QNet::new(&shape, init_seed(seed), &train_device()), optim: optimizer(&cfg.agent) },
            LearnerKind::Fused => Learner::Fused(Box::new(Fused::new(FastNet::of(&QNet::new(&shape, init_seed(seed), &infer_device()))))),
        };
        Dqn::from_parts(cfg.agent.clone(), seed, learner, Replay::new(cfg.agent.replay_capacity), ChaCha8Rng::seed_from_u64(rng_seed(seed)), 0, vec![])
    }

    /// A learner from saved parts (see `checkpoint`).
    pub fn from_parts(cfg: AgentConfig, seed: u64, learner: Learner, replay: Replay, rng: ChaCha8Rng, episode: u64, log: Vec<EpisodeLog>) -> Dqn {
        let loss = HuberLossConfig::new(cfg.huber_delta).init();
        Dqn { cfg, seed, learner, replay, rng, episode, log, loss, device: train_device(), plain: infer_device() }
    }

    /// ε of episode `episode`.
    pub fn epsilon(&self, episode: u64) -> f64 {
        self.cfg.epsilon(episode)
    }

    /// The network θ on the inference device (for saving, evaluating and burn's targets).
    pub fn net(&self) -> QNet {
        match &self.learner {
            Learner::Burn { net, .. } => net.valid(),
            Learner::Fused(f) => f.net.to_qnet(&self.plain),
        }
    }

    /// θ as the plain-Rust forward pass that acts.
    pub fn actor(&self) -> FastNet {
        match &self.learner {
            Learner::Burn { net, .. } => FastNet::of(net),
            Learner::Fused(f) => f.net.clone(),
        }
    }

    /// θ now, as the targets of an update round read it.
    pub fn target(&self) -> Target {
        match &self.learner {
            Learner::Burn { net, .. } => Target::Burn(net.valid()),
            Learner::Fused(f) => Target::Fused(f.net.clone()),
        }
    }

    /// Runs the next episode on `env` with the hand-crafted reward: act, step, store for
    /// every decision, then learn if this is a K-th episode, then log.
    pub fn run_episode(&mut self, env: &mut Env) -> EpisodeLog {
        self.run_episode_with(env, &mut Handcrafted).expect("the hand-crafted reward never fails")
    }

    /// Runs the next episode on `env`, each step's reward from `source`: act, step, rate,
    /// store for every decision, then learn if this is a K-th episode, then log. A step the
    /// source skips is not stored; the episode goes on from its next state.
    pub fn run_episode_with(&mut self, env: &mut Env, source: &mut dyn RewardSource) -> Result<EpisodeLog, AgentError> {
        let i = self.episode;
        let epsilon = self.epsilon(i);
        // The weights change only in `learn`, so one inference copy serves the episode.
        let actor = self.actor();
        let seed = episode_seed(self.seed, i);
        source.episode_start(i, seed)?;
        let mut s = State::from(&env.reset(seed));
        let (mut steps, mut rated, mut total, mut handcrafted, mut collided) = (0u32, 0u32, 0.0f64, 0.0f64, false);
        loop {
            // act: ε-greedy (one uniform draw always, a second when exploring).
            let a = if self.rng.random::<f64>() < epsilon { Shot::ALL[self.rng.random_range(0..ACTIONS)] } else { greedy(&actor.q_values(&s)) };
            // step
            let out = env.step(a);
            let s2 = State::from(&out.obs);
            steps += 1;
            handcrafted += out.reward;
            collided |= out.info.reward.collided;
            // rate, then store
            if let Rated::Reward(r) = source.reward(i, &out)? {
                // Both ends stop the TD target's bootstrap, as in the paper's DQN: a truncated
                // episode counts as terminal too.
                let t = Transition { s, a: a.index() as u8, r: r as f32, s2, done: out.done() };
                self.replay.push(t);
                if self.cfg.mirror_replay {
                    self.replay.push(t.mirrored());
                }
                rated += 1;
                total += r;
            }
            s = s2;
            if out.done() {
                break;
            }
        }
        // A source whose rewards changed (a refitted reward model) rewrites the replay's first.
        if let Some(rewards) = source.relabeled() {
            self.replay.relabel(if self.cfg.mirror_replay { 2 } else { 1 }, &rewards);
        }
        // learn
        let (loss, updates) = if (i + 1).is_multiple_of(self.cfg.update_every_episodes) { self.learn() } else { (None, 0) };
        // log
        self.episode += 1;
        let log = EpisodeLog { episode: i, steps, total_reward: total, rated_steps: rated, handcrafted_total: handcrafted, epsilon, loss, updates, collided };
        self.log.push(log);
        source.episode_end(&log)?;
        Ok(log)
    }

    /// One update round: the replay cut into random minibatches of size n (the last one may
    /// be smaller), one Adam step on each, targets from the weights at the round's start.
    /// Returns the mean loss and the number of updates.
    pub fn learn(&mut self) -> (Option<f64>, u32) {
        if self.replay.is_empty() {
            return (None, 0);
        }
        let target = self.target();
        let n = self.cfg.batch_size;
        let limit = if self.cfg.max_batches_per_update == 0 { usize::MAX } else { self.cfg.max_batches_per_update };
        let mut order: Vec<usize> = (0..self.replay.len()).collect();
        let (mut sum, mut count) = (0.0f64, 0u32);
        for _ in 0..self.cfg.epochs_per_update {
            order.shuffle(&mut self.rng);
            for chunk in order.chunks(n).take(limit) {
                let batch: Vec<Transition> = chunk.iter().map(|&k| *self.replay.get(k)).collect();
                sum += self.update(&batch, &target) as f64;
                count += 1;
            }
        }
        (Some(sum / count as f64), count)
    }

    /// One Adam step on a minibatch toward y = R + γ·max_a' Q(s', a'; `target`). Returns the
    /// minibatch's mean Huber loss before the step.
    ///
    /// # Panics
    /// If `target` is of the other learner's kind (take it from [`Dqn::target`]).
    pub fn update(&mut self, batch: &[Transition], target: &Target) -> f32 {
        match (&mut self.learner, target) {
            (Learner::Fused(f), Target::Fused(t)) => {
                let adam = Adam { lr: self.cfg.learning_rate as f32, beta1: self.cfg.adam_beta1, beta2: self.cfg.adam_beta2, epsilon: self.cfg.adam_epsilon };
                f.update(batch, t, self.cfg.gamma, self.cfg.huber_delta, &adam)
            }
            (Learner::Burn { net, optim }, Target::Burn(target)) => {
                let b = batch.len();
                let next: Vec<&State> = batch.iter().map(|t| &t.s2).collect();
                let q_next = target.forward_states(&next, &self.plain).into_data().try_to_vec::<f32>().expect("f32 Q-values");
                let max_next: Vec<f32> = q_next.chunks(ACTIONS).map(|q| q.iter().copied().fold(f32::NEG_INFINITY, f32::max)).collect();
                let rewards: Vec<f32> = batch.iter().map(|t| t.r).collect();
                let done: Vec<bool> = batch.iter().map(|t| t.done).collect();
                let y = td_targets(&rewards, &max_next, &done, self.cfg.gamma);

                let states: Vec<&State> = batch.iter().map(|t| &t.s).collect();
                let actions: Vec<i64> = batch.iter().map(|t| t.a as i64).collect();
                let q = net.forward_states(&states, &self.device);
                let q_sa = q.gather(1, Tensor::<2, Int>::from_data(TensorData::new(actions, [b, 1]), &self.device));
                let y = Tensor::<2>::from_data(TensorData::new(y, [b, 1]), &self.device);
                let loss = self.loss.forward(q_sa, y, Reduction::Mean);
                let value = loss.clone().into_scalar::<f32>();
                let grads = GradientsParams::from_grads(loss.backward(), &*net);
                *net = optim.step(self.cfg.learning_rate, net.clone(), grads);
                value
            }
            _ => panic!("an update's target must come from the same learner (Dqn::target)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn td_targets_by_hand() {
        // y = R + γ·max Q' = 0.5 + 0.9·2.0 = 2.3; the end of an episode gives y = R = −1.
        let y = td_targets(&[0.5, -1.0, 0.25], &[2.0, 3.0, -0.5], &[false, true, false], 0.9);
        assert_eq!(y, vec![0.5 + 0.9 * 2.0, -1.0, 0.25 + 0.9 * -0.5]);
        assert!((y[0] - 2.3).abs() < 1e-6 && (y[2] - (-0.2)).abs() < 1e-6);
    }

    #[test]
    fn huber_by_hand() {
        // δ = 1: |r| = 0.5 → 0.125; |r| = 2 → 2 − 0.5 = 1.5; |r| = 0 → 0; mean = 1.625 / 3.
        let l = huber_loss(&[0.0, 3.0, 1.0], &[0.5, 1.0, 1.0], 1.0);
        assert!((l - 1.625 / 3.0).abs() < 1e-6, "{l}");
        // δ = 0.5: |r| = 2 → 0.5·2 − 0.125 = 0.875.
        let l = huber_loss(&[3.0], &[1.0], 0.5);
        assert!((l - 0.875).abs() < 1e-6, "{l}");
    }

    #[test]
    fn an_update_targets_r_plus_gamma_max_of_the_round_weights() {
        // A step that is not the episode's last: y = R + γ·max_a' Q(s', a'; target), and the
        // loss the update reports is the Huber loss of Q(s, a; θ) against that y, computed
        // here by hand from the two networks' Q-values.
        for learner in [LearnerKind::Fused, LearnerKind::Burn] {
            let mut cfg = TrainConfig::default();
            cfg.agent.learner = learner;
            let mut dqn = Dqn::new(&cfg, 7);
            let dev = infer_device();
            let s = State::new([30; cinedrone_world::CROP_CELLS], 1, 0.2);
            let s2 = State::new([90; cinedrone_world::CROP_CELLS], 2, 0.4);
            // The round's weights: the network after a few updates elsewhere, then frozen.
            let other = Transition { s: s2, a: 0, r: 3.0, s2, done: true };
            for _ in 0..5 {
                dqn.update(&[other], &dqn.target());
            }
            let target = dqn.target();
            let max_next = dqn.net().q_values(&s2, &dev).iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let q_sa = dqn.net().q_values(&s, &dev)[3];
            let r = 0.5;
            let y = r + cfg.agent.gamma * max_next;
            let e = (q_sa - y).abs();
            let by_hand = if e <= 1.0 { 0.5 * e * e } else { e - 0.5 };
            let t = Transition { s, a: 3, r, s2, done: false };
            let reported = dqn.update(&[t], &target);
            assert!((reported - by_hand).abs() < 1e-5, "{learner:?}: reported {reported}, by hand {by_hand} (q {q_sa}, y {y})");
            // The same step marked as the episode's end targets R alone.
            let q_sa = dqn.net().q_values(&s, &dev)[3];
            let e = (q_sa - r).abs();
            let by_hand = if e <= 1.0 { 0.5 * e * e } else { e - 0.5 };
            let reported = dqn.update(&[Transition { done: true, ..t }], &target);
            assert!((reported - by_hand).abs() < 1e-5, "{learner:?}: reported {reported}, by hand {by_hand}");
        }
    }

    #[test]
    fn an_update_moves_q_toward_the_target() {
        for learner in [LearnerKind::Fused, LearnerKind::Burn] {
            let mut cfg = TrainConfig::default();
            cfg.agent.learner = learner;
            let mut dqn = Dqn::new(&cfg, 5);
            let s = State::new([30; cinedrone_world::CROP_CELLS], 0, 0.2);
            let t = Transition { s, a: 2, r: 1.0, s2: s, done: true };
            let before = dqn.net().q_values(&s, &infer_device())[2];
            let target = dqn.target();
            let l0 = dqn.update(&[t; 4], &target);
            for _ in 0..20 {
                dqn.update(&[t; 4], &target);
            }
            let after = dqn.net().q_values(&s, &infer_device())[2];
            assert!((after - 1.0).abs() < (before - 1.0).abs(), "{learner:?}: {before} -> {after}");
            assert!(l0 > 0.0);
        }
    }
}
