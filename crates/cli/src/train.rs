//! `cinedrone train`: trains the DQN shot-selection agent (paper Algorithm 1) on one world
//! and route and leaves the run in `--out DIR`: `model.safetensors`, `config.toml` (the
//! resolved config, `[agent]` included), `metrics.csv`, `reward_curve.svg`/`.png` and the
//! resumable `checkpoint.bin`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use cinedrone_agent::config::{RewardSourceKind, files};
use cinedrone_agent::log::recent_reward;
use cinedrone_agent::{TrainConfig, TrainJob};
use cinedrone_planner::PlannerKind;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::common::load_world;

/// The flags of a training run, shared by `train` and `rate`.
#[derive(Args)]
pub struct RunArgs {
    /// Built-in world name or path to a NAME.world.toml file.
    #[arg(long)]
    pub world: String,
    /// Route (default: the world's first route).
    #[arg(long)]
    pub route: Option<String>,
    /// Train until this many episodes are done.
    #[arg(long, default_value_t = 300)]
    pub episodes: u64,
    /// Seed of the run: initial weights, exploration and episode i's start (seeded from it and i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Config file (TOML): the simulator's tables and optional [agent], [raters] and [rate]
    /// tables; absent keys take their defaults. With --resume, the checkpoint's config is
    /// used unless this is given.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Planner (default from the config).
    #[arg(long)]
    pub planner: Option<String>,
    /// Continue the interrupted run in --out from its checkpoint (weights, optimiser, replay,
    /// generator, episode count); it ends with the same model as an uninterrupted run.
    #[arg(long)]
    pub resume: bool,
}

impl RunArgs {
    /// The world, the route (the world's first when not given) and, when a file, a planner or
    /// `reward` is given, the explicit config: without one a fresh run takes the defaults and
    /// a resumed run its checkpoint's.
    pub fn resolve(&self, reward: Option<RewardSourceKind>) -> Result<(cinedrone_world::World, String, Option<TrainConfig>)> {
        anyhow::ensure!(self.episodes >= 1, "--episodes: must be at least 1");
        let world = load_world(&self.world)?;
        let route = match &self.route {
            Some(r) => r.clone(),
            None => world.route_names().into_iter().next().expect("every world has roam"),
        };
        let config = if self.config.is_some() || self.planner.is_some() || reward.is_some() {
            let mut cfg = match &self.config {
                Some(p) => TrainConfig::from_file(p)?,
                None => TrainConfig::default(),
            };
            if let Some(name) = &self.planner {
                cfg.sim.planner.kind = PlannerKind::parse(name).map_err(anyhow::Error::msg)?;
            }
            if let Some(k) = reward {
                cfg.agent.reward_source = k;
            }
            Some(cfg)
        } else {
            None
        };
        Ok((world, route, config))
    }

    /// The job these flags ask for.
    pub fn job(&self, world: cinedrone_world::World, route: &str, config: Option<TrainConfig>) -> TrainJob {
        TrainJob { world, route: route.to_string(), config, seed: self.seed, episodes: self.episodes, out: self.out.clone(), resume: self.resume }
    }
}

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Reward source: handcrafted (the paper's Eq. 1-5) or raters (the synthetic rater panel
    /// of the config's [raters] table; labelled synthetic). Default from the config:
    /// handcrafted. Live human ratings: `cinedrone rate`.
    #[arg(long)]
    reward: Option<String>,
}

pub fn run(args: TrainArgs, stop: &(dyn Fn() -> bool + Sync)) -> Result<()> {
    let reward = match &args.reward {
        Some(r) => match RewardSourceKind::parse(r).map_err(|e| anyhow::anyhow!("--reward: {e}"))? {
            RewardSourceKind::Human => anyhow::bail!("--reward human: live ratings need people watching; run `cinedrone rate`"),
            k => Some(k),
        },
        None => None,
    };
    let a = &args.run;
    let (world, route, config) = a.resolve(reward)?;
    let pb = ProgressBar::new(a.episodes);
    pb.set_style(ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} {elapsed} eta {eta}").expect("valid template").progress_chars("=> "));
    pb.set_prefix("train");
    let job = a.job(world, &route, config);
    let report = cinedrone_agent::train_stoppable(job, &mut cinedrone_agent::run::builtin_source, stop, &mut |log, dqn| {
        if pb.position() == 0 && log.episode > 0 {
            pb.set_position(log.episode);
            pb.reset_eta();
        }
        let window = dqn.cfg.curve_episodes_per_point as usize;
        let label = if dqn.cfg.reward_source == RewardSourceKind::Handcrafted { "reward/step" } else { "rated/step" };
        pb.set_message(format!("{label} {:+.3} (last {window}) eps {:.2}", recent_reward(&dqn.log, window), log.epsilon));
        pb.inc(1);
    })
    .with_context(|| format!("training in {}", a.out.display()))?;
    pb.finish_and_clear();
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let from = report.resumed_from.map(|e| format!(" (resumed at episode {e})")).unwrap_or_default();
    let source = if report.config.agent.reward_source == RewardSourceKind::Handcrafted { String::new() } else { format!(" from {}; hand-crafted reward/step {:.4}", report.source, report.final_handcrafted_per_step) };
    println!(
        "trained {} / {}, planner {}, seed {}: {} episodes{from} in {:.1} s; last {} episodes: reward/step {:.4}{source}",
        a.world,
        route,
        report.config.sim.planner.kind.name(),
        a.seed,
        report.episodes,
        report.wall_s,
        report.config.agent.curve_episodes_per_point,
        report.final_reward_per_step
    );
    println!("wrote {}", [files::MODEL, files::CONFIG, files::METRICS, files::CURVE_SVG, files::CURVE_PNG, files::CHECKPOINT].map(|f| a.out.join(f).display().to_string()).join(", "));
    Ok(())
}
