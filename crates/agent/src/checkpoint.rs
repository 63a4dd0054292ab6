//! The resumable checkpoint `DIR/checkpoint.bin`: weights, Adam state, replay, generator
//! state, episode count and the log so far, in one file written atomically (a scratch file
//! renamed into place), so an interrupted run always finds the last complete one.
//!
//! Layout: the magic `CDDQNCK1`, then five length-prefixed (u64 little-endian) sections —
//! a JSON header (format version, seed, world, route, episodes done, generator state and
//! the resolved config as TOML), the per-episode log (binary, floats as their bits), the
//! weights (SafeTensors, as `model.safetensors`), the Adam state (burn's optimiser record,
//! burnpack) and the replay (binary) — and last an FNV-1a 64 checksum of everything before
//! it, so a truncated or damaged file is refused with a clear message.

use std::path::Path;

use burn::tensor::Bytes;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{LearnerKind, TrainConfig};
use crate::dqn::{Dqn, Learner, infer_device, optimizer, train_device};
use crate::error::AgentError;
use crate::fused::Fused;
use crate::log::EpisodeLog;
use crate::net::{FastNet, NetShape, QNet};
use crate::replay::Replay;
use crate::weights;

const MAGIC: &[u8; 8] = b"CDDQNCK1";
/// Version 2 added each episode's rated-step count and hand-crafted reward sum to the log;
/// version 1 files (hand-crafted runs, where both equal the logged ones) still load.
const VERSION: u32 = 2;

/// What a checkpoint says about the run it belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Format version.
    pub version: u32,
    /// The run's seed.
    pub seed: u64,
    /// World name.
    pub world: String,
    /// Route name.
    pub route: String,
    /// Episodes finished.
    pub episodes_done: u64,
    /// The resolved config (TOML).
    pub config: String,
    /// Generator seed (hex).
    pub rng_seed: String,
    /// Generator stream.
    pub rng_stream: u64,
    /// Generator word position (decimal, a u128).
    pub rng_word_pos: String,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

fn put(out: &mut Vec<u8>, section: &[u8]) {
    out.extend_from_slice(&(section.len() as u64).to_le_bytes());
    out.extend_from_slice(section);
}

fn encode_log(log: &[EpisodeLog]) -> Vec<u8> {
    let mut v = Vec::with_capacity(log.len() * 42);
    for e in log {
        v.extend_from_slice(&e.episode.to_le_bytes());
        v.extend_from_slice(&e.steps.to_le_bytes());
        v.extend_from_slice(&e.total_reward.to_bits().to_le_bytes());
        v.extend_from_slice(&e.epsilon.to_bits().to_le_bytes());
        v.push(e.loss.is_some() as u8);
        v.extend_from_slice(&e.loss.unwrap_or(0.0).to_bits().to_le_bytes());
        v.extend_from_slice(&e.updates.to_le_bytes());
        v.push(e.collided as u8);
        v.extend_from_slice(&e.rated_steps.to_le_bytes());
        v.extend_from_slice(&e.handcrafted_total.to_bits().to_le_bytes());
    }
    v
}

fn decode_log(b: &[u8], version: u32) -> Option<Vec<EpisodeLog>> {
    const N1: usize = 8 + 4 + 8 + 8 + 1 + 8 + 4 + 1;
    let n = if version >= 2 { N1 + 4 + 8 } else { N1 };
    if !b.len().is_multiple_of(n) {
        return None;
    }
    let u64_at = |s: &[u8], o: usize| u64::from_le_bytes(s[o..o + 8].try_into().unwrap());
    let u32_at = |s: &[u8], o: usize| u32::from_le_bytes(s[o..o + 4].try_into().unwrap());
    Some(
        b.chunks_exact(n)
            .map(|s| EpisodeLog {
                episode: u64_at(s, 0),
                steps: u32_at(s, 8),
                total_reward: f64::from_bits(u64_at(s, 12)),
                rated_steps: if version >= 2 { u32_at(s, N1) } else { u32_at(s, 8) },
                handcrafted_total: f64::from_bits(if version >= 2 { u64_at(s, N1 + 4) } else { u64_at(s, 12) }),
                epsilon: f64::from_bits(u64_at(s, 20)),
                loss: (s[28] == 1).then(|| f64::from_bits(u64_at(s, 29))),
                updates: u32_at(s, 37),
                collided: s[41] == 1,
            })
            .collect(),
    )
}

/// The checkpoint bytes of a learner trained with `cfg` on `world`/`route`.
pub fn to_bytes(dqn: &Dqn, cfg: &TrainConfig, world: &str, route: &str) -> Result<Vec<u8>, AgentError> {
    let info = RunInfo {
        version: VERSION,
        seed: dqn.seed,
        world: world.to_string(),
        route: route.to_string(),
        episodes_done: dqn.episode,
        config: cfg.to_toml(),
        rng_seed: dqn.rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
        rng_stream: dqn.rng.get_stream(),
        rng_word_pos: dqn.rng.get_word_pos().to_string(),
    };
    let optim = match &dqn.learner {
        Learner::Burn { optim, .. } => optim.into_bytes().map_err(|e| AgentError::checkpoint("checkpoint", format!("cannot serialise the optimiser state: {e}")))?.to_vec(),
        Learner::Fused(f) => f.optimizer_bytes(),
    };
    let mut replay = Vec::new();
    dqn.replay.write_to(&mut replay, cfg.agent.motion_state).expect("writing to memory cannot fail");
    let mut out = MAGIC.to_vec();
    put(&mut out, &serde_json::to_vec(&info).expect("run info serialises"));
    put(&mut out, &encode_log(&dqn.log));
    put(&mut out, &weights::to_bytes(&dqn.net()));
    put(&mut out, &optim);
    put(&mut out, &replay);
    let h = fnv1a(&out);
    out.extend_from_slice(&h.to_le_bytes());
    Ok(out)
}

/// Writes the checkpoint atomically.
pub fn save(path: &Path, dqn: &Dqn, cfg: &TrainConfig, world: &str, route: &str) -> Result<(), AgentError> {
    weights::atomic_write(path, &to_bytes(dqn, cfg, world, route)?)
}

/// Reads a checkpoint: its run info and the learner, which continues exactly where the saved
/// one stopped.
pub fn load(path: &Path) -> Result<(RunInfo, TrainConfig, Dqn), AgentError> {
    let bytes = std::fs::read(path).map_err(|e| AgentError::io(path, e))?;
    from_bytes(&bytes, path)
}

/// [`load`] from bytes; `path` names the source in errors.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<(RunInfo, TrainConfig, Dqn), AgentError> {
    let bad = |why: String| AgentError::checkpoint(path, why);
    if bytes.len() < MAGIC.len() + 8 || &bytes[..8] != MAGIC {
        return Err(bad("not a cinedrone DQN checkpoint (bad magic or too short)".into()));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().unwrap()) {
        return Err(bad("checksum mismatch: the file is truncated or damaged".into()));
    }
    let mut sections = vec![];
    let mut at = MAGIC.len();
    while at < body.len() {
        if body.len() - at < 8 {
            return Err(bad("truncated section header".into()));
        }
        let n = u64::from_le_bytes(body[at..at + 8].try_into().unwrap()) as usize;
        at += 8;
        if n > body.len() - at {
            return Err(bad("section past the end of the file".into()));
        }
        sections.push(&body[at..at + n]);
        at += n;
    }
    let [info, log, model, optim, replay] = sections[..] else {
        return Err(bad(format!("expected 5 sections, found {}", sections.len())));
    };
    let info: RunInfo = serde_json::from_slice(info).map_err(|e| bad(format!("bad header: {e}")))?;
    if !(1..=VERSION).contains(&info.version) {
        return Err(bad(format!("checkpoint format version {} (this build reads {VERSION})", info.version)));
    }
    let mut cfg = TrainConfig::from_toml(&info.config, None).map_err(|e| bad(format!("bad config in checkpoint: {e}")))?;
    // The optimiser's state says which learner wrote it; a checkpoint from before the fused
    // learner (its config has no `learner`) goes on with burn's, as it was trained.
    cfg.agent.learner = if Fused::is_state(optim) { LearnerKind::Fused } else { LearnerKind::Burn };
    let log = decode_log(log, info.version).ok_or_else(|| bad("bad episode log".into()))?;
    let learner = match cfg.agent.learner {
        LearnerKind::Burn => {
            let mut net = QNet::new(&NetShape::of(&cfg.agent), 0, &train_device());
            weights::load_bytes(&mut net, model.to_vec(), path)?;
            let optim = optimizer(&cfg.agent).from_bytes(Bytes::from_bytes_vec(optim.to_vec())).map_err(|e| bad(format!("bad optimiser state: {e}")))?;
            Learner::Burn { net, optim }
        }
        LearnerKind::Fused => {
            let mut net = QNet::new(&NetShape::of(&cfg.agent), 0, &infer_device());
            weights::load_bytes(&mut net, model.to_vec(), path)?;
            Learner::Fused(Box::new(Fused::from_bytes(FastNet::of(&net), optim).map_err(|e| bad(format!("bad optimiser state: {e}")))?))
        }
    };
    let replay = Replay::read_from(&mut &replay[..]).map_err(|e| bad(format!("bad replay: {e}")))?;
    let seed_bytes: Vec<u8> = (0..info.rng_seed.len() / 2).filter_map(|k| u8::from_str_radix(info.rng_seed.get(2 * k..2 * k + 2)?, 16).ok()).collect();
    let rng_seed: [u8; 32] = seed_bytes.try_into().map_err(|_| bad("bad generator seed".into()))?;
    let word_pos: u128 = info.rng_word_pos.parse().map_err(|_| bad("bad generator position".into()))?;
    let mut rng = <ChaCha8Rng as rand::SeedableRng>::from_seed(rng_seed);
    rng.set_stream(info.rng_stream);
    rng.set_word_pos(word_pos);
    if log.len() as u64 != info.episodes_done {
        return Err(bad(format!("log holds {} episodes, header says {}", log.len(), info.episodes_done)));
    }
    let dqn = Dqn::from_parts(cfg.agent.clone(), info.seed, learner, replay, rng, info.episodes_done, log);
    Ok((info, cfg, dqn))
}
