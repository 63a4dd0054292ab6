//! `cinedrone bench`: speed figures as ratios — the real-time factor of the simulation
//! (simulated seconds per wall second, one thread), and with `render` the camera renderer's
//! frames per second against a 15 fps clip.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use cinedrone_planner::PlannerKind;
use cinedrone_sim::Config;
use cinedrone_sim::eval::{episode_seed, run_episode};
use cinedrone_sim::policy::RandomPolicy;
use clap::Args;

use crate::common::{load_world, make_env, progress};

#[derive(Args)]
pub struct BenchArgs {
    /// What to measure: sim (real-time factor), planner (CHOMP plans per second, real-time
    /// factor against direct), render (camera frames per second), or agent (DQN update and
    /// forward pass), or rate (the rating server under concurrent raters), oracle (branch and
    /// bound against exhaustive search), or lookahead (a lookahead director's decision time).
    what: String,
    /// `bench rate`: concurrent raters.
    #[arg(long, default_value_t = 50)]
    raters: usize,
    /// `bench rate`: ratings per rater.
    #[arg(long, default_value_t = 200)]
    ratings: usize,
    /// Episodes per world.
    #[arg(long, default_value_t = 40)]
    episodes: u64,
    /// Planner.
    #[arg(long, default_value = "direct")]
    planner: String,
    /// `bench agent`: also write the minibatches it timed on episode states to this
    /// SafeTensors file, for the PyTorch twin (`scripts/torch-bench-batches.py`).
    #[arg(long)]
    batches_out: Option<std::path::PathBuf>,
}

pub fn run(a: BenchArgs) -> Result<()> {
    match a.what.as_str() {
        "sim" => bench_sim(&a),
        "planner" => bench_planner(&a),
        "render" => crate::film::bench_render(),
        "agent" => bench_agent(&a),
        #[cfg(feature = "web")]
        "rate" => crate::rate::bench_rate(a.raters.max(1), a.ratings.max(1)),
        #[cfg(not(feature = "web"))]
        "rate" => bail!("`bench rate` is not in this build (it needs the 'web' feature); run it with the cinedrone binary"),
        "oracle" => bench_oracle(&a),
        "lookahead" => bench_lookahead(&a),
        other => bail!("unknown benchmark '{other}' (benchmarks: sim, planner, render, agent, rate, oracle, lookahead)"),
    }
}

/// The oracle's branch and bound against the plain exhaustive search, on the same episode
/// starts, in one run: wall time of each (both use every core), and a check that both give
/// the same return and sequence.
fn bench_oracle(a: &BenchArgs) -> Result<()> {
    use cinedrone_sim::policy::{best_sequence, best_sequence_exhaustive};
    let cases = [("blockworld-train", "path"), ("neighborhood", "roam")];
    let n = a.episodes.max(1);
    println!("oracle: branch and bound against exhaustive search, planner {}, {n} episode starts each (seed 7)", a.planner);
    println!("{:<18} {:<8} {:>14} {:>14} {:>9} {:>10}", "world", "route", "exhaustive s", "b&b s", "speed-up", "identical");
    let kind = PlannerKind::parse(&a.planner).map_err(anyhow::Error::msg)?;
    for (w, r) in cases {
        let mut cfg = Config::default();
        cfg.planner.kind = kind;
        let mut env = make_env(load_world(w)?, cfg, Some(r))?;
        let pb = progress(2 * n, w);
        let (mut t_ex, mut t_bb, mut same) = (0.0, 0.0, 0usize);
        for i in 0..n {
            env.reset(episode_seed(7, i));
            let t = Instant::now();
            let ex = best_sequence_exhaustive(&env);
            t_ex += t.elapsed().as_secs_f64();
            pb.inc(1);
            let t = Instant::now();
            let bb = best_sequence(&env);
            t_bb += t.elapsed().as_secs_f64();
            pb.inc(1);
            same += (ex.0.to_bits() == bb.0.to_bits() && ex.1 == bb.1) as usize;
        }
        pb.finish_and_clear();
        println!("{:<18} {:<8} {:>14.2} {:>14.2} {:>8.1}x {:>6}/{}", w, r, t_ex, t_bb, t_ex / t_bb, same, n);
    }
    Ok(())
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

/// What a lookahead director's search costs: wall time per decision of
/// `lookahead-K-dD:greedy` (the network's forward pass adds microseconds) for K guesses and
/// depth D (the default is K = 2, D = 2), its K·(4 + … + 4^D) flown steps spread over every core, against a decision of a policy that does not search (the step
/// itself, one thread), on the same episodes. A flight makes one decision every 6 s.
fn bench_lookahead(a: &BenchArgs) -> Result<()> {
    use cinedrone_agent::lookahead::{LookaheadPolicy, Search};
    let kind = PlannerKind::parse(&a.planner).map_err(anyhow::Error::msg)?;
    let n = a.episodes.max(1);
    let (w, r) = ("neighborhood", "roam");
    let mut cfg = Config::default();
    cfg.planner.kind = kind;
    let mut env = make_env(load_world(w)?, cfg, Some(r))?;
    println!("lookahead: wall time per decision, {w} / {r}, planner {}, the search on {} threads, {n} episodes each (seed 7)", kind.name(), rayon::current_num_threads());
    println!("{:<22} {:>10} {:>14} {:>12}", "policy", "decisions", "ms / decision", "x no search");
    let mut time = |policy: &mut dyn cinedrone_sim::Policy| {
        let (mut decisions, t) = (0usize, Instant::now());
        for i in 0..n {
            decisions += run_episode(&mut env, policy, episode_seed(7, i), i).len();
        }
        (decisions, t.elapsed().as_secs_f64() / decisions.max(1) as f64)
    };
    let (d0, base) = time(&mut RandomPolicy::default());
    println!("{:<22} {:>10} {:>14.2} {:>12.1}", "random (no search)", d0, base * 1e3, 1.0);
    for (k, depth) in [(1, 1), (1, 2), (4, 1), (2, 2), (4, 2), (1, 3)] {
        let name = format!("lookahead-{k}-d{depth}:greedy");
        let (d, per) = time(&mut LookaheadPolicy::new(None, Search { guesses: k, depth, ..Search::default() }, &name));
        println!("{:<22} {:>10} {:>14.2} {:>12.1}", name, d, per * 1e3, per / base);
    }
    Ok(())
}

/// Transitions and states of `episodes` random-policy episodes on each of the three
/// built-in worlds' main routes (seeds from 13): what training stores and a flight decides
/// on, with the crops' ground (zero) as the worlds have it.
fn episode_transitions(episodes: u64) -> Result<Vec<cinedrone_agent::replay::Transition>> {
    use cinedrone_agent::net::State;
    use cinedrone_agent::replay::Transition;
    let mut out = vec![];
    for (w, r) in [("blockworld-train", "path"), ("bigmap", "long"), ("neighborhood", "train")] {
        let mut env = make_env(load_world(w)?, Config::default(), Some(r))?;
        let mut policy = RandomPolicy::default();
        for i in 0..episodes {
            let mut s = State::from(&env.reset(episode_seed(13, i)));
            cinedrone_sim::Policy::reset(&mut policy, i);
            loop {
                let shot = cinedrone_sim::Policy::act(&mut policy, &env.observe());
                let o = env.step(shot);
                let s2 = State::from(&o.obs);
                out.push(Transition { s, a: shot.index() as u8, r: o.reward as f32, s2, done: o.done() });
                s = s2;
                if o.done() {
                    break;
                }
            }
        }
    }
    Ok(out)
}

/// The DQN's speed on one thread: one minibatch update (batch 32 and 256) by each learner
/// (and by each vector kernel of the fused one) and one single-state forward pass, first on
/// synthetic states, then on states from episodes (the kernels skip zero inputs, and a
/// world's crops are mostly ground). Updates: the median of 200 timed updates; forward
/// passes: the median of 20 blocks of 1,000 (one pass is too short to time alone).
fn bench_agent(a: &BenchArgs) -> Result<()> {
    use cinedrone_agent::config::LearnerKind;
    use cinedrone_agent::net::Kernel;
    use cinedrone_agent::speed;
    println!("DQN speed, one thread, default network ({} parameters)", speed::num_params());
    println!("synthetic states (crop cells non-zero with probability 0.3):");
    for batch in [32, 256] {
        for (learner, name) in [(LearnerKind::Fused, "fused, the default"), (LearnerKind::Burn, "burn Flex CPU backend")] {
            println!("update, batch {batch:<4} {:>10.3} ms  ({name})", speed::update_time(learner, batch, 200).as_secs_f64() * 1e3);
        }
        // The vector kernels a CPU with fewer features would run (the baseline's multiply-adds
        // are libm calls: correct, far slower, not timed here).
        for k in [Kernel::Avx2, Kernel::Avx512].into_iter().filter(|k| k.available()) {
            println!("update, batch {batch:<4} {:>10.3} ms  (fused, {} kernel)", speed::fused_update_time_with(batch, 200, k).as_secs_f64() * 1e3, k.name());
        }
    }
    println!("forward, 1 state     {:>10.2} us  (burn)", speed::forward_time(20_000).as_secs_f64() * 1e6);
    println!("forward, 1 state     {:>10.2} us  (plain Rust copy of the weights: what the policy uses)", speed::fast_forward_time(20_000).as_secs_f64() * 1e6);
    for k in [Kernel::Baseline, Kernel::Avx2, Kernel::Avx512].into_iter().filter(|k| k.available()) {
        println!("forward, 1 state     {:>10.2} us  (plain Rust, {} kernel)", speed::fast_forward_time_with(20_000, k).as_secs_f64() * 1e6, k.name());
    }
    let data = episode_transitions(a.episodes)?;
    let states: Vec<_> = data.iter().map(|t| t.s).collect();
    println!(
        "episode states ({} transitions of {} random-policy episodes on each of blockworld-train, bigmap, neighborhood; {:.0} % of crop cells zero); 16 minibatches drawn with seed 17:",
        data.len(),
        a.episodes,
        speed::zero_share(&states) * 100.0
    );
    let pools: Vec<_> = [32, 256].iter().map(|&b| speed::draw_batches(&data, b, 16, 17)).collect();
    for pool in &pools {
        let batch = pool[0].len();
        for (learner, name) in [(LearnerKind::Fused, "fused, the default"), (LearnerKind::Burn, "burn Flex CPU backend")] {
            println!("update, batch {batch:<4} {:>10.3} ms  ({name})", speed::update_time_on(learner, pool, 200).as_secs_f64() * 1e3);
        }
    }
    for k in [Kernel::Baseline, Kernel::Avx2, Kernel::Avx512].into_iter().filter(|k| k.available()) {
        println!("forward, 1 state     {:>10.2} us  (plain Rust, {} kernel)", speed::fast_forward_time_on(&states, 20_000, k).as_secs_f64() * 1e6, k.name());
    }
    if let Some(path) = &a.batches_out {
        speed::write_batches(path, &pools).with_context(|| format!("writing the minibatches to {}", path.display()))?;
        println!("minibatches written to {}", path.display());
    }
    Ok(())
}

/// CHOMP's plans per second on requests (and warm starts) captured from real episodes, and
/// the real-time factor of the whole simulation with CHOMP against the direct planner.
fn bench_planner(a: &BenchArgs) -> Result<()> {
    use cinedrone_planner::{Planner, Scene};
    use cinedrone_sim::Shot;
    let cases = [("blockworld-train", "path"), ("bigmap", "long"), ("neighborhood", "train")];
    println!("CHOMP plans on one thread: requests and warm starts captured every decision step of {} random-policy episodes per world", a.episodes);
    println!("{:<18} {:<6} {:>8} {:>12} {:>12} {:>11} {:>11} {:>10}", "world", "route", "plans", "µs per plan", "plans per s", "iterations", "evaluations", "final J");
    let (mut plans_total, mut secs_total) = (0usize, 0.0f64);
    for (w, r) in cases {
        let mut env = make_env(load_world(w)?, Config::default(), Some(r))?;
        let mut captured = vec![];
        let mut policy = RandomPolicy::default();
        for i in 0..a.episodes {
            env.reset(episode_seed(11, i));
            cinedrone_sim::Policy::reset(&mut policy, i);
            loop {
                let obs = env.observe();
                let shot: Shot = cinedrone_sim::Policy::act(&mut policy, &obs);
                let out = env.step(shot);
                if out.done() {
                    break;
                }
                captured.push((env.planner().clone(), env.plan_request()));
            }
        }
        let geo = env.geometry().clone();
        let scene = Scene { map: &geo.world.map, df: &geo.df };
        let reps = 5;
        let t = Instant::now();
        for _ in 0..reps {
            for (planner, req) in &captured {
                let mut p = planner.clone();
                std::hint::black_box(p.plan(&scene, &req.as_request()));
            }
        }
        let secs = t.elapsed().as_secs_f64();
        // What a plan took, counted on one more pass outside the timing: iterations,
        // evaluations of J that read the distance field, and the mean J it ended at (the
        // line search's quality on the same requests).
        let (mut iterations, mut evaluations, mut final_cost) = (0u64, 0u64, 0.0f64);
        for (planner, req) in &captured {
            if let cinedrone_planner::AnyPlanner::Chomp(p) = planner {
                let mut p = p.clone();
                p.plan(&scene, &req.as_request());
                iterations += p.stats().iterations as u64;
                evaluations += p.stats().evaluations as u64;
                final_cost += p.stats().final_cost;
            }
        }
        let per = |v: u64| v as f64 / captured.len().max(1) as f64;
        let n = captured.len() * reps;
        plans_total += n;
        secs_total += secs;
        println!("{:<18} {:<6} {:>8} {:>12.1} {:>12.0} {:>11.2} {:>11.2} {:>10.2}", w, r, n, secs / n as f64 * 1e6, n as f64 / secs, per(iterations), per(evaluations), final_cost / captured.len().max(1) as f64);
    }
    println!("{:<18} {:<6} {:>8} {:>12.1} {:>12.0}", "all", "", plans_total, secs_total / plans_total as f64 * 1e6, plans_total as f64 / secs_total);
    println!();
    for planner in ["direct", "chomp"] {
        bench_sim(&BenchArgs { what: "sim".into(), episodes: a.episodes, planner: planner.into(), raters: 0, ratings: 0, batches_out: None })?;
        println!();
    }
    Ok(())
}
