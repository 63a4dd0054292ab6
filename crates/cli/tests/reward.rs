//! End-to-end tests of learning from few ratings (issue 21), through the real binary:
//! - `train --reward raters --assist --budget N` never asks more than N steps, records why it
//!   asked each, writes its reward model, and is deterministic;
//! - `train --reward model:RM` trains from that model, and bad model files are refused with
//!   the file and field named;
//! - `reward fit` fits a model to a real `ratings.sqlite` (written with the rating app's own
//!   database code, steps flown by the simulator, stars from the synthetic panel) and to a
//!   real study's rankings (`study make` + `study simulate`), and reports held-out error.

use std::path::Path;
use std::process::{Command, Output};

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).env_remove("CINEDRONE_FFMPEG").output().expect("cinedrone runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A quick config: the direct planner, the second panel.
fn quick_config(dir: &Path) -> String {
    let p = dir.join("quick.toml");
    std::fs::write(&p, "[planner]\nkind = \"direct\"\n[raters]\ncount = 3\npanel = \"b\"\nbias = [0.3, -0.5, 0.1]\nnoise = [0.7, 0.5, 0.6]\nseed = 77\n[assist]\nwarmup = 10\n[assist.model]\nmembers = 3\nmax_updates = 400\n").unwrap();
    p.to_str().unwrap().to_string()
}

/// The steps the assisted run asked about, from its assist.csv, and every row's `why`.
fn asked(dir: &Path) -> (usize, Vec<String>) {
    let text = std::fs::read_to_string(dir.join("assist.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("episode,step,why,predicted,spread,rated,reward"));
    let whys: Vec<String> = lines.map(|l| l.split(',').nth(2).unwrap().to_string()).collect();
    (whys.iter().filter(|w| ["warmup", "doubt", "random"].contains(&w.as_str())).count(), whys)
}

#[test]
fn assisted_training_keeps_its_budget_and_its_model_trains_a_policy() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = quick_config(dir.path());
    let run = |name: &str, budget: &str, query: &str| {
        let out = dir.path().join(name);
        let o = cinedrone(&["train", "--world", "blockworld-train", "--episodes", "30", "--seed", "4", "--reward", "raters", "--assist", "--budget", budget, "--query", query, "--config", &cfg, "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("assisted by a reward model") && stdout(&o).contains(&format!("asked the raters {budget} of 150 steps (budget {budget})")), "{}", stdout(&o));
        out
    };
    let a = run("a", "25", "uncertain");
    let (n, whys) = asked(&a);
    assert_eq!(whys.len(), 150, "one row per step");
    assert_eq!(n, 25, "the whole budget, and no more");
    assert_eq!(whys.iter().filter(|w| *w == "warmup").count(), 10, "the first fit waits for the warmup's ratings");
    assert!(whys.iter().any(|w| w == "doubt"), "later asks follow the model's doubt: {whys:?}");
    assert!(whys[..10].iter().all(|w| w == "warmup"));
    // Rated rows carry the raters' reward; model rows the prediction and doubt.
    let text = std::fs::read_to_string(a.join("assist.csv")).unwrap();
    for l in text.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        match f[2] {
            "model" => assert!(!f[3].is_empty() && !f[4].is_empty() && f[5].is_empty() && f[6] == f[3], "{l}"),
            "doubt" | "random" => assert!(!f[3].is_empty() && !f[5].is_empty() && f[6] == f[5], "{l}"),
            "warmup" => assert!(!f[5].is_empty(), "{l}"),
            other => panic!("unexpected why {other}: {l}"),
        }
    }
    let config = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert!(config.contains("[assist]") && config.contains("budget = 25") && config.contains("panel = \"b\""), "{config}");

    // The same seed and config: the same decisions, reward model and policy, byte for byte.
    let b = run("b", "25", "uncertain");
    for f in ["assist.csv", "reward_model.json", "model.safetensors"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f}");
    }
    // Random queries spend the same budget at random.
    let r = run("r", "25", "random");
    let (n, whys) = asked(&r);
    assert_eq!(n, 25);
    assert!(!whys.iter().any(|w| w == "doubt"));

    // The reward model trains a policy with nobody asked.
    let rm = a.join("reward_model.json");
    let out = dir.path().join("from-model");
    let o = cinedrone(&["train", "--world", "blockworld-train", "--episodes", "3", "--reward", &format!("model:{}", rm.display()), "--config", &cfg, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("from reward model reward_model.json"), "{}", stdout(&o));
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config.contains("reward_source = \"model\"") && config.contains("reward_model = "), "{config}");
    // It is judged as the evaluation of any policy: eval --panel scores by the panel.
    let o = cinedrone(&["eval", "--world", "blockworld-test1", "--policy", out.to_str().unwrap(), "--episodes", "2", "--json", "--panel", "b"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["panel_reward_per_step"].as_f64().is_some_and(|x| (-1.0..=1.0).contains(&x)), "{v}");
}

#[test]
fn bad_reward_flags_and_model_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o_ = out.to_str().unwrap();
    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, "{\"version\": 1}").unwrap();
    let wrong_version = dir.path().join("v9.json");
    std::fs::write(&wrong_version, "{\"version\": 9, \"features\": [], \"reward\": {}, \"config\": {}, \"seed\": 0, \"offset\": [], \"scale\": [], \"members\": [], \"rating_noise\": 0, \"fitted_ratings\": 0, \"fitted_preferences\": 0}").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--assist".into(), "--budget".into(), "10".into()], "--assist asks raters: it needs --reward raters"),
        (vec!["--reward".into(), "raters".into(), "--assist".into()], "--assist needs --budget N"),
        (vec!["--reward".into(), "raters".into(), "--assist".into(), "--budget".into(), "0".into()], "--budget: must be at least 1"),
        (vec!["--reward".into(), "raters".into(), "--assist".into(), "--budget".into(), "5".into(), "--query".into(), "smart".into()], "--query smart"),
        (vec!["--reward".into(), "model:".into()], "name the reward model's file"),
        (vec!["--reward".into(), "model".into()], "--reward model:RM"),
        (vec!["--reward".into(), format!("model:{}", dir.path().join("nosuch.json").display())], "nosuch.json"),
        (vec!["--reward".into(), format!("model:{}", broken.display())], "missing field"),
        (vec!["--reward".into(), format!("model:{}", wrong_version.display())], "version: this build reads reward models of version 1, not 9"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["train", "--world", "blockworld-train", "--episodes", "2", "--out", o_];
        args.extend(extra.iter().map(String::as_str));
        let r = cinedrone(&args);
        assert_eq!(r.status.code(), Some(2), "{args:?}");
        assert!(stderr(&r).starts_with("error: ") && stderr(&r).contains(want), "{args:?}: {}", stderr(&r));
        assert!(!out.exists(), "{args:?} left a run directory");
    }
    let r = cinedrone(&["reward", "fit", "--out", dir.path().join("rm.json").to_str().unwrap()]);
    assert!(stderr(&r).contains("nothing to fit"), "{}", stderr(&r));
    let r = cinedrone(&["reward", "fit", "--ratings", dir.path().join("none.sqlite").to_str().unwrap(), "--out", dir.path().join("rm.json").to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    assert!(stderr(&r).contains("none.sqlite") && stderr(&r).contains("no such ratings database"), "{}", stderr(&r));
    let r = cinedrone(&["reward", "fit", "--ratings", broken.to_str().unwrap(), "--out", dir.path().join("rm.json").to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    assert!(stderr(&r).contains("broken.json"), "{}", stderr(&r));
}

/// A ratings.sqlite written by the rating app's database code: `episodes` random episodes
/// flown by the simulator, each step rated by the synthetic panel B (two raters).
fn ratings_db(path: &Path, episodes: u64) {
    use cinedrone_reward::raters::{Panel, Rater, StepView, stars};
    let db = cinedrone_web::rate::db::Db::open(path).unwrap();
    let world = cinedrone_world::generate::builtin("blockworld-train").unwrap();
    let mut cfg = cinedrone_sim::Config::default();
    cfg.planner.kind = cinedrone_planner::PlannerKind::Direct;
    let mut env = cinedrone_sim::Env::new(std::sync::Arc::new(cinedrone_sim::Geometry::new(world, &cfg)), std::sync::Arc::new(cfg.clone()), "path").unwrap();
    let raters = [Rater { panel: Panel::B, bias: 0.2, noise: 0.4 }, Rater { panel: Panel::B, bias: -0.3, noise: 0.6 }];
    db.set_run("blockworld-train", "path", 1, "").unwrap();
    for ep in 0..episodes {
        let mut policy = cinedrone_sim::policy::RandomPolicy::default();
        let steps = cinedrone_sim::eval::run_episode(&mut env, &mut policy, ep * 7 + 1, ep);
        db.start_episode(ep, ep).unwrap();
        for (i, s) in steps.iter().enumerate() {
            let metrics: Vec<_> = s.frames.iter().map(|f| f.metrics).collect();
            let new = cinedrone_web::rate::db::NewStep {
                episode: ep,
                step: s.step,
                shot: s.shot.name(),
                prev_shot: s.prev_shot.name(),
                count: s.count,
                reward: s.reward,
                frames: (i as u64 * 60, i as u64 * 60 + 60),
                switch_180: s.switch_180,
                metrics: &metrics,
            };
            let id = db.insert_step(&new).unwrap();
            for (k, r) in raters.iter().enumerate() {
                let normal = cinedrone_reward::raters::box_muller(((ep * 31 + i as u64 * 7 + k as u64) % 97) as f64 / 97.0, ((ep * 13 + i as u64 * 3 + k as u64 * 5) % 89) as f64 / 89.0);
                let st = stars(&cfg.reward, &StepView { frames: &metrics, count: s.count, switch_180: s.switch_180 }, r, normal);
                db.insert_rating(id, &format!("r{k}"), st, cinedrone_reward::stars_to_reward(st as i64).unwrap()).unwrap();
            }
        }
    }
}

#[test]
fn reward_fit_learns_from_a_ratings_database() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("ratings.sqlite");
    ratings_db(&db, 60);
    let rm = dir.path().join("rm.json");
    let o = cinedrone(&["reward", "fit", "--ratings", db.to_str().unwrap(), "--out", rm.to_str().unwrap(), "--seed", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("fitted a reward model of 5 members to 600 ratings (300 steps)"), "{}", stdout(&o));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("rm.report.json")).unwrap()).unwrap();
    let h = &report["held_out"];
    let (rmse, of_mean) = (h["rmse"].as_f64().unwrap(), h["rmse_of_mean"].as_f64().unwrap());
    assert!(h["ratings"].as_u64().unwrap() > 40, "{report}");
    assert!(rmse < 0.8 * of_mean, "the model explains the ratings better than their mean: {rmse} vs {of_mean}");
    assert!(h["within_2_sd"].as_f64().unwrap() > 0.8, "roughly calibrated: {h}");
    let m = cinedrone_agent::assist::load_model(&rm).unwrap();
    assert_eq!((m.fitted_ratings, m.members.len()), (600, 5));
    // The database was only read: the rating app can go on with it.
    let again = cinedrone_web::rate::db::read_rated_steps(&db).unwrap();
    assert_eq!((again.0.len(), again.1), (300, 0));
}

#[test]
fn reward_fit_learns_from_a_studys_rankings() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[camera]\nwidth = 96\nheight = 54\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let st = dir.path().join("st");
    let st_ = st.to_str().unwrap();
    let o = cinedrone(&[
        "study",
        "make",
        "--out",
        st_,
        "--policy",
        "steady=back",
        "--policy",
        "random=random",
        "--policy",
        "best=oracle",
        "--scene",
        "blockworld-test1:path:4",
        "--scene",
        "blockworld-train:path:9",
        "--duration",
        "2",
        "--fps",
        "5",
        "--config",
        cfg,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = cinedrone(&["study", "simulate", st_, "--participants", "4", "--seed", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rm = dir.path().join("rm.json");
    let o = cinedrone(&["reward", "fit", "--rankings", st_, "--config", cfg, "--out", rm.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // 4 participants x 2 scenes x 3 pairs of 3 clips.
    assert!(stdout(&o).contains("0 ratings (0 steps) and 24 preferences"), "{}", stdout(&o));
    let m = cinedrone_agent::assist::load_model(&rm).unwrap();
    assert_eq!(m.fitted_preferences, 24);
    // Another config flies other episodes than the clips show: refused, not mis-read.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, "[planner]\nkind = \"direct\"\n").unwrap();
    let o = cinedrone(&["reward", "fit", "--rankings", st_, "--config", other.to_str().unwrap(), "--out", dir.path().join("x.json").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("re-flying the episode gave") && stderr(&o).contains("--config the study was made with"), "{}", stderr(&o));
    assert!(!dir.path().join("x.json").exists());
}

#[test]
fn a_killed_assisted_run_resumes_to_the_same_model() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("assist.toml");
    std::fs::write(&cfg, "[agent]\ncheckpoint_every_episodes = 5\n[raters]\npanel = \"b\"\n[assist]\nbudget = 40\nwarmup = 10\n[assist.model]\nmembers = 3\nmax_updates = 400\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let args = |out: &Path| -> Vec<String> { ["train", "--world", "blockworld-train", "--episodes", "40", "--seed", "6", "--reward", "raters", "--config", cfg, "--out", out.to_str().unwrap()].map(String::from).to_vec() };
    let whole = dir.path().join("whole");
    let o = Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args(&whole)).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    // Killed (SIGKILL) once its second checkpoint is on disk, then resumed.
    let part = dir.path().join("part");
    let mut child = Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args(&part)).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    let start = std::time::Instant::now();
    while !part.join("assist-state-10.json").exists() && start.elapsed() < std::time::Duration::from_secs(120) {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let mut resume = args(&part);
    resume.push("--resume".into());
    let o = Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(&resume).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["assist.csv", "reward_model.json", "model.safetensors", "metrics.csv"] {
        assert_eq!(std::fs::read(whole.join(f)).unwrap(), std::fs::read(part.join(f)).unwrap(), "{f}");
    }
    let states: Vec<String> = std::fs::read_dir(&part).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with("assist-state-")).collect();
    assert!(states.len() <= 2 && states.contains(&"assist-state-40.json".to_string()), "the last two states are kept: {states:?}");
    // A state that does not match its checkpoint is refused, not trusted.
    std::fs::write(part.join("assist-state-40.json"), "{}").unwrap();
    let mut more = args(&part);
    more[4] = "45".into();
    more.push("--resume".into());
    let o = Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(&more).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("assist-state-40.json") && stderr(&o).contains("not an assisted loop's state"), "{}", stderr(&o));
}
