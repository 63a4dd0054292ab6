//! `cinedrone eval`: runs policies for N episodes and prints the evaluation record — a table
//! by default, exactly one JSON object with `--json`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use cinedrone_sim::EvalRecord;
use cinedrone_sim::eval::evaluate_runs;
use clap::Args;

use crate::common::{SceneArgs, load_world, make_env, policy_factory, progress};

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Policy, or several separated by commas: random, back, front, left, right, oracle, a
    /// trained model (a `cinedrone train` output DIR or DIR/model.safetensors), or
    /// lookahead[-K][-dD]:DIR, the model searching the next D steps over K guesses of the
    /// actor first (K = 1, D = 2; DIR `greedy` for the search without a model).
    #[arg(long, default_value = "random")]
    policy: String,
    /// Episodes per policy.
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Evaluation seed: episode i starts from a seed derived from it.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object (the evaluation record; `{"records": [...]}` for several policies).
    #[arg(long)]
    json: bool,
    /// Also write the record(s) to this JSON file, and the resolved config beside it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also score every policy by a synthetic rater panel's noise-free opinion (field
    /// `panel_reward_per_step`: the raters' mean opinion before noise and rounding, mapped
    /// to a reward, −1 for a crash): `a` (the default [raters] panel), `b` (the second panel,
    /// presets/panel-b.toml) or a config file with a [raters] table.
    #[arg(long)]
    panel: Option<String>,
}

/// The [raters] panel `--panel` names.
pub fn panel_config(arg: &str) -> Result<cinedrone_agent::config::RatersConfig> {
    Ok(match arg {
        "a" => cinedrone_agent::config::RatersConfig::default(),
        "b" => cinedrone_agent::TrainConfig::from_toml(crate::reward::PANEL_B, None)?.raters,
        path => cinedrone_agent::TrainConfig::from_file(std::path::Path::new(path))?.raters,
    })
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(a.episodes >= 1, "--episodes: must be at least 1");
    let world = load_world(&a.scene.world)?;
    let cfg = a.scene.config()?;
    let config_toml = cfg.to_toml();
    let policies = policy_list(&a.policy)?;
    let panel = a.panel.as_deref().map(panel_config).transpose().map_err(|e| e.context(format!("--panel {}", a.panel.as_deref().unwrap_or_default())))?;
    let reward_cfg = cfg.reward.clone();
    let (records, secs, runs) = evaluate_policies_runs(world, cfg, a.scene.route.as_deref(), &policies, a.episodes, a.seed, true)?;
    let mut values: Vec<serde_json::Value> = records.iter().map(serde_json::to_value).collect::<Result<_, _>>()?;
    let mut panel_scores = vec![];
    if let Some(p) = &panel {
        for (v, r) in values.iter_mut().zip(&runs) {
            let score = crate::reward::panel_reward_per_step(p, &reward_cfg, r);
            v["panel_reward_per_step"] = serde_json::json!(score);
            panel_scores.push(score);
        }
    }
    let json = if values.len() == 1 { serde_json::to_string(&values[0])? } else { serde_json::to_string(&serde_json::json!({ "records": values }))? };
    if let Some(out) = &a.out {
        // The record and its config as a unit: both files or neither.
        use std::io::Write;
        let record = format!("{json}\n");
        type Fill<'a> = Box<dyn FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()> + 'a>;
        let files: Vec<(std::path::PathBuf, Fill)> = vec![(out.clone(), Box::new(|w| w.write_all(record.as_bytes()))), (out.with_extension("config.toml"), Box::new(|w| w.write_all(config_toml.as_bytes())))];
        cinedrone_world::file::write_all_or_none(files)?;
    }
    if a.json {
        println!("{json}");
    } else {
        print_table(&records, &secs);
        for (r, p) in records.iter().zip(&panel_scores) {
            println!("{:<10} panel opinion/step {p:+.4} (synthetic panel {})", r.policy, a.panel.as_deref().unwrap_or_default());
        }
    }
    Ok(())
}

/// The evaluation records of `policies` on `world` and `route`, as `cinedrone eval` computes
/// them (the Python package's `evaluate` calls this too), with each policy's wall seconds;
/// `bars` draws a progress bar per policy.
pub fn evaluate_policies(world: cinedrone_world::World, cfg: cinedrone_sim::Config, route: Option<&str>, policies: &[&str], episodes: usize, seed: u64, bars: bool) -> Result<(Vec<EvalRecord>, Vec<f64>)> {
    let (records, secs, _) = evaluate_policies_runs(world, cfg, route, policies, episodes, seed, bars)?;
    Ok((records, secs))
}

/// Every episode of one policy's evaluation, as flown.
pub type Flown = Vec<Vec<cinedrone_sim::StepInfo>>;

/// [`evaluate_policies`] with every policy's episodes as flown.
pub fn evaluate_policies_runs(world: cinedrone_world::World, cfg: cinedrone_sim::Config, route: Option<&str>, policies: &[&str], episodes: usize, seed: u64, bars: bool) -> Result<(Vec<EvalRecord>, Vec<f64>, Vec<Flown>)> {
    anyhow::ensure!(episodes >= 1, "--episodes: must be at least 1");
    let world_name = world.name.clone();
    let env = make_env(world, cfg, route)?;
    let factories = policies.iter().map(|p| policy_factory(p)).collect::<Result<Vec<_>>>()?;
    let mut records = vec![];
    let mut secs = vec![];
    let mut all_runs = vec![];
    for (name, make) in policies.iter().zip(&factories) {
        let pb = if bars { progress(episodes as u64, name) } else { indicatif::ProgressBar::hidden() };
        let t = Instant::now();
        let (rec, runs) = evaluate_runs(&env, &world_name, name, make.as_ref(), episodes, seed, &|| pb.inc(1));
        pb.finish_and_clear();
        secs.push(t.elapsed().as_secs_f64());
        records.push(rec);
        all_runs.push(runs);
    }
    Ok((records, secs, all_runs))
}

fn print_table(records: &[EvalRecord], secs: &[f64]) {
    let r0 = &records[0];
    println!("{} / {}, planner {}, {} episodes, seed {}", r0.world, r0.route, r0.planner, r0.episodes, r0.seed);
    println!("{:<10} {:>11} {:>6} {:>9} {:>9} {:>8} {:>8} {:>7} {:>6} {:>9} {:>7}", "policy", "reward/step", "std", "collision", "occluded", "tilt ok", "pres ok", "switch", "180°", "shot len", "wall s");
    for (r, s) in records.iter().zip(secs) {
        println!(
            "{:<10} {:>11.4} {:>6.3} {:>9.3} {:>9.3} {:>8.3} {:>8.3} {:>7.3} {:>6} {:>9.2} {:>7.1}",
            r.policy,
            r.mean_reward_per_step,
            r.std_reward_per_step,
            r.collision_rate,
            r.occluded_frame_rate,
            r.tilt_in_bounds_rate,
            r.presence_in_bounds_rate,
            r.switch_rate,
            r.switch_180_rate.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into()),
            r.mean_shot_length_steps,
            s
        );
    }
}

/// The policies of `--policy A,B,...`: every entry non-empty (`back,,front` is a typo, not
/// two policies) and none given twice (two records of one name could not be told apart).
pub fn policy_list(arg: &str) -> Result<Vec<&str>> {
    let list: Vec<&str> = arg.split(',').map(str::trim).collect();
    for (i, p) in list.iter().enumerate() {
        if p.is_empty() {
            anyhow::bail!("--policy '{arg}': entry {} is empty (separate policies by single commas)", i + 1);
        }
        if list[..i].contains(p) {
            anyhow::bail!("--policy '{arg}': '{p}' is given twice");
        }
    }
    Ok(list)
}
