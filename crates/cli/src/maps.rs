//! `cinedrone map`: a shaded top-down map of a world and its routes, or of one episode of a
//! policy (actor path, drone path coloured by shot mode, collisions, occluded frames).

use std::path::PathBuf;

use anyhow::{Context, Result};
use cinedrone_render::{MapOptions, draw_map};
use cinedrone_sim::eval::{episode_seed, policy_seed, run_episode};
use clap::Args;

use crate::common::{SceneArgs, load_world, make_env, policy_factory};

#[derive(Args)]
pub struct MapArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Fly one episode with this policy and draw it.
    #[arg(long)]
    policy: Option<String>,
    /// Seed of the episode drawn with --policy (episode 0 of `eval --seed S`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Draw a real flight: the log written by `fly --log DIR` (vehicle path by shot, the
    /// actor as estimated).
    #[arg(long, value_name = "DIR", conflicts_with = "policy")]
    flight: Option<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: MapArgs) -> Result<()> {
    let world = load_world(&a.scene.world)?;
    if let Some(r) = &a.scene.route {
        world.route(r)?;
    }
    let cfg = a.scene.config()?;
    let threshold = cfg.camera.occluded_threshold;
    let mut title = format!("{}{}", world.name, a.scene.route.as_ref().map(|r| format!(" / {r}")).unwrap_or_default());
    let mut steps = None;
    if let Some(p) = &a.policy {
        let make = policy_factory(p)?;
        let planner = cfg.planner.kind.name();
        let mut env = make_env(world.clone(), cfg.clone(), a.scene.route.as_deref())?;
        let mut policy = make();
        let s = run_episode(&mut env, policy.as_mut(), episode_seed(a.seed, 0), policy_seed(a.seed, 0));
        let total: f64 = s.iter().map(|x| x.reward.total).sum();
        let shots: Vec<&str> = s.iter().map(|x| x.shot.name()).collect();
        title = format!("{} / {}: policy {p}, planner {planner}, seed {}: {} -> {:.3} per step", world.name, env.route_name(), a.seed, shots.join(" "), total / s.len() as f64);
        steps = Some(s);
    }
    if let Some(dir) = &a.flight {
        let (_, s) = crate::flight_episode(world.clone(), cfg, dir)?;
        let total: f64 = s.iter().map(|x| x.reward.total).sum();
        let shots: Vec<&str> = s.iter().map(|x| x.shot.name()).collect();
        title = format!("{}: flight {}: {} -> {:.3} per step", world.name, dir.display(), shots.join(" "), total / s.len().max(1) as f64);
        steps = Some(s);
    }
    let opts = MapOptions { route: a.scene.route.as_deref(), episode: steps.as_deref(), occluded_threshold: threshold, title };
    draw_map(&world, &opts, &a.out).with_context(|| format!("drawing the map to {}", a.out.display()))?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
