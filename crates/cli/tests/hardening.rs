//! Regression tests for the reproducers of issue 14 ("Hardening"), each named after what it
//! guards: worlds too small or too high are refused at import and load (not a panic later),
//! a failed write leaves no half-written output and no scratch file, a run directory is
//! locked, and bad arguments get a message naming the flag, the field and the reason.
//!
//! A full disk is simulated with the file-size limit (`ulimit -f`, with SIGXFSZ ignored so a
//! write past it fails with EFBIG instead of killing the process): that needs no privileges,
//! so these cases always run. Where `mount` works (root, no container policy against it), a
//! tiny tmpfs gives the real ENOSPC as well; elsewhere that case prints a note and passes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_cinedrone");

fn cinedrone(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("binary runs")
}

/// Runs the binary with every file it writes limited to `blocks` × 512 bytes, as a nearly
/// full disk (`ulimit -f` counts 512-byte blocks in POSIX sh).
fn cinedrone_limited(blocks: u64, args: &[&str]) -> Output {
    let quoted: Vec<String> = args.iter().map(|a| format!("'{}'", a.replace('\'', "'\\''"))).collect();
    let script = format!("trap '' XFSZ; ulimit -f {blocks}; exec '{BIN}' {}", quoted.join(" "));
    Command::new("sh").arg("-c").arg(script).output().expect("sh runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "failed: {}", stderr(o));
}

/// Asserts exit code 2 with a one-line error that contains every `needle`, and no panic.
fn fails_with(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr {err}");
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("no error line: {err}"));
    for n in needles {
        assert!(line.contains(n), "'{n}' not in: {line}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// An ESRI ASCII grid of `ncols × nrows` cells of `cellsize`, 100 m everywhere but `spike`.
fn asc(dir: &Path, name: &str, ncols: usize, nrows: usize, cellsize: &str, spike: Option<f64>) -> PathBuf {
    let mut t = format!("ncols {ncols}\nnrows {nrows}\nxllcorner 0\nyllcorner 0\ncellsize {cellsize}\nNODATA_value -9999\n");
    for r in 0..nrows {
        let row: Vec<String> = (0..ncols).map(|c| if (r, c) == (nrows / 2, ncols / 2) { spike.unwrap_or(100.0).to_string() } else { "100".into() }).collect();
        t.push_str(&row.join(" "));
        t.push('\n');
    }
    let p = dir.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

// ---- item 1: tiny worlds ----

#[test]
fn tiny_rasters_are_refused_at_import() {
    let dir = tempfile::tempdir().unwrap();
    for (name, ncols, nrows, cell) in [("t.asc", 1, 1, "1"), ("wide.asc", 5000, 1, "1"), ("tall.asc", 1, 5000, "1"), ("nano.asc", 4, 4, "1e-9")] {
        let p = asc(dir.path(), name, ncols, nrows, cell, None);
        let out = dir.path().join("t").join(format!("{name}.world.toml"));
        fails_with(&cinedrone(&["import", &s(&p), "--out", &s(&out)]), &[name, "at least"]);
        assert!(!out.exists());
    }
}

#[test]
fn tiny_world_files_are_refused_at_load() {
    // A world file written by hand: 1 × 1 cell of 1 m.
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("t.height.tif");
    let mut enc = tiff::encoder::TiffEncoder::new(std::fs::File::create(&tif).unwrap()).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(1, 1, &[0.0f32]).unwrap();
    let w = dir.path().join("t.world.toml");
    std::fs::write(&w, "name = \"t\"\ncell_size = 1.0\nrows = 1\ncols = 1\nheights = \"t.height.tif\"\n").unwrap();
    fails_with(&cinedrone(&["eval", "--world", &s(&w), "--route", "roam", "--episodes", "2"]), &["t.world.toml", "rows", "at least 4"]);
}

#[test]
fn the_smallest_world_allowed_simulates() {
    // The lower limit is meaningful only if a world at it runs: 5 × 5 cells of 1 m.
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "small.asc", 5, 5, "1", None);
    let out = dir.path().join("small.world.toml");
    ok(&cinedrone(&["import", &s(&p), "--out", &s(&out)]));
    ok(&cinedrone(&["eval", "--world", &s(&out), "--route", "roam", "--episodes", "2", "--policy", "back,front"]));
}

// ---- item 2: heights without an upper bound ----

#[test]
fn heights_above_the_limit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "spike.asc", 40, 40, "1", Some(100_000.0));
    let out = dir.path().join("w").join("spike.world.toml");
    fails_with(&cinedrone(&["import", &s(&p), "--out", &s(&out)]), &["spike.asc", "heights", "limit is 1000 m"]);
    assert!(!out.parent().unwrap().exists());
    // A world file whose height raster holds 3e38 (the "capacity overflow" of the distance
    // field): refused on load.
    let w = dir.path().join("ok.world.toml");
    ok(&cinedrone(&["import", &s(&asc(dir.path(), "ok.asc", 40, 40, "1", None)), "--out", &s(&w)]));
    let mut h = vec![0.0f32; 1600];
    h[41] = 3e38;
    let mut enc = tiff::encoder::TiffEncoder::new(std::fs::File::create(dir.path().join("ok.height.tif")).unwrap()).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(40, 40, &h).unwrap();
    fails_with(&cinedrone(&["eval", "--world", &s(&w), "--episodes", "1"]), &["ok.world.toml", "heights", "cell (row 1, col 1)", "[0, 1000] m"]);
}

// ---- item 3: half-written output ----

#[test]
fn export_onto_a_directory_leaves_no_rasters() {
    let dir = tempfile::tempdir().unwrap();
    let x = dir.path().join("x");
    std::fs::create_dir_all(x.join("ex.world.toml")).unwrap();
    fails_with(&cinedrone(&["export", "--world", "blockworld-train", "--out", &s(&x.join("ex.world.toml"))]), &["ex.world.toml", "is a directory"]);
    assert_eq!(names(&x), ["ex.world.toml"]);
    let p = asc(dir.path(), "in.asc", 20, 20, "1", None);
    std::fs::create_dir_all(x.join("in.world.toml")).unwrap();
    fails_with(&cinedrone(&["import", &s(&p), "--out", &s(&x.join("in.world.toml"))]), &["in.world.toml", "is a directory"]);
    assert_eq!(names(&x), ["ex.world.toml", "in.world.toml"]);
}

#[test]
fn a_full_disk_leaves_no_partial_import() {
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "big.asc", 60, 60, "1", None);
    let out = dir.path().join("w");
    // 60 × 60 float heights are 14 KiB: past a 4 KiB limit.
    let o = cinedrone_limited(8, &["import", &s(&p), "--out", &s(&out.join("big.world.toml"))]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("big.height.tif"), "{}", stderr(&o));
    assert!(!out.exists() || names(&out).is_empty(), "left behind: {:?}", names(&out));
    // The world written but its map PNG not (a folder in its way): neither is kept.
    std::fs::create_dir_all(out.join("big.png")).unwrap();
    let o = cinedrone(&["import", &s(&p), "--out", &s(&out.join("big.world.toml"))]);
    fails_with(&o, &["drawing the map", "big.png"]);
    assert_eq!(names(&out), ["big.png"]);
}

#[test]
fn map_on_a_full_disk_leaves_no_temp_png() {
    let dir = tempfile::tempdir().unwrap();
    let o = cinedrone_limited(4, &["map", "--world", "blockworld-train", "--out", &s(&dir.path().join("m.png"))]);
    fails_with(&o, &["m.png"]);
    assert!(names(dir.path()).is_empty(), "left behind: {:?}", names(dir.path()));
}

#[test]
fn film_to_a_folder_on_a_full_disk_leaves_no_frames() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[camera]\nwidth = 160\nheight = 90\n").unwrap();
    let frames = dir.path().join("frames");
    let args = ["film", "--world", "blockworld-train", "--route", "path", "--policy", "back", "--duration", "2", "--fps", "10", "--config", &s(&cfg), "--out", &format!("{}/", frames.display())];
    let o = cinedrone_limited(4, &args);
    fails_with(&o, &["frame_00000.png"]);
    assert_eq!(names(dir.path()), ["small.toml"]);
    // Into an existing folder: its old content stays as it was.
    std::fs::create_dir(&frames).unwrap();
    std::fs::write(frames.join("frame_00000.png"), b"old").unwrap();
    fails_with(&cinedrone_limited(4, &args), &["frame_00000.png"]);
    assert_eq!(names(&frames), ["frame_00000.png"]);
    assert_eq!(std::fs::read(frames.join("frame_00000.png")).unwrap(), b"old");
    assert_eq!(names(dir.path()), ["frames", "small.toml"]);
    // And with room, the clip replaces it.
    ok(&cinedrone(&args));
    assert_eq!(names(&frames).len(), 20);
}

#[test]
fn eval_out_writes_both_files_or_neither() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path().join("r.json");
    let args = ["eval", "--world", "blockworld-train", "--route", "path", "--policy", "back", "--episodes", "1", "--out", &s(&r)];
    ok(&cinedrone(&args));
    let (json, toml) = (std::fs::metadata(&r).unwrap().len(), std::fs::metadata(dir.path().join("r.config.toml")).unwrap().len());
    std::fs::remove_file(&r).unwrap();
    std::fs::remove_file(dir.path().join("r.config.toml")).unwrap();
    // A limit between the two sizes: one of them fits, the other does not.
    let (small, large) = (json.min(toml), json.max(toml));
    let blocks = small.div_ceil(512);
    assert!(blocks * 512 < large, "the record ({json} B) and its config ({toml} B) are too alike in size for this test");
    let o = cinedrone_limited(blocks, &args);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(names(dir.path()).is_empty(), "left behind: {:?}", names(dir.path()));
}

#[test]
fn a_full_tmpfs_leaves_no_partial_export() {
    // The real ENOSPC, where a tmpfs can be mounted (root outside a restricted container).
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("mnt");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount").args(["-t", "tmpfs", "-o", "size=64k", "tmpfs", &s(&mnt)]).output().is_ok_and(|o| o.status.success());
    if !mounted {
        eprintln!("note: cannot mount a tmpfs here; the full-disk cases run under a file-size limit instead");
        return;
    }
    let o = cinedrone(&["export", "--world", "bigmap", "--out", &s(&mnt.join("b.world.toml"))]);
    let left = names(&mnt);
    let _ = Command::new("umount").arg(&mnt).output();
    fails_with(&o, &["No space left on device"]);
    assert!(left.is_empty(), "left behind: {left:?}");
}

// ---- items 3 and 4: the run directory ----

const SMALL: &str = "[time]\nstep_s = 2.0\nsteps_per_episode = 3\n\n[planner]\nkind = \"direct\"\n\n[agent]\nmap_hidden = [16]\nshot_hidden = [4]\ncount_hidden = [2]\njoint_hidden = [8]\nbatch_size = 4\ncheckpoint_every_episodes = 2\ncurve_episodes_per_point = 2\nepsilon_decay_episodes = 4\n";

fn train_args(out: &Path, cfg: &Path, episodes: &str, resume: bool) -> Vec<String> {
    let mut v: Vec<String> = ["train", "--world", "blockworld-train", "--route", "path", "--episodes", episodes, "--seed", "3", "--out", &s(out), "--config", &s(cfg)].map(String::from).to_vec();
    if resume {
        v.push("--resume".into());
    }
    v
}

#[test]
fn a_locked_run_directory_refuses_a_second_train() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();
    let out = dir.path().join("run");
    std::fs::create_dir(&out).unwrap();
    // This test holds the lock, as a running `train` would.
    let lock = std::fs::File::create(out.join(".lock")).unwrap();
    lock.try_lock().unwrap();
    let args = train_args(&out, &cfg, "2", false);
    let o = Command::new(BIN).args(&args).output().unwrap();
    fails_with(&o, &["run", "another training run is using this directory"]);
    assert_eq!(names(&out), [".lock"]);
    drop(lock);
    ok(&Command::new(BIN).args(&args).output().unwrap());
}

#[test]
fn two_trains_started_together_do_not_both_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();
    let out = dir.path().join("run");
    let args = train_args(&out, &cfg, "4", false);
    let a = Command::new(BIN).args(&args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let b = Command::new(BIN).args(&args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let codes = [a.status.code(), b.status.code()];
    assert!(codes.contains(&Some(0)) && codes.contains(&Some(2)), "{codes:?}: {} / {}", stderr(&a), stderr(&b));
    let loser = if a.status.success() { &b } else { &a };
    let e = stderr(loser);
    assert!(e.contains("another training run is using this directory") || e.contains("already holds a training run"), "{e}");
}

#[test]
fn resume_removes_scratch_files_of_a_killed_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();
    let out = dir.path().join("run");
    ok(&Command::new(BIN).args(train_args(&out, &cfg, "2", false)).output().unwrap());
    // What kill -9 during a checkpoint write leaves, and a file of someone else's.
    for f in [".checkpoint.bin.99999.tmp", ".model.safetensors.99999.tmp", "notes.tmp"] {
        std::fs::write(out.join(f), b"partial").unwrap();
    }
    let o = Command::new(BIN).args(train_args(&out, &cfg, "4", true)).output().unwrap();
    ok(&o);
    assert!(stderr(&o).contains("removed 2 scratch file(s)"), "{}", stderr(&o));
    let left = names(&out);
    assert!(!left.iter().any(|n| n.ends_with(".99999.tmp")), "{left:?}");
    assert!(left.contains(&"notes.tmp".to_string()));
}

// ---- item 5: accepted but wrong, poor messages ----

#[test]
fn route_points_with_three_coordinates_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w.world.toml");
    ok(&cinedrone(&["export", "--world", "blockworld-train", "--out", &s(&w)]));
    let text = std::fs::read_to_string(&w).unwrap().replace("[[32.0, 4.0], ", "[[32.0, 4.0, 7.0], ");
    std::fs::write(&w, text).unwrap();
    fails_with(&cinedrone(&["eval", "--world", &s(&w), "--route", "path", "--episodes", "1"]), &["w.world.toml", "routes.path[0]", "has 3 numbers"]);
    let p = asc(dir.path(), "r.asc", 20, 20, "1", None);
    fails_with(&cinedrone(&["import", &s(&p), "--out", &s(&dir.path().join("r.world.toml")), "--route", "a=1,1,1;5,5,5"]), &["--route", "point 1 ('1,1,1')"]);
}

#[test]
fn zero_length_routes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "z.asc", 20, 20, "1", None);
    fails_with(&cinedrone(&["import", &s(&p), "--out", &s(&dir.path().join("z.world.toml")), "--route", "a=5,5;5,5"]), &["z.asc", "routes.a", "0 m long"]);
}

#[test]
fn empty_policy_entries_are_refused() {
    fails_with(&cinedrone(&["eval", "--world", "blockworld-train", "--policy", "back,,front", "--episodes", "1"]), &["--policy 'back,,front'", "entry 2 is empty"]);
    fails_with(&cinedrone(&["eval", "--world", "blockworld-train", "--policy", "back,", "--episodes", "1"]), &["entry 2 is empty"]);
}

#[test]
fn a_bad_route_point_is_not_called_a_geojson_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "g.asc", 20, 20, "1", None);
    let o = cinedrone(&["import", &s(&p), "--out", &s(&dir.path().join("g.world.toml")), "--route", "a=x,y;1,1"]);
    fails_with(&o, &["--route 'a=x,y;1,1'", "point 1 ('x,y') is not x,y in metres"]);
    assert!(!stderr(&o).contains("GeoJSON"), "{}", stderr(&o));
}

/// Issue 14: physically absurd config values (the audit found 34) are refused by name with
/// exit 2 instead of being simulated into a panic or a memory bomb.
#[test]
fn absurd_config_values_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for (table, key, value) in [
        ("drone", "radius", "40.0"),
        ("actor", "forecast_window_s", "1e12"),
        ("actor", "speed", "1e12"),
        ("shot", "distance", "1e12"),
        ("reward", "collision", "5.0"),
        ("reward", "out_of_bounds", "3.0"),
        ("reward", "c_opt", "1e9"),
        ("drone", "max_speed", "1e6"),
        ("planner", "replan_hz", "1e6"),
        ("planner", "horizon_s", "1e5"),
        ("time", "step_s", "1e9"),
    ] {
        let cfg = dir.path().join(format!("{table}-{key}.toml"));
        std::fs::write(&cfg, format!("[{table}]\n{key} = {value}\n")).unwrap();
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(["eval", "--world", "blockworld-train", "--route", "path", "--episodes", "1", "--config", cfg.to_str().unwrap()]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{table}.{key} = {value}: {err}");
        assert!(err.lines().any(|l| l.starts_with("error:") && l.contains(&format!("{table}.{key}"))), "{table}.{key} = {value}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_closed_pipe_ends_the_command_quietly() {
    // The reader is gone before the command prints (`cinedrone eval ... | head -0`): no panic,
    // no message, exit 0. The table and the JSON record both go to the closed pipe.
    for extra in [&[][..], &["--json"][..]] {
        let mut child = Command::new(BIN)
            .args(["eval", "--world", "blockworld-train", "--route", "path", "--episodes", "2", "--policy", "back,front"])
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("binary runs");
        drop(child.stdout.take());
        let out = child.wait_with_output().expect("binary ends");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{:?}: {err}", out.status);
        assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
    }
}
