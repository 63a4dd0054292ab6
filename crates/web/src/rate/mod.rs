//! `cinedrone rate`: a DQN training run whose reward is live star ratings (paper §III-C).
//!
//! Two halves meet in a [`Hub`]:
//! - the training thread runs Algorithm 1 unchanged ([`cinedrone_agent::train_with`]) with
//!   [`HumanSource`] as its reward source: each decision step is simulated, then played back
//!   to the raters at `--speed` × real time (rendered by `crates/render`, JPEG over a
//!   WebSocket), then opened for ratings; the source blocks until the step closes;
//! - the web server ([`server`]) streams the frames and status, and takes ratings.
//!
//! A step closes when every rater seen in the last `[rate] presence_s` seconds has rated it,
//! or `[rate] window_s` after its first rating, whichever comes first; its reward is the mean
//! of its ratings mapped per SPEC "Human reward". With `[rate] timeout_s` an unrated step
//! takes the recorded fallback. Every step and rating goes to `DIR/ratings.sqlite` ([`db`]);
//! a resumed run re-flies the episodes since the last checkpoint and takes the stored
//! ratings of their steps instead of asking again.

pub mod db;
pub mod server;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use cinedrone_agent::config::{RateConfig, RateFallback, RewardSourceKind};
use cinedrone_agent::{AgentError, EpisodeLog, Rated, RewardSource, SourceContext, TrainJob, TrainReport};
use cinedrone_render::{Pose, RenderConfig, Scene, render_pose};
use cinedrone_reward::mean_rating_reward;
use cinedrone_reward::stars_to_reward;
use cinedrone_sim::{Geometry, StepOutcome};
use serde::Serialize;
use tokio::sync::broadcast;

use db::{Db, NewStep};
use image::ImageEncoder as _;

/// What can go wrong in a rating run.
#[derive(Debug, thiserror::Error)]
pub enum RateError {
    /// The database.
    #[error("{}: {reason}", path.display())]
    Db {
        /// The database file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The server's address.
    #[error("--bind {addr}: {reason}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why it could not be used.
        reason: String,
    },
    /// A flag.
    #[error("{flag}: {reason}")]
    Flag {
        /// The flag.
        flag: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The training run.
    #[error(transparent)]
    Agent(#[from] AgentError),
}

impl RateError {
    pub(crate) fn db(path: &Path, e: impl std::fmt::Display) -> RateError {
        RateError::Db { path: path.to_path_buf(), reason: e.to_string() }
    }
}

/// A rating step the server can take ratings for.
#[derive(Clone, Debug, Serialize)]
pub struct OpenStep {
    /// Step id (`steps.id`, the API's `step_id`).
    pub id: i64,
    /// Episode, from 1.
    pub episode: u64,
    /// Step, from 1.
    pub step: u32,
    #[serde(skip)]
    opened: Instant,
    #[serde(skip)]
    first_rating: Option<Instant>,
    #[serde(skip)]
    ratings: Vec<(String, u8)>,
}

/// One episode's point of the rated reward curve.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    /// Episode, from 1.
    pub episode: u64,
    /// Mean rated reward per rated step (null if no step was rated).
    pub rated: Option<f64>,
    /// Mean hand-crafted reward per step.
    pub handcrafted: f64,
}

/// What the hub knows, behind its lock.
#[derive(Debug)]
pub struct Inner {
    /// Current episode (from 1; 0 before the first).
    pub episode: u64,
    /// Current step (from 1; 0 between episodes).
    pub step: u32,
    /// Shot of the current step.
    pub shot: String,
    /// `starting`, `playing`, `awaiting` or `done`.
    pub phase: &'static str,
    /// The step open for ratings.
    pub awaiting: Option<OpenStep>,
    /// Whether the run has ended.
    pub done: bool,
    /// Ratings stored in all.
    pub ratings: u64,
    /// When each rater was last seen.
    pub seen: HashMap<String, Instant>,
    /// The rated reward curve so far.
    pub curve: Vec<CurvePoint>,
    /// JPEG frames of the last played step, for replays.
    pub last_frames: Vec<Arc<Vec<u8>>>,
    /// Frames per second the last step was streamed at (wall clock).
    pub stream_fps: f64,
    stop: bool,
}

/// A message to every WebSocket client.
#[derive(Clone, Debug)]
pub enum Broadcast {
    /// The status changed (JSON text).
    Status(Arc<String>),
    /// A camera frame: a binary message of `[u32 LE header length][JSON header][JPEG]`.
    Frame(Arc<Vec<u8>>),
}

/// Where the training thread and the web server meet.
pub struct Hub {
    inner: Mutex<Inner>,
    changed: Condvar,
    db: Mutex<Db>,
    /// The run's `[rate]` config.
    pub cfg: RateConfig,
    /// Simulated seconds per wall second.
    pub speed: f64,
    /// World and route names, episodes asked for.
    pub world: String,
    /// Route name.
    pub route: String,
    /// Episodes the run is asked for.
    pub episodes: u64,
    tx: broadcast::Sender<Broadcast>,
}

/// The status the API and the WebSocket report.
#[derive(Serialize)]
struct Status<'a> {
    episode: u64,
    step: u32,
    awaiting: Option<&'a OpenStep>,
    done: bool,
    ratings: u64,
    phase: &'a str,
    shot: &'a str,
    rated_by: Vec<&'a str>,
    raters_present: Vec<&'a str>,
    world: &'a str,
    route: &'a str,
    episodes: u64,
    speed: f64,
    stream_fps: f64,
    curve: &'a [CurvePoint],
}

/// Validates a rater's name: 1–64 characters, no control characters.
pub fn validate_rater(name: &str) -> Result<(), String> {
    let n = name.chars().count();
    if !(1..=64).contains(&n) {
        return Err(format!("must be 1-64 characters, got {n}"));
    }
    if name.chars().any(char::is_control) {
        return Err("must not hold control characters".into());
    }
    if name.trim().is_empty() {
        return Err("must not be blank".into());
    }
    Ok(())
}

/// Why a rating was refused.
#[derive(Debug, PartialEq)]
pub enum RatingRefused {
    /// The step is not open (unknown, still playing, or closed).
    NotOpen(String),
    /// This rater already rated the step.
    AlreadyRated,
    /// The database failed.
    Storage(String),
}

impl Hub {
    /// A hub for a run, with its database.
    pub fn new(db: Db, cfg: RateConfig, speed: f64, world: &str, route: &str, episodes: u64) -> Result<Arc<Hub>, RateError> {
        let curve = db.curve()?.into_iter().map(|(episode, rated, handcrafted)| CurvePoint { episode, rated, handcrafted }).collect();
        let ratings = db.rating_count()?;
        let (tx, _) = broadcast::channel(256);
        let inner = Inner { episode: 0, step: 0, shot: "back".into(), phase: "starting", awaiting: None, done: false, ratings, seen: HashMap::new(), curve, last_frames: vec![], stream_fps: 0.0, stop: false };
        Ok(Arc::new(Hub { inner: Mutex::new(inner), changed: Condvar::new(), db: Mutex::new(db), cfg, speed, world: world.into(), route: route.into(), episodes, tx }))
    }

    /// The state, locked. (A panic elsewhere while holding it is a bug; the state is still
    /// consistent enough to report, so a poisoned lock is taken over.)
    pub fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn db(&self) -> MutexGuard<'_, Db> {
        self.db.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A receiver of the broadcasts.
    pub fn subscribe(&self) -> broadcast::Receiver<Broadcast> {
        self.tx.subscribe()
    }

    /// Notes that `rater` is here.
    pub fn seen(&self, rater: &str) {
        let mut g = self.lock();
        g.seen.insert(rater.to_string(), Instant::now());
        drop(g);
        self.changed.notify_all();
    }

    fn present<'a>(&self, g: &'a Inner) -> Vec<&'a str> {
        let horizon = Duration::from_secs_f64(self.cfg.presence_s);
        let mut v: Vec<&str> = g.seen.iter().filter(|(_, t)| t.elapsed() <= horizon).map(|(n, _)| n.as_str()).collect();
        v.sort_unstable();
        v
    }

    /// The status as JSON.
    pub fn status_json(&self) -> String {
        let g = self.lock();
        self.status_of(&g)
    }

    fn status_of(&self, g: &Inner) -> String {
        let rated_by = g.awaiting.as_ref().map(|a| a.ratings.iter().map(|(r, _)| r.as_str()).collect()).unwrap_or_default();
        let s = Status {
            episode: g.episode,
            step: g.step,
            awaiting: g.awaiting.as_ref(),
            done: g.done,
            ratings: g.ratings,
            phase: g.phase,
            shot: &g.shot,
            rated_by,
            raters_present: self.present(g),
            world: &self.world,
            route: &self.route,
            episodes: self.episodes,
            speed: self.speed,
            stream_fps: g.stream_fps,
            curve: &g.curve,
        };
        serde_json::to_string(&s).expect("status serialises")
    }

    fn publish(&self, g: &Inner) {
        // No receivers is fine: nobody is watching yet.
        let _ = self.tx.send(Broadcast::Status(Arc::new(self.status_of(g))));
    }

    /// Takes a rating: refused unless `step_id` is the open step and `rater` has not rated
    /// it; otherwise committed to the database before this returns `Ok` (the server
    /// acknowledges only then).
    pub fn rate(&self, step_id: i64, rater: &str, stars: u8) -> Result<(), RatingRefused> {
        let reward = stars_to_reward(stars as i64).map_err(|e| RatingRefused::Storage(e.to_string()))?;
        let mut g = self.lock();
        g.seen.insert(rater.to_string(), Instant::now());
        let Some(open) = g.awaiting.as_ref().filter(|a| a.id == step_id) else {
            let why = match &g.awaiting {
                Some(a) => format!("step {step_id} is not open for ratings (step {} is)", a.id),
                None => format!("step {step_id} is not open for ratings (no step is open: {})", g.phase),
            };
            return Err(RatingRefused::NotOpen(why));
        };
        if open.ratings.iter().any(|(r, _)| r == rater) {
            return Err(RatingRefused::AlreadyRated);
        }
        // Under the state lock: the step cannot close between this check and the commit, so
        // every acknowledged rating counts toward its step.
        self.db().insert_rating(step_id, rater, stars, reward).map_err(|e| {
            let msg = e.to_string();
            if msg.contains("UNIQUE") { RatingRefused::AlreadyRated } else { RatingRefused::Storage(msg) }
        })?;
        let open = g.awaiting.as_mut().expect("checked above");
        open.ratings.push((rater.to_string(), stars));
        open.first_rating.get_or_insert_with(Instant::now);
        g.ratings += 1;
        self.publish(&g);
        drop(g);
        self.changed.notify_all();
        Ok(())
    }

    /// Every rating as CSV.
    pub fn ratings_csv(&self) -> Result<String, RateError> {
        self.db().ratings_csv()
    }

    /// Asks the training thread to stop at the next wait (the run ends with an error saying
    /// so; what was stored stays).
    pub fn request_stop(&self) {
        self.lock().stop = true;
        self.changed.notify_all();
    }

    /// Marks the run done.
    pub fn finish(&self) {
        let mut g = self.lock();
        g.done = true;
        g.phase = "done";
        g.awaiting = None;
        self.publish(&g);
        drop(g);
        self.changed.notify_all();
    }
}

/// The reward source of a rating run: plays each step to the raters, then waits for their
/// ratings (or takes the stored ones when a resumed run re-flies a rated step).
pub struct HumanSource {
    hub: Arc<Hub>,
    geometry: Arc<Geometry>,
    sim: cinedrone_sim::Config,
    render: RenderConfig,
    /// The world's scene, built on the first step that is played and kept for the run (the
    /// shadow heights cost tens of milliseconds on the largest worlds).
    scene: std::sync::OnceLock<Scene>,
    jpeg_quality: u8,
}

fn stopped() -> AgentError {
    AgentError::Interrupted { reason: "the rating run was stopped".into() }
}

fn db_err(e: RateError) -> AgentError {
    AgentError::Interrupted { reason: e.to_string() }
}

impl HumanSource {
    /// A source for the run of `ctx`, feeding `hub`.
    pub fn new(hub: Arc<Hub>, ctx: &SourceContext) -> HumanSource {
        HumanSource { hub, geometry: ctx.geometry.clone(), sim: ctx.config.sim.clone(), render: RenderConfig::default(), scene: std::sync::OnceLock::new(), jpeg_quality: ctx.config.rate.jpeg_quality }
    }

    fn frame_jpeg(&self, scene: &Scene, pose: &Pose, header: &serde_json::Value) -> Vec<u8> {
        let mut frame = cinedrone_render::Frame::new(self.sim.camera.width, self.sim.camera.height);
        render_pose(scene, pose, &self.sim.actor, &self.sim.camera, &mut frame);
        let mut jpeg = Vec::with_capacity(64 * 1024);
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, self.jpeg_quality);
        // Encoding RGB bytes of the right size into memory cannot fail.
        enc.write_image(&frame.rgb, frame.width, frame.height, image::ExtendedColorType::Rgb8).expect("JPEG encoding of an RGB frame");
        let head = header.to_string();
        let mut msg = Vec::with_capacity(4 + head.len() + jpeg.len());
        msg.extend_from_slice(&(head.len() as u32).to_le_bytes());
        msg.extend_from_slice(head.as_bytes());
        msg.extend_from_slice(&jpeg);
        msg
    }

    /// Streams the step's frames at `speed` × real time (at most `stream_fps` a second).
    fn play(&self, episode: u64, out: &StepOutcome) -> Result<(), AgentError> {
        let frames = &out.info.frames;
        if frames.is_empty() {
            return Ok(());
        }
        let scene = match self.scene.get() {
            Some(s) => s,
            None => {
                let s = Scene::new(self.geometry.world.map.clone(), &self.render).map_err(|e| AgentError::Interrupted { reason: e.to_string() })?;
                self.scene.get_or_init(|| s)
            }
        };
        let tick = self.sim.time.tick_s;
        let t0 = frames[0].t - tick;
        let sim_len = frames.last().unwrap().t - t0;
        let wall_len = sim_len / self.hub.speed;
        // Frames to show: one per tick at speed 1 and 10 fps; fewer when faster, never none.
        let n_show = ((wall_len * self.hub.cfg.stream_fps).round() as usize).clamp(1, frames.len());
        let start = Instant::now();
        let mut sent = vec![];
        for k in 0..n_show {
            if self.hub.lock().stop {
                return Err(stopped());
            }
            // The k-th shown frame is the simulation frame at the same fraction of the step.
            let idx = ((k + 1) * frames.len()).div_ceil(n_show) - 1;
            let f = &frames[idx.min(frames.len() - 1)];
            let pose = Pose { t: f.t, feet: f.actor, heading: f.heading, drone: f.drone, step: 0 };
            let header = serde_json::json!({"episode": episode, "step": out.info.step, "t": f.t - t0, "shot": out.info.shot.name(), "replay": false, "frame": k, "frames": n_show});
            let msg = Arc::new(self.frame_jpeg(&scene, &pose, &header));
            let due = Duration::from_secs_f64(wall_len * (k + 1) as f64 / n_show as f64);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
            let _ = self.hub.tx.send(Broadcast::Frame(msg.clone()));
            sent.push(msg);
        }
        let secs = start.elapsed().as_secs_f64();
        let mut g = self.hub.lock();
        g.stream_fps = if secs > 0.0 { n_show as f64 / secs } else { 0.0 };
        g.last_frames = sent;
        Ok(())
    }

    /// Waits until the open step closes; returns how it closed.
    fn wait_close(&self) -> Result<(Rated, &'static str, &'static str), AgentError> {
        let cfg = &self.hub.cfg;
        let mut g = self.hub.lock();
        loop {
            if g.stop {
                return Err(stopped());
            }
            let open = g.awaiting.as_ref().expect("a step is open while waiting");
            if !open.ratings.is_empty() {
                let present = self.hub.present(&g);
                let all = present.iter().all(|p| open.ratings.iter().any(|(r, _)| r == p));
                if all {
                    return Ok((Rated::Reward(0.0), "closed", "all_raters"));
                }
                if open.first_rating.is_some_and(|t| t.elapsed().as_secs_f64() >= cfg.window_s) {
                    return Ok((Rated::Reward(0.0), "closed", "window"));
                }
            } else if let Some(limit) = cfg.timeout_s
                && open.opened.elapsed().as_secs_f64() >= limit
            {
                return Ok(match cfg.fallback {
                    RateFallback::Skip => (Rated::Skip, "skipped", "timeout"),
                    RateFallback::Handcrafted => (Rated::Reward(0.0), "fallback", "timeout"),
                });
            }
            // Woken by every rating and presence change; the timeout re-checks the clocks.
            g = self.hub.changed.wait_timeout(g, Duration::from_millis(50)).unwrap_or_else(|p| p.into_inner()).0;
        }
    }
}

impl RewardSource for HumanSource {
    fn name(&self) -> String {
        "human ratings".into()
    }

    fn episode_start(&mut self, episode: u64, seed: u64) -> Result<(), AgentError> {
        self.hub.db().start_episode(episode + 1, seed).map_err(db_err)?;
        let mut g = self.hub.lock();
        g.episode = episode + 1;
        g.step = 0;
        self.hub.publish(&g);
        Ok(())
    }

    fn reward(&mut self, episode: u64, out: &StepOutcome) -> Result<Rated, AgentError> {
        let (ep, st) = (episode + 1, out.info.step);
        let shot = out.info.shot.name();
        let stored = self.hub.db().step(ep, st).map_err(db_err)?;
        if let Some(row) = &stored
            && row.shot != shot
        {
            return Err(AgentError::Interrupted {
                reason: format!("{}: episode {ep} step {st} was flown with shot {} but the resumed run chose {shot}: the run's config or code changed since those ratings", self.hub.db().path().display(), row.shot),
            });
        }
        // A step rated before the run was interrupted: its stored verdict, not a second ask.
        match stored.as_ref().map(|r| (r.status.as_str(), r.reward)) {
            Some(("closed" | "fallback", Some(r))) => return Ok(Rated::Reward(r)),
            Some(("skipped", _)) => return Ok(Rated::Skip),
            _ => {}
        }
        {
            let mut g = self.hub.lock();
            g.step = st;
            g.shot = shot.to_string();
            g.phase = "playing";
            self.hub.publish(&g);
        }
        let frames_per_step = self.sim.time.frames_per_step() as u64;
        let first = (st as u64 - 1) * frames_per_step;
        let (id, ratings) = match &stored {
            Some(row) => (row.id, self.hub.db().ratings_of(row.id).map_err(db_err)?),
            None => {
                let new = NewStep { episode: ep, step: st, shot, prev_shot: out.info.prev_shot.name(), count: out.info.count, reward: out.info.reward, frames: (first, first + out.info.frames.len() as u64) };
                (self.hub.db().insert_step(&new).map_err(db_err)?, vec![])
            }
        };
        // A step interrupted while open already had its ratings: it reopens with them, so
        // nothing acknowledged is lost; one never opened is played first.
        if ratings.is_empty() {
            self.play(ep, out)?;
        }
        self.hub.db().open_step(id).map_err(db_err)?;
        {
            let mut g = self.hub.lock();
            let first_rating = (!ratings.is_empty()).then(Instant::now);
            g.awaiting = Some(OpenStep { id, episode: ep, step: st, opened: Instant::now(), first_rating, ratings });
            g.phase = "awaiting";
            self.hub.publish(&g);
        }
        let (verdict, status, reason) = self.wait_close()?;
        // Close under the state lock so that no rating slips in between the mean and the close.
        let mut g = self.hub.lock();
        let stars: Vec<u8> = g.awaiting.as_ref().map(|a| a.ratings.iter().map(|(_, s)| *s).collect()).unwrap_or_default();
        let verdict = match (verdict, status) {
            (Rated::Skip, _) => Rated::Skip,
            (_, "fallback") => Rated::Reward(out.reward),
            _ => Rated::Reward(mean_rating_reward(&stars).ok().flatten().expect("closed steps have 0-5 star ratings")),
        };
        let reward = match verdict {
            Rated::Reward(r) => Some(r),
            Rated::Skip => None,
        };
        self.hub.db().close_step(id, status, reward, reason).map_err(db_err)?;
        g.awaiting = None;
        g.phase = "closed";
        self.hub.publish(&g);
        Ok(verdict)
    }

    fn episode_end(&mut self, log: &EpisodeLog) -> Result<(), AgentError> {
        let ep = log.episode + 1;
        self.hub.db().end_episode(ep, log).map_err(db_err)?;
        let mut g = self.hub.lock();
        let point = CurvePoint { episode: ep, rated: (log.rated_steps > 0).then(|| log.mean_reward_per_step()), handcrafted: log.mean_handcrafted_per_step() };
        g.curve.retain(|p| p.episode != ep);
        g.curve.push(point);
        self.hub.publish(&g);
        Ok(())
    }
}

/// How to serve a rating run.
#[derive(Clone, Debug)]
pub struct RateOptions {
    /// Address to listen on (port 0 picks a free one).
    pub bind: SocketAddr,
    /// The access token.
    pub token: String,
    /// Simulated seconds per wall second (default 1.0, as the paper).
    pub speed: f64,
}

/// A running web server for a hub.
pub struct Served {
    /// The address it listens on.
    pub addr: SocketAddr,
    /// The page's URL, token included.
    pub url: String,
    runtime: tokio::runtime::Runtime,
}

impl Served {
    /// Stops the server.
    pub fn shutdown(self) {
        self.runtime.shutdown_timeout(Duration::from_secs(2));
    }
}

/// Starts the web server for `hub` on `opts.bind`, on a runtime of its own.
pub fn serve(hub: Arc<Hub>, opts: &RateOptions) -> Result<Served, RateError> {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().thread_name("rate-http").build().map_err(|e| RateError::Bind { addr: opts.bind, reason: e.to_string() })?;
    let listener = runtime.block_on(tokio::net::TcpListener::bind(opts.bind)).map_err(|e| RateError::Bind { addr: opts.bind, reason: e.to_string() })?;
    let addr = listener.local_addr().map_err(|e| RateError::Bind { addr: opts.bind, reason: e.to_string() })?;
    let app = server::router(hub, &opts.token);
    runtime.spawn(async move {
        // The server runs until the runtime is shut down; an accept error ends it.
        let _ = axum::serve(listener, app).await;
    });
    let url = format!("http://{addr}/?token={}", opts.token);
    Ok(Served { addr, url, runtime })
}

/// Runs a rating run: opens `DIR/ratings.sqlite`, starts the server, calls `on_ready` with
/// it, then trains with [`HumanSource`] until the episodes are done.
pub fn run(mut job: TrainJob, opts: &RateOptions, on_ready: &mut dyn FnMut(&Served, &Arc<Hub>), on_episode: &mut dyn FnMut(&EpisodeLog, &cinedrone_agent::Dqn)) -> Result<TrainReport, RateError> {
    if !(opts.speed.is_finite() && opts.speed > 0.0 && opts.speed <= 10_000.0) {
        return Err(RateError::Flag { flag: "--speed", reason: format!("must be in (0, 10000] times real time, got {}", opts.speed) });
    }
    crate::auth::validate_token(&opts.token).map_err(|reason| RateError::Flag { flag: "--token", reason })?;
    if let Some(cfg) = job.config.as_mut() {
        cfg.agent.reward_source = RewardSourceKind::Human;
    }
    let out = job.out.clone();
    if out.exists() && !out.is_dir() {
        return Err(RateError::Flag { flag: "--out", reason: format!("{} exists and is not a directory", out.display()) });
    }
    let db_path = out.join("ratings.sqlite");
    let ckpt = out.join(cinedrone_agent::config::files::CHECKPOINT);
    if !job.resume && db_path.exists() {
        return Err(RateError::db(&db_path, "holds the ratings of an earlier run; pass --resume to continue it, or choose another --out"));
    }
    if job.resume && ckpt.exists() {
        // The checkpoint's config is the run's; a human run says so in its [agent] table.
        let (_, cfg, _) = cinedrone_agent::checkpoint::load(&ckpt)?;
        if cfg.agent.reward_source != RewardSourceKind::Human {
            return Err(RateError::Flag { flag: "--resume", reason: format!("{} is a training run with reward source \"{}\", not a rating run", out.display(), cfg.agent.reward_source.name()) });
        }
    } else if job.config.is_none() {
        let mut cfg = cinedrone_agent::TrainConfig::default();
        cfg.agent.reward_source = RewardSourceKind::Human;
        job.config = Some(cfg);
    }
    // The world and route are checked (by a throwaway environment) before anything is made.
    let probe_cfg = job.config.clone().unwrap_or_default();
    probe_cfg.validate().map_err(AgentError::from)?;
    cinedrone_sim::Env::new(Arc::new(Geometry::new(job.world.clone(), &probe_cfg.sim)), Arc::new(probe_cfg.sim.clone()), &job.route).map_err(AgentError::from)?;
    std::fs::create_dir_all(&out).map_err(|e| RateError::Flag { flag: "--out", reason: format!("{}: {e}", out.display()) })?;
    let db = Db::open(&db_path)?;
    if let Some((w, r, s)) = db.has_run()?
        && (w != job.world.name || r != job.route || s != job.seed)
    {
        return Err(RateError::db(&db_path, format!("holds ratings of world {w} route {r} seed {s}, this run is world {} route {} seed {}", job.world.name, job.route, job.seed)));
    }
    let world_name = job.world.name.clone();
    let route = job.route.clone();
    let episodes = job.episodes;
    let mut made: Option<(Arc<Hub>, Served)> = None;
    let mut served_err = None;
    let mut db_slot = Some(db);
    let mut factory = |ctx: &SourceContext| -> Result<Box<dyn RewardSource>, AgentError> {
        let db = db_slot.take().expect("the source is made once");
        let hub_err = |e: RateError| AgentError::Interrupted { reason: e.to_string() };
        db.set_run(&world_name, &route, ctx.seed, &ctx.config.to_toml()).map_err(hub_err)?;
        let hub = Hub::new(db, ctx.config.rate.clone(), opts.speed, &world_name, &route, episodes).map_err(hub_err)?;
        let served = match serve(hub.clone(), opts) {
            Ok(s) => s,
            Err(e) => {
                let msg = e.to_string();
                served_err = Some(e);
                return Err(AgentError::Interrupted { reason: msg });
            }
        };
        on_ready(&served, &hub);
        let source = HumanSource::new(hub.clone(), ctx);
        made = Some((hub, served));
        Ok(Box::new(source))
    };
    let result = cinedrone_agent::train_with(job, &mut factory, on_episode);
    if let Some(e) = served_err {
        return Err(e);
    }
    if let Some((hub, served)) = made {
        hub.finish();
        // Let the clients see the end before the server goes.
        std::thread::sleep(Duration::from_millis(300));
        served.shutdown();
    }
    Ok(result?)
}
