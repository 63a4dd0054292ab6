//! A training run in a directory: what `cinedrone train` does.
//!
//! `DIR/config.toml` (the resolved config); every `checkpoint_every_episodes` episodes and at
//! the end, each written atomically, `DIR/model.safetensors` (the weights so far),
//! `DIR/metrics.csv` (one row per episode) and `DIR/checkpoint.bin`; at the end
//! `DIR/reward_curve.{svg,png}`.
//! A resumed run loads the checkpoint and continues; since the checkpoint holds the whole
//! learner state, it ends with the same model, byte for byte, as a run never interrupted.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cinedrone_sim::{Env, Geometry};
use cinedrone_world::World;

use crate::checkpoint;
use crate::config::{TrainConfig, files};
use crate::dqn::{Dqn, EpisodeLog};
use crate::error::AgentError;
use crate::plot;
use crate::weights;

/// What to train.
pub struct TrainJob {
    /// The world.
    pub world: World,
    /// Route (`roam` for the roaming actor).
    pub route: String,
    /// The config; `None` takes the defaults, or on `resume` the checkpoint's.
    pub config: Option<TrainConfig>,
    /// The run's seed.
    pub seed: u64,
    /// Train until this many episodes are done.
    pub episodes: u64,
    /// Output directory.
    pub out: PathBuf,
    /// Continue from `out/checkpoint.bin`.
    pub resume: bool,
}

/// How a run went.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// The resolved config.
    pub config: TrainConfig,
    /// Episodes the checkpoint held when the run was resumed.
    pub resumed_from: Option<u64>,
    /// Episodes done at the end.
    pub episodes: u64,
    /// Wall time of this invocation's episodes in s.
    pub wall_s: f64,
    /// Mean reward per step over the last `curve_episodes_per_point` episodes.
    pub final_reward_per_step: f64,
    /// Things that did not stop the run (a reward curve that could not be drawn, say).
    pub warnings: Vec<String>,
}

/// The `metrics.csv` text of a log.
pub fn metrics_csv(log: &[EpisodeLog]) -> String {
    let mut s = String::from("episode,steps,mean_reward_per_step,return,epsilon,loss,updates,collided\n");
    for e in log {
        let loss = e.loss.map(|l| l.to_string()).unwrap_or_default();
        let _ = writeln!(s, "{},{},{},{},{},{},{},{}", e.episode + 1, e.steps, e.mean_reward_per_step(), e.total_reward, e.epsilon, loss, e.updates, e.collided as u8);
    }
    s
}

/// Mean reward per step of the last `n` episodes of `log`.
pub fn recent_reward(log: &[EpisodeLog], n: usize) -> f64 {
    let tail = &log[log.len().saturating_sub(n.max(1))..];
    let steps: u32 = tail.iter().map(|e| e.steps).sum();
    if steps == 0 { 0.0 } else { tail.iter().map(|e| e.total_reward).sum::<f64>() / steps as f64 }
}

/// The files of a run in progress: the weights so far (so `eval --policy DIR` works on a
/// running or interrupted run), the metrics and the resumable checkpoint, each atomically.
fn write_progress(out: &Path, dqn: &Dqn, cfg: &TrainConfig, world: &str, route: &str) -> Result<(), AgentError> {
    weights::save(&dqn.net, &out.join(files::MODEL))?;
    weights::atomic_write(&out.join(files::METRICS), metrics_csv(&dqn.log).as_bytes())?;
    checkpoint::save(&out.join(files::CHECKPOINT), dqn, cfg, world, route)
}

/// Runs `job`, calling `on_episode` after every episode.
pub fn train(job: TrainJob, on_episode: &mut dyn FnMut(&EpisodeLog, &Dqn)) -> Result<TrainReport, AgentError> {
    let out = job.out.clone();
    if out.exists() && !out.is_dir() {
        return Err(AgentError::io(&out, std::io::Error::new(std::io::ErrorKind::AlreadyExists, "exists and is not a directory (--out names the run's directory)")));
    }
    let ckpt = out.join(files::CHECKPOINT);
    let world_name = job.world.name.clone();
    let mut warnings = vec![];
    let (cfg, mut dqn, resumed_from) = if job.resume && ckpt.exists() {
        let (info, cfg, dqn) = checkpoint::load(&ckpt)?;
        let mismatch = |what: &str, theirs: String, ours: String| AgentError::checkpoint(&ckpt, format!("the checkpoint was trained with {what} {theirs}, this run asks for {ours}"));
        if info.seed != job.seed {
            return Err(mismatch("--seed", info.seed.to_string(), job.seed.to_string()));
        }
        if info.world != world_name {
            return Err(mismatch("--world", info.world, world_name));
        }
        if info.route != job.route {
            return Err(mismatch("--route", info.route, job.route));
        }
        if let Some(c) = &job.config
            && *c != cfg
        {
            return Err(AgentError::checkpoint(&ckpt, format!("the checkpoint was trained with another config (see {}); resume without --config/--planner or with the same ones", out.join(files::CONFIG).display())));
        }
        let done = dqn.episode;
        (cfg, dqn, Some(done))
    } else {
        if !job.resume && ckpt.exists() {
            return Err(AgentError::checkpoint(&ckpt, "the output directory already holds a training run; pass --resume to continue it, or choose another --out".to_string()));
        }
        if job.resume {
            warnings.push(format!("no checkpoint in {}: starting from episode 0", out.display()));
        }
        let cfg = job.config.clone().unwrap_or_default();
        cfg.validate()?;
        let dqn = Dqn::new(&cfg, job.seed);
        (cfg, dqn, None)
    };
    // The environment first: a bad route should not leave an empty output directory behind.
    let geo = Arc::new(Geometry::new(job.world, &cfg.sim));
    let mut env = Env::new(geo, Arc::new(cfg.sim.clone()), &job.route)?;
    std::fs::create_dir_all(&out).map_err(|e| AgentError::io(&out, e))?;
    weights::atomic_write(&out.join(files::CONFIG), cfg.to_toml().as_bytes())?;
    let every = cfg.agent.checkpoint_every_episodes;
    let t = Instant::now();
    while dqn.episode < job.episodes {
        let log = dqn.run_episode(&mut env);
        on_episode(&log, &dqn);
        if dqn.episode.is_multiple_of(every) && dqn.episode < job.episodes {
            write_progress(&out, &dqn, &cfg, &world_name, &job.route)?;
        }
    }
    let wall_s = t.elapsed().as_secs_f64();
    if dqn.episode > job.episodes {
        warnings.push(format!("the checkpoint already holds {} episodes (more than --episodes {})", dqn.episode, job.episodes));
    }
    write_progress(&out, &dqn, &cfg, &world_name, &job.route)?;
    let per_point = cfg.agent.curve_episodes_per_point;
    let title = format!("{world_name} / {}: DQN training, seed {}", job.route, job.seed);
    if let Err(e) = plot::reward_curve(&dqn.log, per_point, &title, &out.join(files::CURVE_SVG), &out.join(files::CURVE_PNG)) {
        warnings.push(format!("reward curve not drawn: {e}"));
    }
    Ok(TrainReport { final_reward_per_step: recent_reward(&dqn.log, per_point as usize), config: cfg, resumed_from, episodes: dqn.episode, wall_s, warnings })
}
