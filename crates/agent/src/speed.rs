//! Speed measurements of the network (for `cinedrone bench agent` and the Criterion
//! benches): one minibatch update and one single-state forward pass, on synthetic states or
//! on states the caller captured from episodes (the kernels skip inputs that are zero, so
//! what a state holds changes what a pass costs), and the batches written for the PyTorch
//! twin to time the same work.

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
    update_time_on(learner, &[random_transitions(batch, 2)], iters)
}

/// [`update_time`] on a pool of minibatches, taken in turn (as the PyTorch twin takes its
/// pool): what an update costs on the batches a training run draws.
pub fn update_time_on(learner: LearnerKind, pool: &[Vec<Transition>], iters: usize) -> Duration {
    let _flush = crate::denormals::FlushDenormals::new(true);
    let (mut dqn, target) = update_fixture(learner);
    let mut i = 0;
    let mut run = || {
        i += 1;
        dqn.update(&pool[i % pool.len()], &target)
    };
    timed_updates(&mut run, iters)
}

/// [`update_time`] of the fused learner with a chosen kernel (the baseline if the CPU lacks
/// it): what the update costs on a CPU with fewer vector features than this one.
pub fn fused_update_time_with(batch: usize, iters: usize, kernel: Kernel) -> Duration {
    fused_update_time_on(&[random_transitions(batch, 2)], iters, kernel)
}

/// [`fused_update_time_with`] on a pool of minibatches, taken in turn.
pub fn fused_update_time_on(pool: &[Vec<Transition>], iters: usize, kernel: Kernel) -> Duration {
    let _flush = crate::denormals::FlushDenormals::new(true);
    let cfg = AgentConfig::default();
    let mut f = Fused::new(FastNet::of(&QNet::new(&NetShape::of(&cfg), 1, &infer_device())));
    let target = f.net.clone();
    let adam = Adam { lr: cfg.learning_rate as f32, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, epsilon: cfg.adam_epsilon };
    let mut i = 0;
    let mut run = || {
        i += 1;
        f.update_with(&pool[i % pool.len()], &target, cfg.gamma, cfg.huber_delta, &adam, kernel)
    };
    timed_updates(&mut run, iters)
}

/// The median of `iters` timed calls of `run`, after ten untimed ones.
fn timed_updates<T>(run: &mut impl FnMut() -> T, iters: usize) -> Duration {
    for _ in 0..10 {
        std::hint::black_box(run());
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
    fast_forward_time_on(&[random_transitions(1, 3)[0].s], iters, kernel)
}

/// [`fast_forward_time_with`] over `states`, taken in turn: what a decision costs on the
/// states a flight meets. Each block of the median passes over the states from where the
/// last block stopped.
pub fn fast_forward_time_on(states: &[State], iters: usize, kernel: Kernel) -> Duration {
    let (dqn, _) = update_fixture(LearnerKind::Fused);
    let net = dqn.actor();
    let mut i = 0;
    let mut pass = || {
        i = (i + 1) % states.len();
        std::hint::black_box(net.q_values_with(std::hint::black_box(&states[i]), kernel));
    };
    for _ in 0..200 {
        pass();
    }
    let per_block = (iters / 20).max(1);
    median(
        (0..20)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..per_block {
                    pass();
                }
                t.elapsed() / per_block as u32
            })
            .collect(),
    )
}

/// `count` minibatches of `batch` transitions drawn uniformly (with replacement, as the
/// replay buffer draws) from `data`, with seed `seed`.
pub fn draw_batches(data: &[Transition], batch: usize, count: usize, seed: u64) -> Vec<Vec<Transition>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count).map(|_| (0..batch).map(|_| data[rng.random_range(0..data.len())]).collect()).collect()
}

/// The share of map inputs (crop cells) that are zero over `states`.
pub fn zero_share(states: &[State]) -> f64 {
    let zeros: usize = states.iter().map(|s| s.crop.iter().filter(|&&g| g == 0).count()).sum();
    zeros as f64 / (states.len().max(1) * CROP_CELLS) as f64
}

/// The minibatches of `pool` as one SafeTensors file for the PyTorch twin
/// (`scripts/torch-bench-batches.py`): per batch `i` of `b` transitions, `{b}.{i}.h`
/// `[b, 576]` (grey / 255), `.shot` `[b, 4]` (one-hot), `.rep` `[b, 1]` (the count), `.act`
/// `[b]` (i64), `.rew` `[b]`, `.nd` `[b]` (1 − done), and `.h2`, `.shot2`, `.rep2` of the
/// next state: the names and layouts of its `make_batch`. Written atomically.
pub fn write_batches(path: &std::path::Path, pools: &[Vec<Vec<Transition>>]) -> Result<(), crate::error::AgentError> {
    let mut tensors: Vec<(String, &'static str, Vec<usize>, Vec<u8>)> = vec![];
    let f32s = |v: Vec<f32>| v.into_iter().flat_map(f32::to_le_bytes).collect::<Vec<u8>>();
    let crops = |s: &mut dyn Iterator<Item = &State>| f32s(s.flat_map(|s| s.crop.iter().map(|&g| g as f32 / 255.0)).collect());
    let hots = |s: &mut dyn Iterator<Item = &State>| f32s(s.flat_map(|s| (0..4).map(move |k| if k == s.shot as usize % 4 { 1.0 } else { 0.0 })).collect());
    for pool in pools {
        for (i, batch) in pool.iter().enumerate() {
            let b = batch.len();
            let name = |t: &str| format!("{b}.{i}.{t}");
            tensors.push((name("h"), "F32", vec![b, CROP_CELLS], crops(&mut batch.iter().map(|t| &t.s))));
            tensors.push((name("shot"), "F32", vec![b, 4], hots(&mut batch.iter().map(|t| &t.s))));
            tensors.push((name("rep"), "F32", vec![b, 1], f32s(batch.iter().map(|t| t.s.count_norm).collect())));
            tensors.push((name("act"), "I64", vec![b], batch.iter().flat_map(|t| (t.a as i64).to_le_bytes()).collect()));
            tensors.push((name("rew"), "F32", vec![b], f32s(batch.iter().map(|t| t.r).collect())));
            tensors.push((name("nd"), "F32", vec![b], f32s(batch.iter().map(|t| if t.done { 0.0 } else { 1.0 }).collect())));
            tensors.push((name("h2"), "F32", vec![b, CROP_CELLS], crops(&mut batch.iter().map(|t| &t.s2))));
            tensors.push((name("shot2"), "F32", vec![b, 4], hots(&mut batch.iter().map(|t| &t.s2))));
            tensors.push((name("rep2"), "F32", vec![b, 1], f32s(batch.iter().map(|t| t.s2.count_norm).collect())));
        }
    }
    // SafeTensors: a little-endian u64 header length, the JSON header, then the data.
    let mut header = serde_json::Map::new();
    let mut offset = 0;
    for (name, dtype, shape, bytes) in &tensors {
        header.insert(name.clone(), serde_json::json!({ "dtype": dtype, "shape": shape, "data_offsets": [offset, offset + bytes.len()] }));
        offset += bytes.len();
    }
    let mut head = serde_json::to_vec(&header).expect("a JSON map serialises");
    while !head.len().is_multiple_of(8) {
        head.push(b' ');
    }
    let mut out = (head.len() as u64).to_le_bytes().to_vec();
    out.extend(head);
    for (_, _, _, bytes) in tensors {
        out.extend(bytes);
    }
    crate::weights::atomic_write(path, &out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The file holds every tensor the PyTorch twin reads, with its shape, and the values of
    /// the transitions at the offsets its header names.
    #[test]
    fn written_batches_hold_every_tensor_with_its_shape_and_values() {
        let data = random_transitions(64, 3);
        let pools = vec![draw_batches(&data, 4, 2, 17), draw_batches(&data, 8, 1, 17)];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("batches.safetensors");
        write_batches(&path, &pools).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let shapes: std::collections::HashMap<_, _> = crate::weights::tensor_shapes(&bytes, &path).unwrap().into_iter().collect();
        assert_eq!(shapes.len(), 3 * 9);
        assert_eq!(shapes["4.1.h"], vec![4, CROP_CELLS]);
        assert_eq!(shapes["8.0.shot2"], vec![8, 4]);
        assert_eq!(shapes["4.0.rep"], vec![4, 1]);
        assert_eq!(shapes["8.0.act"], vec![8]);
        // The data block starts after the 8-byte length and the header.
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0, "the header is padded to 8 bytes");
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let data_of = |name: &str| {
            let o = &header[name]["data_offsets"];
            &bytes[8 + n + o[0].as_u64().unwrap() as usize..8 + n + o[1].as_u64().unwrap() as usize]
        };
        let f32_at = |b: &[u8], i: usize| f32::from_le_bytes(b[4 * i..4 * i + 4].try_into().unwrap());
        let batch = &pools[0][1];
        let (act, rew, nd, h2, shot) = (data_of("4.1.act"), data_of("4.1.rew"), data_of("4.1.nd"), data_of("4.1.h2"), data_of("4.1.shot"));
        for (j, t) in batch.iter().enumerate() {
            assert_eq!(i64::from_le_bytes(act[8 * j..8 * j + 8].try_into().unwrap()), t.a as i64);
            assert_eq!(f32_at(rew, j), t.r);
            assert_eq!(f32_at(nd, j), if t.done { 0.0 } else { 1.0 });
            assert_eq!(f32_at(h2, j * CROP_CELLS + 5), t.s2.crop[5] as f32 / 255.0);
            let hot: Vec<f32> = (0..4).map(|k| f32_at(shot, 4 * j + k)).collect();
            assert_eq!(hot.iter().sum::<f32>(), 1.0);
            assert_eq!(hot[t.s.shot as usize % 4], 1.0);
        }
    }
}
