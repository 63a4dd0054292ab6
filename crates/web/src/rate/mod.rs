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

pub mod clock;
pub mod config;
pub mod db;
pub mod fields;
pub mod frame;
pub mod hub;
pub mod server;
mod source;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use cinedrone_agent::config::RewardSourceKind;
use cinedrone_agent::{AgentError, EpisodeLog, RewardSource, SourceContext, TrainJob, TrainReport};
use cinedrone_sim::Geometry;

pub use clock::Clock;
pub use config::{RateConfig, RateFallback};
use db::Db;
pub use fields::{RaterName, Stars};
pub use hub::{AssistView, Broadcast, CurvePoint, Hub, Inner, OpenStep, RatingRefused};
pub use source::HumanSource;

/// What can go wrong in a rating run.
#[derive(Debug, thiserror::Error)]
pub enum RateError {
    /// The database failed (SQLite's error is the source).
    #[error("{}", path.display())]
    Sqlite {
        /// The database file.
        path: PathBuf,
        /// What SQLite said.
        #[source]
        source: rusqlite::Error,
    },
    /// The database file could not be made.
    #[error("{}", path.display())]
    File {
        /// The database file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The database holds another run than this one.
    #[error("{}: {reason}", path.display())]
    OtherRun {
        /// The database file.
        path: PathBuf,
        /// What it holds.
        reason: String,
    },
    /// A database whose contents are not what a rating run writes.
    #[error("{}: {reason}", path.display())]
    Inconsistent {
        /// The database file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The server's address.
    #[error("--bind {addr}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why it could not be used.
        #[source]
        source: std::io::Error,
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

/// How to serve a rating run.
#[derive(Clone, Debug)]
pub struct RateOptions {
    /// Address to listen on (port 0 picks a free one).
    pub bind: SocketAddr,
    /// The access token.
    pub token: String,
    /// Simulated seconds per wall second (default 1.0, as the paper).
    pub speed: f64,
    /// The run's clock: [`Clock::real`], or a test's manual one.
    pub clock: Clock,
}

/// A running web server for a hub.
pub struct Served {
    /// The address it listens on.
    pub addr: SocketAddr,
    /// The page's URL, token included: the one to send (see [`crate::auth::reachable_urls`]).
    pub url: String,
    /// Every URL the page can be reached by (`url` first; more when listening on 0.0.0.0).
    pub urls: Vec<String>,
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
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().thread_name("rate-http").build().map_err(|source| RateError::Bind { addr: opts.bind, source })?;
    let listener = runtime.block_on(tokio::net::TcpListener::bind(opts.bind)).map_err(|source| RateError::Bind { addr: opts.bind, source })?;
    let addr = listener.local_addr().map_err(|source| RateError::Bind { addr: opts.bind, source })?;
    let app = server::router(hub, &opts.token);
    runtime.spawn(async move {
        // The server runs until the runtime is shut down; an accept error ends it.
        let _ = crate::serve::serve(listener, app).await;
    });
    let urls = crate::auth::reachable_urls(addr, &format!("/?token={}", opts.token));
    Ok(Served { addr, url: urls[0].clone(), urls, runtime })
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
        return Err(RateError::OtherRun { path: db_path, reason: "holds the ratings of an earlier run; pass --resume to continue it, or choose another --out".into() });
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
    if probe_cfg.mix.is_on() {
        // The page shows the world the raters rate; a mix would fly others behind it.
        return Err(RateError::Flag { flag: "--config", reason: "mix: a rating run films one world and route; leave [mix] out".into() });
    }
    // The [rate] table, resolved into the run's config (so its config.toml says every
    // setting); a resumed run keeps its checkpoint's.
    let rate_cfg = RateConfig::from_train(&probe_cfg).map_err(AgentError::from)?;
    if let Some(c) = job.config.as_mut() {
        c.rate = rate_cfg.to_table();
    }
    cinedrone_sim::Env::new(Arc::new(Geometry::new(job.world.clone(), &probe_cfg.sim)), Arc::new(probe_cfg.sim.clone()), &job.route).map_err(AgentError::from)?;
    std::fs::create_dir_all(&out).map_err(|e| RateError::Flag { flag: "--out", reason: format!("{}: {e}", out.display()) })?;
    let db = Db::open(&db_path)?;
    if let Some((w, r, s)) = db.has_run()?
        && (w != job.world.name || r != job.route || s != job.seed)
    {
        return Err(RateError::OtherRun { path: db_path, reason: format!("holds ratings of world {w} route {r} seed {s}, this run is world {} route {} seed {}", job.world.name, job.route, job.seed) });
    }
    let world_name = job.world.name.clone();
    let route = job.route.clone();
    let episodes = job.episodes;
    let mut made: Option<(Arc<Hub>, Served)> = None;
    let mut served_err = None;
    let mut db_slot = Some(db);
    let mut factory = |ctx: &SourceContext| -> Result<Box<dyn RewardSource>, AgentError> {
        let db = db_slot.take().expect("the source is made once");
        let hub_err = |e: RateError| AgentError::Interrupted { reason: crate::errors::chain(&e) };
        db.set_run(&world_name, &route, ctx.seed, &ctx.config.to_toml()).map_err(hub_err)?;
        let rate = RateConfig::from_train(ctx.config).map_err(AgentError::from)?;
        let hub = Hub::new(db, rate, opts.speed, &world_name, &route, episodes, opts.clock.clone()).map_err(hub_err)?;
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
        let cfg = ctx.config;
        let boxed: Box<dyn RewardSource> = if cfg.assist.is_on() {
            // `--assist`: people rate only what the reward model is unsure of.
            hub.lock().assist = Some(AssistView { budget: cfg.assist.budget, warmup: cfg.assist.warmup, ..Default::default() });
            let assisted = cinedrone_agent::assist::Assisted::new(&cfg.assist, &cfg.sim.reward, Box::new(source), ctx.episodes, cfg.sim.time.steps_per_episode).recording_into(ctx.out, cfg.agent.checkpoint_every_episodes).resume(ctx.episodes_done)?;
            // A resumed run's page goes on counting where the run was.
            if let Some(a) = hub.lock().assist.as_mut() {
                a.asked = assisted.asked();
                a.model_steps = assisted.decisions.iter().filter(|d| d.why == cinedrone_agent::assist::Why::Model).count();
            }
            Box::new(assisted)
        } else {
            Box::new(source)
        };
        made = Some((hub, served));
        Ok(boxed)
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
