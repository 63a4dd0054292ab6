//! Glue shared by the subcommands: resolving `--world`, `--config` and `--planner` into the
//! library's types, building environments and policies, and progress bars.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use cinedrone_planner::PlannerKind;
use cinedrone_sim::{BUILTIN_POLICIES, Config, Env, Geometry, Policy, builtin_policy};
use cinedrone_world::{World, generate};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

/// The flags that pick the world, route and simulator config of a command that flies
/// episodes (`eval`, `map`, `film`, `snapshot`).
#[derive(Args)]
pub struct SceneArgs {
    /// Built-in world name or path to a NAME.world.toml file.
    #[arg(long)]
    pub world: String,
    /// Route (default: the world's first route; `roam` for the roaming actor).
    #[arg(long)]
    pub route: Option<String>,
    /// Planner: chomp or direct (default from the config: chomp).
    #[arg(long)]
    pub planner: Option<String>,
    /// Config file (TOML); absent keys take their defaults. A training run's config.toml works
    /// as it is (its `[agent]` table is checked and ignored).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl SceneArgs {
    /// The resolved config: the file (or the defaults) with `--planner` on top.
    pub fn config(&self) -> Result<Config> {
        load_config(self.config.as_ref(), self.planner.as_deref())
    }
}

/// The flags that pick one episode to fly (`film`, `snapshot`).
#[derive(Args)]
pub struct EpisodeArgs {
    /// Policy that picks the shots: random, back, front, left, right, oracle, or a trained
    /// model (a `cinedrone train` output DIR or DIR/model.safetensors). Required unless the
    /// command takes a flight log instead (`film --flight`).
    #[arg(long)]
    pub policy: Option<String>,
    /// Seed of the episode (episode 0 of `eval --seed S`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl EpisodeArgs {
    /// The policy, which the command needs.
    pub fn policy(&self) -> Result<&str> {
        self.policy.as_deref().context("--policy is required (a policy name or a trained model)")
    }
}

/// A built-in world by name, or a world file by path.
pub fn load_world(arg: &str) -> Result<World> {
    let path = Path::new(arg);
    if arg.ends_with(".toml") || path.is_file() {
        return Ok(cinedrone_world::file::load(path)?);
    }
    Ok(generate::builtin(arg)?)
}

/// The config from an optional TOML file, with `--planner` applied on top.
pub fn load_config(file: Option<&PathBuf>, planner: Option<&str>) -> Result<Config> {
    let mut cfg = match file {
        // A training run's config.toml carries an `[agent]` table beside the simulator's; reading
        // it as a training config lets every command take that file as it is.
        Some(p) => cinedrone_agent::TrainConfig::from_file(p)?.sim,
        None => Config::default(),
    };
    if let Some(name) = planner {
        cfg.planner.kind = PlannerKind::parse(name).map_err(anyhow::Error::msg)?;
    }
    Ok(cfg)
}

/// An environment on `route` (the world's first route when `None`).
pub fn make_env(world: World, cfg: Config, route: Option<&str>) -> Result<Env> {
    let route = match route {
        Some(r) => r.to_string(),
        None => world.route_names().into_iter().next().expect("every world has roam"),
    };
    let geo = Arc::new(Geometry::new(world, &cfg));
    Ok(Env::new(geo, Arc::new(cfg), &route)?)
}

/// A factory for the policy named `name`: a built-in, or a trained model (a `cinedrone
/// train` output directory or its `model.safetensors`), loaded once and cloned per episode.
pub fn policy_factory(name: &str) -> Result<Box<dyn Fn() -> Box<dyn Policy> + Sync>> {
    // `oracle:panel-a`, `oracle:panel-b`, `oracle:panel=FILE`: the exact best sequence by a
    // synthetic panel's noise-free opinion (a diagnosis of rater-trained policies).
    if let Some(panel) = name.strip_prefix("oracle:panel-").or_else(|| name.strip_prefix("oracle:panel=")) {
        let raters = crate::eval::panel_config(panel).with_context(|| format!("policy '{name}'"))?;
        let name = name.to_string();
        return Ok(Box::new(move || {
            let (raters, reward) = (raters.clone(), cinedrone_sim::Config::default().reward);
            let score: cinedrone_sim::policy::StepScore = std::sync::Arc::new(move |step| crate::reward::panel_step_reward(&raters, &reward, step));
            Box::new(cinedrone_sim::policy::ScoredOracle::new(&name, score)) as Box<dyn Policy>
        }));
    }
    // `lookahead[-K][-dD][-qP]:DIR`: a trained model that first flies every sequence of the
    // next D shots (2 by default) through K guesses of the actor (1 by default);
    // `lookahead:greedy` without a model.
    if let Some(parsed) = cinedrone_agent::lookahead::parse_name(name) {
        let (search, model) = parsed.map_err(anyhow::Error::msg)?;
        let net = if model == "greedy" { None } else { Some(cinedrone_agent::DqnPolicy::load(Path::new(model)).with_context(|| format!("loading policy '{name}'"))?) };
        let policy = cinedrone_agent::LookaheadPolicy::new(net, search, name);
        return Ok(Box::new(move || Box::new(policy.clone()) as Box<dyn Policy>));
    }
    if builtin_policy(name).is_none() {
        if cinedrone_agent::policy::looks_like_model(name) {
            let policy = cinedrone_agent::DqnPolicy::load(Path::new(name)).with_context(|| format!("loading policy '{name}'"))?;
            return Ok(Box::new(move || Box::new(policy.clone()) as Box<dyn Policy>));
        }
        bail!("unknown policy '{name}' (policies: {}, or a trained model: a `cinedrone train` output directory or a .safetensors file, or lookahead[-K][-dD][-qP]:MODEL)", BUILTIN_POLICIES.join(", "));
    }
    let name = name.to_string();
    Ok(Box::new(move || builtin_policy(&name).expect("checked above")))
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed} eta {eta}").expect("valid template").progress_chars("=> "));
    pb.set_message(what.to_string());
    pb
}

/// Writes text to a file atomically, with context.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    use std::io::Write;
    // The error already names the file.
    Ok(cinedrone_world::file::atomic_write(path, |w| w.write_all(text.as_bytes()))?)
}

/// A token given as a value (a flag, or its environment variable) or as a file (its first
/// line, trimmed: a file keeps it out of `ps` and of the shell's history). `None` if neither.
pub fn token_arg(value: Option<&str>, file: Option<&Path>, flag: &str) -> Result<Option<String>> {
    match (value, file) {
        (Some(t), _) => Ok(Some(t.to_string())),
        (None, Some(path)) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("{flag}-file {}: cannot read", path.display()))?;
            let token = text.lines().next().unwrap_or("").trim().to_string();
            anyhow::ensure!(!token.is_empty(), "{flag}-file {}: empty (the token is its first line)", path.display());
            Ok(Some(token))
        }
        (None, None) => Ok(None),
    }
}
