//! A training run in a directory: what `cinedrone train` does.
//!
//! `DIR/config.toml` (the resolved config); every `checkpoint_every_episodes` episodes and at
//! the end, each written atomically, `DIR/model.safetensors` (the weights so far),
//! `DIR/metrics.csv` (one row per episode) and `DIR/checkpoint.bin`; at the end
//! `DIR/reward_curve.{svg,png}`.
//! `DIR/.lock` is held (an OS advisory lock) while the run goes, so a second run into the same
//! directory is refused; scratch files of writes a killed run left are removed at the start.
//! A resumed run loads the checkpoint and continues; since the checkpoint holds the whole
//! learner state, it ends with the same model, byte for byte, as a run never interrupted.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use cinedrone_sim::{Env, Geometry};
use cinedrone_world::World;

use crate::checkpoint;
use crate::config::{RewardSourceKind, TrainConfig, files};
use crate::dqn::Dqn;
use crate::error::AgentError;
use crate::log::{self, EpisodeLog};
use crate::plot;
use crate::reward_source::{Handcrafted, RewardSource, SyntheticRaters};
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
    /// Mean reward per step (from the run's source) over the last `curve_episodes_per_point`
    /// episodes.
    pub final_reward_per_step: f64,
    /// Mean hand-crafted reward per step over the same episodes.
    pub final_handcrafted_per_step: f64,
    /// The reward source's name.
    pub source: String,
    /// Things that did not stop the run (a reward curve that could not be drawn, say).
    pub warnings: Vec<String>,
}

/// What a run's reward source is built from, once the config is resolved and the world's
/// geometry derived.
pub struct SourceContext<'a> {
    /// The resolved config.
    pub config: &'a TrainConfig,
    /// The world's geometry.
    pub geometry: &'a Arc<Geometry>,
    /// Route name.
    pub route: &'a str,
    /// The run's seed.
    pub seed: u64,
    /// Episodes already done (the checkpoint's, when resumed).
    pub episodes_done: u64,
    /// Episodes the run is asked for.
    pub episodes: u64,
    /// The run's directory (it exists).
    pub out: &'a Path,
}

/// A factory for a run's reward source.
pub type SourceFactory<'s> = dyn FnMut(&SourceContext) -> Result<Box<dyn RewardSource>, AgentError> + 's;

/// The reward source of a `cinedrone train` run: the hand-crafted reward, or the synthetic
/// raters; live human ratings need the web server of `cinedrone rate`.
pub fn builtin_source(ctx: &SourceContext) -> Result<Box<dyn RewardSource>, AgentError> {
    let cfg = ctx.config;
    match cfg.agent.reward_source {
        RewardSourceKind::Handcrafted => Ok(Box::new(Handcrafted)),
        RewardSourceKind::Raters if cfg.assist.is_on() => {
            let panel = Box::new(SyntheticRaters::new(&cfg.raters, &cfg.sim.reward));
            Ok(Box::new(crate::assist::Assisted::new(&cfg.assist, &cfg.sim.reward, panel, ctx.episodes, cfg.sim.time.steps_per_episode).recording_into(ctx.out, cfg.agent.checkpoint_every_episodes).resume(ctx.episodes_done)?))
        }
        RewardSourceKind::Raters => Ok(Box::new(SyntheticRaters::new(&cfg.raters, &cfg.sim.reward))),
        RewardSourceKind::Model => Ok(Box::new(crate::assist::ModelReward::open(Path::new(cfg.agent.reward_model.as_deref().unwrap_or_default()))?)),
        RewardSourceKind::Human => Err(AgentError::Config(cinedrone_sim::ConfigError { path: None, field: "agent.reward_source".into(), reason: "\"human\" needs people rating live: run `cinedrone rate` (train takes handcrafted or raters)".into() })),
    }
}

/// The files of a run in progress: the weights so far (so `eval --policy DIR` works on a
/// running or interrupted run), the metrics and the resumable checkpoint, each atomically.
fn write_progress(out: &Path, dqn: &Dqn, cfg: &TrainConfig, world: &str, route: &str) -> Result<(), AgentError> {
    weights::save(&dqn.net(), &out.join(files::MODEL))?;
    weights::atomic_write(&out.join(files::METRICS), log::metrics_csv(&dqn.log).as_bytes())?;
    checkpoint::save(&out.join(files::CHECKPOINT), dqn, cfg, world, route)
}

/// The environment of slot `slot` of a `[mix]` run of seed `seed`.
pub fn mix_env(cfg: &TrainConfig, seed: u64, slot: u64) -> Result<Env, AgentError> {
    let (name, draw) = cfg.mix.pick(seed, slot);
    let world = cinedrone_world::generate::builtin(&name)?;
    let route = draw.route(&world.route_names());
    Ok(Env::new(Arc::new(Geometry::new(world, &cfg.sim)), Arc::new(cfg.sim.clone()), &route)?)
}

/// Runs `job` with the reward source its config names ([`builtin_source`]), calling
/// `on_episode` after every episode.
pub fn train(job: TrainJob, on_episode: &mut dyn FnMut(&EpisodeLog, &Dqn)) -> Result<TrainReport, AgentError> {
    train_with(job, &mut builtin_source, on_episode)
}

/// Creates the run directory if need be and takes the OS advisory lock on `DIR/.lock`,
/// held until the returned file is dropped (or the process dies: the OS releases it, so a
/// killed run never leaves a stale lock). A directory another run holds is an error.
pub fn lock_run_dir(out: &Path) -> Result<std::fs::File, AgentError> {
    std::fs::create_dir_all(out).map_err(|e| AgentError::io(out, e))?;
    let path = out.join(files::LOCK);
    let file = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&path).map_err(|e| AgentError::io(&path, e))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(AgentError::io(out, std::io::Error::new(std::io::ErrorKind::ResourceBusy, "another training run is using this directory (it holds DIR/.lock); wait for it to finish or choose another --out"))),
        Err(std::fs::TryLockError::Error(e)) => Err(AgentError::io(&path, e)),
    }
}

/// Removes the scratch files of atomic writes (`.NAME.PID.tmp` for the run's own file names)
/// that a run killed mid-write left behind. Only called with the lock held, so none of them
/// belongs to a live run. Returns how many were removed.
pub fn remove_stale_scratch(out: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(out) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let ours =
            files::WRITTEN.iter().any(|f| name.strip_prefix('.').and_then(|n| n.strip_prefix(*f)).and_then(|n| n.strip_prefix('.')).and_then(|n| n.strip_suffix(".tmp")).is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())));
        if ours && e.file_type().is_ok_and(|t| t.is_file()) && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Runs `job` with the reward source `make_source` builds, calling `on_episode` after every
/// episode.
///
/// The run holds the lock of its directory ([`lock_run_dir`]) from before it looks for a
/// checkpoint until its last file is written, so two runs into one directory cannot both
/// start fresh and overwrite each other: the second is refused.
pub fn train_with<'s>(job: TrainJob, make_source: &mut SourceFactory<'s>, on_episode: &mut dyn FnMut(&EpisodeLog, &Dqn)) -> Result<TrainReport, AgentError> {
    train_stoppable(job, make_source, &|| false, on_episode)
}

/// [`train_with`] that asks `stop` after every episode: when it says yes the run writes its
/// progress (model, metrics, checkpoint) and ends with [`AgentError::Stopped`], so `--resume`
/// continues it to the same model as an uninterrupted run. The Python package stops here on
/// Ctrl-C.
pub fn train_stoppable<'s>(job: TrainJob, make_source: &mut SourceFactory<'s>, stop: &dyn Fn() -> bool, on_episode: &mut dyn FnMut(&EpisodeLog, &Dqn)) -> Result<TrainReport, AgentError> {
    let out = job.out.clone();
    if out.exists() && !out.is_dir() {
        return Err(AgentError::io(&out, std::io::Error::new(std::io::ErrorKind::AlreadyExists, "exists and is not a directory (--out names the run's directory)")));
    }
    let existed = out.exists();
    let lock = lock_run_dir(&out)?;
    let stale = remove_stale_scratch(&out);
    let mut result = train_locked(job, make_source, stop, on_episode);
    if let Ok(report) = &mut result
        && stale > 0
    {
        report.warnings.push(format!("removed {stale} scratch file(s) of an interrupted write from {}", out.display()));
    }
    if result.is_err() && !existed {
        // A run that failed before writing anything (a bad route, say) leaves no empty
        // directory behind; `remove_dir` refuses one that holds files, which is kept.
        let _ = std::fs::remove_file(out.join(files::LOCK));
        let _ = std::fs::remove_dir(&out);
    }
    drop(lock);
    result
}

/// [`train_with`] once the directory is locked.
fn train_locked<'s>(job: TrainJob, make_source: &mut SourceFactory<'s>, stop: &dyn Fn() -> bool, on_episode: &mut dyn FnMut(&EpisodeLog, &Dqn)) -> Result<TrainReport, AgentError> {
    let out = job.out.clone();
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
    // The environment before any file: a bad route should leave nothing behind.
    let geo = Arc::new(Geometry::new(job.world, &cfg.sim));
    let mut env = Env::new(geo.clone(), Arc::new(cfg.sim.clone()), &job.route)?;
    weights::atomic_write(&out.join(files::CONFIG), cfg.to_toml().as_bytes())?;
    let ctx = SourceContext { config: &cfg, geometry: &geo, route: &job.route, seed: job.seed, episodes_done: dqn.episode, episodes: job.episodes, out: &out };
    let mut source = make_source(&ctx)?;
    let source_name = source.name();
    let every = cfg.agent.checkpoint_every_episodes;
    let t = Instant::now();
    // Denormals flushed for the loop only (see `denormals`); restored before returning.
    let flush = crate::denormals::FlushDenormals::new(cfg.agent.flush_denormals);
    let mut slot = None;
    while dqn.episode < job.episodes {
        // With a [mix], each slot of episodes flies the world and route drawn for it.
        if cfg.mix.is_on() && slot != Some(cfg.mix.slot(dqn.episode)) {
            let s = cfg.mix.slot(dqn.episode);
            env = mix_env(&cfg, job.seed, s)?;
            slot = Some(s);
        }
        let log = dqn.run_episode_with(&mut env, source.as_mut())?;
        on_episode(&log, &dqn);
        if dqn.episode < job.episodes && stop() {
            write_progress(&out, &dqn, &cfg, &world_name, &job.route)?;
            return Err(AgentError::Stopped { episodes: dqn.episode, out: out.clone() });
        }
        if dqn.episode.is_multiple_of(every) && dqn.episode < job.episodes {
            write_progress(&out, &dqn, &cfg, &world_name, &job.route)?;
        }
    }
    drop(flush);
    let wall_s = t.elapsed().as_secs_f64();
    if dqn.episode > job.episodes {
        warnings.push(format!("the checkpoint already holds {} episodes (more than --episodes {})", dqn.episode, job.episodes));
    }
    write_progress(&out, &dqn, &cfg, &world_name, &job.route)?;
    let per_point = cfg.agent.curve_episodes_per_point;
    let title = if cfg.mix.is_on() {
        format!("a mix of {} world kinds, a new draw every {} episodes: DQN training, seed {}, reward: {source_name}", cfg.mix.worlds.len(), cfg.mix.switch_every_episodes, job.seed)
    } else {
        format!("{world_name} / {}: DQN training, seed {}, reward: {source_name}", job.route, job.seed)
    };
    if let Err(e) = plot::reward_curve(&dqn.log, per_point, &title, &out.join(files::CURVE_SVG), &out.join(files::CURVE_PNG)) {
        warnings.push(format!("reward curve not drawn: {e}"));
    }
    drop(source);
    Ok(TrainReport {
        final_reward_per_step: log::recent_reward(&dqn.log, per_point as usize),
        final_handcrafted_per_step: log::recent_handcrafted(&dqn.log, per_point as usize),
        source: source_name,
        config: cfg,
        resumed_from,
        episodes: dqn.episode,
        wall_s,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_locked_run_directory_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let held = lock_run_dir(&out).unwrap();
        // flock locks belong to the open file, so a second open conflicts even in one process.
        let e = lock_run_dir(&out).unwrap_err().to_string();
        assert!(e.contains("another training run is using this directory"), "{e}");
        drop(held);
        lock_run_dir(&out).unwrap();
    }

    #[test]
    fn stale_scratch_files_of_our_names_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let ours = [".checkpoint.bin.4242.tmp", ".model.safetensors.17.tmp", ".metrics.csv.1.tmp"];
        let theirs = [".notes.txt.12.tmp", ".model.safetensors.tmp", "model.safetensors", ".checkpoint.bin.12x.tmp"];
        for n in ours.iter().chain(&theirs) {
            std::fs::write(dir.path().join(n), b"x").unwrap();
        }
        assert_eq!(remove_stale_scratch(dir.path()), ours.len());
        for n in ours {
            assert!(!dir.path().join(n).exists(), "{n}");
        }
        for n in theirs {
            assert!(dir.path().join(n).exists(), "{n}");
        }
    }
}
