//! `cinedrone reward fit`: a reward model from people's judgements.
//!
//! Star ratings come from `ratings.sqlite` files of `cinedrone rate` runs: every rated step
//! with its frames (each rating is one sample; crashes, rated 0 by rule, are left out).
//! Rankings come from user-study directories (`cinedrone study make` + `serve`): each
//! participant's ranking of a scene's clips is a set of preferences between the clips'
//! episodes, whose steps are re-flown here (the simulator is deterministic) and checked
//! against the shots and reward the study recorded, so a study made with another config is
//! refused rather than silently mis-read.
//!
//! The fit is scored on held-out episodes and scenes first (about `--held-out` of them,
//! whole), then refitted on everything and written atomically.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use cinedrone_reward::model::{self, FitData, ModelConfig, Preference, RatedStep, StepInput, StepX};
use cinedrone_reward::{RewardConfig, stars_to_reward};
use cinedrone_sim::{Config, Shot};
use clap::Args;
use serde::Serialize;

use crate::common::{load_world, write_text};

#[derive(Args)]
pub struct FitArgs {
    /// Rating databases (`DIR/ratings.sqlite` of `cinedrone rate`), one or more.
    #[arg(long, num_args = 1..)]
    ratings: Vec<PathBuf>,
    /// User-study directories whose rankings to fit as preferences, one or more.
    #[arg(long, num_args = 1..)]
    rankings: Vec<PathBuf>,
    /// The model file to write (JSON).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the fit.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Share of episodes and scenes held out to score the fit before the final fit on all.
    #[arg(long, default_value_t = 0.2)]
    held_out: f64,
    /// A TOML file: the simulator's tables (the `[reward]` bounds the features are judged
    /// against; the config the study's clips were flown with) and an optional `[model]`
    /// table (cinedrone_reward::model::ModelConfig).
    #[arg(long)]
    config: Option<PathBuf>,
}

/// What `reward fit` found, printed and written beside the model as RM.report.json.
#[derive(Serialize)]
struct FitReport {
    ratings: usize,
    rated_steps: usize,
    steps_without_frames: usize,
    preferences: usize,
    held_out: model::HeldOut,
    rating_noise: f64,
    sources: Vec<String>,
}

pub fn run(a: FitArgs) -> Result<()> {
    anyhow::ensure!(!a.ratings.is_empty() || !a.rankings.is_empty(), "give --ratings DB... and/or --rankings STUDY...: there is nothing to fit");
    anyhow::ensure!((0.0..0.9).contains(&a.held_out), "--held-out: must be within [0, 0.9), got {}", a.held_out);
    let (sim, mcfg) = match &a.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
            let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", p.display(), e.message()))?;
            let m: ModelConfig = match table.remove("model") {
                Some(toml::Value::Table(t)) => cinedrone_agent::config::table_into(t, "model", Some(p))?,
                Some(_) => anyhow::bail!("{}: model: must be a table", p.display()),
                None => ModelConfig::default(),
            };
            (Config::from_toml(&toml::to_string(&table)?, Some(p))?, m)
        }
        None => (Config::default(), ModelConfig::default()),
    };
    mcfg.validate().map_err(|e| anyhow::anyhow!("model.{}: {}", e.field, e.reason))?;
    let reward = sim.reward.clone();
    let mut data = FitData::default();
    let mut sources = vec![];
    let mut without = 0;
    let mut rated_steps = 0;
    for (k, db) in a.ratings.iter().enumerate() {
        let (rows, missing) = cinedrone_web::rate::db::read_rated_steps(db).map_err(|e| anyhow::anyhow!("--ratings {}", cinedrone_web::errors::chain(&e)))?;
        without += missing;
        let before = data.ratings.len();
        for r in &rows {
            let (Some(shot), Some(prev)) = (Shot::parse(&r.shot), Shot::parse(&r.prev_shot)) else {
                anyhow::bail!("--ratings {}: episode {} step {}: unknown shot '{}' or '{}'", db.display(), r.episode, r.step, r.shot, r.prev_shot);
            };
            let input = StepInput { frames: &r.metrics, shot: shot.index(), prev_shot: prev.index(), count: r.count, switch_180: r.switch_180 };
            if input.collided() {
                continue;
            }
            rated_steps += 1;
            let x = model::features(&reward, &input);
            for &s in &r.stars {
                // A 0 (a crash) on a step without one is a rater's mistake the model cannot use.
                if s == 0 {
                    continue;
                }
                let y = stars_to_reward(s as i64).expect("0-5 stars, checked by the reader");
                data.ratings.push(RatedStep { x, reward: y, group: (k as u64) << 40 | r.episode });
            }
        }
        sources.push(format!("{}: {} ratings", db.display(), data.ratings.len() - before));
    }
    for (k, dir) in a.rankings.iter().enumerate() {
        let prefs = study_preferences(dir, &sim, &reward, k as u64).with_context(|| format!("--rankings {}", dir.display()))?;
        sources.push(format!("{}: {} preferences", dir.display(), prefs.len()));
        data.preferences.extend(prefs);
    }
    anyhow::ensure!(!data.ratings.is_empty() || !data.preferences.is_empty(), "no ratings or rankings to fit in {}", sources.join("; "));
    let (train, test) = model::split(&data, a.held_out, a.seed);
    let held = if a.held_out > 0.0 && (!test.ratings.is_empty() || !test.preferences.is_empty()) && (!train.ratings.is_empty() || !train.preferences.is_empty()) {
        let m = model::fit(&train, &reward, &mcfg, a.seed).map_err(|e| anyhow::anyhow!("fit: {}: {}", e.field, e.reason))?;
        let mean = if train.ratings.is_empty() { 0.0 } else { train.ratings.iter().map(|r| r.reward).sum::<f64>() / train.ratings.len() as f64 };
        model::held_out(&m, &test, mean)
    } else {
        model::HeldOut::default()
    };
    let m = model::fit(&data, &reward, &mcfg, a.seed).map_err(|e| anyhow::anyhow!("fit: {}: {}", e.field, e.reason))?;
    cinedrone_agent::assist::save_model(&m, &a.out)?;
    let report = FitReport { ratings: data.ratings.len(), rated_steps, steps_without_frames: without, preferences: data.preferences.len(), held_out: held.clone(), rating_noise: m.rating_noise, sources };
    let report_path = a.out.with_extension("report.json");
    write_text(&report_path, &serde_json::to_string_pretty(&report)?)?;
    println!("fitted a reward model of {} members to {} ratings ({} steps) and {} preferences", m.members.len(), report.ratings, rated_steps, report.preferences);
    if without > 0 {
        println!("left out {without} rated steps recorded without their frames (a database from before reward models)");
    }
    if held.ratings > 0 {
        println!(
            "held out {} ratings: RMSE {:.3} (predicting the mean: {:.3}); within 1 sd {:.0} % (68 % if calibrated), within 2 sd {:.0} % (95 %); spread vs error r = {:.2}",
            held.ratings,
            held.rmse,
            held.rmse_of_mean,
            100.0 * held.within_1_sd,
            100.0 * held.within_2_sd,
            held.spread_error_correlation
        );
    }
    if held.preferences > 0 {
        println!("held out {} preferences: {:.0} % ordered as people did", held.preferences, 100.0 * held.preference_accuracy);
    }
    println!("wrote {} and {}; train with --reward model:{}", a.out.display(), report_path.display(), a.out.display());
    Ok(())
}

/// The preferences of a study's rankings: for every participant and scene, every pair of
/// clips ranked one above the other. `k` keeps groups of several studies apart.
fn study_preferences(dir: &std::path::Path, sim: &Config, reward: &RewardConfig, k: u64) -> Result<Vec<Preference>> {
    let study = cinedrone_web::study::spec::Study::open(dir, false).map_err(|e| anyhow::anyhow!("{e}"))?;
    let db = cinedrone_web::study::db::Db::open(&study.db_path()).map_err(|e| anyhow::anyhow!("{}", cinedrone_web::errors::chain(&e)))?;
    let rows = db.rankings().map_err(|e| anyhow::anyhow!("{}", cinedrone_web::errors::chain(&e)))?;
    // Re-fly each clip's episode once, checked against what the study recorded.
    let mut episodes: BTreeMap<(String, String), Vec<StepX>> = BTreeMap::new();
    let mut needed: Vec<(String, String)> = rows.iter().map(|r| (r.scene.clone(), r.policy.clone())).collect();
    needed.sort();
    needed.dedup();
    for (scene, label) in needed {
        let s = study.spec.scene(&scene).with_context(|| format!("a ranking of scene '{scene}', which the study does not have"))?;
        let p = study.spec.policies.iter().find(|p| p.label == label).with_context(|| format!("a ranking of policy '{label}', which the study does not have"))?;
        let clip = study.spec.clip(&scene, &label).with_context(|| format!("no clip of scene {scene} and policy {label}"))?;
        let world = load_world(&s.world)?;
        let (_, steps) = crate::film::fly_world(world, Some(&s.route), &p.policy, s.seed, sim.clone()).with_context(|| format!("re-flying scene {scene} with policy {label} ({})", p.policy))?;
        let shots: Vec<String> = steps.iter().map(|x| x.shot.name().to_string()).collect();
        let mean = steps.iter().map(|x| x.reward.total).sum::<f64>() / steps.len().max(1) as f64;
        anyhow::ensure!(
            shots == clip.shots && (mean - clip.mean_reward_per_step).abs() < 1e-9,
            "scene {scene}, policy {label}: re-flying the episode gave shots {shots:?} (reward {mean:.4}/step) but the study recorded {:?} ({:.4}/step); pass the --config the study was made with",
            clip.shots,
            clip.mean_reward_per_step
        );
        let xs = steps
            .iter()
            .map(|st| {
                let metrics: Vec<_> = st.frames.iter().map(|f| f.metrics).collect();
                let input = StepInput { frames: &metrics, shot: st.shot.index(), prev_shot: st.prev_shot.index(), count: st.count, switch_180: st.switch_180 };
                if input.collided() { StepX::Crash } else { StepX::Judged(model::features(reward, &input)) }
            })
            .collect();
        episodes.insert((scene, label), xs);
    }
    let mut by_answer: BTreeMap<(String, String), Vec<(f64, String)>> = BTreeMap::new();
    for r in &rows {
        by_answer.entry((r.participant.clone(), r.scene.clone())).or_default().push((r.rank, r.policy.clone()));
    }
    let scene_index: BTreeMap<&str, u64> = study.spec.scenes.iter().enumerate().map(|(i, s)| (s.id.as_str(), i as u64)).collect();
    let mut prefs = vec![];
    for ((_, scene), ranked) in by_answer {
        for (i, (ra, a)) in ranked.iter().enumerate() {
            for (rb, b) in &ranked[i + 1..] {
                let (better, worse) = match ra.total_cmp(rb) {
                    std::cmp::Ordering::Less => (a, b),
                    std::cmp::Ordering::Greater => (b, a),
                    std::cmp::Ordering::Equal => continue,
                };
                let ep = |l: &String| episodes[&(scene.clone(), l.clone())].clone();
                prefs.push(Preference { better: ep(better), worse: ep(worse), group: k << 40 | scene_index.get(scene.as_str()).copied().unwrap_or(0) });
            }
        }
    }
    Ok(prefs)
}
