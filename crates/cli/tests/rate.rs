//! `cinedrone rate` and `train --reward raters` as processes: a rating run killed with
//! SIGKILL mid-step and resumed loses no acknowledged rating and asks no rated step again;
//! the synthetic rater panel trains and logs both rewards; bad flags exit 2.

#[path = "../../web/tests/common/cdp.rs"]
mod cdp;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const TOKEN: &str = "cli-test-token-42";

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).output().expect("binary runs")
}

/// Starts `cinedrone rate` and returns the process and its address, read from the URL it prints.
fn start_rate(out: &Path, cfg: &Path, extra: &[&str]) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cinedrone"))
        .args(["rate", "--world", "blockworld-train", "--route", "path", "--episodes", "3", "--seed", "2", "--speed", "50", "--bind", "127.0.0.1:0", "--token", TOKEN])
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(cfg)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert!(line.starts_with("rating page: http://127.0.0.1:") && line.contains(&format!("?token={TOKEN}")), "{line}");
    let addr = line.trim().trim_start_matches("rating page: http://").split('/').next().unwrap().to_string();
    (child, addr)
}

fn status(addr: &str, rater: Option<&str>) -> Value {
    let path = match rater {
        Some(r) => format!("/api/status?rater={r}"),
        None => "/api/status".into(),
    };
    let (code, body) = cdp::http(addr, "GET", &path, Some(TOKEN), None);
    assert_eq!(code, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

/// Waits for an open step with an id above `after`; returns (id, episode, step).
fn next_open(addr: &str, after: i64) -> (i64, u64, u64) {
    let start = Instant::now();
    loop {
        let s = status(addr, None);
        if let Some(id) = s["awaiting"]["id"].as_i64().filter(|&id| id > after) {
            return (id, s["awaiting"]["episode"].as_u64().unwrap(), s["awaiting"]["step"].as_u64().unwrap());
        }
        assert!(start.elapsed() < Duration::from_secs(120), "no open step after {after}: {s}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn rate(addr: &str, id: i64, stars: u8, rater: &str) -> u16 {
    cdp::http(addr, "POST", "/api/ratings", Some(TOKEN), Some(&format!(r#"{{"step_id": {id}, "stars": {stars}, "rater": "{rater}"}}"#))).0
}

#[test]
fn a_killed_rating_run_resumes_without_losing_or_reasking() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rate.toml");
    std::fs::write(&cfg, "[time]\nsteps_per_episode = 2\n[agent]\ncheckpoint_every_episodes = 1\n[rate]\nwindow_s = 60.0\n").unwrap();
    let out = dir.path().join("run");
    let (mut child, addr) = start_rate(&out, &cfg, &[]);
    let mut acked = vec![];
    // Episode 1 (both steps) and episode 2 step 1, rated by ana alone.
    let mut last = 0;
    for want in [(1, 1), (1, 2), (2, 1)] {
        let (id, ep, st) = next_open(&addr, last);
        assert_eq!((ep, st), want);
        assert_eq!(rate(&addr, id, 4, "ana"), 200);
        acked.push((id, "ana"));
        last = id;
    }
    // Episode 2 step 2: bob is watching, so ana's rating leaves it open; then the process dies.
    let (open_id, ep, st) = next_open(&addr, last);
    assert_eq!((ep, st), (2, 2));
    // Bob's page says hello over the WebSocket (a name in the status URL alone does not
    // count as present).
    let (mut bob, _) = tungstenite::connect(format!("ws://{addr}/ws?token={TOKEN}")).unwrap();
    bob.send(tungstenite::Message::Text(r#"{"type": "hello", "rater": "bob"}"#.into())).unwrap();
    let start = Instant::now();
    while !status(&addr, None)["raters_present"].as_array().unwrap().iter().any(|r| r == "bob") {
        assert!(start.elapsed() < Duration::from_secs(10), "bob's hello was not counted");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(rate(&addr, open_id, 2, "ana"), 200);
    acked.push((open_id, "ana"));
    assert_eq!(status(&addr, None)["awaiting"]["id"], open_id);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(out.join("checkpoint.bin").exists());

    // Without --resume the directory is refused.
    let o = cinedrone(&["rate", "--world", "blockworld-train", "--route", "path", "--episodes", "3", "--seed", "2", "--bind", "127.0.0.1:0", "--out", out.to_str().unwrap(), "--config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"), "{}", String::from_utf8_lossy(&o.stderr));

    let (child, addr) = start_rate(&out, &cfg, &["--resume"]);
    // Re-flown from the episode-1 checkpoint: episode 2 step 1 is not asked again, and step 2
    // comes back open with ana's rating re-applied. Nobody has been seen since the restart,
    // and an empty presence list does not count as "everyone rated" (issue 22, item 4: it
    // closed 2 ms after the resume): the step waits, for its 60 s window or for its raters.
    let start = Instant::now();
    while status(&addr, None)["awaiting"]["id"] != open_id {
        assert!(start.elapsed() < Duration::from_secs(60), "the interrupted step did not reopen");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(800));
    assert_eq!(status(&addr, None)["awaiting"]["id"], open_id, "the reopened step closed with nobody present");
    // Ana comes back; she has rated it, and she is everyone present: it closes.
    status(&addr, Some("ana"));
    let (id, ep, st) = next_open(&addr, open_id);
    assert_eq!((ep, st), (3, 1), "the first step asked after the resume");
    assert_eq!(rate(&addr, id, 5, "ana"), 200);
    acked.push((id, "ana"));
    let (id, ep, st) = next_open(&addr, id);
    assert_eq!((ep, st), (3, 2));
    assert_eq!(rate(&addr, id, 5, "ana"), 200);
    acked.push((id, "ana"));
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success());

    let conn = rusqlite::Connection::open(out.join("ratings.sqlite")).unwrap();
    for (id, rater) in &acked {
        let n: i64 = conn.query_row("SELECT COUNT(*) FROM ratings WHERE step_id = ?1 AND rater = ?2", rusqlite::params![id, rater], |r| r.get(0)).unwrap();
        assert_eq!(n, 1, "acknowledged rating of step {id} by {rater}");
    }
    let total: i64 = conn.query_row("SELECT COUNT(*) FROM ratings", [], |r| r.get(0)).unwrap();
    assert_eq!(total as usize, acked.len());
    // One row per (episode, step), all closed; the interrupted step with ana's 2 stars.
    let steps: i64 = conn.query_row("SELECT COUNT(*) FROM steps WHERE status = 'closed'", [], |r| r.get(0)).unwrap();
    assert_eq!(steps, 6);
    let (reward, reason): (f64, String) = conn.query_row("SELECT reward, close_reason FROM steps WHERE id = ?1", [open_id], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
    assert!((reward - (-0.125)).abs() < 1e-12, "{reward}");
    assert_eq!(reason, "all_raters", "closed once ana was back, not by the window");
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 4, "{metrics}");
}

#[test]
fn synthetic_raters_train_and_log_both_rewards() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[time]\nstep_s = 2.0\nsteps_per_episode = 3\n[planner]\nkind = \"direct\"\n[agent]\nmap_hidden = [16]\nshot_hidden = [4]\ncount_hidden = [2]\njoint_hidden = [8]\nbatch_size = 4\n[raters]\ncount = 2\nbias = [0.3, -0.3]\nnoise = [0.5]\nseed = 9\n").unwrap();
    let run = |out: &Path| cinedrone(&["train", "--world", "blockworld-train", "--route", "path", "--episodes", "6", "--seed", "1", "--reward", "raters", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let o = run(&a);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("raters (synthetic, 2)") && stdout.contains("hand-crafted reward/step"), "{stdout}");
    let metrics = std::fs::read_to_string(a.join("metrics.csv")).unwrap();
    let rows: Vec<Vec<f64>> = metrics.lines().skip(1).map(|l| l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect()).collect();
    assert_eq!(rows.len(), 6);
    // Rated rewards are means of two mapped ratings: multiples of 0.375 / 2 above −1.
    for r in &rows {
        let per_step = r[2];
        assert!((-1.0..=1.0).contains(&per_step), "{metrics}");
    }
    assert!(rows.iter().any(|r| (r[2] - r[9]).abs() > 1e-9), "the rated and hand-crafted rewards differ somewhere: {metrics}");
    let config = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert!(config.contains("reward_source = \"raters\"") && config.contains("[raters]") && config.contains("seed = 9"), "{config}");
    // Deterministic: the same command gives the same model.
    assert!(run(&b).status.success());
    assert_eq!(std::fs::read(a.join("model.safetensors")).unwrap(), std::fs::read(b.join("model.safetensors")).unwrap());
}

#[test]
fn bad_reward_flags_and_rate_options_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let o = cinedrone(&["train", "--world", "blockworld-train", "--episodes", "1", "--reward", "crowd", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--reward: unknown reward source 'crowd'"));
    let o = cinedrone(&["train", "--world", "blockworld-train", "--episodes", "1", "--reward", "human", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cinedrone rate"));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[rate]\nwindow_s = -1\n").unwrap();
    let o = cinedrone(&["rate", "--world", "blockworld-train", "--bind", "127.0.0.1:0", "--out", out.to_str().unwrap(), "--config", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.toml: rate.window_s:"), "{err}");
    // A rating run films one world: a [mix] is refused, not flown behind the raters' backs.
    let mix = dir.path().join("mix.toml");
    std::fs::write(&mix, "[mix]\nworlds = [\"bigmap@0-9\"]\n").unwrap();
    let o = cinedrone(&["rate", "--world", "blockworld-train", "--bind", "127.0.0.1:0", "--out", out.to_str().unwrap(), "--config", mix.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("mix.toml: mix: a rating run films one world"), "{err}");
    for (flag, value, needle) in [("--speed", "0", "--speed"), ("--token", "short", "--token"), ("--route", "nowhere", "nowhere")] {
        let o = cinedrone(&["rate", "--world", "blockworld-train", "--bind", "127.0.0.1:0", "--out", out.to_str().unwrap(), flag, value]);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.lines().any(|l| l.starts_with("error:") && l.contains(needle)), "{flag}: {err}");
        assert!(!err.contains("panicked"));
    }
    assert!(!out.exists(), "a refused run leaves nothing behind");
}

/// Starts `cinedrone rate` with `args` and `env`, returns its first two stdout lines, kills it.
fn rate_banner(args: &[&str], env: &[(&str, &str)]) -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_cinedrone"))
        .args(["rate", "--world", "blockworld-train", "--route", "path", "--episodes", "1", "--speed", "50"])
        .arg("--out")
        .arg(dir.path().join("run"))
        .args(args)
        .env_remove("CINEDRONE_TOKEN")
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut lines = vec![];
    for _ in 0..2 {
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        lines.push(line.trim().to_string());
    }
    child.kill().unwrap();
    child.wait().unwrap();
    lines
}

#[test]
fn the_token_comes_from_a_file_or_the_environment_and_0_0_0_0_prints_real_addresses() {
    // Issue 22, item 12: a token that `ps` does not show.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("token");
    std::fs::write(&file, "from-a-file-123\n").unwrap();
    let lines = rate_banner(&["--bind", "127.0.0.1:0", "--token-file", file.to_str().unwrap()], &[]);
    assert!(lines[0].starts_with("rating page: http://127.0.0.1:") && lines[0].ends_with("/?token=from-a-file-123"), "{lines:?}");
    let with_env = |env: &[(&str, &str)]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_cinedrone"));
        c.args(["rate", "--help"]).envs(env.iter().copied());
        String::from_utf8(c.output().unwrap().stdout).unwrap()
    };
    // The variable's value never shows in --help.
    assert!(!with_env(&[("CINEDRONE_TOKEN", "secret-in-env-1")]).contains("secret-in-env-1"));
    let lines = rate_banner(&["--bind", "127.0.0.1:0"], &[("CINEDRONE_TOKEN", "from-the-env-42")]);
    assert!(lines[0].ends_with("/?token=from-the-env-42"), "{lines:?}");
    // Issue 22, item 10: listening on every interface, the link names this machine's
    // addresses, never 0.0.0.0 (which is no address to send anyone).
    let lines = rate_banner(&["--bind", "0.0.0.0:0", "--token", TOKEN], &[]);
    assert!(lines[0].starts_with("rating page: http://") && !lines.join("\n").contains("0.0.0.0"), "{lines:?}");
    // An empty token file is refused, naming the file.
    std::fs::write(&file, "\n").unwrap();
    let o = cinedrone(&["rate", "--world", "blockworld-train", "--episodes", "1", "--out", dir.path().join("r").to_str().unwrap(), "--token-file", file.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--token-file") && String::from_utf8_lossy(&o.stderr).contains("empty"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_killed_assisted_rating_run_resumes_without_losing_or_reasking() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("assist.toml");
    std::fs::write(&cfg, "[time]\nsteps_per_episode = 2\n[agent]\ncheckpoint_every_episodes = 1\n[rate]\nwindow_s = 60.0\n[assist]\nwarmup = 2\nrandom_share = 0.5\n[assist.model]\nmembers = 2\nmax_updates = 300\n").unwrap();
    let out = dir.path().join("run");
    let flags = ["--assist", "--budget", "4"];
    let (mut child, addr) = start_rate(&out, &cfg, &flags);
    // Ana watches and rates whatever she is asked; alone, her rating closes the step.
    status(&addr, Some("ana"));
    let mut acked = vec![];
    let mut last = 0;
    for _ in 0..3 {
        let (id, _, _) = next_open(&addr, last);
        let s = status(&addr, Some("ana"));
        let a = &s["assist"];
        assert_eq!(a["budget"], 4, "{s}");
        assert!(a["asked"].as_u64().unwrap() as usize == acked.len() + 1, "the page counts this step: {s}");
        assert!(["warmup", "doubt", "random"].contains(&a["why"].as_str().unwrap()), "{s}");
        assert_eq!(rate(&addr, id, 4, "ana"), 200);
        acked.push(id);
        last = id;
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let mut resume = flags.to_vec();
    resume.push("--resume");
    let (mut child, addr) = start_rate(&out, &cfg, &resume);
    status(&addr, Some("ana"));
    // Answer whatever is asked until the run ends.
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(start.elapsed() < Duration::from_secs(120), "the resumed run did not end");
        let (code, body) = cdp::http(&addr, "GET", "/api/status?rater=ana", Some(TOKEN), None);
        if code != 200 {
            break;
        }
        let s: Value = serde_json::from_str(&body).unwrap_or(Value::Null);
        if let Some(id) = s["awaiting"]["id"].as_i64()
            && !acked.contains(&id)
            && !s["rated_by"].as_array().is_some_and(|r| r.iter().any(|x| x == "ana"))
            && rate(&addr, id, 3, "ana") == 200
        {
            acked.push(id);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(child.wait().unwrap().success());

    let conn = rusqlite::Connection::open(out.join("ratings.sqlite")).unwrap();
    // Every acknowledged rating once; nothing rated twice; never more than the budget asked.
    for id in &acked {
        let n: i64 = conn.query_row("SELECT COUNT(*) FROM ratings WHERE step_id = ?1 AND rater = 'ana'", [id], |r| r.get(0)).unwrap();
        assert_eq!(n, 1, "acknowledged rating of step {id}");
    }
    let total: i64 = conn.query_row("SELECT COUNT(*) FROM ratings", [], |r| r.get(0)).unwrap();
    assert_eq!(total as usize, acked.len());
    assert!(acked.len() <= 4 && acked.len() >= 3, "{acked:?}");
    // Each of the 6 steps once, closed, saying who gave its reward; the model's prediction
    // beside every human rating after the warmup, and on every step it rewarded.
    type Row = (u64, u32, String, Option<String>, Option<f64>, i64);
    let rows: Vec<Row> = conn
        .prepare("SELECT episode, step, status, reward_by, predicted, (SELECT COUNT(*) FROM ratings r WHERE r.step_id = s.id) FROM steps s ORDER BY episode, step")
        .unwrap()
        .query_map([], |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?, r.get(5)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(rows.len(), 6, "{rows:?}");
    let whys: Vec<Option<String>> = conn.prepare("SELECT asked_why FROM steps ORDER BY episode, step").unwrap().query_map([], |r| r.get(0)).unwrap().map(Result::unwrap).collect();
    for ((ep, st, status, by, predicted, n), why) in rows.iter().zip(&whys) {
        assert_eq!(status, "closed", "episode {ep} step {st}");
        match by.as_deref() {
            Some("people") => {
                assert_eq!(*n, 1);
                assert!(why.as_deref() == Some("warmup") || predicted.is_some(), "episode {ep} step {st}: {why:?} {predicted:?}");
            }
            Some("model") => assert!(predicted.is_some() && *n == 0 && why.as_deref() == Some("model"), "episode {ep} step {st}"),
            other => panic!("episode {ep} step {st}: reward by {other:?}"),
        }
    }
    assert_eq!(whys.iter().filter(|w| w.as_deref() == Some("warmup")).count(), 2);
    // The loop's own record: one decision per step, episodes in order, resumed not restarted.
    let csv = std::fs::read_to_string(out.join("assist.csv")).unwrap();
    let keys: Vec<String> = csv.lines().skip(1).map(|l| l.split(',').take(2).collect::<Vec<_>>().join(",")).collect();
    assert_eq!(keys, ["0,1", "0,2", "1,1", "1,2", "2,1", "2,2"], "{csv}");
    assert!(out.join("reward_model.json").exists());
}
