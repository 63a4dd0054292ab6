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
    /// Built-in world name or path to a NAME.world.toml file (required unless a --preset
    /// names one).
    #[arg(long)]
    pub world: Option<String>,
    /// Route (default: the preset's, else the world's first route).
    #[arg(long)]
    pub route: Option<String>,
    /// Train until this many episodes are done (default: the preset's, else 300).
    #[arg(long)]
    pub episodes: Option<u64>,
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

/// A named training setup: world, route, episodes and config in one word
/// (`train --preset NAME`). Flags given beside it win; a `--config` file is laid over its
/// config key by key.
pub struct Preset {
    /// The name `--preset` takes.
    pub name: &'static str,
    /// What it is for.
    pub about: &'static str,
    /// World.
    pub world: &'static str,
    /// Route.
    pub route: &'static str,
    /// Episodes.
    pub episodes: u64,
    /// The config (TOML).
    pub config: &'static str,
}

/// The presets.
pub const PRESETS: &[Preset] = &[
    Preset { name: "paper", about: "the paper's DQN on its training map (the reproduction default)", world: "blockworld-train", route: "path", episodes: 300, config: "" },
    Preset {
        name: "generalist",
        about: "a director for worlds it has never seen: generated layouts of every kind, a fresh one every few episodes, fixed and roaming routes (issue 25)",
        world: "blockworld-train",
        route: "path",
        episodes: GENERALIST_EPISODES,
        config: include_str!("../presets/generalist.toml"),
    },
];

/// Episodes of the `generalist` preset.
pub const GENERALIST_EPISODES: u64 = 3000;

/// The preset called `name`.
pub fn preset(name: &str) -> Result<&'static Preset> {
    PRESETS.iter().find(|p| p.name == name).with_context(|| format!("--preset {name}: unknown preset ({})", PRESETS.iter().map(|p| p.name).collect::<Vec<_>>().join(", ")))
}

/// A preset's config with a user's config file laid over it, key by key within each table.
fn preset_config(p: &Preset, file: Option<&std::path::Path>) -> Result<TrainConfig> {
    let mut table: toml::Table = p.config.parse().with_context(|| format!("preset {}: its config", p.name))?;
    let Some(file) = file else {
        return TrainConfig::from_toml(p.config, None).with_context(|| format!("preset {}", p.name));
    };
    let text = std::fs::read_to_string(file).with_context(|| format!("{}: cannot read", file.display()))?;
    let user: toml::Table = text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", file.display(), e.message()))?;
    for (k, v) in user {
        match (table.get_mut(&k), v) {
            (Some(toml::Value::Table(base)), toml::Value::Table(over)) => base.extend(over),
            (_, v) => {
                table.insert(k, v);
            }
        }
    }
    Ok(TrainConfig::from_toml(&toml::to_string(&table).expect("a TOML table serialises"), Some(file))?)
}

/// What a run's flags resolve to.
pub struct Resolved {
    /// The world.
    pub world: cinedrone_world::World,
    /// The route.
    pub route: String,
    /// The explicit config (`None`: the defaults, or a resumed run's checkpoint's).
    pub config: Option<TrainConfig>,
    /// Episodes.
    pub episodes: u64,
}

impl RunArgs {
    /// The world, the route (the preset's, else the world's first), the episodes and, when a
    /// preset, a file, a planner or `reward` is given, the explicit config: without one a
    /// fresh run takes the defaults and a resumed run its checkpoint's.
    pub fn resolve(&self, reward: Option<RewardSourceKind>, preset: Option<&Preset>) -> Result<Resolved> {
        let episodes = self.episodes.or(preset.map(|p| p.episodes)).unwrap_or(300);
        anyhow::ensure!(episodes >= 1, "--episodes: must be at least 1");
        let world_name = self.world.as_deref().or(preset.map(|p| p.world)).context("--world is required (or a --preset that names one)")?;
        let world = load_world(world_name)?;
        let route = match (&self.route, preset) {
            (Some(r), _) => r.clone(),
            (None, Some(p)) if self.world.is_none() => p.route.to_string(),
            _ => world.route_names().into_iter().next().expect("every world has roam"),
        };
        let config = if preset.is_some() || self.config.is_some() || self.planner.is_some() || reward.is_some() {
            let mut cfg = match (preset, &self.config) {
                (Some(p), f) => preset_config(p, f.as_deref())?,
                (None, Some(p)) => TrainConfig::from_file(p)?,
                (None, None) => TrainConfig::default(),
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
        Ok(Resolved { world, route, config, episodes })
    }

    /// The job these flags ask for.
    pub fn job(&self, r: Resolved) -> TrainJob {
        TrainJob { world: r.world, route: r.route, config: r.config, seed: self.seed, episodes: r.episodes, out: self.out.clone(), resume: self.resume }
    }
}

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Reward source: handcrafted (the paper's Eq. 1-5), raters (the synthetic rater panel
    /// of the config's [raters] table; labelled synthetic) or model:RM (a reward model file
    /// from `cinedrone reward fit`). Default from the config: handcrafted. Live human
    /// ratings: `cinedrone rate`.
    #[arg(long)]
    reward: Option<String>,
    #[command(flatten)]
    assist: AssistArgs,
    /// A named setup of world, route, episodes and config: `paper` (the paper's DQN on its
    /// training map) or `generalist` (many generated worlds, for worlds never seen).
    #[arg(long)]
    preset: Option<String>,
}

/// `--assist --budget N --query Q`: ask raters only where a reward model is unsure.
#[derive(Args)]
pub struct AssistArgs {
    /// Ask the raters only where a reward model is unsure, and let the model reward the
    /// other steps (the config's [assist] table; `train` needs --reward raters). Writes
    /// DIR/reward_model.json and DIR/assist.csv.
    #[arg(long)]
    pub assist: bool,
    /// With --assist: most steps the raters are asked to rate.
    #[arg(long, requires = "assist")]
    pub budget: Option<usize>,
    /// With --assist: which steps to ask, `uncertain` (the model's doubt) or `random`.
    #[arg(long, requires = "assist")]
    pub query: Option<String>,
}

impl AssistArgs {
    /// Lays the flags over `cfg`'s [assist] table and checks it.
    pub fn apply(&self, cfg: &mut TrainConfig) -> Result<()> {
        if let Some(b) = self.budget {
            anyhow::ensure!(b >= 1, "--budget: must be at least 1 rating");
            cfg.assist.budget = b;
        }
        anyhow::ensure!(cfg.assist.budget >= 1, "--assist needs --budget N (or [assist] budget in the config)");
        if let Some(q) = &self.query {
            cfg.assist.query = match q.as_str() {
                "uncertain" => cinedrone_agent::assist::Query::Uncertain,
                "random" => cinedrone_agent::assist::Query::Random,
                _ => anyhow::bail!("--query {q}: must be `uncertain` or `random`"),
            };
        }
        cfg.validate()?;
        Ok(())
    }
}

/// `--reward NAME` or `--reward model:RM`: the source, and the model file of the latter.
pub fn parse_reward(r: Option<&str>) -> Result<(Option<RewardSourceKind>, Option<String>)> {
    let Some(r) = r else { return Ok((None, None)) };
    if let Some(path) = r.strip_prefix("model:") {
        anyhow::ensure!(!path.is_empty(), "--reward model:RM: name the reward model's file after `model:`");
        // Read it now, so a bad file is refused before the run directory is made.
        cinedrone_agent::assist::load_model(std::path::Path::new(path)).with_context(|| format!("--reward {r}"))?;
        return Ok((Some(RewardSourceKind::Model), Some(path.to_string())));
    }
    match RewardSourceKind::parse(r).map_err(|e| anyhow::anyhow!("--reward: {e}"))? {
        RewardSourceKind::Human => anyhow::bail!("--reward human: live ratings need people watching; run `cinedrone rate`"),
        RewardSourceKind::Model => anyhow::bail!("--reward model: name the file, as --reward model:RM"),
        k => Ok((Some(k), None)),
    }
}

pub fn run(args: TrainArgs, stop: &(dyn Fn() -> bool + Sync)) -> Result<()> {
    let (reward, model_file) = parse_reward(args.reward.as_deref())?;
    let a = &args.run;
    let preset = args.preset.as_deref().map(preset).transpose()?;
    let mut resolved = a.resolve(reward, preset)?;
    if let (Some(cfg), Some(f)) = (resolved.config.as_mut(), &model_file) {
        cfg.agent.reward_model = Some(f.clone());
    }
    if args.assist.assist {
        let cfg = resolved.config.get_or_insert_with(TrainConfig::default);
        anyhow::ensure!(cfg.agent.reward_source == RewardSourceKind::Raters, "--assist asks raters: it needs --reward raters (people: `cinedrone rate --assist`)");
        args.assist.apply(cfg)?;
    }
    let (world_name, route, episodes) = (resolved.world.name.clone(), resolved.route.clone(), resolved.episodes);
    let mix = resolved.config.as_ref().is_some_and(|c| c.mix.is_on());
    let pb = ProgressBar::new(episodes);
    pb.set_style(ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} {elapsed} eta {eta}").expect("valid template").progress_chars("=> "));
    pb.set_prefix("train");
    let job = a.job(resolved);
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
    let scene = if mix { format!("a mix of worlds ({})", report.config.mix.worlds.join(", ")) } else { format!("{world_name} / {route}") };
    println!(
        "trained {scene}, planner {}, seed {}: {} episodes{from} in {:.1} s; last {} episodes: reward/step {:.4}{source}",
        report.config.sim.planner.kind.name(),
        a.seed,
        report.episodes,
        report.wall_s,
        report.config.agent.curve_episodes_per_point,
        report.final_reward_per_step
    );
    println!("wrote {}", [files::MODEL, files::CONFIG, files::METRICS, files::CURVE_SVG, files::CURVE_PNG, files::CHECKPOINT].map(|f| a.out.join(f).display().to_string()).join(", "));
    if report.config.assist.is_on() {
        // What the loop asked, from its own record.
        let c = cinedrone_agent::assist::read_counts(&a.out)?;
        let (asked, model) = (c.asked, c.model);
        println!(
            "asked the raters {asked} of {} steps (budget {}); the reward model rewarded {model}; wrote {} and {}",
            c.steps,
            report.config.assist.budget,
            a.out.join(cinedrone_agent::assist::files::MODEL).display(),
            a.out.join(cinedrone_agent::assist::files::DECISIONS).display()
        );
    }
    Ok(())
}
