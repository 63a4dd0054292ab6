//! `cinedrone fly` against `cinedrone sitl`, as real processes over UDP on loopback: a flown
//! episode scores like `eval` of the same episode, a director that reads motion flies from
//! telemetry and the feed, and every fault ends safely — `fly` killed mid-flight (the
//! vehicle holds within a second), the actor feed lost (hover, then HOLD), the vehicle
//! outside the map (refused before anything is commanded), the link gone (exit 3). pytest
//! (`python/tests/test_mavlink.py`) checks the same binaries against pymavlink and MAVSDK.

use std::io::Read;
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_cinedrone");

/// A free UDP port on loopback.
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Kills the child when dropped, so a failed assertion leaves no process behind.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    fn wait_output(mut self, limit: Duration) -> Output {
        let start = Instant::now();
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                let (mut stdout, mut stderr) = (vec![], vec![]);
                self.0.stdout.take().unwrap().read_to_end(&mut stdout).unwrap();
                self.0.stderr.take().unwrap().read_to_end(&mut stderr).unwrap();
                return Output { status, stdout, stderr };
            }
            assert!(start.elapsed() < limit, "still running after {limit:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn spawn(args: &[&str]) -> Proc {
    Proc(Command::new(BIN).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap())
}

fn sitl(port: u16, extra: &[&str]) -> Proc {
    let listen = format!("udp:127.0.0.1:{port}");
    let mut args = vec!["sitl", "--world", "blockworld-test1", "--route", "path", "--listen", &listen, "--seed", "103", "--timeout", "60"];
    args.extend_from_slice(extra);
    let p = spawn(&args);
    std::thread::sleep(Duration::from_millis(300));
    p
}

fn fly(port: u16, log: &Path, extra: &[&str]) -> Proc {
    fly_policy(port, log, "back", extra)
}

fn fly_policy(port: u16, log: &Path, policy: &str, extra: &[&str]) -> Proc {
    let connect = format!("udpout:127.0.0.1:{port}");
    let log = log.to_str().unwrap().to_string();
    let mut args = vec!["fly", "--connect", &connect, "--world", "blockworld-test1", "--policy", policy, "--log", &log];
    args.extend_from_slice(extra);
    spawn(&args)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// Waits until `fly`'s log has a filming row.
fn wait_filming(log: &Path, limit: Duration) {
    let start = Instant::now();
    while !std::fs::read_to_string(log.join("flight.jsonl")).unwrap_or_default().contains("\"phase\":\"film\"") {
        assert!(start.elapsed() < limit, "no filming within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn events(record: &serde_json::Value) -> Vec<(f64, String, String)> {
    record["events"].as_array().unwrap().iter().map(|e| (e["t"].as_f64().unwrap(), e["kind"].as_str().unwrap().to_string(), e["detail"].as_str().unwrap().to_string())).collect()
}

#[test]
fn a_flown_episode_scores_like_eval_of_the_same_episode() {
    let dir = tempfile::tempdir().unwrap();
    let (port, rec, log) = (free_port(), dir.path().join("rec.json"), dir.path().join("log"));
    let s = sitl(port, &["--speed", "4", "--record", rec.to_str().unwrap()]);
    let f = fly(port, &log, &["--duration", "31"]).wait_output(Duration::from_secs(60));
    assert!(f.status.success(), "fly: {}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: Duration"), "{}", text(&f.stdout));
    let s = s.wait_output(Duration::from_secs(30));
    assert!(s.status.success(), "sitl: {}", text(&s.stderr));
    let flown = read_json(&rec);
    let eval = Command::new(BIN).args(["eval", "--world", "blockworld-test1", "--route", "path", "--policy", "back", "--episodes", "1", "--seed", "103", "--json"]).output().unwrap();
    let eval: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(flown["collision_rate"], 0.0);
    assert_eq!(flown["decisions"], 5);
    let (a, b) = (flown["mean_reward_per_step"].as_f64().unwrap(), eval["mean_reward_per_step"].as_f64().unwrap());
    assert!((a - b).abs() <= 0.03, "flown {a} against eval {b}");
    assert_eq!(flown["shot_shares"], eval["shot_shares"]);
    // The log: a row per setpoint, at 20 Hz of the vehicle's clock while filming.
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(log.join("flight.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let film: Vec<&serde_json::Value> = rows.iter().filter(|r| r["phase"] == "film").collect();
    let span = film.last().unwrap()["vehicle_t"].as_f64().unwrap() - film[0]["vehicle_t"].as_f64().unwrap();
    assert!(film.len() as f64 / span >= 19.0, "{} setpoints in {span} s", film.len());
    assert!(film.iter().all(|r| r["setpoint"].is_array() && r["actor"].is_array()));
    let summary = read_json(&log.join("summary.json"));
    assert_eq!(summary["report"]["ended"], "duration");
    assert!(summary["report"]["decision_us"].is_array() && summary["report"]["plan_us"].is_array());
    // The flight drawn on the map and rendered from the logged poses.
    let png = dir.path().join("flight.png");
    let m = Command::new(BIN).args(["map", "--world", "blockworld-test1", "--flight", log.to_str().unwrap(), "--out", png.to_str().unwrap()]).output().unwrap();
    assert!(m.status.success(), "{}", text(&m.stderr));
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    let frames = dir.path().join("frames");
    let f = Command::new(BIN).args(["film", "--world", "blockworld-test1", "--flight", log.to_str().unwrap(), "--out", frames.to_str().unwrap(), "--duration", "1", "--fps", "4"]).output().unwrap();
    assert!(f.status.success(), "{}", text(&f.stderr));
    assert_eq!(std::fs::read_dir(&frames).unwrap().count(), 4);
}

/// Flies `policy` for 31 s against `sitl` at 4× and checks the flight the vehicle recorded: it
/// ended by its duration, five decisions, no collision, shot shares summing to 1.
fn flies_five_decisions(dir: &Path, policy: &str) {
    let (port, rec, log) = (free_port(), dir.join("rec.json"), dir.join("log"));
    let s = sitl(port, &["--speed", "4", "--record", rec.to_str().unwrap()]);
    let f = fly_policy(port, &log, policy, &["--duration", "31"]).wait_output(Duration::from_secs(60));
    assert!(f.status.success(), "fly: {}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: Duration"), "{}", text(&f.stdout));
    assert!(s.wait_output(Duration::from_secs(30)).status.success());
    let flown = read_json(&rec);
    assert_eq!(flown["collision_rate"], 0.0);
    assert_eq!(flown["decisions"], 5);
    let shares: f64 = flown["shot_shares"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).sum();
    assert!((shares - 1.0).abs() < 1e-9, "{}", flown["shot_shares"]);
}

#[test]
fn a_director_that_reads_motion_flies_from_telemetry_and_the_feed() {
    // A small network built with `motion_state`: in a flight its motion inputs come from the
    // vehicle's telemetry and the actor feed, not from the simulator.
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("net.toml");
    std::fs::write(&cfg, "[agent]\nmotion_state = true\nmap_hidden = [32]\njoint_hidden = [32]\n").unwrap();
    let run = dir.path().join("run");
    let t = Command::new(BIN).args(["train", "--world", "blockworld-test1", "--route", "path", "--episodes", "3", "--seed", "3", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]).output().unwrap();
    assert!(t.status.success(), "train: {}", text(&t.stderr));
    flies_five_decisions(dir.path(), run.to_str().unwrap());
}

#[test]
fn a_lookahead_director_flies_guesses_from_the_flight_state() {
    // `lookahead-2:greedy` simulates every sequence of the next two shots through two
    // guesses of the actor's next seconds before each decision; in a flight the guesses start from the measured drone and
    // the actor as the feed shows it.
    let dir = tempfile::tempdir().unwrap();
    flies_five_decisions(dir.path(), "lookahead-2:greedy");
}

#[test]
fn a_slow_director_never_pauses_the_setpoints() {
    // `lookahead-8-d3:greedy` flies every sequence of the next three shots through eight
    // guesses: a decision takes longer than the 0.5 s of vehicle time (at sitl's 4×) that sitl's
    // offboard failsafe, like PX4's, allows between setpoints. It runs on the director's thread:
    // the setpoints stream on with the shot before, and the new shot takes effect when it comes.
    let dir = tempfile::tempdir().unwrap();
    let (port, rec, log) = (free_port(), dir.path().join("rec.json"), dir.path().join("log"));
    let s = sitl(port, &["--speed", "4", "--record", rec.to_str().unwrap()]);
    let f = fly_policy(port, &log, "lookahead-8-d3:greedy", &["--duration", "31"]).wait_output(Duration::from_secs(90));
    assert!(f.status.success(), "fly: {}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: Duration"), "{}", text(&f.stdout));
    assert!(s.wait_output(Duration::from_secs(30)).status.success());
    let summary = read_json(&log.join("summary.json"));
    let slowest = summary["report"]["decision_us"][1].as_f64().unwrap();
    // The test means something only if a decision outlasts the failsafe.
    assert!(slowest > 0.5e6 / 4.0, "the slowest decision took {slowest} µs, under the failsafe's 125 ms of wall time");
    assert!(summary["report"]["late_decisions"].as_u64().unwrap() >= 1, "{}", summary["report"]);
    let flown = read_json(&rec);
    let ev = events(&flown);
    assert!(!ev.iter().any(|e| e.1 == "failsafe"), "{ev:?}");
    assert_eq!(flown["collision_rate"], 0.0);
    assert!(flown["decisions"].as_u64().unwrap() >= 2, "{}", flown["decisions"]);
    // The setpoints kept their rate on the vehicle's clock.
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(log.join("flight.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let t: Vec<f64> = rows.iter().filter(|r| r["phase"] == "film").map(|r| r["vehicle_t"].as_f64().unwrap()).collect();
    let gap = t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(gap < 0.5, "{gap} s between two setpoints");
}

#[test]
fn killing_fly_mid_flight_makes_the_vehicle_hold_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let (port, rec, log) = (free_port(), dir.path().join("rec.json"), dir.path().join("log"));
    let s = sitl(port, &["--speed", "3", "--record", rec.to_str().unwrap()]);
    let mut f = fly(port, &log, &[]);
    wait_filming(&log, Duration::from_secs(40));
    std::thread::sleep(Duration::from_millis(1500));
    f.0.kill().unwrap();
    let s = s.wait_output(Duration::from_secs(40));
    assert!(s.status.success(), "sitl: {}", text(&s.stderr));
    let record = read_json(&rec);
    let ev = events(&record);
    let (t_fail, _, detail) = ev.iter().find(|e| e.1 == "failsafe").unwrap_or_else(|| panic!("no failsafe in {ev:?}")).clone();
    let last = record["flight"]["last_setpoint_s"].as_f64().unwrap();
    assert!(t_fail - last <= 1.0, "held {:.2} s after the last setpoint ({detail})", t_fail - last);
    assert!(ev.iter().any(|e| e.1 == "mode" && e.2.starts_with("Hold by failsafe")), "{ev:?}");
    assert_eq!(record["collision_rate"], 0.0);
}

#[test]
fn a_lost_actor_feed_hovers_then_holds() {
    let dir = tempfile::tempdir().unwrap();
    let (port, rec, log) = (free_port(), dir.path().join("rec.json"), dir.path().join("log"));
    let s = sitl(port, &["--speed", "3", "--actor-feed-until", "6", "--record", rec.to_str().unwrap()]);
    let f = fly(port, &log, &[]).wait_output(Duration::from_secs(60));
    assert!(f.status.success(), "fly: {}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: ActorLost"), "{}", text(&f.stdout));
    let rows = std::fs::read_to_string(log.join("flight.jsonl")).unwrap();
    let hover: Vec<serde_json::Value> = rows.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()).filter(|r| r["phase"] == "hover").collect();
    assert!(!hover.is_empty(), "no hover rows");
    // Hovering: the setpoint stays where the actor was lost, at rest.
    let first = hover[0]["setpoint"].clone();
    assert!(hover.iter().all(|r| r["setpoint"] == first && r["setpoint_vel"] == serde_json::json!([0.0, 0.0, 0.0])));
    // The actor timeout (3 s) after the feed stopped at 6 s; the hover (2 s) before the hold.
    let t0 = hover[0]["t"].as_f64().unwrap();
    assert!((8.5..=10.5).contains(&t0), "hovered from {t0} s");
    drop(s.wait_output(Duration::from_secs(40)));
    let ev = events(&read_json(&rec));
    assert!(ev.iter().any(|e| e.1 == "mode" && e.2.starts_with("Hold by system 1 component 191")), "{ev:?}");
}

#[test]
fn a_vehicle_outside_the_map_is_refused_before_anything_is_commanded() {
    let dir = tempfile::tempdir().unwrap();
    let (port, log) = (free_port(), dir.path().join("log"));
    let _s = sitl(port, &["--start-at", "-40,-30"]);
    let f = fly(port, &log, &[]).wait_output(Duration::from_secs(30));
    assert_eq!(f.status.code(), Some(2), "{}", text(&f.stderr));
    let err = text(&f.stderr);
    assert!(err.contains("refusing to fly") && err.contains("outside the map"), "{err}");
    let rows = std::fs::read_to_string(log.join("flight.jsonl")).unwrap_or_default();
    assert!(rows.trim().is_empty(), "commanded something: {rows}");
}

#[test]
fn a_lost_vehicle_link_ends_fly_with_exit_3() {
    let dir = tempfile::tempdir().unwrap();
    let (port, log) = (free_port(), dir.path().join("log"));
    let mut s = sitl(port, &["--speed", "2"]);
    let f = fly(port, &log, &[]);
    wait_filming(&log, Duration::from_secs(40));
    s.0.kill().unwrap();
    let killed = Instant::now();
    let f = f.wait_output(Duration::from_secs(20));
    assert_eq!(f.status.code(), Some(3), "{}", text(&f.stderr));
    assert!(text(&f.stderr).contains("no message from the vehicle"), "{}", text(&f.stderr));
    assert!(killed.elapsed() < Duration::from_secs(6), "noticed after {:?}", killed.elapsed());
    let summary = read_json(&log.join("summary.json"));
    assert!(summary["error"].as_str().unwrap().contains("vehicle link"), "{summary}");
}

#[test]
fn ardupilot_flies_in_guided_and_a_lost_actor_lands_when_configured() {
    let dir = tempfile::tempdir().unwrap();
    let (port, rec, log) = (free_port(), dir.path().join("rec.json"), dir.path().join("log"));
    let cfg = dir.path().join("fly.toml");
    std::fs::write(&cfg, "[fly]\non_actor_lost = \"land\"\nactor_timeout_s = 1.0\nactor_lost_hover_s = 0.5\n").unwrap();
    let s = sitl(port, &["--speed", "3", "--autopilot", "ardupilot", "--actor-feed-until", "4", "--record", rec.to_str().unwrap()]);
    let f = fly(port, &log, &["--config", cfg.to_str().unwrap()]).wait_output(Duration::from_secs(60));
    assert!(f.status.success(), "fly: {}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: ActorLost"), "{}", text(&f.stdout));
    drop(s.wait_output(Duration::from_secs(40)));
    let ev = events(&read_json(&rec));
    // GUIDED is ArduPilot's offboard mode; the lost actor ends in LAND, then on the ground.
    assert!(ev.iter().any(|e| e.1 == "mode" && e.2.starts_with("Offboard by system 1 component 191")), "{ev:?}");
    assert!(ev.iter().any(|e| e.1 == "mode" && e.2.starts_with("Land by system 1 component 191")), "{ev:?}");
    assert!(ev.iter().any(|e| e.1 == "disarmed" && e.2 == "landed"), "{ev:?}");
}

#[test]
fn no_arm_takes_over_a_hovering_vehicle_and_refuses_a_landed_one() {
    let dir = tempfile::tempdir().unwrap();
    let (port, log) = (free_port(), dir.path().join("log"));
    let s = sitl(port, &["--speed", "3"]);
    // Landed: --no-arm is refused before anything is commanded.
    let f = fly(port, &log, &["--no-arm", "--duration", "3"]).wait_output(Duration::from_secs(30));
    assert_eq!(f.status.code(), Some(2), "{}", text(&f.stderr));
    assert!(text(&f.stderr).contains("already hovering"), "{}", text(&f.stderr));
    // A first flight takes off and leaves the vehicle hovering in HOLD ...
    let f = fly(port, &log, &["--duration", "3"]).wait_output(Duration::from_secs(40));
    assert!(f.status.success(), "{}", text(&f.stderr));
    // ... which a second one takes over without arming or taking off.
    let log2 = dir.path().join("log2");
    let f = fly(port, &log2, &["--no-arm", "--duration", "3"]).wait_output(Duration::from_secs(40));
    assert!(f.status.success(), "{}", text(&f.stderr));
    assert!(text(&f.stdout).contains("ended: Duration"), "{}", text(&f.stdout));
    let rows = std::fs::read_to_string(log2.join("flight.jsonl")).unwrap();
    assert!(!rows.contains("\"phase\":\"takeoff\"") && rows.contains("\"phase\":\"film\""));
    drop(s);
}
