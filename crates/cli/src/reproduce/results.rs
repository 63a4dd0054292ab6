//! The results of `reproduce`, typed: the evaluation records read back from the cached
//! files (the same [`EvalRecord`] `eval --json` writes), and the rows, gaps, behaviours and
//! curves of `results.json` built from them.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use cinedrone_sim::EvalRecord;
use cinedrone_sim::eval::mean_std;
use serde::{Deserialize, Serialize};

use super::paper::paper;
use super::plan::{Plan, Scale, Trained};
use super::{FRESH_WORLD, ReproduceArgs};

/// The evaluation records of one file, by policy name.
pub struct Records {
    path: String,
    by_policy: BTreeMap<String, EvalRecord>,
}

/// What `eval --out` writes: one record, or several under `records`.
#[derive(Deserialize)]
#[serde(untagged)]
enum RecordFile {
    Many { records: Vec<EvalRecord> },
    One(Box<EvalRecord>),
}

impl Records {
    /// Reads an evaluation file.
    pub fn read(path: &Path) -> Result<Records> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: reading", path.display()))?;
        let file: RecordFile = serde_json::from_str(&text).with_context(|| format!("{}: not an evaluation record", path.display()))?;
        let list = match file {
            RecordFile::Many { records } => records,
            RecordFile::One(r) => vec![*r],
        };
        Ok(Records { path: path.display().to_string(), by_policy: list.into_iter().map(|r| (r.policy.clone(), r)).collect() })
    }

    /// The record of `policy`; an error naming the file if the file has none (a cache
    /// entry from another plan, or a damaged one).
    pub fn get(&self, policy: &str) -> Result<&EvalRecord> {
        self.by_policy.get(policy).with_context(|| format!("{}: no record of policy {policy} (delete the file to evaluate again)", self.path))
    }

    /// Every record, by policy name.
    pub fn all(&self) -> impl Iterator<Item = &EvalRecord> {
        self.by_policy.values()
    }
}

/// A row of Tables I–III: one policy on one world and route.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Row {
    /// `random`, `back`, `trained`, `oracle`, or the training world/route of Table III.
    pub policy: String,
    /// Planner.
    pub planner: String,
    /// Training world of a trained policy.
    pub train_world: Option<String>,
    /// Training route of a trained policy.
    pub train_route: Option<String>,
    /// Evaluation world.
    pub world: String,
    /// Evaluation route.
    pub route: String,
    /// Mean reward per step (over training seeds where there are several).
    pub mean: f64,
    /// Standard deviation over training seeds, or over episodes where there is one.
    pub std: f64,
    /// Training seeds.
    pub seeds: Vec<u64>,
    /// Evaluation episodes.
    pub episodes: usize,
    /// Collision rate.
    pub collision_rate: f64,
    /// The paper's number, if it published one.
    pub paper: Option<f64>,
}

/// The optimality gap of one cell: trained against the oracle on the oracle's episodes.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Gap {
    /// World.
    pub world: String,
    /// Route.
    pub route: String,
    /// Planner.
    pub planner: String,
    /// Trained policy's mean reward per step (mean over seeds).
    pub trained: f64,
    /// The oracle's.
    pub oracle: f64,
    /// trained / oracle.
    pub ratio: f64,
    /// Episodes.
    pub episodes: usize,
    /// Training seeds.
    pub seeds: Vec<u64>,
}

/// How one policy behaved in one evaluation (Fig. 6's behaviours).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Behaviour {
    /// World (a file's name without `.world.toml`).
    pub world: String,
    /// Route.
    pub route: String,
    /// Planner.
    pub planner: String,
    /// Policy (a trained one by its training world, route and seed).
    pub policy: String,
    /// Episodes.
    pub episodes: usize,
    /// Mean reward per step.
    pub mean: f64,
    /// 180° switches over switches (`null` without switches).
    pub switch_180_share: Option<f64>,
    /// Mean shot length in steps.
    pub mean_shot_length_steps: f64,
    /// Switches over decisions.
    pub switch_rate: f64,
    /// Collision rate.
    pub collision_rate: f64,
    /// Frames over obstacles.
    pub over_obstacle_frame_rate: f64,
    /// Occluded frames.
    pub occluded_frame_rate: f64,
}

/// A training run's reward curve (Fig. 6), by [`cinedrone_agent::log::curve_points`].
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Curve {
    /// Training world.
    pub world: String,
    /// Training route.
    pub route: String,
    /// Training seed.
    pub seed: u64,
    /// Training episodes.
    pub episodes: u64,
    /// Episodes a point.
    pub bin: usize,
    /// Reward per rated step of each group of `bin` episodes.
    pub points: Vec<f64>,
}

/// Fig. 6.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Fig6 {
    /// Reward curves of every training.
    pub reward_curves: Vec<Curve>,
    /// Every policy in every main evaluation.
    pub behaviours: Vec<Behaviour>,
    /// The behaviours on worlds no policy trained on.
    pub generalisation: Vec<Behaviour>,
    /// Where the Autzen world came from.
    pub autzen: String,
}

/// The generalisation table (issue 25): the held-out suite's cells, each policy's reward per
/// step and share of the oracle, from `cinedrone suite`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Generalisation {
    /// Episodes per cell and seed.
    pub episodes: usize,
    /// Evaluation seeds.
    pub seeds: Vec<u64>,
    /// The policies, by label, in the order of every row's values.
    pub policies: Vec<String>,
    /// One row per cell.
    pub rows: Vec<GeneralisationRow>,
    /// Each trained policy over the suite.
    pub summaries: Vec<crate::suite::Summary>,
}

/// One cell of the generalisation table.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct GeneralisationRow {
    /// World (a file's name without `.world.toml`).
    pub world: String,
    /// Route.
    pub route: String,
    /// Reward per step of each policy.
    pub reward: Vec<f64>,
    /// Its share of the oracle's (`None` where the oracle's is not above 0).
    pub of_oracle: Vec<Option<f64>>,
}

/// Job counts of a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct JobCounts {
    /// Jobs in the plan.
    pub total: usize,
    /// Trainings (and imports) run this time.
    pub trainings_run: usize,
    /// Other jobs run this time.
    pub others_run: usize,
    /// Jobs found in the cache.
    pub cached: usize,
}

/// How the results were made.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Meta {
    /// Package version and the binary's digest.
    pub code_version: String,
    /// `--quick`.
    pub quick: bool,
    /// `--smoke`.
    pub smoke: bool,
    /// Training seeds.
    pub seeds: Vec<u64>,
    /// Evaluation seed.
    pub eval_seed: u64,
    /// Episodes of each part.
    pub scale: Scale,
    /// Every job's command line.
    pub commands: Vec<String>,
    /// Config files the jobs read, by path.
    pub configs: BTreeMap<String, String>,
    /// The default training config.
    pub default_config: String,
    /// Wall time of the run in s.
    pub wall_s: f64,
    /// Job counts.
    pub jobs: JobCounts,
}

/// `results.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Results {
    /// Table I.
    pub table1: Vec<Row>,
    /// Table II.
    pub table2: Vec<Row>,
    /// Table III.
    pub table3: Vec<Row>,
    /// Trained against the oracle.
    pub oracle_gap: Vec<Gap>,
    /// Worlds no policy trained on: the held-out suite (issue 25).
    pub generalisation: Generalisation,
    /// Fig. 6.
    pub fig6: Fig6,
    /// How they were made.
    pub meta: Meta,
}

/// A results row: the mean over `recs` (one per training seed, or one).
#[allow(clippy::too_many_arguments)]
fn row(policy: &str, planner: &str, train: Option<&Trained>, world: &str, route: &str, recs: &[&EvalRecord], seeds: Vec<u64>, paper: Option<f64>) -> Row {
    let means: Vec<f64> = recs.iter().map(|r| r.mean_reward_per_step).collect();
    let (mean, std_seeds) = mean_std(&means);
    // Over training seeds where there are several, else over the evaluation's episodes.
    let std = if recs.len() > 1 { std_seeds } else { recs.first().map_or(0.0, |r| r.std_episode_reward_per_step) };
    let collision_rate = mean_std(&recs.iter().map(|r| r.collision_rate).collect::<Vec<_>>()).0;
    Row {
        policy: policy.into(),
        planner: planner.into(),
        train_world: train.map(|t| t.world.clone()),
        train_route: train.map(|t| t.route.clone()),
        world: world.into(),
        route: route.into(),
        mean,
        std,
        seeds,
        episodes: recs.first().map_or(0, |r| r.episodes),
        collision_rate,
        paper,
    }
}

fn world_label(w: &str) -> String {
    Path::new(w).file_name().and_then(|f| f.to_str()).map(|f| f.trim_end_matches(".world.toml").to_string()).unwrap_or_else(|| w.to_string())
}

/// Builds the results from the finished jobs (`wall_s` and `jobs` filled in by the caller).
pub fn assemble(p: &Plan, a: &ReproduceArgs) -> Result<Results> {
    let rec = |w: &str, r: &str, planner: &str, tag: &'static str| -> Result<Records> {
        let path = p.evals.get(&(w.to_string(), r.to_string(), planner.to_string(), tag)).with_context(|| format!("no evaluation of {w}/{r} ({planner}, {tag}) in the plan"))?;
        Records::read(path)
    };
    let (ne, no) = ("main", "oracle");
    let n_oracle = p.scale.oracle;
    let mut table1 = vec![];
    let mut gaps = vec![];
    let seeds: Vec<u64> = p.block.iter().map(|t| t.seed).collect();
    let gap = |world: &str, route: &str, planner: &str, trained: f64, oracle: f64, seeds: Vec<u64>| Gap { world: world.into(), route: route.into(), planner: planner.into(), trained, oracle, ratio: trained / oracle, episodes: n_oracle, seeds };
    for w in ["blockworld-train", "blockworld-test1", "blockworld-test2"] {
        for planner in ["chomp", "direct"] {
            let r = rec(w, "path", planner, ne)?;
            let published = |policy: &str| if planner == "chomp" { paper("table1", policy, w, "path") } else { None };
            for b in ["random", "back"] {
                table1.push(row(b, planner, None, w, "path", &[r.get(b)?], vec![], published(b)));
            }
            let trained = p.block.iter().map(|t| r.get(&t.policy())).collect::<Result<Vec<_>>>()?;
            table1.push(row("trained", planner, Some(&p.block[0]), w, "path", &trained, seeds.clone(), published("trained")));
            let g = rec(w, "path", planner, no)?;
            let oracle = g.get("oracle")?;
            table1.push(row("oracle", planner, None, w, "path", &[oracle], vec![], None));
            let tg = p.block.iter().map(|t| g.get(&t.policy()).map(|r| r.mean_reward_per_step)).collect::<Result<Vec<_>>>()?;
            gaps.push(gap(w, "path", planner, mean_std(&tg).0, oracle.mean_reward_per_step, seeds.clone()));
        }
    }
    let mut table2 = vec![];
    for route in ["mountain", "block", "pillar", "long"] {
        let r = rec("bigmap", route, "chomp", ne)?;
        let own = &p.bigmap[route];
        for b in ["random", "back"] {
            table2.push(row(b, "chomp", None, "bigmap", route, &[r.get(b)?], vec![], paper("table2", b, "bigmap", route)));
        }
        table2.push(row("trained", "chomp", Some(own), "bigmap", route, &[r.get(&own.policy())?], vec![own.seed], paper("table2", "trained", "bigmap", route)));
        if route != "long" {
            let l = &p.bigmap["long"];
            table2.push(row("trained on long", "chomp", Some(l), "bigmap", route, &[r.get(&l.policy())?], vec![l.seed], None));
        }
        let g = rec("bigmap", route, "chomp", no)?;
        let oracle = g.get("oracle")?;
        table2.push(row("oracle", "chomp", None, "bigmap", route, &[oracle], vec![], None));
        gaps.push(gap("bigmap", route, "chomp", g.get(&own.policy())?.mean_reward_per_step, oracle.mean_reward_per_step, vec![own.seed]));
    }
    let mut table3 = vec![];
    let r = rec("neighborhood", "test", "chomp", ne)?;
    table3.push(row("random", "chomp", None, "neighborhood", "test", &[r.get("random")?], vec![], paper("table3", "random", "neighborhood", "test")));
    table3.push(row("back", "chomp", None, "neighborhood", "test", &[r.get("back")?], vec![], None));
    for (label, t) in [("bigmap/long", &p.bigmap["long"]), ("bigmap/block", &p.bigmap["block"]), ("neighborhood/train", &p.hood["train"]), ("neighborhood/roam", &p.hood["roam"])] {
        table3.push(row(label, "chomp", Some(t), "neighborhood", "test", &[r.get(&t.policy())?], vec![t.seed], paper("table3", label, "neighborhood", "test")));
    }
    let g = rec("neighborhood", "test", "chomp", no)?;
    let ht = &p.hood["train"];
    let oracle = g.get("oracle")?;
    table3.push(row("oracle", "chomp", None, "neighborhood", "test", &[oracle], vec![], None));
    gaps.push(gap("neighborhood", "test", "chomp", g.get(&ht.policy())?.mean_reward_per_step, oracle.mean_reward_per_step, vec![ht.seed]));

    // Fig. 6: behaviours of every evaluated policy, and the worlds no policy trained on.
    let mut behaviours = vec![];
    let mut general = vec![];
    let mut worlds: Vec<(String, String)> = vec![("bigmap".into(), "roam".into()), (FRESH_WORLD.into(), "roam".into())];
    if let Some(az) = &p.autzen {
        worlds.push((az.display().to_string(), "roam".into()));
    }
    let trainings = || p.block.iter().chain(p.bigmap.values()).chain(p.hood.values()).chain(std::iter::once(&p.generalist));
    let trained_name =
        |policy: &str| -> String { trainings().find(|t| t.policy() == policy).map_or_else(|| policy.to_string(), |t| if t.world == "generalist" { format!("generalist s{}", t.seed) } else { format!("trained {}/{} s{}", t.world, t.route, t.seed) }) };
    // `lookahead[-K][-dD][-qP]:MODEL` reads as "lookahead[-K][-dD][-qP] <the model's name>".
    let named = |policy: &str| -> String {
        match policy.split_once(':').filter(|_| cinedrone_agent::lookahead::parse_name(policy).is_some()) {
            Some((head, model)) => format!("{head} {}", trained_name(model)),
            None => trained_name(policy),
        }
    };
    let suite: crate::suite::SuiteResult = serde_json::from_str(&std::fs::read_to_string(&p.suite).with_context(|| format!("{}: reading", p.suite.display()))?).with_context(|| format!("{}: not a suite result", p.suite.display()))?;
    let generalisation = Generalisation {
        episodes: suite.episodes,
        seeds: suite.seeds.clone(),
        policies: suite.cells.first().map(|c| c.reward_per_step.iter().map(|(n, _)| named(n)).collect()).unwrap_or_default(),
        rows: suite.cells.iter().map(|c| GeneralisationRow { world: world_label(&c.world), route: c.route.clone(), reward: c.reward_per_step.iter().map(|x| x.1).collect(), of_oracle: c.of_oracle.iter().map(|x| x.1).collect() }).collect(),
        summaries: suite
            .summaries
            .iter()
            .map(|m| crate::suite::Summary { policy: named(&m.policy), worst_cell: world_label(m.worst_cell.split(" / ").next().unwrap_or("")) + " / " + m.worst_cell.split(" / ").nth(1).unwrap_or(""), ..m.clone() })
            .collect(),
    };
    for ((w, r, planner, tag), path) in &p.evals {
        if *tag != ne {
            continue;
        }
        for x in Records::read(path)?.all() {
            let b = Behaviour {
                world: world_label(w),
                route: r.clone(),
                planner: planner.clone(),
                policy: named(&x.policy),
                episodes: x.episodes,
                mean: x.mean_reward_per_step,
                switch_180_share: x.switch_180_rate,
                mean_shot_length_steps: x.mean_shot_length_steps,
                switch_rate: x.switch_rate,
                collision_rate: x.collision_rate,
                over_obstacle_frame_rate: x.over_obstacle_frame_rate,
                occluded_frame_rate: x.occluded_frame_rate,
            };
            if worlds.iter().any(|(gw, gr)| gw == w && gr == r) {
                general.push(b.clone());
            }
            behaviours.push(b);
        }
    }
    // Reward curves (30 episodes a point in the full run) from the trainings' metrics, by
    // the same definition as each run's own reward_curve.svg.
    let mut curves = vec![];
    for t in trainings() {
        let log = cinedrone_agent::log::read_metrics_csv(&t.dir.join(cinedrone_agent::config::files::METRICS))?;
        let bin = p.scale.curve_bin.max(1);
        let points = cinedrone_agent::log::curve_points(&log, bin as u64).into_iter().map(|(_, y)| y).collect();
        curves.push(Curve { world: t.world.clone(), route: t.route.clone(), seed: t.seed, episodes: t.episodes, bin, points });
    }
    Ok(Results {
        table1,
        table2,
        table3,
        oracle_gap: gaps,
        generalisation,
        fig6: Fig6 { reward_curves: curves, behaviours, generalisation: general, autzen: p.autzen_note.clone() },
        meta: Meta {
            code_version: p.cache.version.clone(),
            quick: a.quick,
            smoke: a.smoke,
            seeds,
            eval_seed: a.eval_seed,
            scale: p.scale,
            commands: p.trainings.iter().chain(p.later.iter()).map(|j| format!("cinedrone {}", j.args.join(" "))).collect(),
            configs: p.configs.clone(),
            default_config: cinedrone_agent::TrainConfig::default().to_toml(),
            wall_s: 0.0,
            jobs: JobCounts { total: 0, trainings_run: 0, others_run: 0, cached: 0 },
        },
    })
}
