//! `cinedrone reproduce`: the paper's Tables I–III and Fig. 6 in one command, as a report.
//!
//! The work is a list of jobs, each an ordinary command line of the cinedrone binary
//! (`import`, `train`, `eval`, `map`, `film`) run as a child process with its output under
//! `DIR/cache/`, named by a SHA-256 digest of its arguments, the contents of its config and
//! input files and the code version (the binary's digest). A job whose output is there is not run again,
//! so a second run of the same command only assembles the report, and a changed setting or
//! binary re-runs exactly what it affects. Trainings come first (in parallel with `--jobs`),
//! then evaluations, maps and clips; then `DIR/results.json`, `DIR/report.md` and a
//! self-contained `DIR/index.html` are written together.
//!
//! Held out: every policy trains on its training world only; evaluations use `--eval-seed`
//! (default 9001), a seed no tuning ever used; `blockworld-val` is for choosing
//! hyper-parameters and appears in no table.
//!
//! Code map: [`plan`] (what to run), [`cache`] (where outputs go, keyed by content; which
//! binary runs the jobs), [`runner`] (the child processes), [`results`] (the typed records
//! and tables), [`report`] (markdown and HTML), [`paper`] (the published numbers, as data).

pub(crate) mod cache;
mod paper;
mod plan;
mod report;
mod results;
mod runner;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use crate::common::progress;
use cache::cinedrone_binary;
use plan::Plan;
use report::report;
use results::{JobCounts, assemble};
use runner::run_jobs;

/// Flags of `cinedrone reproduce`.
#[derive(Args)]
pub struct ReproduceArgs {
    /// Output directory: the report, and the cache of every training and evaluation.
    #[arg(long)]
    pub out: PathBuf,
    /// The same code path with few episodes and one seed (under 5 minutes on 2 cores).
    #[arg(long)]
    pub quick: bool,
    /// Jobs (trainings, evaluations) run at once.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Training seeds of Table I (Tables II and III train one policy per route, with the
    /// first seed, as the paper did).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub seeds: Vec<u64>,
    /// Evaluation seed of every table (never used while tuning).
    #[arg(long, default_value_t = 9001)]
    pub eval_seed: u64,
    /// The Autzen LiDAR file to import (default: ../shared/data/autzen/autzen_trim.las, if
    /// present; else the world in docs/autzen; else the Autzen row is left out).
    #[arg(long)]
    pub autzen: Option<PathBuf>,
    /// The smallest run of the same path, for the test suite.
    #[arg(long, hide = true)]
    pub smoke: bool,
}

/// A generated world that no policy trained on: the neighborhood generator with a seed of
/// its own (the built-in neighborhood is generator seed 31).
const FRESH_WORLD: &str = "neighborhood@2026";

/// Runs `cinedrone reproduce`.
pub fn run(a: ReproduceArgs) -> Result<()> {
    let start = Instant::now();
    anyhow::ensure!(a.jobs >= 1, "--jobs: must be at least 1");
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: creating the output directory", a.out.display()))?;
    let out = a.out.canonicalize().with_context(|| format!("{}: resolving", a.out.display()))?;
    let _lock = cinedrone_agent::run::lock_run_dir(&out)?;
    let exe = cinedrone_binary()?;
    let plan = Plan::new(&a, &out, &exe)?;
    for (path, text) in &plan.configs {
        let path = Path::new(path);
        if std::fs::read_to_string(path).ok().as_deref() != Some(text.as_str()) {
            std::fs::create_dir_all(path.parent().expect("a config lives in cache/configs"))?;
            cinedrone_world::file::atomic_write(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
        }
    }
    let total = plan.trainings.len() + plan.later.len();
    let pb = progress(total as u64, "reproduce");
    let logs = out.join("cache").join("logs");
    let trained = run_jobs(&exe, &plan.trainings, a.jobs, &logs, &pb)?;
    let evaluated = run_jobs(&exe, &plan.later, a.jobs, &logs, &pb)?;
    pb.finish_and_clear();
    let mut results = assemble(&plan, &a)?;
    let wall = start.elapsed().as_secs_f64();
    results.meta.wall_s = wall;
    results.meta.jobs = JobCounts { total, trainings_run: trained, others_run: evaluated, cached: total - trained - evaluated };
    let (md, html) = report(&plan, &results, wall)?;
    // Through a `Value`, whose maps are sorted: the file keeps its keys in name order.
    let json_text = serde_json::to_string_pretty(&serde_json::to_value(&results)?)? + "\n";
    type Fill<'x> = Box<dyn FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()> + 'x>;
    let files: Vec<(PathBuf, Fill)> = vec![
        (out.join("results.json"), Box::new(|w| std::io::Write::write_all(w, json_text.as_bytes()))),
        (out.join("report.md"), Box::new(|w| std::io::Write::write_all(w, md.as_bytes()))),
        (out.join("index.html"), Box::new(|w| std::io::Write::write_all(w, html.as_bytes()))),
    ];
    cinedrone_world::file::write_all_or_none(files)?;
    println!("reproduce: {total} jobs, {trained} trainings and {evaluated} other jobs run, {} cached; {wall:.0} s", total - trained - evaluated);
    println!("wrote {}, {}, {}", out.join("index.html").display(), out.join("report.md").display(), out.join("results.json").display());
    Ok(())
}
