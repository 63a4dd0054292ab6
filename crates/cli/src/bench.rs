//! `cinedrone bench`: speed figures as ratios — the real-time factor of the simulation
//! (simulated seconds per wall second, one thread).

use std::time::Instant;

use anyhow::{Result, bail};
use cinedrone_planner::PlannerKind;
use cinedrone_sim::Config;
use cinedrone_sim::eval::{episode_seed, run_episode};
use cinedrone_sim::policy::RandomPolicy;
use clap::Args;

use crate::common::{load_world, make_env, progress};

#[derive(Args)]
pub struct BenchArgs {
    /// What to measure: sim.
    what: String,
    /// Episodes per world.
    #[arg(long, default_value_t = 40)]
    episodes: u64,
    /// Planner.
    #[arg(long, default_value = "direct")]
    planner: String,
}

pub fn run(a: BenchArgs) -> Result<()> {
    match a.what.as_str() {
        "sim" => bench_sim(&a),
        other => bail!("unknown benchmark '{other}' (benchmarks: sim)"),
    }
}

/// Real-time factor of whole episodes with the random policy on one thread.
fn bench_sim(a: &BenchArgs) -> Result<()> {
    let kind = PlannerKind::parse(&a.planner).map_err(anyhow::Error::msg)?;
    let cases = [("blockworld-train", "path"), ("bigmap", "long"), ("neighborhood", "train"), ("bigmap", "roam")];
    println!("real-time factor, planner {}, one thread, random policy, {} episodes each", kind.name(), a.episodes);
    println!("{:<18} {:<8} {:>12} {:>10} {:>14}", "world", "route", "simulated s", "wall s", "real-time x");
    let (mut sim_total, mut wall_total) = (0.0, 0.0);
    for (w, r) in cases {
        let mut cfg = Config::default();
        cfg.planner.kind = kind;
        let tick = cfg.time.tick_s;
        let mut env = make_env(load_world(w)?, cfg, Some(r))?;
        let pb = progress(a.episodes, w);
        let mut policy = RandomPolicy::default();
        let mut frames = 0usize;
        let t = Instant::now();
        for i in 0..a.episodes {
            let steps = run_episode(&mut env, &mut policy, episode_seed(7, i), i);
            frames += steps.iter().map(|s| s.frames.len()).sum::<usize>();
            pb.inc(1);
        }
        let wall = t.elapsed().as_secs_f64();
        pb.finish_and_clear();
        let sim = frames as f64 * tick;
        sim_total += sim;
        wall_total += wall;
        println!("{:<18} {:<8} {:>12.0} {:>10.3} {:>14.0}", w, r, sim, wall, sim / wall);
    }
    println!("{:<18} {:<8} {:>12.0} {:>10.3} {:>14.0}", "all", "", sim_total, wall_total, sim_total / wall_total);
    Ok(())
}
