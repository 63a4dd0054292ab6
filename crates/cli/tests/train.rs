//! Integration tests of `cinedrone train` and of `eval --policy DIR`: a smoke training run
//! writes every file, its model evaluates like any policy, bad weight files exit 2 with a
//! clear message, and a resumed run ends with the same model, byte for byte, as an
//! uninterrupted one. A small network, short episodes and the direct planner keep it fast.

use std::path::Path;
use std::process::{Command, Output};

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).output().expect("binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "failed: {}", stderr(o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Asserts exit code 2 with an `error:` line containing every needle.
fn fails_with(o: &Output, needles: &[&str]) {
    assert_eq!(o.status.code(), Some(2), "stderr {}", stderr(o));
    let err = stderr(o);
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {err}"));
    for n in needles {
        assert!(line.contains(n), "'{n}' not in: {line}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

const SMALL: &str = "[time]\nstep_s = 2.0\nsteps_per_episode = 3\n\n[planner]\nkind = \"direct\"\n\n[agent]\nmap_hidden = [16]\nshot_hidden = [4]\ncount_hidden = [2]\njoint_hidden = [8]\nbatch_size = 4\ncheckpoint_every_episodes = 2\ncurve_episodes_per_point = 2\nepsilon_decay_episodes = 4\n";

fn small_config(dir: &Path) -> String {
    let p = dir.join("small.toml");
    std::fs::write(&p, SMALL).unwrap();
    p.display().to_string()
}

fn train(out: &Path, cfg: &str, episodes: u32, extra: &[&str]) -> Output {
    let episodes = episodes.to_string();
    let out = out.display().to_string();
    let mut args = vec!["train", "--world", "blockworld-train", "--route", "path", "--episodes", &episodes, "--seed", "3", "--out", &out, "--config", cfg];
    args.extend_from_slice(extra);
    cinedrone(&args)
}

#[test]
fn smoke_training_writes_every_file_and_evaluates() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    let out = tmp.path().join("run");
    let text = ok(&train(&out, &cfg, 6, &[]));
    assert!(text.contains("6 episodes"), "{text}");
    for f in ["model.safetensors", "config.toml", "metrics.csv", "reward_curve.svg", "reward_curve.png", "checkpoint.bin"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 7, "{csv}");
    assert!(lines[0].starts_with("episode,steps,mean_reward_per_step,return,epsilon,loss"), "{csv}");
    assert!(lines[1].starts_with("1,") && lines[6].starts_with("6,"), "{csv}");
    let resolved = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(resolved.contains("[agent]") && resolved.contains("map_hidden = [16]") && resolved.contains("steps_per_episode = 3"), "{resolved}");
    // The curve: one point a group of `curve_episodes_per_point` = 2 episodes, so 3 points
    // for 6 episodes, each drawn as a marker on the line, with the axis titles.
    let svg = std::fs::read_to_string(out.join("reward_curve.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{svg}");
    assert!(svg.contains("episode") && svg.contains("mean reward per step"), "{svg}");
    assert_eq!(svg.matches("<circle").count(), 3, "{svg}");
    assert_eq!(&std::fs::read(out.join("reward_curve.png")).unwrap()[1..4], b"PNG");

    // The trained model evaluates like any policy, from the directory or the file.
    let dir = out.display().to_string();
    let file = out.join("model.safetensors").display().to_string();
    let rec = ok(&cinedrone(&["eval", "--world", "blockworld-test1", "--route", "path", "--policy", &dir, "--episodes", "3", "--planner", "direct", "--json"]));
    let rec: serde_json::Value = serde_json::from_str(rec.trim()).expect("one JSON record");
    assert_eq!(rec["policy"], dir.as_str());
    assert_eq!(rec["episodes"], 3);
    assert!(rec["mean_reward_per_step"].as_f64().unwrap().is_finite());
    let two = ok(&cinedrone(&["eval", "--world", "blockworld-test1", "--route", "path", "--policy", &format!("{file},random"), "--episodes", "2", "--planner", "direct", "--json"]));
    let two: serde_json::Value = serde_json::from_str(two.trim()).unwrap();
    assert_eq!(two["records"].as_array().unwrap().len(), 2);
    // The run's resolved config (with its [agent] table) is a valid --config for eval.
    let run_cfg = out.join("config.toml").display().to_string();
    let same = ok(&cinedrone(&["eval", "--world", "blockworld-train", "--route", "path", "--policy", &dir, "--episodes", "2", "--config", &run_cfg, "--json"]));
    let same: serde_json::Value = serde_json::from_str(same.trim()).unwrap();
    assert_eq!(same["planner"], "direct", "{same}");
    // Three steps per episode in that config (fewer where an episode ends in a collision).
    let decisions = same["decisions"].as_u64().unwrap();
    assert!((2..=6).contains(&decisions), "{same}");

    // Running again into the same directory without --resume is refused.
    fails_with(&train(&out, &cfg, 6, &[]), &["checkpoint.bin", "--resume"]);
}

#[test]
fn bad_weight_files_exit_2_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    let out = tmp.path().join("run");
    ok(&train(&out, &cfg, 2, &[]));
    let good = std::fs::read(out.join("model.safetensors")).unwrap();
    let eval = |policy: &Path| cinedrone(&["eval", "--world", "blockworld-train", "--route", "path", "--policy", &policy.display().to_string(), "--episodes", "1", "--planner", "direct"]);

    let truncated = tmp.path().join("truncated.safetensors");
    std::fs::write(&truncated, &good[..good.len() / 2]).unwrap();
    fails_with(&eval(&truncated), &["truncated.safetensors", "truncated or corrupt"]);

    let corrupt = tmp.path().join("corrupt.safetensors");
    let mut bytes = good.clone();
    for b in bytes.iter_mut().skip(8).take(40) {
        *b = b'#';
    }
    std::fs::write(&corrupt, &bytes).unwrap();
    fails_with(&eval(&corrupt), &["corrupt.safetensors", "truncated or corrupt"]);

    // Damaged data inside a tensor (a NaN where a weight was): the header is intact.
    let nan = tmp.path().join("nan.safetensors");
    let mut bytes = good.clone();
    let data_start = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    bytes[data_start..data_start + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&nan, &bytes).unwrap();
    fails_with(&eval(&nan), &["nan.safetensors", "NaN or infinite"]);

    let empty = tmp.path().join("empty.safetensors");
    std::fs::write(&empty, b"").unwrap();
    fails_with(&eval(&empty), &["empty.safetensors", "truncated or corrupt"]);

    // Weights of the small network beside a config of the default one.
    let mismatch = tmp.path().join("mismatch");
    std::fs::create_dir(&mismatch).unwrap();
    std::fs::write(mismatch.join("model.safetensors"), &good).unwrap();
    std::fs::write(mismatch.join("config.toml"), "[agent]\n").unwrap();
    fails_with(&eval(&mismatch), &["model.safetensors", "does not fit the network"]);

    let missing = tmp.path().join("nothing-here.safetensors");
    fails_with(&eval(&missing), &["nothing-here.safetensors"]);

    fails_with(&cinedrone(&["eval", "--world", "blockworld-train", "--policy", "randum", "--episodes", "1"]), &["unknown policy 'randum'", "random", "trained model"]);
}

#[test]
fn a_resumed_run_ends_with_the_same_model() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    let whole = tmp.path().join("whole");
    ok(&train(&whole, &cfg, 6, &[]));
    // Interrupted after 4 episodes (the checkpoint of episode 4), then resumed to 6, the
    // second time without --config: the checkpoint's config is used.
    let parts = tmp.path().join("parts");
    ok(&train(&parts, &cfg, 4, &[]));
    let out = parts.display().to_string();
    let text = ok(&cinedrone(&["train", "--world", "blockworld-train", "--route", "path", "--episodes", "6", "--seed", "3", "--out", &out, "--resume"]));
    assert!(text.contains("resumed at episode 4"), "{text}");
    for f in ["model.safetensors", "metrics.csv"] {
        assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(parts.join(f)).unwrap(), "{f} differs after resuming");
    }
    // A resume that asks for another seed is refused.
    fails_with(&cinedrone(&["train", "--world", "blockworld-train", "--route", "path", "--episodes", "8", "--seed", "4", "--out", &out, "--resume"]), &["checkpoint.bin", "--seed"]);
    // A damaged checkpoint is refused.
    let ck = parts.join("checkpoint.bin");
    let bytes = std::fs::read(&ck).unwrap();
    std::fs::write(&ck, &bytes[..bytes.len() - 10]).unwrap();
    fails_with(&cinedrone(&["train", "--world", "blockworld-train", "--route", "path", "--episodes", "8", "--seed", "3", "--out", &out, "--resume"]), &["checkpoint.bin", "truncated or damaged"]);
}

#[test]
fn bad_training_input_exits_2_and_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    // A config value out of range names the file and the field.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "[agent]\ngamma = 2.0\n").unwrap();
    let out = tmp.path().join("run");
    fails_with(&train(&out, &bad.display().to_string(), 2, &[]), &["bad.toml", "agent.gamma"]);
    // A route the world does not have: refused before the output directory is made.
    let o = cinedrone(&["train", "--world", "blockworld-train", "--route", "nope", "--episodes", "2", "--out", &out.display().to_string(), "--config", &cfg]);
    fails_with(&o, &["no route 'nope'", "path"]);
    assert!(!out.exists(), "a failed start left {} behind", out.display());
    // --out naming a file: refused, and the file is left as it was.
    let file = tmp.path().join("notes.txt");
    std::fs::write(&file, "keep me").unwrap();
    fails_with(&train(&file, &cfg, 2, &[]), &["notes.txt", "not a directory"]);
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
}

#[test]
fn a_mix_run_flies_many_worlds_resumes_to_the_same_model_and_refuses_held_out_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("mix.toml");
    std::fs::write(&cfg, format!("{SMALL}\n[mix]\nworlds = [\"blockworld-train@0-899\", \"bigmap@0-899:block|roam\"]\nswitch_every_episodes = 2\n")).unwrap();
    let cfg = cfg.display().to_string();
    let whole = dir.path().join("whole");
    let out = ok(&train(&whole, &cfg, 6, &[]));
    assert!(out.contains("trained a mix of worlds (blockworld-train@0-899, bigmap@0-899:block|roam)"), "{out}");
    let written = std::fs::read_to_string(whole.join("config.toml")).unwrap();
    assert!(written.contains("[mix]") && written.contains("switch_every_episodes = 2"), "{written}");
    // Interrupted after 4 episodes (in the middle of the draws) and resumed: the same model.
    let part = dir.path().join("part");
    ok(&train(&part, &cfg, 4, &[]));
    ok(&train(&part, &cfg, 6, &["--resume"]));
    assert_eq!(std::fs::read(whole.join("model.safetensors")).unwrap(), std::fs::read(part.join("model.safetensors")).unwrap());
    // Seeds from 1000 are the held-out suite's.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[mix]\nworlds = [\"neighborhood@0-1500\"]\n").unwrap();
    fails_with(&cinedrone(&["train", "--world", "blockworld-train", "--config", bad.to_str().unwrap(), "--out", dir.path().join("x").to_str().unwrap()]), &["bad.toml: mix.worlds[0]:", "held out"]);
}

#[test]
fn the_generalist_preset_needs_no_world_and_flags_and_files_win() {
    let dir = tempfile::tempdir().unwrap();
    // The preset's config with the small network and short episodes laid over it.
    let cfg = small_config(dir.path());
    let out = dir.path().join("g");
    let o = cinedrone(&["train", "--preset", "generalist", "--episodes", "3", "--seed", "2", "--config", &cfg, "--out", out.to_str().unwrap()]);
    let text = ok(&o);
    assert!(text.contains("trained a mix of worlds (") && text.contains(": 3 episodes"), "{text}");
    let written = std::fs::read_to_string(out.join("config.toml")).unwrap();
    // From the preset: the mix and burn's learner; from the file: the small network and the
    // direct planner.
    assert!(written.contains("[mix]") && written.contains("learner = \"burn\"") && written.contains("map_hidden = [16]") && written.contains("kind = \"direct\""), "{written}");
    fails_with(&cinedrone(&["train", "--preset", "nothing", "--out", dir.path().join("n").to_str().unwrap()]), &["--preset nothing: unknown preset (paper, generalist)"]);
    fails_with(&cinedrone(&["train", "--out", dir.path().join("n").to_str().unwrap()]), &["--world is required"]);
}

#[test]
fn the_suite_scores_against_the_oracle_and_caches() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let args = ["suite", "--suite", "heldout", "--policy", "front", "--episodes", "1", "--seeds", "3", "--config", &small_config(dir.path()), "--cache", cache.to_str().unwrap(), "--json"];
    let o = cinedrone(&args);
    let v: serde_json::Value = serde_json::from_str(&ok(&o)).unwrap();
    let cells = v["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 14);
    assert!(cells.iter().all(|c| c["world"].as_str().unwrap().split('@').nth(1).is_some_and(|s| (1000..2000).contains(&s.parse::<u64>().unwrap()))), "held-out seeds only");
    for c in cells {
        let get = |key: &str, p: &str| c[key].as_array().unwrap().iter().find(|x| x[0] == p).unwrap()[1].clone();
        let oracle = get("reward_per_step", "oracle").as_f64().unwrap();
        // The oracle is exact over all shot sequences: nothing beats it on its episodes.
        for p in ["front", "random", "back"] {
            let r = get("reward_per_step", p).as_f64().unwrap();
            assert!(r <= oracle + 1e-9, "{p} above the oracle: {c}");
            // A share only where the oracle's reward is above 0.
            let share = get("of_oracle", p).as_f64();
            assert_eq!(share.is_some(), oracle > 0.0, "{c}");
            assert!(share.is_none_or(|s| (s - r / oracle).abs() < 1e-12), "{c}");
        }
    }
    let s = &v["summaries"][0];
    assert_eq!((s["policy"].as_str(), s["cells"].as_u64()), (Some("front"), Some(14)));
    // A second run takes every record from the cache: the same numbers, nothing flown.
    let again = cinedrone(&args);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&ok(&again)).unwrap(), v);
    assert!(!stderr(&again).contains("suite heldout:"), "{}", stderr(&again));
    fails_with(&cinedrone(&["suite", "--suite", "test", "--policy", "back"]), &["--suite test: unknown suite (validation, validation-roam, heldout)"]);
}
