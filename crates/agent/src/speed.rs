//! Speed measurements of the network (for `cinedrone bench agent` and the Criterion
//! benches): one minibatch update and one single-state forward pass on synthetic states.

use std::time::{Duration, Instant};

use cinedrone_world::CROP_CELLS;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{AgentConfig, LearnerKind, TrainConfig};
use crate::dqn::{Dqn, Target, infer_device};
use crate::fused::{Adam, Fused};
use crate::net::{FastNet, Kernel, NetShape, QNet, State};
use crate::replay::Transition;

/// Parameters of the default network.
pub fn num_params() -> usize {
    NetShape::of(&TrainConfig::default().agent).num_params()
}

/// `n` random transitions (crops of blocks up to 15 m, random shots, counts and rewards).
pub fn random_transitions(n: usize, seed: u64) -> Vec<Transition> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let state = |rng: &mut ChaCha8Rng| {
        let mut crop = [0u8; CROP_CELLS];
        for c in crop.iter_mut() {
            *c = if rng.random_bool(0.3) { rng.random_range(10..75) } else { 0 };
        }
        State::new(crop, rng.random_range(0..4), rng.random_range(0..=5) as f32 / 5.0)
    };
    (0..n).map(|_| Transition { s: state(&mut rng), a: rng.random_range(0..4), r: rng.random_range(-1.0..1.0), s2: state(&mut rng), done: rng.random_bool(0.2) }).collect()
}

/// A learner with the default config and `learner`, and its target copy, ready for
/// [`Dqn::update`].
pub fn update_fixture(learner: LearnerKind) -> (Dqn, Target) {
    let mut cfg = TrainConfig::default();
    cfg.agent.learner = learner;
    let dqn = Dqn::new(&cfg, 1);
    let target = dqn.target();
    (dqn, target)
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Median wall time of one update by `learner` on a minibatch of `batch` (targets, forward,
/// backward, Adam step), over `iters` updates after a warm-up, with denormals flushed as a
/// training run flushes them by default.
pub fn update_time(learner: LearnerKind, batch: usize, iters: usize) -> Duration {
    let _flush = crate::denormals::FlushDenormals::new(true);
    let (mut dqn, target) = update_fixture(learner);
    let data = random_transitions(batch, 2);
    for _ in 0..10 {
        dqn.update(&data, &target);
    }
    median(
        (0..iters.max(1))
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(dqn.update(&data, &target));
                t.elapsed()
            })
            .collect(),
    )
}

/// [`update_time`] of the fused learner with a chosen kernel (the baseline if the CPU lacks
/// it): what the update costs on a CPU with fewer vector features than this one.
pub fn fused_update_time_with(batch: usize, iters: usize, kernel: Kernel) -> Duration {
    let _flush = crate::denormals::FlushDenormals::new(true);
    let cfg = AgentConfig::default();
    let mut f = Fused::new(FastNet::of(&QNet::new(&NetShape::of(&cfg), 1, &infer_device())));
    let target = f.net.clone();
    let adam = Adam { lr: cfg.learning_rate as f32, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, epsilon: cfg.adam_epsilon };
    let data = random_transitions(batch, 2);
    let mut run = || f.update_with(&data, &target, cfg.gamma, cfg.huber_delta, &adam, kernel);
    for _ in 0..10 {
        run();
    }
    median(
        (0..iters.max(1))
            .map(|_| {
                let t = Instant::now();
                std::hint::black_box(run());
                t.elapsed()
            })
            .collect(),
    )
}

/// Mean wall time of one single-state forward pass (encoding included) on the inference
/// device, over `iters` passes after a warm-up.
pub fn forward_time(iters: usize) -> Duration {
    let dev = infer_device();
    let (dqn, _) = update_fixture(LearnerKind::Burn);
    let net = dqn.net();
    let s = random_transitions(1, 3)[0].s;
    for _ in 0..200 {
        std::hint::black_box(net.q_values(&s, &dev));
    }
    let t = Instant::now();
    for _ in 0..iters.max(1) {
        std::hint::black_box(net.q_values(&s, &dev));
    }
    t.elapsed() / iters.max(1) as u32
}

/// Wall time of one single-state forward pass by the plain-Rust [`FastNet`] (what the
/// policy and the training's action selection use) with the widest kernel this CPU runs:
/// the median over 20 blocks of `iters / 20` passes (one pass is too short to time alone,
/// and the median of blocks is steadier than one mean on a shared machine).
pub fn fast_forward_time(iters: usize) -> Duration {
    fast_forward_time_with(iters, Kernel::best())
}

/// [`fast_forward_time`] with a chosen kernel.
pub fn fast_forward_time_with(iters: usize, kernel: Kernel) -> Duration {
    let (dqn, _) = update_fixture(LearnerKind::Fused);
    let net = dqn.actor();
    let s = random_transitions(1, 3)[0].s;
    for _ in 0..200 {
        std::hint::black_box(net.q_values_with(std::hint::black_box(&s), kernel));
    }
    let per_block = (iters / 20).max(1);
    median(
        (0..20)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..per_block {
                    std::hint::black_box(net.q_values_with(std::hint::black_box(&s), kernel));
                }
                t.elapsed() / per_block as u32
            })
            .collect(),
    )
}
