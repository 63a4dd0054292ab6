//! `cinedrone reward`: reward models learnt from people.
//!
//! - `reward fit --ratings DB... [--rankings STUDY...] --out RM`: fits a reward model
//!   (`cinedrone_reward::model`) to the star ratings of `cinedrone rate` runs and to the
//!   rankings of user studies, reports its error and calibration on held-out episodes and
//!   scenes, and writes the model (fitted on everything) for `train --reward model:RM`.
//! - `reward curve --out DIR`: the evidence of issue 21 in one command. For each number of
//!   ratings asked (50, 150, 500, 1,500) and training seed it trains three ways from a
//!   synthetic panel — direct per-step training (every step rated, so budget/5 episodes),
//!   the assisted loop with random queries, and with the model's doubt — and scores every
//!   policy on evaluation seeds no choice was made on, by the panel's noise-free opinion and
//!   by the hand-crafted reward, beside random, back and a hand-crafted-trained policy.
//!   Cells are cached in DIR/runs, so an interrupted curve goes on where it stopped.

use std::path::PathBuf;

use anyhow::{Context, Result};
use cinedrone_agent::assist::{self, Query};
use cinedrone_agent::config::{RatersConfig, RewardSourceKind};
use cinedrone_agent::{TrainConfig, TrainJob};
use cinedrone_reward::raters::StepView;
use cinedrone_reward::{RewardConfig, raters};
use cinedrone_sim::StepInfo;
use cinedrone_sim::eval::evaluate_runs;
use clap::{Args, Subcommand};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::common::{load_world, make_env, policy_factory, write_text};

#[derive(Args)]
pub struct RewardArgs {
    #[command(subcommand)]
    cmd: RewardCmd,
}

#[derive(Subcommand)]
enum RewardCmd {
    /// Fit a reward model to star ratings (ratings.sqlite of `cinedrone rate`) and study
    /// rankings (a `cinedrone study` directory), and write it for `train --reward model:RM`.
    #[cfg(feature = "web")]
    Fit(crate::reward_fit::FitArgs),
    /// Policy quality against the number of ratings asked: direct, assisted with random
    /// queries, assisted with the model's doubt (synthetic panel; issue 21's evidence).
    Curve(CurveArgs),
}

pub fn run(a: RewardArgs) -> Result<()> {
    match a.cmd {
        #[cfg(feature = "web")]
        RewardCmd::Fit(a) => crate::reward_fit::run(a),
        RewardCmd::Curve(a) => curve(a),
    }
}

/// The second synthetic panel's `[raters]` table (the curve's default).
pub const PANEL_B: &str = include_str!("../presets/panel-b.toml");

#[derive(Args)]
pub struct CurveArgs {
    /// Output directory: curve.json, curve.md, curve_panel.svg, curve_handcrafted.svg and the
    /// cached runs under runs/.
    #[arg(long)]
    out: PathBuf,
    /// Numbers of ratings asked, comma-separated.
    #[arg(long, default_value = "50,150,500,1500")]
    budgets: String,
    /// Training seeds, comma-separated.
    #[arg(long, default_value = "1,2,3")]
    seeds: String,
    /// Episodes of an assisted run (direct runs train budget / steps-per-episode episodes,
    /// since each of their steps is a rating; the hand-crafted reference trains 300). The
    /// model rewards any number of episodes for free: 600 beat 300 on the validation map
    /// (docs/results.md).
    #[arg(long, default_value_t = 600)]
    episodes: u64,
    /// A config file for every run (its [raters] table is the panel); default: the second
    /// panel (presets/panel-b.toml) with the default simulator and agent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training world and route.
    #[arg(long, default_value = "blockworld-train")]
    world: String,
    #[arg(long, default_value = "path")]
    route: String,
    /// Evaluation world (its first route).
    #[arg(long, default_value = "blockworld-test1")]
    eval_world: String,
    /// Evaluation seeds, comma-separated (never used to choose anything).
    #[arg(long, default_value = "7101,7102")]
    eval_seeds: String,
    /// Evaluation episodes per seed.
    #[arg(long, default_value_t = 50)]
    eval_episodes: usize,
    /// Methods, comma-separated: direct, random, uncertain.
    #[arg(long, default_value = "direct,random,uncertain")]
    methods: String,
}

fn list<T: std::str::FromStr>(flag: &str, s: &str) -> Result<Vec<T>> {
    s.split(',').map(|v| v.trim().parse::<T>().map_err(|_| anyhow::anyhow!("--{flag} '{s}': '{v}' is not a number"))).collect()
}

/// The panel's noise-free verdict on a flown episode set: per step, the mean over raters of
/// their opinion (before noise and rounding) mapped to a reward (1–5 stars → −0.5 … +1), −1
/// for a crash; the mean over all steps.
pub fn panel_reward_per_step(panel: &RatersConfig, reward: &RewardConfig, runs: &[Vec<StepInfo>]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for step in runs.iter().flatten() {
        sum += panel_step_reward(panel, reward, step);
        n += 1;
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// One step's noise-free panel reward (see [`panel_reward_per_step`]).
pub fn panel_step_reward(panel: &RatersConfig, reward: &RewardConfig, step: &StepInfo) -> f64 {
    let metrics: Vec<_> = step.frames.iter().map(|f| f.metrics).collect();
    let view = StepView { frames: &metrics, count: step.count, switch_180: step.switch_180 };
    (0..panel.count).map(|k| raters::opinion(reward, &view, &panel.rater(k)).map_or(-1.0, |o| -0.5 + 0.375 * (o - 1.0))).sum::<f64>() / panel.count as f64
}

/// One trained (or reference) policy's scores.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Cell {
    /// `direct`, `random`, `uncertain`, or a reference: `handcrafted`, `policy:random`, `policy:back`.
    pub method: String,
    /// Ratings asked (0 for references).
    pub budget: usize,
    /// Training seed (0 for built-in policies).
    pub seed: u64,
    /// Ratings the run actually asked.
    pub asked: usize,
    /// Training episodes.
    pub episodes: u64,
    /// The panel's noise-free opinion per step, as a reward.
    pub panel_reward_per_step: f64,
    /// The hand-crafted reward per step.
    pub handcrafted_per_step: f64,
    /// Training wall seconds.
    pub train_s: f64,
}

#[derive(Serialize)]
struct CurveOut<'a> {
    about: &'a str,
    train: String,
    eval: String,
    eval_seeds: Vec<u64>,
    eval_episodes: usize,
    panel: RatersConfig,
    cells: &'a [Cell],
    summary: Vec<Summary>,
}

#[derive(Clone, Debug, Serialize)]
struct Summary {
    method: String,
    budget: usize,
    seeds: usize,
    panel_mean: f64,
    panel_std: f64,
    handcrafted_mean: f64,
    handcrafted_std: f64,
}

fn curve(a: CurveArgs) -> Result<()> {
    let budgets: Vec<usize> = list("budgets", &a.budgets)?;
    let seeds: Vec<u64> = list("seeds", &a.seeds)?;
    let eval_seeds: Vec<u64> = list("eval-seeds", &a.eval_seeds)?;
    anyhow::ensure!(budgets.iter().all(|&b| b >= 1), "--budgets: every budget must be at least 1");
    anyhow::ensure!(a.eval_episodes >= 1 && a.episodes >= 1, "--episodes and --eval-episodes must be at least 1");
    let methods: Vec<String> = a.methods.split(',').map(|m| m.trim().to_string()).collect();
    for m in &methods {
        anyhow::ensure!(["direct", "random", "uncertain"].contains(&m.as_str()), "--methods: unknown method '{m}' (direct, random, uncertain)");
    }
    let base = match &a.config {
        Some(p) => TrainConfig::from_file(p)?,
        None => TrainConfig::from_toml(PANEL_B, None).context("presets/panel-b.toml")?,
    };
    std::fs::create_dir_all(a.out.join("runs")).with_context(|| format!("{}: cannot create", a.out.display()))?;
    write_text(&a.out.join("config.toml"), &base.to_toml())?;
    let train_world = load_world(&a.world)?;
    let eval_world = load_world(&a.eval_world)?;
    let eval_env = make_env(eval_world.clone(), base.sim.clone(), None)?;
    let spe = base.sim.time.steps_per_episode as usize;

    // Every training cell: (method, budget, seed); references train once per seed.
    let mut jobs: Vec<(String, usize, u64)> = vec![];
    for &s in &seeds {
        jobs.push(("handcrafted".into(), 0, s));
        for &b in &budgets {
            for m in &methods {
                jobs.push((m.clone(), b, s));
            }
        }
    }
    let pb = crate::common::progress(jobs.len() as u64 + 2, "reward curve");
    let score = |policy: &str| -> Result<(f64, f64)> {
        let make = policy_factory(policy)?;
        let (mut panel, mut hand) = (0.0, 0.0);
        for &es in &eval_seeds {
            let (rec, runs) = evaluate_runs(&eval_env, &eval_world.name, policy, make.as_ref(), a.eval_episodes, es, &|| {});
            panel += panel_reward_per_step(&base.raters, &base.sim.reward, &runs);
            hand += rec.mean_reward_per_step;
        }
        Ok((panel / eval_seeds.len() as f64, hand / eval_seeds.len() as f64))
    };
    let cells: Vec<Cell> = jobs
        .par_iter()
        .map(|(method, budget, seed)| -> Result<Cell> {
            let dir = a.out.join("runs").join(format!("{method}-{budget}-s{seed}"));
            let cached = dir.join("cell.json");
            if let Ok(text) = std::fs::read_to_string(&cached)
                && let Ok(c) = serde_json::from_str::<Cell>(&text)
            {
                pb.inc(1);
                return Ok(c);
            }
            let mut cfg = base.clone();
            let mut episodes = a.episodes;
            match method.as_str() {
                "handcrafted" => {
                    cfg.agent.reward_source = RewardSourceKind::Handcrafted;
                    episodes = 300;
                }
                "direct" => {
                    cfg.agent.reward_source = RewardSourceKind::Raters;
                    episodes = (budget / spe).max(1) as u64;
                }
                m => {
                    cfg.agent.reward_source = RewardSourceKind::Raters;
                    cfg.assist.budget = *budget;
                    cfg.assist.query = if m == "random" { Query::Random } else { Query::Uncertain };
                    cfg.assist.seed = *seed;
                }
            }
            if dir.exists() {
                std::fs::remove_dir_all(&dir).with_context(|| format!("{}: cannot clear an unfinished run", dir.display()))?;
            }
            let job = TrainJob { world: train_world.clone(), route: a.route.clone(), config: Some(cfg), seed: *seed, episodes, out: dir.clone(), resume: false };
            let report = cinedrone_agent::train(job, &mut |_, _| {}).with_context(|| format!("training {}", dir.display()))?;
            let asked = match method.as_str() {
                "handcrafted" => 0,
                "direct" => episodes as usize * spe,
                _ => assist::read_counts(&dir)?.asked,
            };
            let (panel, hand) = score(dir.to_str().context("a run directory that is UTF-8")?)?;
            let cell = Cell { method: method.clone(), budget: *budget, seed: *seed, asked, episodes, panel_reward_per_step: panel, handcrafted_per_step: hand, train_s: report.wall_s };
            write_text(&cached, &serde_json::to_string(&cell)?)?;
            pb.inc(1);
            Ok(cell)
        })
        .collect::<Result<_>>()?;
    let mut cells = cells;
    for p in ["random", "back"] {
        let (panel, hand) = score(p)?;
        cells.push(Cell { method: format!("policy:{p}"), budget: 0, seed: 0, asked: 0, episodes: 0, panel_reward_per_step: panel, handcrafted_per_step: hand, train_s: 0.0 });
        pb.inc(1);
    }
    pb.finish_and_clear();

    let summary = summarize(&cells);
    let text = report_md(&a, &summary, &base);
    let train = format!("{} / {}", a.world, a.route);
    let eval = format!("{} / {}", eval_world.name, eval_env.route_name());
    let out = CurveOut {
        about: "synthetic rater panel: stands in for people, says nothing about what people like",
        train,
        eval,
        eval_seeds: eval_seeds.clone(),
        eval_episodes: a.eval_episodes,
        panel: base.raters.clone(),
        cells: &cells,
        summary: summary.clone(),
    };
    write_text(&a.out.join("curve.json"), &serde_json::to_string_pretty(&out)?)?;
    write_text(&a.out.join("curve.md"), &text)?;
    for (file, panel_metric, what) in [("curve_panel.svg", true, "panel's noise-free opinion per step (reward units)"), ("curve_handcrafted.svg", false, "hand-crafted reward per step")] {
        let mut series = vec![];
        for m in &methods {
            let pts = summary.iter().filter(|s| &s.method == m).map(|s| ((s.budget as f64).log10(), if panel_metric { s.panel_mean } else { s.handcrafted_mean })).collect();
            series.push(cinedrone_render::chart::Series { label: m.clone(), points: pts });
        }
        let lo = (*budgets.iter().min().unwrap_or(&1) as f64).log10();
        let hi = (*budgets.iter().max().unwrap_or(&1) as f64).log10();
        for r in ["handcrafted", "policy:random", "policy:back"] {
            if let Some(s) = summary.iter().find(|s| s.method == r) {
                let y = if panel_metric { s.panel_mean } else { s.handcrafted_mean };
                series.push(cinedrone_render::chart::Series { label: r.trim_start_matches("policy:").to_string() + if r == "handcrafted" { "-trained" } else { "" }, points: vec![(lo, y), (hi, y)] });
            }
        }
        let svg = cinedrone_render::chart::line_chart_svg(&format!("{what}, {} (seeds {}), synthetic panel", eval_world.name, a.eval_seeds), "log10 ratings asked", "per step", &series)?;
        write_text(&a.out.join(file), &svg)?;
    }
    print!("{text}");
    println!("wrote {}", a.out.join("curve.json").display());
    Ok(())
}

fn summarize(cells: &[Cell]) -> Vec<Summary> {
    let mut keys: Vec<(String, usize)> = vec![];
    for c in cells {
        if !keys.contains(&(c.method.clone(), c.budget)) {
            keys.push((c.method.clone(), c.budget));
        }
    }
    keys.into_iter()
        .map(|(method, budget)| {
            let of: Vec<&Cell> = cells.iter().filter(|c| c.method == method && c.budget == budget).collect();
            let (pm, ps) = cinedrone_sim::eval::mean_std(&of.iter().map(|c| c.panel_reward_per_step).collect::<Vec<_>>());
            let (hm, hs) = cinedrone_sim::eval::mean_std(&of.iter().map(|c| c.handcrafted_per_step).collect::<Vec<_>>());
            Summary { method, budget, seeds: of.len(), panel_mean: pm, panel_std: ps, handcrafted_mean: hm, handcrafted_std: hs }
        })
        .collect()
}

fn report_md(a: &CurveArgs, summary: &[Summary], base: &TrainConfig) -> String {
    let mut s = format!(
        "# Policy quality against ratings asked (synthetic panel {}, {} raters)\n\nTrained on {} / {}, seeds {} (assisted runs {} episodes, direct runs budget / {} episodes, the hand-crafted reference 300); scored on {} (evaluation seeds {}, {} episodes each). Mean ± std over training seeds.\n\n| method | ratings | panel opinion/step | hand-crafted/step |\n|---|---|---|---|\n",
        base.raters.panel.name(),
        base.raters.count,
        a.world,
        a.route,
        a.seeds,
        a.episodes,
        base.sim.time.steps_per_episode,
        a.eval_world,
        a.eval_seeds,
        a.eval_episodes
    );
    for m in summary {
        let b = if m.budget == 0 { "-".to_string() } else { m.budget.to_string() };
        s.push_str(&format!("| {} | {b} | {:.3} ± {:.3} | {:.3} ± {:.3} |\n", m.method, m.panel_mean, m.panel_std, m.handcrafted_mean, m.handcrafted_std));
    }
    s
}
