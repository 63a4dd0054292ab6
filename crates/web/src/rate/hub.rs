//! The hub of a rating run, where the training thread and the web server meet: the state
//! behind one lock (the open step, who is present, the curve), the database, and the
//! broadcast every WebSocket client listens to.

use std::collections::HashMap;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use super::config::RateConfig;
use serde::Serialize;
use tokio::sync::broadcast;

use super::db::Db;
use super::fields::{RaterName, Stars};
use super::{Clock, RateError};

/// A rating step the server can take ratings for.
#[derive(Clone, Debug, Serialize)]
pub struct OpenStep {
    /// Step id (`steps.id`, the API's `step_id`).
    pub id: i64,
    /// Episode, from 1.
    pub episode: u64,
    /// Step, from 1.
    pub step: u32,
    /// When it opened (on the hub's clock).
    #[serde(skip)]
    pub(super) opened: Duration,
    /// When its first rating came (on the hub's clock).
    #[serde(skip)]
    pub(super) first_rating: Option<Duration>,
    /// Its ratings so far: rater and stars.
    #[serde(skip)]
    pub(super) ratings: Vec<(String, u8)>,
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
    pub phase: Phase,
    /// The step open for ratings.
    pub awaiting: Option<OpenStep>,
    /// Whether the run has ended.
    pub done: bool,
    /// Ratings stored in all.
    pub ratings: u64,
    /// When each rater was last seen, on the hub's clock (at most [`MAX_PRESENT`] names, the
    /// oldest dropped).
    pub seen: HashMap<String, Duration>,
    /// Raters who have rated in this run (the database's, on a resume) or said hello over
    /// the WebSocket: the only names `/api/status?rater=` keeps present.
    pub known: std::collections::HashSet<String>,
    /// The rated reward curve so far.
    pub curve: Vec<CurvePoint>,
    /// JPEG frames of the last played step, for replays.
    pub last_frames: Vec<Arc<Vec<u8>>>,
    /// Frames per second the last step was streamed at (wall clock).
    pub stream_fps: f64,
    /// With `--assist`: what the loop asked and why, for the page.
    pub assist: Option<AssistView>,
    /// A stop was asked for.
    pub(super) stop: bool,
}

/// What the page shows of the assisted loop (`rate --assist`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AssistView {
    /// Steps asked so far (this one included).
    pub asked: usize,
    /// Most steps it will ask.
    pub budget: usize,
    /// Steps the model rewarded without asking.
    pub model_steps: usize,
    /// Why the current (or last) step was asked: `warmup`, `doubt` or `random`.
    pub why: Option<String>,
    /// The model's prediction for it (reward units), if it had a model.
    pub predicted: Option<f64>,
    /// The model's doubt.
    pub spread: Option<f64>,
    /// Ratings the model needs before its first fit.
    pub warmup: usize,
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
    /// Signalled on every rating, presence change and stop request.
    pub(super) changed: Condvar,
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
    pub(super) tx: broadcast::Sender<Broadcast>,
    /// The run's clock.
    pub clock: Clock,
}

/// The status the API and the WebSocket report.
#[derive(Serialize)]
struct Status<'a> {
    episode: u64,
    step: u32,
    awaiting: Option<&'a OpenStep>,
    done: bool,
    ratings: u64,
    phase: Phase,
    shot: &'a str,
    rated_by: Vec<&'a str>,
    /// The first [`STATUS_PRESENT`] present raters, so the message stays small.
    raters_present: Vec<&'a str>,
    /// How many are present.
    raters_present_count: usize,
    world: &'a str,
    route: &'a str,
    episodes: u64,
    speed: f64,
    stream_fps: f64,
    curve: &'a [CurvePoint],
    #[serde(skip_serializing_if = "Option::is_none")]
    assist: Option<&'a AssistView>,
}

/// Where the run is, as the page shows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Before the first step.
    Starting,
    /// A step's frames are streaming.
    Playing,
    /// A step waits for ratings.
    Awaiting,
    /// The last step closed; the next is being simulated.
    Closed,
    /// The run has ended.
    Done,
}

impl Phase {
    /// The name the status message and the page use.
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Starting => "starting",
            Phase::Playing => "playing",
            Phase::Awaiting => "awaiting",
            Phase::Closed => "closed",
            Phase::Done => "done",
        }
    }
}

/// How a step ended (the `steps.status` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Closed {
    /// By its ratings.
    Rated,
    /// Nobody rated it in `timeout_s`; no transition stored.
    Skipped,
    /// Nobody rated it in `timeout_s`; its hand-crafted reward stood in.
    Fallback,
}

impl Closed {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            Closed::Rated => "closed",
            Closed::Skipped => "skipped",
            Closed::Fallback => "fallback",
        }
    }
    /// The verdict of a stored name; `None` for a step still open or never closed.
    pub fn parse(s: &str) -> Option<Closed> {
        [Closed::Rated, Closed::Skipped, Closed::Fallback].into_iter().find(|c| c.as_str() == s)
    }
}

/// Why a step closed (the `steps.close_reason` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloseReason {
    /// Every present rater had rated it.
    AllRaters,
    /// `window_s` after its first rating.
    Window,
    /// `timeout_s` without a rating.
    Timeout,
}

impl CloseReason {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            CloseReason::AllRaters => "all_raters",
            CloseReason::Window => "window",
            CloseReason::Timeout => "timeout",
        }
    }
}

/// Raters kept present at most.
pub const MAX_PRESENT: usize = 256;
/// Names remembered as known at most (raters of the run and hellos).
pub const MAX_KNOWN: usize = 4096;
/// Present raters listed in a status message at most.
pub const STATUS_PRESENT: usize = 64;

/// Why a rating was refused.
#[derive(Debug, thiserror::Error)]
pub enum RatingRefused {
    /// The step is not open (unknown, still playing, or closed).
    #[error("{0}")]
    NotOpen(String),
    /// This rater already rated the step.
    #[error("already rated")]
    AlreadyRated,
    /// The database failed.
    #[error("not stored")]
    Storage(#[source] RateError),
}

impl Hub {
    /// A hub for a run, with its database.
    pub fn new(db: Db, cfg: RateConfig, speed: f64, world: &str, route: &str, episodes: u64, clock: Clock) -> Result<Arc<Hub>, RateError> {
        let curve = db.curve()?.into_iter().map(|(episode, rated, handcrafted)| CurvePoint { episode, rated, handcrafted }).collect();
        let ratings = db.rating_count()?;
        let (tx, _) = broadcast::channel(256);
        let known = db.raters()?.into_iter().collect();
        let inner = Inner { episode: 0, step: 0, shot: "back".into(), phase: Phase::Starting, awaiting: None, done: false, ratings, seen: HashMap::new(), known, curve, last_frames: vec![], stream_fps: 0.0, assist: None, stop: false };
        Ok(Arc::new(Hub { inner: Mutex::new(inner), changed: Condvar::new(), db: Mutex::new(db), cfg, speed, world: world.into(), route: route.into(), episodes, tx, clock }))
    }

    /// The state, locked. (A panic elsewhere while holding it is a bug; the state is still
    /// consistent enough to report, so a poisoned lock is taken over.)
    pub fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(super) fn db(&self) -> MutexGuard<'_, Db> {
        self.db.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A receiver of the broadcasts.
    pub fn subscribe(&self) -> broadcast::Receiver<Broadcast> {
        self.tx.subscribe()
    }

    /// Notes that `rater` is still here (`/api/status?rater=`): only a rater who has rated or
    /// said hello counts, so that a flood of made-up names (5,000 of them made every
    /// rater's page list 302 strangers and every step wait for its window) changes nothing.
    pub fn seen(&self, rater: &str) {
        let mut g = self.lock();
        if g.known.contains(rater) {
            self.mark_present(&mut g, rater);
            drop(g);
            self.changed.notify_all();
        }
    }

    /// A rater said hello over the WebSocket: known, and present from now on.
    pub fn hello(&self, rater: &str) {
        let mut g = self.lock();
        self.mark_present(&mut g, rater);
        drop(g);
        self.changed.notify_all();
    }

    /// Marks `rater` known and present; forgets names not seen for `presence_s`, and the
    /// oldest when more than [`MAX_PRESENT`] remain.
    fn mark_present(&self, g: &mut Inner, rater: &str) {
        let (horizon, now) = (Duration::from_secs_f64(self.cfg.presence_s), self.clock.now());
        g.seen.retain(|_, t| now.saturating_sub(*t) <= horizon);
        if g.seen.len() >= MAX_PRESENT
            && !g.seen.contains_key(rater)
            && let Some(oldest) = g.seen.iter().min_by_key(|(_, t)| **t).map(|(n, _)| n.clone())
        {
            g.seen.remove(&oldest);
        }
        if g.known.len() < MAX_KNOWN || g.known.contains(rater) {
            g.known.insert(rater.to_string());
        }
        g.seen.insert(rater.to_string(), now);
    }

    /// The present raters, sorted (all of them: the step-closing rule needs every name).
    pub(super) fn present<'a>(&self, g: &'a Inner) -> Vec<&'a str> {
        let (horizon, now) = (Duration::from_secs_f64(self.cfg.presence_s), self.clock.now());
        let mut v: Vec<&str> = g.seen.iter().filter(|(_, t)| now.saturating_sub(**t) <= horizon).map(|(n, _)| n.as_str()).collect();
        v.sort_unstable();
        v
    }

    /// The status as JSON.
    pub fn status_json(&self) -> String {
        let g = self.lock();
        self.status_of(&g)
    }

    fn status_of(&self, g: &Inner) -> String {
        let present = self.present(g);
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
            raters_present: present[..present.len().min(STATUS_PRESENT)].to_vec(),
            raters_present_count: present.len(),
            world: &self.world,
            route: &self.route,
            episodes: self.episodes,
            speed: self.speed,
            stream_fps: g.stream_fps,
            curve: &g.curve,
            assist: g.assist.as_ref(),
        };
        serde_json::to_string(&s).expect("status serialises")
    }

    pub(super) fn publish(&self, g: &Inner) {
        // No receivers is fine: nobody is watching yet.
        let _ = self.tx.send(Broadcast::Status(Arc::new(self.status_of(g))));
    }

    /// Takes a rating: refused unless `step_id` is the open step and `rater` has not rated
    /// it; otherwise committed to the database before this returns `Ok` (the server
    /// acknowledges only then).
    pub fn rate(&self, step_id: i64, rater: &RaterName, stars: Stars) -> Result<(), RatingRefused> {
        let (rater, reward, stars) = (rater.as_str(), stars.reward(), stars.get());
        let mut g = self.lock();
        self.mark_present(&mut g, rater);
        let Some(open) = g.awaiting.as_ref().filter(|a| a.id == step_id) else {
            let why = match &g.awaiting {
                Some(a) => format!("step {step_id} is not open for ratings (step {} is)", a.id),
                None => format!("step {step_id} is not open for ratings (no step is open: {})", g.phase.as_str()),
            };
            return Err(RatingRefused::NotOpen(why));
        };
        if open.ratings.iter().any(|(r, _)| r == rater) {
            return Err(RatingRefused::AlreadyRated);
        }
        // Under the state lock: the step cannot close between this check and the commit, so
        // every acknowledged rating counts toward its step.
        match self.db().insert_rating(step_id, rater, stars, reward) {
            Ok(Some(_)) => {}
            Ok(None) => return Err(RatingRefused::AlreadyRated),
            Err(e) => return Err(RatingRefused::Storage(e)),
        }
        let open = g.awaiting.as_mut().expect("checked above");
        open.ratings.push((rater.to_string(), stars));
        open.first_rating.get_or_insert(self.clock.now());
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

    /// Moves a manual clock on by `d` and lets the waiting step look at it (tests; the real
    /// clock cannot be moved).
    pub fn advance(&self, d: Duration) {
        self.clock.advance(d);
        self.changed.notify_all();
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
        g.phase = Phase::Done;
        g.awaiting = None;
        self.publish(&g);
        drop(g);
        self.changed.notify_all();
    }
}
