//! `cinedrone reproduce`: the paper's Tables I–III and Fig. 6 in one command, as a report.
//!
//! The work is a list of jobs, each an ordinary command line of this binary (`import`,
//! `train`, `eval`, `map`, `film`) run as a child process with its output under
//! `DIR/cache/`, named by a hash of its arguments, the contents of its config file and the
//! code version (a hash of this executable). A job whose output is there is not run again,
//! so a second run of the same command only assembles the report, and a changed setting or
//! binary re-runs exactly what it affects. Trainings come first (in parallel with `--jobs`),
//! then evaluations, maps and clips; then `DIR/results.json`, `DIR/report.md` and a
//! self-contained `DIR/index.html` are written together.
//!
//! Held out: every policy trains on its training world only; evaluations use `--eval-seed`
//! (default 9001), a seed no tuning ever used; `blockworld-val` is for choosing
//! hyper-parameters and appears in no table.

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::hash::{Hash, Hasher};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use base64::Engine;
use clap::Args;
use serde_json::{Value, json};

use crate::common::progress;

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

/// Episodes of each part of the run.
#[derive(Clone, Copy, Debug, serde::Serialize)]
struct Scale {
    /// Table I training episodes (the paper: 300).
    block_train: u64,
    /// Table II training episodes per bigmap route (the paper: 1000–2000).
    bigmap_train: u64,
    /// Table III: neighborhood `train` route (the paper: 500).
    hood_train: u64,
    /// Table III: neighborhood `roam` (the paper: 2000).
    hood_roam: u64,
    /// Evaluation episodes per cell.
    eval: usize,
    /// Oracle episodes per map (the first `oracle` of the evaluation's episodes).
    oracle: usize,
    /// MP4 clips in the report.
    clips: usize,
    /// Episodes per point of the reward curves.
    curve_bin: usize,
}

impl Scale {
    fn of(a: &ReproduceArgs) -> Scale {
        if a.smoke {
            Scale { block_train: 2, bigmap_train: 2, hood_train: 2, hood_roam: 2, eval: 2, oracle: 1, clips: 0, curve_bin: 1 }
        } else if a.quick {
            Scale { block_train: 100, bigmap_train: 200, hood_train: 100, hood_roam: 200, eval: 20, oracle: 4, clips: 1, curve_bin: 10 }
        } else {
            Scale { block_train: 300, bigmap_train: 1500, hood_train: 500, hood_roam: 2000, eval: 100, oracle: 20, clips: 3, curve_bin: 30 }
        }
    }
}

/// The paper's numbers (Tables I–III), by (table, policy row, world, route).
fn paper(table: &str, policy: &str, world: &str, route: &str) -> Option<f64> {
    let v = match (table, policy, world, route) {
        ("table1", "random", "blockworld-train", _) => -0.0061,
        ("table1", "random", "blockworld-test1", _) => 0.0616,
        ("table1", "random", "blockworld-test2", _) => 0.0308,
        ("table1", "trained", "blockworld-train", _) => 0.3444,
        ("table1", "trained", "blockworld-test1", _) => 0.3581,
        ("table1", "trained", "blockworld-test2", _) => 0.3662,
        ("table2", "random", _, "mountain") => 0.2654,
        ("table2", "random", _, "block") => 0.1203,
        ("table2", "random", _, "pillar") => 0.2319,
        ("table2", "random", _, "long") => 0.1944,
        ("table2", "trained", _, "mountain") => 0.5908,
        ("table2", "trained", _, "block") => 0.3957,
        ("table2", "trained", _, "pillar") => 0.4687,
        ("table2", "trained", _, "long") => 0.5052,
        ("table3", "random", _, _) => 0.2047,
        ("table3", "bigmap/long", _, _) => 0.5760,
        ("table3", "bigmap/block", _, _) => 0.4638,
        ("table3", "neighborhood/train", _, _) => 0.5882,
        ("table3", "neighborhood/roam", _, _) => 0.5546,
        _ => return None,
    };
    Some(v)
}

/// One job: a command line of this binary and where its output lands.
#[derive(Clone, Debug)]
struct Job {
    /// Short name for the progress bar and errors.
    name: String,
    /// Arguments after the program name.
    args: Vec<String>,
    /// The output: a run directory (train) or a file (the others).
    out: PathBuf,
    /// A train job's output is a directory, finished when it holds `.done`.
    is_dir: bool,
}

impl Job {
    fn done(&self) -> bool {
        if self.is_dir { self.out.join(".done").is_file() } else { self.out.is_file() }
    }
}

/// Where a job's output goes: `DIR/cache/KIND/SLUG-HASH[.EXT]`, the hash over the code
/// version, the arguments and the config file's text.
struct Cache {
    root: PathBuf,
    version: String,
}

impl Cache {
    fn path(&self, kind: &str, slug: &str, args: &[String], config: Option<&str>, ext: &str) -> PathBuf {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        self.version.hash(&mut h);
        kind.hash(&mut h);
        args.hash(&mut h);
        config.hash(&mut h);
        let slug: String = slug.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect();
        self.root.join(kind).join(format!("{slug}-{:016x}{ext}", h.finish()))
    }
}

/// The code version: this executable's bytes, hashed (any rebuild that changes the code
/// changes it; the package version alone would not).
fn code_version() -> Result<String> {
    let exe = std::env::current_exe().context("locating this executable")?;
    let mut f = std::fs::File::open(&exe).with_context(|| format!("{}: reading this executable", exe.display()))?;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        buf[..n].hash(&mut h);
    }
    Ok(format!("{}+{:016x}", env!("CARGO_PKG_VERSION"), h.finish()))
}

/// A trained policy of the run.
#[derive(Clone, Debug)]
struct Trained {
    world: String,
    route: String,
    seed: u64,
    episodes: u64,
    dir: PathBuf,
}

/// Everything the run builds, before it is run.
struct Plan {
    cache: Cache,
    eval_seed: u64,
    scale: Scale,
    configs: BTreeMap<String, String>,
    trainings: Vec<Job>,
    later: Vec<Job>,
    /// Table I policies per seed; Tables II/III per (world, route).
    block: Vec<Trained>,
    bigmap: BTreeMap<String, Trained>,
    hood: BTreeMap<String, Trained>,
    /// Evaluations: (world, route, planner, "main" or "oracle") → record file.
    evals: BTreeMap<(String, String, String, &'static str), PathBuf>,
    /// The Autzen world file, if there is one to use, and how it was found.
    autzen: Option<PathBuf>,
    autzen_note: String,
    maps: Vec<(String, PathBuf)>,
    clips: Vec<(String, PathBuf)>,
}

fn s(x: impl ToString) -> String {
    x.to_string()
}

/// The training config of a run of `episodes` episodes: ε decays over half of them for the
/// long runs, with an update round every 5 episodes (the bigmap runs of docs/results.md);
/// the defaults (ε over 150 episodes, a round after every episode) for 300 or fewer.
fn train_config(episodes: u64) -> Option<String> {
    (episodes > 300).then(|| format!("# cinedrone reproduce: a long training run\n[agent]\nepsilon_decay_episodes = {}\nupdate_every_episodes = 5\n", episodes / 2))
}

impl Plan {
    fn new(a: &ReproduceArgs, out: &Path) -> Result<Plan> {
        let scale = Scale::of(a);
        let cache = Cache { root: out.join("cache"), version: code_version()? };
        let seeds: Vec<u64> = if a.quick || a.smoke { a.seeds.iter().take(1).copied().collect() } else { a.seeds.clone() };
        anyhow::ensure!(!seeds.is_empty(), "--seeds: give at least one seed");
        let first = seeds[0];
        let mut p = Plan {
            cache,
            eval_seed: a.eval_seed,
            scale,
            configs: BTreeMap::new(),
            trainings: vec![],
            later: vec![],
            block: vec![],
            bigmap: BTreeMap::new(),
            hood: BTreeMap::new(),
            evals: BTreeMap::new(),
            autzen: None,
            autzen_note: String::new(),
            maps: vec![],
            clips: vec![],
        };

        // Trainings.
        for &seed in &seeds {
            let t = p.train("blockworld-train", "path", scale.block_train, seed)?;
            p.block.push(t);
        }
        for route in ["mountain", "block", "pillar", "long"] {
            let t = p.train("bigmap", route, scale.bigmap_train, first)?;
            p.bigmap.insert(route.to_string(), t);
        }
        let t = p.train("neighborhood", "train", scale.hood_train, first)?;
        p.hood.insert("train".into(), t);
        let t = p.train("neighborhood", "roam", scale.hood_roam, first)?;
        p.hood.insert("roam".into(), t);

        // The Autzen world: imported from the shared LiDAR file, else the one in docs/.
        let las = a.autzen.clone().or_else(|| ["../shared/data/autzen/autzen_trim.las", "shared/data/autzen/autzen_trim.las"].iter().map(PathBuf::from).find(|p| p.is_file()));
        if let Some(las) = las {
            anyhow::ensure!(las.is_file(), "--autzen: {}: no such file", las.display());
            let text = std::fs::metadata(&las).map(|m| m.len().to_string()).unwrap_or_default();
            let dir = p.cache.path("worlds", "autzen", &[las.display().to_string()], Some(&text), "");
            let file = dir.join("autzen.world.toml");
            p.trainings.push(Job { name: "import autzen".into(), args: vec![s("import"), las.display().to_string(), s("--out"), file.display().to_string(), s("--cell"), s("1")], out: file.clone(), is_dir: false });
            p.autzen_note = format!("imported from {} at 1 m cells", las.display());
            p.autzen = Some(file);
        } else if Path::new("docs/autzen/autzen.world.toml").is_file() {
            p.autzen = Some(PathBuf::from("docs/autzen/autzen.world.toml"));
            p.autzen_note = "docs/autzen/autzen.world.toml (no LiDAR file found to import)".into();
        } else {
            p.autzen_note = "left out: no Autzen LiDAR file (--autzen) and no docs/autzen world".into();
        }

        // Evaluations. Table I, each planner.
        let block_policies: Vec<String> = p.block.iter().map(|t| t.dir.display().to_string()).collect();
        for world in ["blockworld-train", "blockworld-test1", "blockworld-test2"] {
            for planner in ["chomp", "direct"] {
                let mut pols = vec![s("random"), s("back")];
                pols.extend(block_policies.clone());
                p.eval(world, "path", planner, &pols, scale.eval)?;
                let mut gap = vec![s("oracle")];
                gap.extend(block_policies.clone());
                p.eval(world, "path", planner, &gap, scale.oracle)?;
            }
        }
        // Table II: each route's own policy; the cross-route matrix of the `long` policy.
        let long = p.bigmap["long"].dir.display().to_string();
        for route in ["mountain", "block", "pillar", "long"] {
            let own = p.bigmap[route].dir.display().to_string();
            let mut pols = vec![s("random"), s("back"), own.clone()];
            if route != "long" {
                pols.push(long.clone());
            }
            p.eval("bigmap", route, "chomp", &pols, scale.eval)?;
            p.eval("bigmap", route, "chomp", &[s("oracle"), own], scale.oracle)?;
        }
        // Table III.
        let hood_pols = vec![s("random"), s("back"), long.clone(), p.bigmap["block"].dir.display().to_string(), p.hood["train"].dir.display().to_string(), p.hood["roam"].dir.display().to_string()];
        p.eval("neighborhood", "test", "chomp", &hood_pols, scale.eval)?;
        p.eval("neighborhood", "test", "chomp", &[s("oracle"), p.hood["train"].dir.display().to_string()], scale.oracle)?;
        // Fig. 6 generalisation: worlds no policy trained on.
        let general = vec![s("random"), s("back"), p.block[0].dir.display().to_string(), long.clone(), p.hood["roam"].dir.display().to_string()];
        p.eval("bigmap", "roam", "chomp", &general, scale.eval)?;
        p.eval(FRESH_WORLD, "roam", "chomp", &general, scale.eval)?;
        if let Some(autzen) = p.autzen.clone() {
            p.eval(&autzen.display().to_string(), "roam", "chomp", &general, scale.eval)?;
        }

        // Maps with trajectories and clips.
        let shows = [("blockworld-test1", "path", p.block[0].dir.clone()), ("bigmap", "pillar", p.bigmap["pillar"].dir.clone()), ("neighborhood", "test", p.hood["train"].dir.clone())];
        for (w, r, pol) in &shows {
            let args = vec![s("map"), s("--world"), s(w), s("--route"), s(r), s("--policy"), pol.display().to_string(), s("--seed"), a.eval_seed.to_string()];
            let out = p.cache.path("maps", &format!("{w}-{r}"), &args, None, ".png");
            let mut full = args.clone();
            full.extend([s("--out"), out.display().to_string()]);
            p.later.push(Job { name: format!("map {w}/{r}"), args: full, out: out.clone(), is_dir: false });
            p.maps.push((format!("{w} / {r}, trained policy, seed {}", a.eval_seed), out));
        }
        for (w, r, pol) in shows.iter().take(scale.clips) {
            let args = vec![s("film"), s("--world"), s(w), s("--route"), s(r), s("--policy"), pol.display().to_string(), s("--seed"), a.eval_seed.to_string()];
            let out = p.cache.path("clips", &format!("{w}-{r}"), &args, None, ".mp4");
            let mut full = args.clone();
            full.extend([s("--out"), out.display().to_string()]);
            p.later.push(Job { name: format!("film {w}/{r}"), args: full, out: out.clone(), is_dir: false });
            p.clips.push((format!("{w} / {r}, trained policy, seed {}", a.eval_seed), out));
        }
        Ok(p)
    }

    fn train(&mut self, world: &str, route: &str, episodes: u64, seed: u64) -> Result<Trained> {
        let cfg = train_config(episodes);
        let mut args = vec![s("train"), s("--world"), s(world), s("--route"), s(route), s("--episodes"), episodes.to_string(), s("--seed"), seed.to_string()];
        let dir = self.cache.path("train", &format!("{world}-{route}-e{episodes}-s{seed}"), &args, cfg.as_deref(), "");
        if let Some(text) = &cfg {
            let file = self.cache.root.join("configs").join(format!("train-e{episodes}.toml"));
            self.configs.insert(file.display().to_string(), text.clone());
            args.extend([s("--config"), file.display().to_string()]);
        }
        args.extend([s("--out"), dir.display().to_string()]);
        self.trainings.push(Job { name: format!("train {world}/{route} s{seed}"), args, out: dir.clone(), is_dir: true });
        Ok(Trained { world: world.into(), route: route.into(), seed, episodes, dir })
    }

    fn eval(&mut self, world: &str, route: &str, planner: &str, policies: &[String], episodes: usize) -> Result<()> {
        let tag = if policies.first().map(String::as_str) == Some("oracle") { "oracle" } else { "main" };
        let args = vec![s("eval"), s("--world"), s(world), s("--route"), s(route), s("--planner"), s(planner), s("--policy"), policies.join(","), s("--episodes"), episodes.to_string(), s("--seed"), self.eval_seed.to_string()];
        let name = Path::new(world).file_stem().and_then(|x| x.to_str()).unwrap_or(world).trim_end_matches(".world").to_string();
        let out = self.cache.path("eval", &format!("{name}-{route}-{planner}-n{episodes}"), &args, None, ".json");
        let mut full = args.clone();
        full.extend([s("--out"), out.display().to_string()]);
        self.later.push(Job { name: format!("eval {name}/{route} {planner} ({} policies)", policies.len()), args: full, out: out.clone(), is_dir: false });
        self.evals.insert((world.to_string(), route.to_string(), planner.to_string(), tag), out);
        Ok(())
    }
}

/// Runs `jobs` (those not done) on `n` workers, each a child process of this binary whose
/// output goes to a log file beside the job's output. Returns how many ran.
fn run_jobs(jobs: &[Job], n: usize, logs: &Path, pb: &indicatif::ProgressBar) -> Result<usize> {
    let todo: VecDeque<Job> = jobs.iter().filter(|j| !j.done()).cloned().collect();
    let ran = todo.len();
    pb.inc((jobs.len() - ran) as u64);
    let queue = Arc::new(Mutex::new(todo));
    let errors: Arc<Mutex<Vec<String>>> = Arc::default();
    let exe = std::env::current_exe().context("locating this executable")?;
    std::fs::create_dir_all(logs).with_context(|| format!("{}: creating the log directory", logs.display()))?;
    std::thread::scope(|scope| {
        for _ in 0..n.max(1) {
            let (queue, errors, exe) = (queue.clone(), errors.clone(), exe.clone());
            scope.spawn(move || {
                loop {
                    let Some(job) = queue.lock().expect("queue lock").pop_front() else { break };
                    pb.set_message(job.name.clone());
                    let log = logs.join(format!("{}.log", job.out.file_name().and_then(|f| f.to_str()).unwrap_or("job")));
                    let result = run_one(&exe, &job, &log);
                    if let Err(e) = result {
                        errors.lock().expect("errors lock").push(format!("{}: {e:#} (log: {})", job.name, log.display()));
                    }
                    pb.inc(1);
                }
            });
        }
    });
    let errors = errors.lock().expect("errors lock");
    if !errors.is_empty() {
        bail!("{} job(s) failed: {}", errors.len(), errors.join("; "));
    }
    Ok(ran)
}

fn run_one(exe: &Path, job: &Job, log: &Path) -> Result<()> {
    if let Some(parent) = job.out.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("{}: creating", parent.display()))?;
    }
    let mut args = job.args.clone();
    // A training interrupted earlier continues from its checkpoint (same final model).
    if job.is_dir && job.out.join("checkpoint.bin").is_file() {
        args.push("--resume".into());
    }
    let file = std::fs::File::create(log).with_context(|| format!("{}: creating the log", log.display()))?;
    let err = file.try_clone()?;
    let status = Command::new(exe).args(&args).stdout(file).stderr(err).env("NO_COLOR", "1").status().with_context(|| format!("starting {}", exe.display()))?;
    if !status.success() {
        let tail = std::fs::read_to_string(log).unwrap_or_default();
        let last = tail.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string();
        bail!("exit {}: {last}", status.code().unwrap_or(-1));
    }
    if job.is_dir {
        cinedrone_world::file::atomic_write(&job.out.join(".done"), |w| std::io::Write::write_all(w, job.args.join(" ").as_bytes()))?;
    }
    Ok(())
}

/// The evaluation records of one file, by policy name; a policy that is not there reads as
/// null (and its cells as "–"), never a panic.
struct Records(BTreeMap<String, Value>);

static NULL: Value = Value::Null;

impl std::ops::Index<&str> for Records {
    type Output = Value;
    fn index(&self, k: &str) -> &Value {
        self.0.get(k).unwrap_or(&NULL)
    }
}

impl std::ops::Index<&String> for Records {
    type Output = Value;
    fn index(&self, k: &String) -> &Value {
        &self[k.as_str()]
    }
}

fn records(path: &Path) -> Result<Records> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: reading", path.display()))?;
    let v: Value = serde_json::from_str(&text).with_context(|| format!("{}: not an evaluation record", path.display()))?;
    let list = match v.get("records") {
        Some(Value::Array(a)) => a.clone(),
        _ => vec![v],
    };
    Ok(Records(list.into_iter().map(|r| (r["policy"].as_str().unwrap_or("").to_string(), r)).collect()))
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt())
}

/// A results row (the keys, plus the collision rate).
#[allow(clippy::too_many_arguments)]
fn row(policy: &str, planner: &str, train: Option<&Trained>, world: &str, route: &str, recs: &[&Value], seeds: Vec<u64>, paper: Option<f64>) -> Value {
    let means: Vec<f64> = recs.iter().map(|r| r["mean_reward_per_step"].as_f64().unwrap_or(f64::NAN)).collect();
    let (mean, std_seeds) = mean_std(&means);
    // Over training seeds where there are several, else over the evaluation's episodes.
    let std = if recs.len() > 1 { std_seeds } else { recs.first().and_then(|r| r["std_episode_reward_per_step"].as_f64()).unwrap_or(0.0) };
    let collisions = mean_std(&recs.iter().map(|r| r["collision_rate"].as_f64().unwrap_or(0.0)).collect::<Vec<_>>()).0;
    json!({
        "policy": policy, "planner": planner,
        "train_world": train.map(|t| t.world.clone()), "train_route": train.map(|t| t.route.clone()),
        "world": world, "route": route, "mean": mean, "std": std, "seeds": seeds,
        "episodes": recs.first().and_then(|r| r["episodes"].as_u64()).unwrap_or(0),
        "collision_rate": collisions, "paper": paper,
    })
}

fn world_label(w: &str) -> String {
    Path::new(w).file_name().and_then(|f| f.to_str()).map(|f| f.trim_end_matches(".world.toml").to_string()).unwrap_or_else(|| w.to_string())
}

/// Builds results.json from the finished jobs.
fn assemble(p: &Plan, a: &ReproduceArgs) -> Result<Value> {
    let rec = |w: &str, r: &str, planner: &str, tag: &'static str| -> Result<Records> {
        let path = p.evals.get(&(w.to_string(), r.to_string(), planner.to_string(), tag)).with_context(|| format!("no evaluation of {w}/{r} ({planner}, {tag}) in the plan"))?;
        records(path)
    };
    let key = |t: &Trained| t.dir.display().to_string();
    let (ne, no) = ("main", "oracle");
    let n_oracle = p.scale.oracle;
    let mut table1 = vec![];
    let mut gaps = vec![];
    let seeds: Vec<u64> = p.block.iter().map(|t| t.seed).collect();
    for w in ["blockworld-train", "blockworld-test1", "blockworld-test2"] {
        for planner in ["chomp", "direct"] {
            let r = rec(w, "path", planner, ne)?;
            for b in ["random", "back"] {
                table1.push(row(b, planner, None, w, "path", &[&r[b]], vec![], if planner == "chomp" { paper("table1", b, w, "path") } else { None }));
            }
            let trained: Vec<&Value> = p.block.iter().map(|t| &r[&key(t)]).collect();
            table1.push(row("trained", planner, Some(&p.block[0]), w, "path", &trained, seeds.clone(), if planner == "chomp" { paper("table1", "trained", w, "path") } else { None }));
            let g = rec(w, "path", planner, no)?;
            table1.push(row("oracle", planner, None, w, "path", &[&g["oracle"]], vec![], None));
            let tg: Vec<f64> = p.block.iter().map(|t| g[&key(t)]["mean_reward_per_step"].as_f64().unwrap_or(0.0)).collect();
            let o = g["oracle"]["mean_reward_per_step"].as_f64().unwrap_or(f64::NAN);
            let tm = mean_std(&tg).0;
            gaps.push(json!({"world": w, "route": "path", "planner": planner, "trained": tm, "oracle": o, "ratio": tm / o, "episodes": n_oracle, "seeds": seeds}));
        }
    }
    let mut table2 = vec![];
    for route in ["mountain", "block", "pillar", "long"] {
        let r = rec("bigmap", route, "chomp", ne)?;
        let own = &p.bigmap[route];
        for b in ["random", "back"] {
            table2.push(row(b, "chomp", None, "bigmap", route, &[&r[b]], vec![], paper("table2", b, "bigmap", route)));
        }
        table2.push(row("trained", "chomp", Some(own), "bigmap", route, &[&r[&key(own)]], vec![own.seed], paper("table2", "trained", "bigmap", route)));
        if route != "long" {
            let l = &p.bigmap["long"];
            table2.push(row("trained on long", "chomp", Some(l), "bigmap", route, &[&r[&key(l)]], vec![l.seed], None));
        }
        let g = rec("bigmap", route, "chomp", no)?;
        let (t, o) = (g[&key(own)]["mean_reward_per_step"].as_f64().unwrap_or(0.0), g["oracle"]["mean_reward_per_step"].as_f64().unwrap_or(f64::NAN));
        table2.push(row("oracle", "chomp", None, "bigmap", route, &[&g["oracle"]], vec![], None));
        gaps.push(json!({"world": "bigmap", "route": route, "planner": "chomp", "trained": t, "oracle": o, "ratio": t / o, "episodes": n_oracle, "seeds": [own.seed]}));
    }
    let mut table3 = vec![];
    let r = rec("neighborhood", "test", "chomp", ne)?;
    table3.push(row("random", "chomp", None, "neighborhood", "test", &[&r["random"]], vec![], paper("table3", "random", "neighborhood", "test")));
    table3.push(row("back", "chomp", None, "neighborhood", "test", &[&r["back"]], vec![], None));
    for (label, t) in [("bigmap/long", &p.bigmap["long"]), ("bigmap/block", &p.bigmap["block"]), ("neighborhood/train", &p.hood["train"]), ("neighborhood/roam", &p.hood["roam"])] {
        table3.push(row(label, "chomp", Some(t), "neighborhood", "test", &[&r[&key(t)]], vec![t.seed], paper("table3", label, "neighborhood", "test")));
    }
    let g = rec("neighborhood", "test", "chomp", no)?;
    let ht = &p.hood["train"];
    table3.push(row("oracle", "chomp", None, "neighborhood", "test", &[&g["oracle"]], vec![], None));
    let (t, o) = (g[&key(ht)]["mean_reward_per_step"].as_f64().unwrap_or(0.0), g["oracle"]["mean_reward_per_step"].as_f64().unwrap_or(f64::NAN));
    gaps.push(json!({"world": "neighborhood", "route": "test", "planner": "chomp", "trained": t, "oracle": o, "ratio": t / o, "episodes": n_oracle, "seeds": [ht.seed]}));

    // Fig. 6: behaviours of every evaluated policy, and the worlds no policy trained on.
    let mut behaviours = vec![];
    let mut general = vec![];
    let mut worlds: Vec<(String, String)> = vec![("bigmap".into(), "roam".into()), (FRESH_WORLD.into(), "roam".into())];
    if let Some(az) = &p.autzen {
        worlds.push((az.display().to_string(), "roam".into()));
    }
    let named = |dir: &str| -> String {
        for t in p.block.iter().chain(p.bigmap.values()).chain(p.hood.values()) {
            if key(t) == dir {
                return format!("trained {}/{} s{}", t.world, t.route, t.seed);
            }
        }
        dir.to_string()
    };
    for ((w, r, planner, tag), path) in &p.evals {
        if *tag != ne {
            continue;
        }
        for (pol, x) in records(path)?.0 {
            let b = json!({
                "world": world_label(w), "route": r, "planner": planner, "policy": named(&pol), "episodes": x["episodes"],
                "mean": x["mean_reward_per_step"], "switch_180_share": x["switch_180_rate"], "mean_shot_length_steps": x["mean_shot_length_steps"],
                "switch_rate": x["switch_rate"], "collision_rate": x["collision_rate"], "over_obstacle_frame_rate": x["over_obstacle_frame_rate"],
                "occluded_frame_rate": x["occluded_frame_rate"],
            });
            if worlds.iter().any(|(gw, gr)| gw == w && gr == r) {
                general.push(b.clone());
            }
            behaviours.push(b);
        }
    }
    // Reward curves (30 episodes a point in the full run) from the trainings' metrics.
    let mut curves = vec![];
    for t in p.block.iter().chain(p.bigmap.values()).chain(p.hood.values()) {
        let text = std::fs::read_to_string(t.dir.join("metrics.csv")).with_context(|| format!("{}: reading metrics.csv", t.dir.display()))?;
        let vals: Vec<f64> = text.lines().skip(1).filter_map(|l| l.split(',').nth(2)?.parse().ok()).collect();
        let bin = p.scale.curve_bin.max(1);
        let points: Vec<f64> = vals.chunks(bin).map(|c| c.iter().sum::<f64>() / c.len() as f64).collect();
        curves.push(json!({"world": t.world, "route": t.route, "seed": t.seed, "episodes": t.episodes, "bin": bin, "points": points}));
    }
    Ok(json!({
        "table1": table1, "table2": table2, "table3": table3, "oracle_gap": gaps,
        "fig6": {"reward_curves": curves, "behaviours": behaviours, "generalisation": general, "autzen": p.autzen_note},
        "meta": {
            "code_version": p.cache.version, "quick": a.quick, "smoke": a.smoke, "seeds": seeds, "eval_seed": a.eval_seed, "scale": p.scale,
            "commands": p.trainings.iter().chain(p.later.iter()).map(|j| format!("cinedrone {}", j.args.join(" "))).collect::<Vec<_>>(),
            "configs": p.configs,
            "default_config": cinedrone_agent::TrainConfig::default().to_toml(),
        },
    }))
}

fn fmt(v: &Value) -> String {
    v.as_f64().map(|x| format!("{x:.3}")).unwrap_or_else(|| "–".into())
}

/// Markdown of a table's rows: one line per (policy, planner), one column per (world, route).
fn md_table(rows: &[Value]) -> String {
    let mut cols: Vec<(String, String)> = vec![];
    let mut lines: Vec<(String, String)> = vec![];
    for r in rows {
        let c = (r["world"].as_str().unwrap_or("").to_string(), r["route"].as_str().unwrap_or("").to_string());
        if !cols.contains(&c) {
            cols.push(c);
        }
        let l = (r["policy"].as_str().unwrap_or("").to_string(), r["planner"].as_str().unwrap_or("").to_string());
        if !lines.contains(&l) {
            lines.push(l);
        }
    }
    let mut out = String::from("| policy | planner |");
    for (w, r) in &cols {
        let _ = write!(out, " {w} / {r} |");
    }
    out.push_str("\n|---|---|");
    out.push_str(&"---|".repeat(cols.len()));
    out.push('\n');
    for (pol, planner) in &lines {
        let _ = write!(out, "| {pol} | {planner} |");
        for (w, r) in &cols {
            let cell = rows.iter().find(|x| x["policy"] == *pol && x["planner"] == *planner && x["world"] == *w && x["route"] == *r);
            match cell {
                Some(x) => {
                    let paper = if x["paper"].is_null() { String::new() } else { format!(" (paper {})", fmt(&x["paper"])) };
                    let std = if x["seeds"].as_array().is_some_and(|s| s.len() > 1) { format!(" ± {}", fmt(&x["std"])) } else { String::new() };
                    let _ = write!(out, " {}{std} / {}{paper} |", fmt(&x["mean"]), fmt(&x["collision_rate"]));
                }
                None => out.push_str(" |"),
            }
        }
        out.push('\n');
    }
    out
}

fn md_gaps(gaps: &[Value]) -> String {
    let mut out = String::from("| world | route | planner | trained | oracle | trained / oracle |\n|---|---|---|---|---|---|\n");
    for g in gaps {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {:.1} % |",
            g["world"].as_str().unwrap_or(""),
            g["route"].as_str().unwrap_or(""),
            g["planner"].as_str().unwrap_or(""),
            fmt(&g["trained"]),
            fmt(&g["oracle"]),
            g["ratio"].as_f64().unwrap_or(f64::NAN) * 100.0
        );
    }
    out
}

fn md_behaviours(rows: &[Value]) -> String {
    let mut out = String::from("| world | route | planner | policy | reward / step | 180° share of switches | shot length (steps) | switch rate | collisions | over obstacles | occluded |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for b in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            b["world"].as_str().unwrap_or(""),
            b["route"].as_str().unwrap_or(""),
            b["planner"].as_str().unwrap_or(""),
            b["policy"].as_str().unwrap_or(""),
            fmt(&b["mean"]),
            fmt(&b["switch_180_share"]),
            fmt(&b["mean_shot_length_steps"]),
            fmt(&b["switch_rate"]),
            fmt(&b["collision_rate"]),
            fmt(&b["over_obstacle_frame_rate"]),
            fmt(&b["occluded_frame_rate"])
        );
    }
    out
}

/// A reward-curve plot as inline SVG: one polyline per training run.
fn curves_svg(curves: &[Value]) -> String {
    let (w, h, m) = (640.0, 300.0, 40.0);
    let series: Vec<(String, Vec<f64>)> =
        curves.iter().map(|c| (format!("{}/{} s{}", c["world"].as_str().unwrap_or(""), c["route"].as_str().unwrap_or(""), c["seed"]), c["points"].as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default())).collect();
    let all: Vec<f64> = series.iter().flat_map(|s| s.1.iter().copied()).filter(|x| x.is_finite()).collect();
    let (lo, hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (-1.0, 1.0) };
    let colours = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
    let mut svg = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\"><rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>");
    let _ = write!(svg, "<line x1=\"{m}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"#888\"/><line x1=\"{m}\" y1=\"{m}\" x2=\"{m}\" y2=\"{}\" stroke=\"#888\"/>", h - m, w - m, h - m, h - m);
    let _ = write!(svg, "<text x=\"4\" y=\"{}\">{lo:.2}</text><text x=\"4\" y=\"{}\">{hi:.2}</text><text x=\"{}\" y=\"{}\">training progress (points of the curve's bin) →</text>", h - m, m + 4.0, m + 4.0, h - 8.0);
    for (i, (label, pts)) in series.iter().enumerate() {
        if pts.is_empty() {
            continue;
        }
        let n = (pts.len() - 1).max(1) as f64;
        let path: Vec<String> = pts.iter().enumerate().map(|(k, v)| format!("{:.1},{:.1}", m + (w - 2.0 * m) * k as f64 / n, (h - m) - (h - 2.0 * m) * (v - lo) / (hi - lo))).collect();
        let c = colours[i % colours.len()];
        let _ = write!(svg, "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"1.5\" points=\"{}\"/><text x=\"{}\" y=\"{}\" fill=\"{c}\">{}</text>", path.join(" "), w - m - 150.0, m + 12.0 * i as f64, html_escape(label));
    }
    svg.push_str("</svg>");
    svg
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Markdown table → HTML table (the report's tables are the markdown's).
fn md_to_html(md: &str) -> String {
    let mut out = String::from("<table>");
    for (i, line) in md.lines().filter(|l| l.starts_with('|')).enumerate() {
        if i == 1 {
            continue;
        }
        let tag = if i == 0 { "th" } else { "td" };
        out.push_str("<tr>");
        for cell in line.trim_matches('|').split('|') {
            let _ = write!(out, "<{tag}>{}</{tag}>", html_escape(cell.trim()));
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");
    out
}

fn report(p: &Plan, results: &Value, wall_s: f64) -> Result<(String, String)> {
    let t = |k: &str| results[k].as_array().cloned().unwrap_or_default();
    let fig6 = &results["fig6"];
    let meta = &results["meta"];
    let seeds = meta["seeds"].clone();
    let intro = format!(
        "Code version {}; training seeds {} (Tables II and III: the first); evaluation seed {} ({} episodes a cell, the oracle on the first {}); {}. Cells: mean reward per step / collision rate, the paper's number in brackets.",
        meta["code_version"].as_str().unwrap_or(""),
        seeds,
        meta["eval_seed"],
        p.scale.eval,
        p.scale.oracle,
        if meta["smoke"].as_bool() == Some(true) {
            "SMOKE run (tiny episode counts: a test of the pipeline, not results)"
        } else if meta["quick"].as_bool() == Some(true) {
            "QUICK run (few episodes, one seed: a check of the pipeline, not the paper's numbers)"
        } else {
            "full run"
        }
    );
    let sections = [
        ("Table I: block world", md_table(&t("table1"))),
        ("Table II: bigmap, one policy per route (and the `long` policy on every route)", md_table(&t("table2"))),
        ("Table III: neighborhood test route", md_table(&t("table3"))),
        ("Optimality gap: trained / oracle on the oracle's episodes", md_gaps(&t("oracle_gap"))),
        ("Fig. 6: behaviours", md_behaviours(&fig6["behaviours"].as_array().cloned().unwrap_or_default())),
        (
            &*format!("Fig. 6: worlds no policy trained on ({FRESH_WORLD} roam, a fresh neighborhood layout; bigmap roam, whose routes some policies trained on; Autzen: {})", fig6["autzen"].as_str().unwrap_or("")),
            md_behaviours(&fig6["generalisation"].as_array().cloned().unwrap_or_default()),
        ),
    ];
    let mut md = format!("# cinedrone reproduce\n\n{intro}\n\nWall time of this run: {wall_s:.0} s.\n\n");
    for (title, body) in &sections {
        let _ = write!(md, "## {title}\n\n{body}\n");
    }
    md.push_str("## Reward curves\n\nIn `index.html` (inline SVG); the points are in `results.json` (`fig6.reward_curves`).\n");
    let mut html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>cinedrone reproduce</title><style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}}table{{border-collapse:collapse;margin:1em 0;font-size:13px}}td,th{{border:1px solid #ccc;padding:3px 6px;text-align:left}}th{{background:#f3f3f3}}img,video{{max-width:100%}}</style></head><body><h1>cinedrone reproduce</h1><p>{}</p><p>Wall time of this run: {wall_s:.0} s.</p>",
        html_escape(&intro)
    );
    for (title, body) in &sections {
        let _ = write!(html, "<h2>{}</h2>{}", html_escape(title), md_to_html(body));
    }
    let _ = write!(html, "<h2>Fig. 6: reward curves</h2><p>Mean reward per step, {} episodes a point.</p>{}", p.scale.curve_bin, curves_svg(&fig6["reward_curves"].as_array().cloned().unwrap_or_default()));
    html.push_str("<h2>Maps with trajectories</h2>");
    let b64 = base64::engine::general_purpose::STANDARD;
    for (label, path) in &p.maps {
        let bytes = std::fs::read(path).with_context(|| format!("{}: reading", path.display()))?;
        let _ = write!(html, "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{1}\"><figcaption>{0}</figcaption></figure>", html_escape(label), b64.encode(bytes));
    }
    if !p.clips.is_empty() {
        html.push_str("<h2>Clips</h2>");
    }
    for (label, path) in &p.clips {
        let bytes = std::fs::read(path).with_context(|| format!("{}: reading", path.display()))?;
        let _ = write!(html, "<figure><video controls src=\"data:video/mp4;base64,{1}\"></video><figcaption>{0}</figcaption></figure>", html_escape(label), b64.encode(bytes));
    }
    html.push_str("</body></html>\n");
    Ok((md, html))
}

/// Runs `cinedrone reproduce`.
pub fn run(a: ReproduceArgs) -> Result<()> {
    let start = Instant::now();
    anyhow::ensure!(a.jobs >= 1, "--jobs: must be at least 1");
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: creating the output directory", a.out.display()))?;
    let out = a.out.canonicalize().with_context(|| format!("{}: resolving", a.out.display()))?;
    let _lock = cinedrone_agent::run::lock_run_dir(&out)?;
    let plan = Plan::new(&a, &out)?;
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
    let trained = run_jobs(&plan.trainings, a.jobs, &logs, &pb)?;
    let evaluated = run_jobs(&plan.later, a.jobs, &logs, &pb)?;
    pb.finish_and_clear();
    let mut results = assemble(&plan, &a)?;
    let wall = start.elapsed().as_secs_f64();
    results["meta"]["wall_s"] = json!(wall);
    results["meta"]["jobs"] = json!({"total": total, "trainings_run": trained, "others_run": evaluated, "cached": total - trained - evaluated});
    let (md, html) = report(&plan, &results, wall)?;
    let json_text = serde_json::to_string_pretty(&results)? + "\n";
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
