//! The reward source of a rating run ([`HumanSource`]): it plays each decision step to the
//! raters at `--speed` × real time, opens it for ratings, waits until it closes and hands the
//! mean of its ratings to the learner; a resumed run takes the stored verdicts instead.

use std::sync::{Arc, OnceLock};
use std::time::Duration;

use super::config::RateFallback;
use cinedrone_agent::{AgentError, EpisodeLog, Rated, RewardSource, SourceContext};
use cinedrone_render::{Pose, RenderConfig, Scene, render_pose};
use cinedrone_reward::mean_rating_reward;
use cinedrone_sim::{Geometry, StepOutcome};
use image::ImageEncoder as _;

use super::RateError;
use super::db::NewStep;
use super::frame::{self, FrameHeader};
use super::hub::{Broadcast, CloseReason, Closed, CurvePoint, Hub, OpenStep, Phase};

/// The reward source of a rating run: plays each step to the raters, then waits for their
/// ratings (or takes the stored ones when a resumed run re-flies a rated step).
pub struct HumanSource {
    hub: Arc<Hub>,
    geometry: Arc<Geometry>,
    sim: cinedrone_sim::Config,
    render: RenderConfig,
    /// The world's scene, built on the first step that is played and kept for the run (the
    /// shadow heights cost tens of milliseconds on the largest worlds).
    scene: OnceLock<Scene>,
    jpeg_quality: u8,
}

fn stopped() -> AgentError {
    AgentError::Interrupted { reason: "the rating run was stopped".into() }
}

fn db_err(e: RateError) -> AgentError {
    AgentError::Interrupted { reason: crate::errors::chain(&e) }
}

impl HumanSource {
    /// A source for the run of `ctx`, feeding `hub`.
    pub fn new(hub: Arc<Hub>, ctx: &SourceContext) -> HumanSource {
        let jpeg_quality = hub.cfg.jpeg_quality;
        HumanSource { hub, geometry: ctx.geometry.clone(), sim: ctx.config.sim.clone(), render: RenderConfig::default(), scene: OnceLock::new(), jpeg_quality }
    }

    fn frame_message(&self, scene: &Scene, pose: &Pose, header: &FrameHeader) -> Vec<u8> {
        let mut frame = cinedrone_render::Frame::new(self.sim.camera.width, self.sim.camera.height);
        render_pose(scene, pose, &self.sim.actor, &self.sim.camera, &mut frame);
        let mut jpeg = Vec::with_capacity(64 * 1024);
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, self.jpeg_quality);
        // Encoding RGB bytes of the right size into memory cannot fail.
        enc.write_image(&frame.rgb, frame.width, frame.height, image::ExtendedColorType::Rgb8).expect("JPEG encoding of an RGB frame");
        frame::encode(header, &jpeg)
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
        let clock = &self.hub.clock;
        let start = clock.now();
        let mut sent = vec![];
        for k in 0..n_show {
            if self.hub.lock().stop {
                return Err(stopped());
            }
            // The k-th shown frame is the simulation frame at the same fraction of the step.
            let idx = ((k + 1) * frames.len()).div_ceil(n_show) - 1;
            let f = &frames[idx.min(frames.len() - 1)];
            let pose = Pose { t: f.t, feet: f.actor, heading: f.heading, drone: f.drone, step: 0 };
            let header = FrameHeader { episode, step: out.info.step, t: f.t - t0, shot: out.info.shot.name().into(), replay: false, frame: k, frames: n_show };
            let msg = Arc::new(self.frame_message(scene, &pose, &header));
            let due = Duration::from_secs_f64(wall_len * (k + 1) as f64 / n_show as f64);
            if let Some(wait) = due.checked_sub(clock.since(start)) {
                clock.sleep(wait);
            }
            let _ = self.hub.tx.send(Broadcast::Frame(msg.clone()));
            sent.push(msg);
        }
        let secs = clock.since(start).as_secs_f64();
        let mut g = self.hub.lock();
        g.stream_fps = if secs > 0.0 { n_show as f64 / secs } else { 0.0 };
        g.last_frames = sent;
        Ok(())
    }

    /// Waits until the open step closes; returns how it closed.
    fn wait_close(&self) -> Result<(Rated, Closed, CloseReason), AgentError> {
        let cfg = &self.hub.cfg;
        let mut g = self.hub.lock();
        loop {
            if g.stop {
                return Err(stopped());
            }
            let open = g.awaiting.as_ref().expect("a step is open while waiting");
            if !open.ratings.is_empty() {
                let present = self.hub.present(&g);
                // "Every present rater has rated" needs someone present: after a resume
                // nobody has been seen yet, and an empty list must not close a step that
                // was waiting for others (issue 22, item 4). The window still closes it.
                let all = !present.is_empty() && present.iter().all(|p| open.ratings.iter().any(|(r, _)| r == p));
                if all {
                    return Ok((Rated::Reward(0.0), Closed::Rated, CloseReason::AllRaters));
                }
                if open.first_rating.is_some_and(|t| self.hub.clock.since(t).as_secs_f64() >= cfg.window_s) {
                    return Ok((Rated::Reward(0.0), Closed::Rated, CloseReason::Window));
                }
            } else if let Some(limit) = cfg.timeout_s
                && self.hub.clock.since(open.opened).as_secs_f64() >= limit
            {
                return Ok(match cfg.fallback {
                    RateFallback::Skip => (Rated::Skip, Closed::Skipped, CloseReason::Timeout),
                    RateFallback::Handcrafted => (Rated::Reward(0.0), Closed::Fallback, CloseReason::Timeout),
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
        match stored.as_ref().map(|r| (Closed::parse(&r.status), r.reward)) {
            Some((Some(Closed::Rated | Closed::Fallback), Some(r))) => return Ok(Rated::Reward(r)),
            Some((Some(Closed::Skipped), _)) => return Ok(Rated::Skip),
            _ => {}
        }
        {
            let mut g = self.hub.lock();
            g.step = st;
            g.shot = shot.to_string();
            g.phase = Phase::Playing;
            self.hub.publish(&g);
        }
        let frames_per_step = self.sim.time.frames_per_step() as u64;
        let first = (st as u64 - 1) * frames_per_step;
        let (id, ratings) = match &stored {
            Some(row) => (row.id, self.hub.db().ratings_of(row.id).map_err(db_err)?),
            None => {
                let metrics: Vec<_> = out.info.frames.iter().map(|f| f.metrics).collect();
                let new = new_step(ep, out, first, &metrics);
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
            let now = self.hub.clock.now();
            let first_rating = (!ratings.is_empty()).then_some(now);
            g.awaiting = Some(OpenStep { id, episode: ep, step: st, opened: now, first_rating, ratings });
            g.phase = Phase::Awaiting;
            self.hub.publish(&g);
        }
        let (verdict, status, reason) = self.wait_close()?;
        // Close under the state lock so that no rating slips in between the mean and the close.
        let mut g = self.hub.lock();
        let stars: Vec<u8> = g.awaiting.as_ref().map(|a| a.ratings.iter().map(|(_, s)| *s).collect()).unwrap_or_default();
        let verdict = match (verdict, status) {
            (Rated::Skip, _) => Rated::Skip,
            (_, Closed::Fallback) => Rated::Reward(out.reward),
            _ => Rated::Reward(mean_rating_reward(&stars).ok().flatten().expect("closed steps have 0-5 star ratings")),
        };
        let reward = match verdict {
            Rated::Reward(r) => Some(r),
            Rated::Skip => None,
        };
        self.hub.db().close_step(id, status.as_str(), reward, reason.as_str()).map_err(db_err)?;

        g.awaiting = None;
        g.phase = Phase::Closed;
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

/// `rate --assist`: people are asked only the steps the loop picks; the page says why.
impl cinedrone_agent::assist::Labeller for HumanSource {
    fn name(&self) -> String {
        RewardSource::name(self)
    }

    fn episode_start(&mut self, episode: u64, seed: u64) -> Result<(), AgentError> {
        RewardSource::episode_start(self, episode, seed)
    }

    fn label(&mut self, episode: u64, out: &StepOutcome, ask: &cinedrone_agent::assist::Ask) -> Result<Option<f64>, AgentError> {
        let why = why_name(ask.why);
        {
            let mut g = self.hub.lock();
            if let Some(a) = g.assist.as_mut() {
                a.asked = ask.asked;
                a.why = Some(why.to_string());
                a.predicted = ask.predicted;
                a.spread = ask.spread;
            }
            self.hub.publish(&g);
        }
        let verdict = RewardSource::reward(self, episode, out)?;
        // The model's view beside the people's ratings (again on a resume: the same values).
        // (The row first: the database's lock must be released before it is taken again.)
        let row = self.hub.db().step(episode + 1, out.info.step).map_err(db_err)?;
        if let Some(row) = row {
            self.hub.db().set_step_assist(row.id, why, ask.predicted, ask.spread).map_err(db_err)?;
        }
        Ok(match verdict {
            Rated::Reward(r) => Some(r),
            Rated::Skip => None,
        })
    }

    fn not_asked(&mut self, episode: u64, out: &StepOutcome, ask: &cinedrone_agent::assist::Ask, reward: f64) -> Result<(), AgentError> {
        let (ep, st) = (episode + 1, out.info.step);
        let frames_per_step = self.sim.time.frames_per_step() as u64;
        let first = (st as u64 - 1) * frames_per_step;
        let metrics: Vec<_> = out.info.frames.iter().map(|f| f.metrics).collect();
        let new = new_step(ep, out, first, &metrics);
        let by = if ask.why == cinedrone_agent::assist::Why::Crash { "rule" } else { "model" };
        self.hub.db().insert_unasked_step(&new, reward, by, ask.predicted, ask.spread).map_err(db_err)?;
        let mut g = self.hub.lock();
        g.step = st;
        g.shot = out.info.shot.name().to_string();
        if let Some(a) = g.assist.as_mut() {
            a.model_steps += 1;
        }
        self.hub.publish(&g);
        Ok(())
    }

    fn episode_end(&mut self, log: &EpisodeLog) -> Result<(), AgentError> {
        RewardSource::episode_end(self, log)
    }
}

/// The database row of step `out` of episode `ep` (from 1), its frames from `first`.
fn new_step<'a>(ep: u64, out: &'a StepOutcome, first: u64, metrics: &'a [cinedrone_reward::FrameMetrics]) -> NewStep<'a> {
    NewStep {
        episode: ep,
        step: out.info.step,
        shot: out.info.shot.name(),
        prev_shot: out.info.prev_shot.name(),
        count: out.info.count,
        reward: out.info.reward,
        frames: (first, first + out.info.frames.len() as u64),
        switch_180: out.info.switch_180,
        metrics,
    }
}

/// The name of why a step was asked, as the database and the page say it.
fn why_name(w: cinedrone_agent::assist::Why) -> &'static str {
    use cinedrone_agent::assist::Why;
    match w {
        Why::Warmup => "warmup",
        Why::Doubt => "doubt",
        Why::Random => "random",
        Why::Crash => "rule",
        Why::Model => "model",
    }
}
