//! Integration tests of the `cinedrone` binary: the contract users and scripts rely on —
//! world listing, evaluation records, determinism, maps, and clear exit-2 errors for bad
//! input.

use std::path::Path;
use std::process::{Command, Output};

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).output().expect("binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "failed: {}", stderr(o));
    let text = stdout(o);
    assert_eq!(text.trim().lines().count(), 1, "exactly one JSON line: {text}");
    serde_json::from_str(text.trim()).expect("valid JSON")
}

/// Asserts exit code 2 with a one-line error that contains every `needle`.
fn fails_with(o: &Output, needles: &[&str]) {
    assert_eq!(o.status.code(), Some(2), "stdout {} stderr {}", stdout(o), stderr(o));
    let err = stderr(o);
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {err}"));
    for n in needles {
        assert!(line.contains(n), "'{n}' not in: {line}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

const SPEC_ROUTES: [(&str, &[&str]); 6] = [
    ("blockworld-train", &["path", "roam"]),
    ("blockworld-test1", &["path", "roam"]),
    ("blockworld-test2", &["path", "roam"]),
    ("blockworld-val", &["path", "roam"]),
    ("bigmap", &["block", "long", "mountain", "pillar", "roam"]),
    ("neighborhood", &["test", "train", "roam"]),
];

#[test]
fn worlds_json_lists_every_spec_world_and_route() {
    let v = json(&cinedrone(&["worlds", "--json"]));
    let worlds = v["worlds"].as_array().unwrap();
    assert_eq!(worlds.len(), SPEC_ROUTES.len());
    for (name, routes) in SPEC_ROUTES {
        let w = worlds.iter().find(|w| w["name"] == name).unwrap_or_else(|| panic!("{name} missing"));
        let got: Vec<&str> = w["routes"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
        assert_eq!(got, routes, "{name}");
    }
}

const REQUIRED: [&str; 18] = [
    "world",
    "route",
    "policy",
    "episodes",
    "seed",
    "mean_reward_per_step",
    "std_reward_per_step",
    "collision_rate",
    "occluded_frame_rate",
    "tilt_in_bounds_rate",
    "presence_in_bounds_rate",
    "switch_rate",
    "switch_180_rate",
    "mean_shot_length_steps",
    "min_clearance_m",
    "safety_interventions_per_episode",
    "planner",
    "actor_moving_rate",
];

fn check_record(r: &serde_json::Value, world: &str, route: &str, policy: &str, episodes: u64) {
    for k in REQUIRED {
        assert!(r.get(k).is_some(), "{world}/{route}/{policy}: missing {k}");
    }
    assert_eq!(r["world"], world);
    assert_eq!(r["route"], route);
    assert_eq!(r["policy"], policy);
    assert_eq!(r["episodes"], episodes);
    let m = r["mean_reward_per_step"].as_f64().unwrap();
    assert!((-4.5..=1.0).contains(&m), "{m}");
    for k in ["collision_rate", "occluded_frame_rate", "tilt_in_bounds_rate", "presence_in_bounds_rate", "switch_rate", "actor_moving_rate"] {
        let x = r[k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
    // With the safety layer on (the default) no episode collides.
    assert_eq!(r["collision_rate"].as_f64().unwrap(), 0.0, "{world}/{route}/{policy}");
    assert!(r["min_clearance_m"].as_f64().unwrap() >= 0.0, "{world}/{route}/{policy}: {}", r["min_clearance_m"]);
    assert!(r["safety_interventions_per_episode"].as_f64().unwrap() >= 0.0);
}

#[test]
fn eval_gives_valid_records_for_every_world_and_route() {
    for (world, routes) in SPEC_ROUTES {
        for route in routes {
            let v = json(&cinedrone(&["eval", "--world", world, "--route", route, "--policy", "random,back", "--episodes", "2", "--seed", "5", "--json"]));
            let recs = v["records"].as_array().unwrap();
            check_record(&recs[0], world, route, "random", 2);
            check_record(&recs[1], world, route, "back", 2);
            // A fixed shot never switches after its first decision.
            assert!(recs[1]["switch_rate"].as_f64().unwrap() == 0.0);
        }
    }
}

#[test]
fn same_seed_gives_byte_identical_json() {
    let args = ["eval", "--world", "bigmap", "--route", "roam", "--policy", "random", "--episodes", "6", "--seed", "42", "--json"];
    let a = cinedrone(&args);
    let b = cinedrone(&args);
    assert!(a.status.success());
    assert_eq!(a.stdout, b.stdout);
    let other = cinedrone(&["eval", "--world", "bigmap", "--route", "roam", "--policy", "random", "--episodes", "6", "--seed", "43", "--json"]);
    assert_ne!(a.stdout, other.stdout, "a different seed gives different episodes");
}

#[test]
fn oracle_is_at_least_as_good_as_back_and_random() {
    // The direct planner keeps the exhaustive search quick; the search is the same for any.
    let v = json(&cinedrone(&["eval", "--world", "blockworld-train", "--route", "path", "--policy", "oracle,back,random", "--episodes", "6", "--planner", "direct", "--json"]));
    let r: Vec<f64> = v["records"].as_array().unwrap().iter().map(|r| r["mean_reward_per_step"].as_f64().unwrap()).collect();
    assert!(r[0] >= r[1] - 1e-9 && r[0] >= r[2] - 1e-9, "oracle {} back {} random {}", r[0], r[1], r[2]);
}

#[test]
fn eval_table_is_readable() {
    let o = cinedrone(&["eval", "--world", "blockworld-test1", "--route", "path", "--policy", "back,front", "--episodes", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("reward/step") && out.lines().any(|l| l.starts_with("back")) && out.lines().any(|l| l.starts_with("front")), "{out}");
}

#[test]
fn map_writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.png");
    let o = cinedrone(&["map", "--world", "blockworld-test2", "--route", "path", "--policy", "random", "--seed", "1", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn unknown_names_list_the_valid_ones() {
    fails_with(&cinedrone(&["eval", "--world", "atlantis"]), &["unknown world 'atlantis'", "blockworld-train", "neighborhood"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--route", "nowhere"]), &["no route 'nowhere'", "block", "pillar", "roam"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--policy", "sideways"]), &["unknown policy 'sideways'", "random", "oracle"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--planner", "teleport"]), &["unknown planner 'teleport'", "direct"]);
}

#[test]
fn a_lookahead_director_is_deterministic_beats_random_and_never_crashes() {
    // `lookahead-2:greedy`: every sequence of the next two shots flown through two guesses of
    // the actor's next seconds, the best guessed reward taken (no network). On a roaming
    // actor between houses.
    let args = ["eval", "--world", "neighborhood", "--route", "roam", "--policy", "lookahead-2:greedy,random", "--episodes", "4", "--seed", "11", "--planner", "direct", "--json"];
    let a = cinedrone(&args);
    let v = json(&a);
    assert_eq!(a.stdout, cinedrone(&args).stdout, "the same seed gives the same guesses and shots");
    let recs = v["records"].as_array().unwrap();
    check_record(&recs[0], "neighborhood", "roam", "lookahead-2:greedy", 4);
    let r = |i: usize| recs[i]["mean_reward_per_step"].as_f64().unwrap();
    assert!(r(0) > r(1), "lookahead {} random {}", r(0), r(1));
    assert_eq!(recs[0]["collision_rate"], 0.0);
    // Bad forms name the policy and the reason.
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--policy", "lookahead-0:greedy"]), &["lookahead-0:greedy", "from 1 to 64"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--policy", "lookahead-x:greedy"]), &["'x'", "whole number"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--policy", "lookahead-d4:greedy"]), &["lookahead-d4:greedy", "'d4'", "d1, d2 or d3"]);
    fails_with(&cinedrone(&["eval", "--world", "bigmap", "--policy", "lookahead:/no/such/run"]), &["lookahead:/no/such/run"]);
}

/// Exports a small built-in world and returns the world file path.
fn exported(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("bw.world.toml");
    let o = cinedrone(&["export", "--world", "blockworld-train", "--out", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    p
}

fn edit(p: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(p).unwrap();
    assert!(text.contains(from), "{from} not in {text}");
    std::fs::write(p, text.replacen(from, to, 1)).unwrap();
}

fn write_heights(path: &Path, cols: u32, rows: u32, values: &[f32]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(cols, rows, values).unwrap();
}

#[test]
fn world_file_round_trip_evaluates_like_the_builtin() {
    let dir = tempfile::tempdir().unwrap();
    let p = exported(dir.path());
    let a = json(&cinedrone(&["eval", "--world", p.to_str().unwrap(), "--route", "path", "--policy", "random", "--episodes", "3", "--json"]));
    let b = json(&cinedrone(&["eval", "--world", "blockworld-train", "--route", "path", "--policy", "random", "--episodes", "3", "--json"]));
    assert_eq!(a, b);
}

#[test]
fn malformed_world_files_exit_2_naming_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let eval = |p: &Path| cinedrone(&["eval", "--world", p.to_str().unwrap(), "--route", "path", "--episodes", "1"]);

    let p = exported(dir.path());
    edit(&p, "cell_size = 1.0\n", "");
    fails_with(&eval(&p), &["bw.world.toml", "cell_size"]);

    let p = exported(dir.path());
    edit(&p, "rows = 220", "rows = 221");
    fails_with(&eval(&p), &["bw.world.toml", "heights", "220 rows"]);

    let p = exported(dir.path());
    edit(&p, "[routes]\npath = [[", "[routes]\npath = [[500.0, 10.0], [");
    fails_with(&eval(&p), &["bw.world.toml", "routes.path[0]", "off the map"]);

    // A route straight across the map passes through blocks.
    let p = exported(dir.path());
    edit(&p, "[routes]\n", "[routes]\nacross = [[1.0, 30.0], [63.0, 190.0]]\n");
    fails_with(&eval(&p), &["bw.world.toml", "routes.across", "obstacle"]);

    let p = exported(dir.path());
    edit(&p, "name = ", "colour = \"red\"\nname = ");
    fails_with(&eval(&p), &["bw.world.toml", "unknown field"]);

    // NaN and negative heights in the raster.
    for bad in [f32::NAN, -2.0] {
        let p = exported(dir.path());
        let mut values = vec![0.0f32; 64 * 220];
        values[64 * 3 + 5] = bad;
        write_heights(&dir.path().join("bw.height.tif"), 64, 220, &values);
        fails_with(&eval(&p), &["bw.world.toml", "heights", "row 3, col 5"]);
    }

    // A raster that is not a TIFF.
    let p = exported(dir.path());
    std::fs::write(dir.path().join("bw.height.tif"), b"not a tiff").unwrap();
    fails_with(&eval(&p), &["bw.height.tif"]);

    fails_with(&cinedrone(&["eval", "--world", dir.path().join("missing.world.toml").to_str().unwrap()]), &["missing.world.toml"]);
}

#[test]
fn bad_config_values_exit_2_naming_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("[reward]\ntheta_tol_deg = -5.0\n", "reward.theta_tol_deg"),
        ("[time]\ntick_s = 0.0\n", "time.tick_s"),
        ("[drone]\nmax_sped = 4.0\n", "drone.max_sped"),
        ("[camera]\nhfov_deg = 200.0\n", "camera.hfov_deg"),
        ("[reward]\npr_min_percent = 3.0\n", "reward.pr_max_percent"),
        ("[time]\nstep_s = \"six\"\n", "time.step_s"),
    ];
    for (i, (text, field)) in cases.iter().enumerate() {
        let p = dir.path().join(format!("c{i}.toml"));
        std::fs::write(&p, text).unwrap();
        let o = cinedrone(&["eval", "--world", "blockworld-train", "--config", p.to_str().unwrap(), "--episodes", "1"]);
        fails_with(&o, &[&format!("c{i}.toml"), field]);
    }
}

#[test]
fn eval_out_writes_record_and_resolved_config() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rec.json");
    let o = cinedrone(&["eval", "--world", "blockworld-train", "--policy", "back", "--episodes", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(rec["policy"], "back");
    let cfg = std::fs::read_to_string(dir.path().join("rec.config.toml")).unwrap();
    assert!(cfg.contains("[drone]") && cfg.contains("max_speed = 5.0"), "{cfg}");
}
