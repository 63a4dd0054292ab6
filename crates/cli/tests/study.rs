//! End-to-end tests of `cinedrone study`: `make` on one tiny scene (two policies, 3 s clips
//! at 160×90) writes clips, posters, study.toml and study.sqlite, is deterministic and
//! refuses to overwrite; `simulate` fills it through the HTTP API; `report --json` and
//! `--out` show the rankings; bad input is `error: ...` and exit 2.

use std::path::Path;
use std::process::{Command, Output};

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).env_remove("CINEDRONE_FFMPEG").output().expect("cinedrone runs")
}

fn make_args<'a>(out: &'a str, cfg: &'a str) -> Vec<&'a str> {
    vec!["study", "make", "--out", out, "--policy", "steady=back", "--policy", "random=random", "--scene", "blockworld-test1:path:4", "--duration", "3", "--fps", "10", "--config", cfg]
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn make_simulate_report() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[camera]\nwidth = 160\nheight = 90\n").unwrap();
    let cfg = cfg.to_str().unwrap();
    let out = dir.path().join("st");
    let o = cinedrone(&make_args(out.to_str().unwrap(), cfg));
    assert!(o.status.success(), "{}", stderr(&o));
    let study = cinedrone_web::study::Study::open(&out, true).unwrap();
    assert_eq!((study.spec.scenes.len(), study.spec.clips.len()), (1, 2));
    for c in &study.spec.clips {
        assert_eq!(c.frames, 30);
        let mp4 = std::fs::read(study.clip_path(&c.file)).unwrap();
        assert_eq!(&mp4[4..8], b"ftyp", "an MP4");
        assert!(!c.file.contains(&c.policy), "blind file names");
        assert_eq!(&std::fs::read(study.clip_path(&c.poster)).unwrap()[1..4], b"PNG");
        assert_eq!(c.shots.len(), 5);
    }
    assert!(out.join("study.sqlite").exists());
    let no_leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with('.')).collect();
    assert!(no_leftovers.is_empty(), "{no_leftovers:?}");

    // Refuses to overwrite; --force replaces, and the same inputs give the same clips, under
    // new names: the names come from a secret made at random per study and written nowhere
    // (issue 22, item 1: they were a hash of the order seed, 0 by default, scene and label,
    // so anyone could name the `back` clip of s1 in every study).
    let o = cinedrone(&make_args(out.to_str().unwrap(), cfg));
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).starts_with("error: --out ") && stderr(&o).contains("--force"), "{}", stderr(&o));
    let first = cinedrone_web::study::Study::open(&out, true).unwrap().spec;
    let mut again = make_args(out.to_str().unwrap(), cfg);
    again.push("--force");
    let o = cinedrone(&again);
    assert!(o.status.success(), "{}", stderr(&o));
    let second = cinedrone_web::study::Study::open(&out, true).unwrap().spec;
    for (a, b) in first.clips.iter().zip(&second.clips) {
        assert_eq!((&a.scene, &a.policy, &a.sha256, &a.poster_sha256, a.frames, &a.shots), (&b.scene, &b.policy, &b.sha256, &b.poster_sha256, b.frames, &b.shots), "the same clip");
        assert_ne!(a.file, b.file, "a new secret, new names");
        let stem = b.file.trim_end_matches(".mp4");
        assert!(stem.len() == 32 && stem.bytes().all(|c| c.is_ascii_hexdigit()) && b.poster == format!("{stem}.png"), "{}", b.file);
        let old_scheme = cinedrone_web::study::spec::sha256_hex(format!("cinedrone-study\0{}\0{}\0{}", b.scene, second.study.order_seed, b.policy).as_bytes());
        let old_scheme2 = cinedrone_web::study::spec::sha256_hex(format!("cinedrone-study\0{}\0{}\0{}", second.study.order_seed, b.scene, b.policy).as_bytes());
        assert!(!old_scheme.starts_with(&stem[..16]) && !old_scheme2.starts_with(&stem[..16]), "the name is not the guessable hash");
    }
    assert!(!std::fs::read_to_string(out.join("study.toml")).unwrap().contains("secret"), "the secret is not stored");

    let o = cinedrone(&["study", "simulate", out.to_str().unwrap(), "--participants", "3", "--seed", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = cinedrone(&["study", "report", out.to_str().unwrap(), "--json", "--out", dir.path().join("rep").to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((r["participants"].as_u64(), r["synthetic_participants"].as_u64(), r["blocks"].as_u64()), (Some(3), Some(3), Some(3)));
    assert_eq!(r["rankings"].as_array().unwrap().len(), 6);
    let sum: f64 = r["table"].as_array().unwrap().iter().map(|p| p["average"].as_f64().unwrap()).sum();
    assert!((sum - 10.0).abs() < 1e-9, "two policies' scores add to 10: {sum}");
    for f in ["index.html", "report.json", "report.txt", "rankings.csv", "rank-histogram.svg"] {
        assert!(dir.path().join("rep").join(f).exists(), "{f}");
    }
    let text = cinedrone(&["study", "report", out.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("SYNTHETIC"));
}

#[test]
fn bad_input_is_an_error_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("st");
    let o = out.to_str().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (&["study", "make", "--out", o, "--policy", "a=back"], "2 to 26 policies"),
        (&["study", "make", "--out", o, "--policy", "a=back", "--policy", "b=nosuch"], "unknown policy 'nosuch'"),
        (&["study", "make", "--out", o, "--policy", "a=back", "--policy", "a=front"], "appears twice"),
        (&["study", "make", "--out", o, "--policy", "a=back", "--policy", "b=front", "--scene", "blockworld-test1:nosuch:1"], "nosuch"),
        (&["study", "make", "--out", o, "--policy", "a=back", "--policy", "b=front", "--scene", "blockworld-test1:path:x"], "SEED"),
        (&["study", "make", "--out", o, "--policy", "a=back", "--policy", "b=front", "--paper-row", "a=humans"], "ROW"),
    ];
    for (args, want) in cases {
        let r = cinedrone(args);
        assert_eq!(r.status.code(), Some(2), "{args:?}");
        let e = stderr(&r);
        assert!(e.starts_with("error: ") && e.contains(want), "{args:?}: {e}");
    }
    assert!(!out.exists());
    // A study directory that is not one.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("study.toml"), "[study]\nversion = 1\n").unwrap();
    let r = cinedrone(&["study", "report", o]);
    assert_eq!(r.status.code(), Some(2));
    let e = stderr(&r);
    assert!(e.starts_with(&format!("error: {}: ", Path::new(o).join("study.toml").display())), "{e}");
}
