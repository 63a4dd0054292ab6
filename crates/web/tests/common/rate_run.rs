//! Starting a real rating run (training thread, SQLite, web server on a free loopback port)
//! for the rating app's tests.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use cinedrone_agent::{TrainConfig, TrainJob, TrainReport};
use cinedrone_web::rate::{Clock, Hub, RateError, RateOptions};
use serde_json::Value;

use super::cdp::http;

pub const TOKEN: &str = "test-token-0123456789";

pub struct Run {
    pub dir: tempfile::TempDir,
    pub addr: SocketAddr,
    pub hub: Arc<Hub>,
    pub handle: Option<JoinHandle<Result<TrainReport, RateError>>>,
}

impl Run {
    pub fn host(&self) -> String {
        self.addr.to_string()
    }
    pub fn get(&self, path: &str) -> (u16, String) {
        http(&self.host(), "GET", path, Some(TOKEN), None)
    }
    pub fn post(&self, path: &str, body: &str) -> (u16, String) {
        http(&self.host(), "POST", path, Some(TOKEN), Some(body))
    }
    pub fn status(&self) -> Value {
        let (code, body) = self.get("/api/status");
        assert_eq!(code, 200, "{body}");
        serde_json::from_str(&body).unwrap()
    }
    /// Polls the status until `pred` holds.
    pub fn wait(&self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let start = Instant::now();
        loop {
            let s = self.status();
            if pred(&s) {
                return s;
            }
            assert!(start.elapsed() < Duration::from_secs(120), "waited too long for {what}; status {s}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    /// Waits for the next open step after `after` (a step id) and returns its id.
    pub fn next_open(&self, after: i64) -> i64 {
        let s = self.wait("an open step", |s| s["awaiting"]["id"].as_i64().is_some_and(|id| id > after) || s["done"] == true);
        s["awaiting"]["id"].as_i64().expect("the run ended before another step opened")
    }
    pub fn rate(&self, id: i64, stars: u8, rater: &str) -> (u16, String) {
        self.post("/api/ratings", &serde_json::json!({"step_id": id, "stars": stars, "rater": rater}).to_string())
    }
    pub fn finish(&mut self) -> TrainReport {
        self.handle.take().unwrap().join().unwrap().unwrap()
    }
}

/// A config for quick runs: 2 steps per episode, a checkpoint after every episode.
pub fn quick_config(window_s: f64) -> TrainConfig {
    let mut cfg = TrainConfig::default();
    cfg.sim.time.steps_per_episode = 2;
    cfg.agent.checkpoint_every_episodes = 1;
    cfg.rate = cinedrone_web::rate::RateConfig { window_s, ..Default::default() }.to_table();
    cfg
}

/// Starts a rating run of `episodes` on blockworld-train / path at `speed`, on the real clock.
pub fn start(cfg: TrainConfig, episodes: u64, speed: f64) -> Run {
    start_with(cfg, episodes, speed, Clock::real())
}

/// The same on a manual clock: playback takes no real time, and windows and timeouts pass
/// only when the test moves the clock (`run.hub.advance`).
pub fn start_manual(cfg: TrainConfig, episodes: u64, speed: f64) -> Run {
    start_with(cfg, episodes, speed, Clock::manual())
}

fn start_with(cfg: TrainConfig, episodes: u64, speed: f64, clock: Clock) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let job = TrainJob { world: cinedrone_world::generate::builtin("blockworld-train").unwrap(), route: "path".into(), config: Some(cfg), seed: 5, episodes, out: dir.path().join("run"), resume: false };
    let opts = RateOptions { bind: "127.0.0.1:0".parse().unwrap(), token: TOKEN.into(), speed, clock };
    let (tx, rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || cinedrone_web::rate::run(job, &opts, &mut |s, hub| tx.send((s.addr, hub.clone())).unwrap(), &mut |_, _| {}));
    let (addr, hub) = rx.recv_timeout(Duration::from_secs(120)).expect("the rating server started");
    Run { dir, addr, hub, handle: Some(handle) }
}
