//! `cinedrone suite`: policies against the exact oracle on a fixed suite of worlds no policy
//! trains on (issue 25). Two suites, both of fresh generated layouts:
//!
//! - `validation` (generator seeds 900–999, and the built-in `blockworld-val`): where every
//!   knob of a generalising policy is chosen;
//! - `heldout` (generator seeds 1000–1999, which `[mix]` refuses to train on, plus imported
//!   terrain, Autzen, when its world file is given): where the chosen policy is scored, once.
//!
//! Each cell is a world and route; each is flown with every policy on the same episodes (the
//! same seeds) as the oracle, and the table gives each policy's reward per step over the
//! oracle's. Records are cached by everything they depend on under `--cache`, so trying a new
//! policy does not re-run the oracle.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use cinedrone_sim::EvalRecord;
use clap::Args;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::common::{load_config, load_world};
use crate::eval::{evaluate_policies, policy_list};

/// A suite's cells: world and routes.
pub type Cells = &'static [(&'static str, &'static [&'static str])];

/// Where knobs are chosen: fresh layouts of generator seeds 900–999 (kept out of every
/// training mix, which draws from 0–899) and the built-in validation block world.
pub const VALIDATION: Cells = &[
    ("blockworld-val", &["path", "roam"]),
    ("blockworld-train@900", &["path", "roam"]),
    ("blockworld-test2@901", &["path", "roam"]),
    ("bigmap@902", &["block", "long", "mountain", "pillar", "roam"]),
    ("neighborhood@903", &["test", "train", "roam"]),
];

/// Where a director for roaming actors between houses is tuned: six more fresh neighborhood
/// layouts of validation seeds (904–909), the roaming route only. The validation suite's one
/// roaming neighborhood (903) turned out easier than most: the lookahead director reached
/// 90 % of the oracle there and 81–92 % on these, like the held-out suite's 82–85 %
/// (docs/results.md, "Fifth round").
pub const VALIDATION_ROAM: Cells = &[("neighborhood@904", &["roam"]), ("neighborhood@905", &["roam"]), ("neighborhood@906", &["roam"]), ("neighborhood@907", &["roam"]), ("neighborhood@908", &["roam"]), ("neighborhood@909", &["roam"])];

/// Where the chosen policy is scored: fresh layouts of generator seeds 1000–1999, which no
/// training run may draw (`[mix]` refuses them), and Autzen's imported terrain when given.
pub const HELDOUT: Cells = &[
    ("blockworld-train@1000", &["path", "roam"]),
    ("blockworld-test2@1001", &["path", "roam"]),
    ("bigmap@1002", &["block", "long", "mountain", "pillar", "roam"]),
    ("neighborhood@1003", &["test", "train", "roam"]),
    ("neighborhood@1004", &["roam"]),
    ("bigmap@1005", &["roam"]),
];

#[derive(Args)]
pub struct SuiteArgs {
    /// The suite: validation (for choosing knobs), validation-roam (six roaming neighborhood
    /// layouts, for tuning on the hardest kind of cell) or heldout (for scoring, once).
    #[arg(long)]
    pub suite: String,
    /// Policies separated by commas (trained models and built-ins); the oracle is always
    /// added, and random and back unless given.
    #[arg(long)]
    pub policy: String,
    /// Episodes per cell, policy and seed.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Evaluation seeds, separated by commas (none of them used while tuning, for heldout).
    #[arg(long, default_value = "9101,9102")]
    pub seeds: String,
    /// An imported world file to add as a cell with its routes (heldout: Autzen's).
    #[arg(long)]
    pub world_file: Option<PathBuf>,
    /// Simulator config file (TOML); absent keys take their defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory of cached records (created); a record is reused only when everything it
    /// depends on is the same.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One cell's result: the records of every policy, per seed.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Cell {
    /// World.
    pub world: String,
    /// Route.
    pub route: String,
    /// Mean reward per step of each policy over all seeds, in the order asked.
    pub reward_per_step: Vec<(String, f64)>,
    /// Each policy's reward per step over the oracle's (the oracle's is 1); `None` where the
    /// oracle's is not above 0, so the share would mean nothing.
    pub of_oracle: Vec<(String, Option<f64>)>,
    /// The records, per seed.
    pub records: Vec<Vec<EvalRecord>>,
}

/// A policy's summary over the suite.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// The policy.
    pub policy: String,
    /// Mean of its per-cell share of the oracle (`None` when no cell has one).
    pub mean_of_oracle: Option<f64>,
    /// Its worst cell's share.
    pub worst_of_oracle: Option<f64>,
    /// The worst cell, `world / route`.
    pub worst_cell: String,
    /// Cells where it beats random / back.
    pub beats_random: usize,
    /// Cells where it beats back.
    pub beats_back: usize,
    /// Cells in all.
    pub cells: usize,
    /// Cells whose share is defined (the oracle's reward above 0); the mean and the worst
    /// are over these.
    pub cells_with_share: usize,
}

/// The whole result, as `--json` prints it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SuiteResult {
    /// The suite's name.
    pub suite: String,
    /// Episodes per cell, policy and seed.
    pub episodes: usize,
    /// Evaluation seeds.
    pub seeds: Vec<u64>,
    /// The cells.
    pub cells: Vec<Cell>,
    /// One summary per policy that is not a baseline (random, back, oracle).
    pub summaries: Vec<Summary>,
}

/// The cells of the suite `name`.
pub fn cells(name: &str) -> Result<Cells> {
    match name {
        "validation" => Ok(VALIDATION),
        "validation-roam" => Ok(VALIDATION_ROAM),
        "heldout" => Ok(HELDOUT),
        _ => anyhow::bail!("--suite {name}: unknown suite (validation, validation-roam, heldout)"),
    }
}

pub fn run(a: SuiteArgs) -> Result<()> {
    let seeds: Vec<u64> = a.seeds.split(',').map(|s| s.trim().parse::<u64>().with_context(|| format!("--seeds '{}': '{s}' is not a seed", a.seeds))).collect::<Result<_>>()?;
    anyhow::ensure!(!seeds.is_empty(), "--seeds: give at least one");
    let mut policies: Vec<String> = policy_list(&a.policy)?.into_iter().map(str::to_string).collect();
    for base in ["random", "back", "oracle"] {
        if !policies.iter().any(|p| p == base) {
            policies.push(base.into());
        }
    }
    let result = evaluate_suite(&a.suite, &policies, a.episodes, &seeds, a.world_file.as_deref(), a.config.as_ref(), a.cache.as_deref())?;
    let json = serde_json::to_string_pretty(&result)?;
    if let Some(out) = &a.out {
        crate::common::write_text(out, &format!("{json}\n"))?;
    }
    if a.json {
        println!("{json}");
    } else {
        print!("{}", table(&result));
    }
    Ok(())
}

/// Flies the suite: every cell, policy and seed (from the cache where it has the record).
pub fn evaluate_suite(suite: &str, policies: &[String], episodes: usize, seeds: &[u64], world_file: Option<&Path>, config: Option<&PathBuf>, cache: Option<&Path>) -> Result<SuiteResult> {
    anyhow::ensure!(episodes >= 1, "--episodes: must be at least 1");
    let mut list: Vec<(String, Vec<String>)> = cells(suite)?.iter().map(|(w, r)| (w.to_string(), r.iter().map(|r| r.to_string()).collect())).collect();
    if let Some(f) = world_file {
        let w = cinedrone_world::file::load(f)?;
        list.push((f.display().to_string(), w.route_names()));
    }
    let cfg = load_config(config, None)?;
    let identities: Vec<String> = policies.iter().map(|p| policy_identity(p)).collect::<Result<_>>()?;
    // The code (this binary) and the world file's bytes are part of every record's key.
    let version = crate::reproduce::cache::code_version(&std::env::current_exe().context("locating this executable")?)?;
    let world_bytes = |w: &str| if Path::new(w).is_file() { crate::reproduce::cache::world_digest(Path::new(w)) } else { Ok(String::new()) };
    let mut out = vec![];
    for (world, routes) in &list {
        for route in routes {
            let mut per_seed = vec![];
            let wb = world_bytes(world)?;
            for &seed in seeds {
                let key = |ident: &str| digest(&[ident, world, &wb, route, &episodes.to_string(), &seed.to_string(), &cfg.to_toml(), &version]);
                let cached: Vec<Option<EvalRecord>> = identities.iter().map(|id| cache.and_then(|c| std::fs::read(c.join(format!("{}.json", key(id)))).ok()).and_then(|b| serde_json::from_slice(&b).ok())).collect();
                let missing: Vec<&str> = policies.iter().zip(&cached).filter(|(_, c)| c.is_none()).map(|(p, _)| p.as_str()).collect();
                let mut fresh = if missing.is_empty() {
                    vec![]
                } else {
                    eprintln!("suite {suite}: {world} / {route}, seed {seed}: {}", missing.join(", "));
                    evaluate_policies(load_world(world)?, cfg.clone(), Some(route), &missing, episodes, seed, true)?.0
                }
                .into_iter();
                let mut recs = vec![];
                for (id, c) in identities.iter().zip(cached) {
                    let r = match c {
                        Some(r) => r,
                        None => {
                            let r = fresh.next().expect("one record per missing policy");
                            if let Some(dir) = cache {
                                std::fs::create_dir_all(dir).with_context(|| format!("--cache {}", dir.display()))?;
                                crate::common::write_text(&dir.join(format!("{}.json", key(id))), &serde_json::to_string(&r)?)?;
                            }
                            r
                        }
                    };
                    recs.push(r);
                }
                per_seed.push(recs);
            }
            out.push(cell(world, route, policies, per_seed));
        }
    }
    let summaries = policies.iter().filter(|p| !["random", "back", "oracle"].contains(&p.as_str())).map(|p| summarise(p, &out)).collect();
    Ok(SuiteResult { suite: suite.to_string(), episodes, seeds: seeds.to_vec(), cells: out, summaries })
}

/// What a record of `policy` depends on besides the cell: its name for a built-in, the
/// bytes of the model and its config for a trained one.
fn policy_identity(policy: &str) -> Result<String> {
    if cinedrone_sim::builtin_policy(policy).is_some() {
        return Ok(policy.to_string());
    }
    // `lookahead[-K][-dD][-qP]:MODEL`: the search's settings and the model's identity.
    if let Some(parsed) = cinedrone_agent::lookahead::parse_name(policy) {
        let (search, model) = parsed.map_err(anyhow::Error::msg)?;
        return Ok(if model == "greedy" { format!("lookahead {search:?} greedy") } else { format!("lookahead {search:?} {}", policy_identity(model)?) });
    }
    let p = Path::new(policy);
    let model = if p.is_dir() { p.join(cinedrone_agent::config::files::MODEL) } else { p.to_path_buf() };
    let bytes = std::fs::read(&model).with_context(|| format!("--policy {policy}: cannot read {}", model.display()))?;
    let config = std::fs::read(model.with_file_name(cinedrone_agent::config::files::CONFIG)).unwrap_or_default();
    Ok(format!("model {:x} {:x}", Sha256::digest(&bytes), Sha256::digest(&config)))
}

fn digest(parts: &[&str]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p.as_bytes());
    }
    format!("{:x}", h.finalize())[..32].to_string()
}

fn cell(world: &str, route: &str, policies: &[String], records: Vec<Vec<EvalRecord>>) -> Cell {
    // Every seed flies the same number of decisions, so the mean of the seeds' means is the
    // mean over all episodes.
    let mean = |k: usize| records.iter().map(|r| r[k].mean_reward_per_step).sum::<f64>() / records.len() as f64;
    let oracle = mean(policies.iter().position(|p| p == "oracle").expect("the oracle is always flown"));
    let reward_per_step: Vec<(String, f64)> = policies.iter().enumerate().map(|(k, p)| (p.clone(), mean(k))).collect();
    let of_oracle = reward_per_step.iter().map(|(p, r)| (p.clone(), (oracle > 0.0).then(|| r / oracle))).collect();
    Cell { world: world.to_string(), route: route.to_string(), reward_per_step, of_oracle, records }
}

fn summarise(policy: &str, cells: &[Cell]) -> Summary {
    let get = |c: &Cell, p: &str| c.reward_per_step.iter().find(|(n, _)| n == p).map(|x| x.1).expect("every policy in every cell");
    let shares: Vec<(f64, String)> = cells.iter().filter_map(|c| c.of_oracle.iter().find(|(n, _)| n == policy).expect("every policy").1.map(|s| (s, format!("{} / {}", c.world, c.route)))).collect();
    let worst = shares.iter().min_by(|a, b| a.0.total_cmp(&b.0));
    Summary {
        policy: policy.to_string(),
        mean_of_oracle: (!shares.is_empty()).then(|| shares.iter().map(|s| s.0).sum::<f64>() / shares.len() as f64),
        worst_of_oracle: worst.map(|w| w.0),
        worst_cell: worst.map_or_else(|| "-".into(), |w| w.1.clone()),
        cells_with_share: shares.len(),
        beats_random: cells.iter().filter(|c| get(c, policy) > get(c, "random")).count(),
        beats_back: cells.iter().filter(|c| get(c, policy) > get(c, "back")).count(),
        cells: cells.len(),
    }
}

/// The result as a text table: reward per step per policy, and each trained policy's share of
/// the oracle.
pub fn table(r: &SuiteResult) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let names: Vec<&String> = r.cells[0].reward_per_step.iter().map(|(p, _)| p).collect();
    // A policy is named by its last path component; a run's `model.safetensors` by its run
    // directory, so that the models of two runs get two names. Names that still clash are
    // given whole.
    let last = |p: &str| {
        let path = Path::new(p);
        let named = if path.file_name().is_some_and(|f| f == cinedrone_agent::config::files::MODEL) { path.parent().and_then(Path::file_name) } else { path.file_name() };
        named.map(|f| f.to_string_lossy().to_string()).unwrap_or_else(|| p.to_string())
    };
    let short = |p: &str| {
        let n = last(p);
        if names.iter().filter(|q| last(q) == n).count() > 1 { p.to_string() } else { n }
    };
    let _ = writeln!(s, "suite {}: {} episodes a cell and seed, seeds {:?}; reward per step (share of the oracle)", r.suite, r.episodes, r.seeds);
    let _ = write!(s, "{:<28} {:<9}", "world", "route");
    for n in &names {
        let _ = write!(s, " {:>16}", short(n));
    }
    s.push('\n');
    for c in &r.cells {
        let _ = write!(s, "{:<28} {:<9}", short(&c.world), c.route);
        for ((p, v), (_, f)) in c.reward_per_step.iter().zip(&c.of_oracle) {
            match f {
                _ if p == "oracle" => {
                    let _ = write!(s, " {:>16.3}", v);
                }
                Some(f) => {
                    let _ = write!(s, " {:>8.3} ({:>4.0}%)", v, f * 100.0);
                }
                None => {
                    let _ = write!(s, " {:>8.3} (   -)", v);
                }
            }
        }
        s.push('\n');
    }
    for m in &r.summaries {
        let _ = writeln!(
            s,
            "{}: mean {:.1} % of the oracle, worst {:.1} % ({}) over {} cells with a share; beats random in {}/{} cells, back in {}/{}",
            short(&m.policy),
            m.mean_of_oracle.unwrap_or(f64::NAN) * 100.0,
            m.worst_of_oracle.unwrap_or(f64::NAN) * 100.0,
            m.worst_cell,
            m.cells_with_share,
            m.beats_random,
            m.cells,
            m.beats_back,
            m.cells
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The generator seed of a cell's world, `None` for a built-in world as it is.
    fn seed(world: &str) -> Option<u64> {
        world.split_once('@').map(|(_, s)| s.parse().expect("a numeric generator seed"))
    }

    /// The seed sets stay apart: tuning suites draw 900–999, the held-out suite 1000–1999,
    /// and no layout is in two suites.
    #[test]
    fn the_suites_keep_to_their_generator_seeds() {
        for (suite, cells, range) in [("validation", VALIDATION, 900..1000), ("validation-roam", VALIDATION_ROAM, 900..1000), ("heldout", HELDOUT, 1000..2000)] {
            for (world, routes) in cells {
                assert!(!routes.is_empty(), "{suite}: {world} has no route");
                if let Some(s) = seed(world) {
                    assert!(range.contains(&s), "{suite}: {world} is outside seeds {range:?}");
                }
            }
        }
        let mut layouts: Vec<&str> = VALIDATION.iter().chain(VALIDATION_ROAM).chain(HELDOUT).map(|(w, _)| *w).collect();
        let n = layouts.len();
        layouts.sort();
        layouts.dedup();
        assert_eq!(layouts.len(), n, "a layout is in two suites");
        assert_eq!(cells("validation-roam").unwrap().len(), 6);
        assert!(cells("test").is_err());
    }
}
