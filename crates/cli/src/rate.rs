//! `cinedrone rate`: a DQN training run whose reward is live star ratings from people in a
//! browser (paper §III-C), and `cinedrone bench rate`, the rating server under load.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use cinedrone_agent::config::files;
use cinedrone_agent::log::{recent_handcrafted, recent_reward};
use cinedrone_agent::{TrainConfig, TrainJob};
use cinedrone_web::rate::{RateOptions, Served};
use clap::Args;

use crate::common::load_world;
use crate::train::RunArgs;

#[derive(Args)]
pub struct RateArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Address to listen on; anything but loopback prints a warning (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: SocketAddr,
    /// Access token (8-128 of [A-Za-z0-9_-]); a random one when absent. A flag shows in
    /// `ps`: prefer the CINEDRONE_TOKEN environment variable or --token-file.
    #[arg(long, env = "CINEDRONE_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    token: Option<String>,
    /// A file holding the access token (its first line).
    #[arg(long)]
    token_file: Option<std::path::PathBuf>,
    /// Simulated seconds per wall second while a step plays (default 1.0, as the paper).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    #[command(flatten)]
    assist: crate::train::AssistArgs,
}

pub fn run(args: RateArgs) -> Result<()> {
    let mut r = args.run.resolve(None, None)?;
    if args.assist.assist {
        // People are asked only the steps a reward model is unsure of.
        let cfg = r.config.get_or_insert_with(cinedrone_agent::TrainConfig::default);
        cfg.agent.reward_source = cinedrone_agent::config::RewardSourceKind::Human;
        args.assist.apply(cfg)?;
    }
    let (world_name, route) = (r.world.name.clone(), r.route.clone());
    let a = &args;
    // The [rate] table is checked here, where the file's name is known.
    if let Some(cfg) = &r.config {
        anyhow::ensure!(!cfg.mix.is_on(), "{}: mix: a rating run films one world and route (people rate what they watch); leave [mix] out", a.run.config.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "--config".into()));
        cinedrone_web::rate::RateConfig::from_train(cfg).map_err(|mut e| {
            e.path = a.run.config.clone();
            e
        })?;
    }
    let token = crate::common::token_arg(a.token.as_deref(), a.token_file.as_deref(), "--token")?.unwrap_or_else(cinedrone_web::auth::random_token);
    if let Some(w) = cinedrone_web::auth::bind_warning(&a.bind) {
        eprintln!("{w}");
    }
    let opts = RateOptions { bind: a.bind, token, speed: a.speed, clock: Default::default() };
    let job = a.run.job(r);
    let report = cinedrone_web::rate::run(
        job,
        &opts,
        &mut |served: &Served, _hub| {
            // The URL on stdout (and flushed) is what scripts and tests wait for.
            println!("rating page: {}", served.url);
            for other in &served.urls[1..] {
                println!("        also: {other}");
            }
            let api = served.url.split('?').next().unwrap_or(&served.url);
            println!("api: {api}api/status (token as ?token= or Authorization: Bearer)");
            use std::io::Write;
            let _ = std::io::stdout().flush();
        },
        &mut |log, dqn| {
            let w = dqn.cfg.curve_episodes_per_point as usize;
            eprintln!(
                "episode {}: {} steps, {} rated, rated reward/step {:+.3}, hand-crafted {:+.3} (last {w}: {:+.3} / {:+.3})",
                log.episode + 1,
                log.steps,
                log.rated_steps,
                log.mean_reward_per_step(),
                log.mean_handcrafted_per_step(),
                recent_reward(&dqn.log, w),
                recent_handcrafted(&dqn.log, w)
            );
        },
    )
    .with_context(|| format!("rating run in {}", a.run.out.display()))?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let from = report.resumed_from.map(|e| format!(" (resumed at episode {e})")).unwrap_or_default();
    println!(
        "trained {} / {} from human ratings, seed {}: {} episodes{from} in {:.1} s; last {} episodes: rated reward/step {:.4}, hand-crafted {:.4}",
        world_name, route, a.run.seed, report.episodes, report.wall_s, report.config.agent.curve_episodes_per_point, report.final_reward_per_step, report.final_handcrafted_per_step
    );
    println!("wrote {}", [files::MODEL, files::CONFIG, files::METRICS, files::CURVE_SVG, files::CURVE_PNG, files::CHECKPOINT, "ratings.sqlite"].map(|f| a.run.out.join(f).display().to_string()).join(", "));
    Ok(())
}

/// `bench rate`: `raters` concurrent raters, each rating `per_rater` steps through the HTTP
/// API of a real rating run (real training, real SQLite, real server on loopback) at a high
/// `--speed`; then every acknowledged rating is looked up in the database.
pub fn bench_rate(raters: usize, per_rater: usize) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("cinedrone-bench-rate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // Every present rater rates every step: the window only matters if one stalls.
    let mut cfg = TrainConfig { rate: cinedrone_web::rate::RateConfig { window_s: 60.0, ..Default::default() }.to_table(), ..TrainConfig::default() };
    cfg.agent.checkpoint_every_episodes = 10;
    let steps = cfg.sim.time.steps_per_episode as usize;
    let episodes = (per_rater.div_ceil(steps) * 3) as u64;
    let job = TrainJob { world: load_world("blockworld-train")?, route: "path".into(), config: Some(cfg), seed: 1, episodes, out: dir.clone(), resume: false };
    let token = cinedrone_web::auth::random_token();
    let opts = RateOptions { bind: "127.0.0.1:0".parse().unwrap(), token: token.clone(), speed: 1000.0, clock: Default::default() };
    println!("bench rate: {raters} concurrent raters × {per_rater} ratings, blockworld-train / path, speed 1000×, SQLite WAL synchronous=FULL");
    let (tx, rx) = std::sync::mpsc::channel::<(SocketAddr, Arc<cinedrone_web::rate::Hub>)>();
    let trainer = std::thread::spawn(move || cinedrone_web::rate::run(job, &opts, &mut |s, hub| tx.send((s.addr, hub.clone())).unwrap(), &mut |_, _| {}));
    let (addr, hub) = rx.recv().context("the rating server did not start")?;
    let finished = Arc::new(AtomicBool::new(false));
    let pb = crate::common::progress((raters * per_rater) as u64, "ratings");
    let t0 = Instant::now();
    let workers: Vec<_> = (0..raters)
        .map(|k| {
            let token = token.clone();
            let finished = finished.clone();
            let pb = pb.clone();
            std::thread::spawn(move || {
                let name = format!("bench-rater-{k:02}");
                let (mut acked, mut refused, mut lat) = (vec![], 0usize, vec![]);
                let mut last = -1i64;
                while acked.len() < per_rater && !finished.load(Ordering::Relaxed) {
                    let Ok((200, body)) = cinedrone_web::http::request(addr, "GET", &format!("/api/status?rater={name}"), Some(&token), None) else {
                        std::thread::sleep(Duration::from_millis(20));
                        continue;
                    };
                    let v: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
                    let Some(id) = v["awaiting"]["id"].as_i64().filter(|&id| id != last) else {
                        std::thread::sleep(Duration::from_millis(10));
                        continue;
                    };
                    let stars = 1 + (id as usize + k) % 5;
                    let body = format!(r#"{{"step_id": {id}, "stars": {stars}, "rater": "{name}"}}"#);
                    let t = Instant::now();
                    match cinedrone_web::http::request(addr, "POST", "/api/ratings", Some(&token), Some(&body)) {
                        Ok((200, _)) => {
                            lat.push(t.elapsed().as_secs_f64());
                            acked.push(id);
                            pb.inc(1);
                        }
                        _ => refused += 1,
                    }
                    last = id;
                }
                (name, acked, refused, lat)
            })
        })
        .collect();
    let results: Vec<_> = workers.into_iter().map(|w| w.join().expect("rater thread")).collect();
    let wall = t0.elapsed().as_secs_f64();
    finished.store(true, Ordering::Relaxed);
    hub.request_stop();
    let _ = trainer.join();
    pb.finish_and_clear();
    // Every acknowledged rating must be in the database, read back by a separate connection.
    let conn = rusqlite::Connection::open(dir.join("ratings.sqlite"))?;
    let (mut accepted, mut refused, mut lost, mut lat) = (0usize, 0usize, 0usize, vec![]);
    for (name, acked, r, l) in &results {
        accepted += acked.len();
        refused += r;
        lat.extend_from_slice(l);
        for id in acked {
            let n: i64 = conn.query_row("SELECT COUNT(*) FROM ratings WHERE step_id = ?1 AND rater = ?2", rusqlite::params![id, name], |r| r.get(0))?;
            if n != 1 {
                lost += 1;
            }
        }
    }
    lat.sort_by(f64::total_cmp);
    let pct = |p: f64| if lat.is_empty() { 0.0 } else { lat[((lat.len() - 1) as f64 * p).round() as usize] * 1000.0 };
    println!("accepted {accepted}, refused (409) {refused}, lost {lost}");
    println!("ack latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms", pct(0.5), pct(0.99), pct(1.0));
    println!("{:.0} acknowledged ratings per second over {:.1} s", accepted as f64 / wall, wall);
    let _ = std::fs::remove_dir_all(&dir);
    anyhow::ensure!(lost == 0, "{lost} acknowledged ratings are missing from the database");
    Ok(())
}
