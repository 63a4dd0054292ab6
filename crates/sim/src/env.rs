//! The shot-selection environment: every decision step the agent picks a shot mode, the
//! planner and drone fly it for N frames while the actor walks, the camera metrics of every
//! frame are scored by the hand-crafted reward. `reset(seed)` / `step(action)` in the usual
//! RL shape; the whole state clones cheaply, which the oracle uses to try every future.
//!
//! **Invariant:** an episode is a pure function of the geometry, the config, the route and
//! the seed passed to `reset`, and of the actions taken: nothing reads a clock or a global.

use std::sync::Arc;

use cinedrone_planner::{AnyPlanner, Limits, Plan, PlanRequest, Planner, Scene};
use cinedrone_reward::{FrameMetrics, RewardBreakdown, step_reward};
use cinedrone_world::{DVec2, DVec3, Route, StateCrop, state_crop};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::actor::{Actor, GuessKind};
use crate::camera::{Body, frame_metrics, occlusion_below};
use crate::config::Config;
use crate::drone::{Drone, collides};
use crate::geometry::{Geometry, frame_clearance, local_top};
use crate::safety::{brake_and_climb, plan_is_clear};
use crate::shot::{Shot, ground_under, shot_at};
use crate::target::{TargetRules, start_position, target_moves, turn_toward};

/// A [`PlanRequest`] that owns its horizon, as [`Env::plan_request`] builds it.
#[derive(Clone, Debug)]
pub struct OwnedPlanRequest {
    /// Time of the first waypoint (s).
    pub t0: f64,
    /// Waypoint spacing (s).
    pub dt: f64,
    /// Drone position.
    pub pos: DVec3,
    /// Drone velocity.
    pub vel: DVec3,
    /// Ideal shot positions over the horizon.
    pub shot: Vec<DVec3>,
    /// Forecast actor centres over the horizon.
    pub actor: Vec<DVec3>,
    /// Drone limits.
    pub limits: Limits,
}

impl OwnedPlanRequest {
    /// The borrowed request planners take.
    pub fn as_request(&self) -> PlanRequest<'_> {
        PlanRequest { t0: self.t0, dt: self.dt, pos: self.pos, vel: self.vel, shot: &self.shot, actor: &self.actor, limits: self.limits }
    }
}

/// What the agent observes (`SPEC.md` "State").
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Heading-aligned 24×24 height crop around the actor.
    pub crop: StateCrop,
    /// The current shot mode.
    pub shot: Shot,
    /// Steps the current shot has been flown in a row (0 at the start of an episode).
    pub count: u32,
    /// `count` over the episode length, in [0, 1].
    pub count_norm: f32,
    /// How the drone and the actor move, in the crop's frame: see [`MOTION_LEN`]. Not in the
    /// paper's state; a network reads it only when it was built with `motion_state`.
    pub motion: [f32; MOTION_LEN],
}

/// Entries of [`Observation::motion`], each in the actor's heading frame (forward = the
/// crop's up, left = the crop's left), each clamped to ±4:
///
/// 0–2. the drone's offset from the actor's feet (forward, left, up) over the shot distance;
/// 3–4. the drone's velocity (forward, left) over its max speed;
/// 5–6. the actor's velocity (forward, left) over its walking speed;
/// 7–8. sine and cosine of the shot target's azimuth about the actor, relative to the
///      heading (it turns toward the chosen shot's at the orbit rate, so it says how far the
///      camera still has to swing).
///
/// All of it is known in flight too: the drone from its telemetry, the actor from the feed.
/// Mirroring the world left–right negates entries 1, 4, 6 and 7.
pub const MOTION_LEN: usize = 9;

/// The entries of [`Observation::motion`] that change sign when the world is mirrored
/// left–right.
pub const MOTION_LATERAL: [usize; 4] = [1, 4, 6, 7];

/// One simulated frame.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FrameRecord {
    /// Time (s) since the episode began.
    pub t: f64,
    /// Actor feet position.
    pub actor: DVec3,
    /// Actor heading (rad).
    pub heading: f64,
    /// Drone position.
    pub drone: DVec3,
    /// Camera metrics.
    pub metrics: FrameMetrics,
    /// Exact clearance of the drone's body from obstacles (ground and map border excluded),
    /// in m: distance to the nearest obstacle column minus the radius; negative in contact.
    pub clearance_m: f64,
}

/// What happened in one decision step.
#[derive(Clone, Debug, Serialize)]
pub struct StepInfo {
    /// Step index in the episode, from 1.
    pub step: u32,
    /// Shot flown in this step.
    pub shot: Shot,
    /// Shot flown before it.
    pub prev_shot: Shot,
    /// Repetition count c of this step.
    pub count: u32,
    /// Whether the shot changed.
    pub switched: bool,
    /// Whether it changed by 180°.
    pub switch_180: bool,
    /// Reward and its parts.
    pub reward: RewardBreakdown,
    /// Plans the safety layer rejected in this step (the drone flew a fallback instead).
    pub safety_interventions: u32,
    /// Every frame of the step (up to the collision, if any).
    pub frames: Vec<FrameRecord>,
}

/// The result of `step`.
#[derive(Clone, Debug)]
pub struct StepOutcome {
    /// The next observation.
    pub obs: Observation,
    /// The step's reward R.
    pub reward: f64,
    /// Whether the episode ended in a terminal state: the drone collided (Gymnasium's
    /// `terminated`).
    pub terminated: bool,
    /// Whether the episode was cut off by its length, `steps_per_episode` steps, without a
    /// collision (Gymnasium's `truncated`).
    pub truncated: bool,
    /// Details.
    pub info: StepInfo,
}

impl StepOutcome {
    /// Whether the episode is over, either way.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

#[derive(Clone, Debug)]
struct State {
    t: f64,
    tick: u64,
    step: u32,
    actor: Actor,
    drone: Drone,
    planner: AnyPlanner,
    plan: Plan,
    shot: Shot,
    count: u32,
    /// The episode ended by a collision.
    terminated: bool,
    /// The episode ended by its length.
    truncated: bool,
    /// Azimuth (rad, world frame) of the shot target around the actor, turned toward the
    /// selected shot's azimuth no faster than `planner.target_speed_fraction` allows.
    az: f64,
    /// Plans rejected by the safety layer in the current step.
    interventions: u32,
}

impl State {
    /// Time 0 of an episode: the back shot with count 0 (its target at azimuth `az`), a fresh
    /// planner, and the drone hovering where it is until the first plan.
    fn start(cfg: &Config, actor: Actor, drone: Drone, az: f64) -> State {
        let mut planner = AnyPlanner::from_config(&cfg.planner);
        planner.reset();
        let plan = Plan { t0: 0.0, dt: cfg.planner.waypoint_dt_s, points: vec![drone.pos, drone.pos] };
        State { t: 0.0, tick: 0, step: 0, actor, drone, planner, plan, shot: Shot::Back, count: 0, terminated: false, truncated: false, az, interventions: 0 }
    }
}

/// The environment. Clone it to branch a simulation.
#[derive(Clone, Debug)]
pub struct Env {
    geo: Arc<Geometry>,
    cfg: Arc<Config>,
    route_name: String,
    route: Option<Arc<Route>>,
    /// Where a blocked shot target may move: (azimuth offset in rad, height offset in m),
    /// nearest first.
    moves: Arc<Vec<(f64, f64)>>,
    st: State,
}

impl Env {
    /// An environment on `route_name` of the geometry's world (`roam` for roaming). Call
    /// [`Env::reset`] before stepping.
    pub fn new(geo: Arc<Geometry>, cfg: Arc<Config>, route_name: &str) -> Result<Env, cinedrone_world::WorldError> {
        let route = geo.world.route(route_name)?.cloned().map(Arc::new);
        let planner = AnyPlanner::from_config(&cfg.planner);
        let st = State {
            t: 0.0,
            tick: 0,
            step: 0,
            actor: match &route {
                Some(r) => Actor::on_route(r.clone(), 0.0, &cfg.actor),
                None => Actor::on_route(Arc::new(Route { points: vec![DVec2::ZERO, DVec2::X] }), 0.0, &cfg.actor),
            },
            drone: Drone { pos: DVec3::ZERO, vel: DVec3::ZERO },
            planner,
            plan: Plan { t0: 0.0, dt: 1.0, points: vec![DVec3::ZERO] },
            shot: Shot::Back,
            count: 0,
            // Not started: the episode counts as over until `reset`.
            terminated: false,
            truncated: true,
            az: 0.0,
            interventions: 0,
        };
        let moves = Arc::new(target_moves(geo.world.map.max_height() + cfg.drone.radius + cfg.planner.target_clearance_m + 1.0, cfg.shot.distance));
        Ok(Env { geo, cfg, route_name: route_name.to_string(), route, moves, st })
    }

    /// The geometry.
    pub fn geometry(&self) -> &Arc<Geometry> {
        &self.geo
    }
    /// The config.
    pub fn config(&self) -> &Arc<Config> {
        &self.cfg
    }
    /// The route's name.
    pub fn route_name(&self) -> &str {
        &self.route_name
    }
    /// The shot being flown and its repetition count c (0 at the start of an episode).
    pub fn shot_and_count(&self) -> (Shot, u32) {
        (self.st.shot, self.st.count)
    }
    /// Decision steps taken in this episode.
    pub fn step_index(&self) -> u32 {
        self.st.step
    }
    /// Whether the episode has ended.
    pub fn done(&self) -> bool {
        self.st.terminated || self.st.truncated
    }
    /// Current drone position.
    pub fn drone_pos(&self) -> DVec3 {
        self.st.drone.pos
    }
    /// Current actor feet position and heading.
    pub fn actor_pose(&self) -> (DVec2, f64) {
        (self.st.actor.pos, self.st.actor.heading)
    }
    /// The planner's current trajectory.
    pub fn plan(&self) -> &Plan {
        &self.st.plan
    }
    /// The drone's state (position and velocity).
    pub fn drone(&self) -> Drone {
        self.st.drone
    }
    /// Simulated time since the episode began (s).
    pub fn time(&self) -> f64 {
        self.st.t
    }

    /// Starts a new episode from `seed`: the actor at a seeded random place on its route (or
    /// a random walkable cell when roaming), walked for one forecast window so its heading
    /// and forecast are established; the drone at rest at the ideal back shot, raised until
    /// it is clear of obstacles.
    pub fn reset(&mut self, seed: u64) -> Observation {
        let cfg = self.cfg.clone();
        let map = &self.geo.world.map;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let warmup = cfg.actor.forecast_window_s;
        let episode_len = cfg.time.step_s * cfg.time.steps_per_episode as f64 + warmup;
        let mut actor = match &self.route {
            Some(route) => {
                let length = route.length();
                // Leave room behind for the back shot and ahead for the whole episode.
                let lo = (cfg.shot.distance + 2.0).min(length * 0.25);
                let hi = (length - episode_len * cfg.actor.speed - cfg.actor.lookahead_m).max(lo);
                let s0 = if hi > lo { rng.random_range(lo..hi) } else { lo };
                Actor::on_route(route.clone(), s0, &cfg.actor)
            }
            None => {
                let label = self.geo.walk.largest();
                let cells: Vec<(usize, usize)> = match label {
                    Some(l) => (0..map.rows()).flat_map(|r| (0..map.cols()).map(move |c| (r, c))).filter(|&(r, c)| self.geo.walk.label(r, c) == Some(l)).collect(),
                    None => vec![(map.rows() / 2, map.cols() / 2)],
                };
                let (r, c) = cells[rng.random_range(0..cells.len())];
                let walker_rng = ChaCha8Rng::seed_from_u64(rng.next_u64());
                Actor::roaming(map, &self.geo.walk, map.cell_center(r, c), label.unwrap_or(0), walker_rng, &cfg.actor)
            }
        };
        let dt = cfg.time.tick_s;
        let warm_ticks = (warmup / dt).round() as u64;
        actor.observe(-(warm_ticks as f64) * dt);
        for k in 0..warm_ticks {
            let t = -((warm_ticks - k - 1) as f64) * dt;
            actor.step(map, &self.geo.walk, &cfg.actor, t, dt);
        }
        let pos = start_position(&cfg, &self.target_rules(), actor.pos, actor.heading);
        let az = actor.forecast_heading() + Shot::Back.azimuth_offset();
        self.st = State::start(&cfg, actor, Drone { pos, vel: DVec3::ZERO }, az);
        self.observe()
    }

    /// The current observation.
    pub fn observe(&self) -> Observation {
        let crop = state_crop(&self.geo.world.map, self.st.actor.pos, self.st.actor.heading);
        Observation { crop, shot: self.st.shot, count: self.st.count, count_norm: (self.st.count as f32 / self.cfg.time.steps_per_episode as f32).min(1.0), motion: self.motion() }
    }

    /// [`Observation::motion`] now.
    fn motion(&self) -> [f32; MOTION_LEN] {
        let cfg = &self.cfg;
        let (a, d) = (&self.st.actor, &self.st.drone);
        let (fwd, left) = (DVec2::new(a.heading.cos(), a.heading.sin()), DVec2::new(-a.heading.sin(), a.heading.cos()));
        let frame = |v: DVec2| (v.dot(fwd), v.dot(left));
        let off = d.pos.truncate() - a.pos;
        let (of, ol) = frame(off);
        let up = d.pos.z - ground_under(&self.geo.world.map, a.pos);
        let (vf, vl) = frame(d.vel.truncate());
        let (af, al) = frame(a.vel);
        let rel = self.st.az - a.heading;
        let dist = cfg.shot.distance.max(1e-6);
        let vmax = cfg.drone.max_speed.max(1e-6);
        let walk = cfg.actor.speed.max(1e-6);
        let raw = [of / dist, ol / dist, up / dist, vf / vmax, vl / vmax, af / walk, al / walk, rel.sin(), rel.cos()];
        raw.map(|x| if x.is_finite() { x.clamp(-4.0, 4.0) as f32 } else { 0.0 })
    }

    /// The request the planner gets next: the drone's state and, over the horizon, the
    /// ideal shot positions and actor centres of the constant-velocity forecast.
    pub fn plan_request(&self) -> OwnedPlanRequest {
        let cfg = &self.cfg;
        let map = &self.geo.world.map;
        let n = cfg.planner.intervals();
        let wdt = cfg.planner.waypoint_dt_s;
        let heading = self.st.actor.forecast_heading();
        let goal = heading + self.st.shot.azimuth_offset();
        let rate = self.orbit_rate();
        let rules = self.target_rules();
        let clear_r = rules.clear_r;
        let v_target = cfg.planner.target_speed_fraction * cfg.drone.max_speed;
        let mut shot: Vec<DVec3> = Vec::with_capacity(n + 1);
        let mut actor = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let feet = self.st.actor.forecast(k as f64 * wdt);
            // The target's azimuth keeps turning toward the shot's at the orbit rate, so
            // the targets over the horizon never swing faster than the drone can follow.
            let az = turn_toward(self.st.az, goal, rate * k as f64 * wdt);
            let ideal = shot_at(cfg, map, feet, az);
            let body = Body { feet, base: ground_under(map, feet) };
            let hidden = |p: DVec3, bound: f64| occlusion_below(map, p, &body, &cfg.actor, &cfg.camera, bound);
            let mut target = rules.target(&body, hidden, ideal, az);
            // A target that the projection made jump is pulled back toward its predecessor
            // to the target speed, where that is clear. (Asking too that it hide no more of
            // the actor left targets jumping, and the drone chasing them over roofs: bigmap
            // `roam`, validation seed 777, lost 0.015 reward per step.)
            if let Some(&prev) = shot.last() {
                let step = target - prev;
                let max = v_target * wdt;
                if step.length() > max {
                    let slower = prev + step * (max / step.length());
                    if !collides(map, slower, clear_r) {
                        target = slower;
                    }
                }
            }
            shot.push(target);
            actor.push(body.centre(&cfg.actor));
        }
        OwnedPlanRequest { t0: self.st.t, dt: wdt, pos: self.st.drone.pos, vel: self.st.drone.vel, shot, actor, limits: Limits { max_speed: cfg.drone.max_speed, max_accel: cfg.drone.max_accel, radius: cfg.drone.radius } }
    }

    /// The rules the shot targets (and the drone's start) meet in this world and config.
    fn target_rules(&self) -> TargetRules<'_> {
        let cfg = &self.cfg;
        TargetRules { map: &self.geo.world.map, moves: &self.moves, d: cfg.shot.distance, clear_r: cfg.drone.radius + cfg.planner.target_clearance_m, occluded: cfg.camera.occluded_threshold }
    }

    /// The planner in its current (warm-started) state.
    pub fn planner(&self) -> &AnyPlanner {
        &self.st.planner
    }

    /// How fast (rad/s) the shot target may turn around the actor: what is left of
    /// `target_speed_fraction` of the drone's speed after the actor's own speed, at the shot
    /// distance (at least a tenth of the drone's speed, so every shot is reached).
    fn orbit_rate(&self) -> f64 {
        let cfg = &self.cfg;
        let v = cfg.planner.target_speed_fraction * cfg.drone.max_speed;
        (v - cfg.actor.speed).max(0.1 * cfg.drone.max_speed) / cfg.shot.distance
    }

    fn replan(&mut self) {
        let req = self.plan_request();
        let scene = Scene { map: &self.geo.world.map, df: &self.geo.df };
        let plan = self.st.planner.plan(&scene, &req.as_request());
        let cfg = &self.cfg;
        if !cfg.planner.safety {
            self.st.plan = plan;
            return;
        }
        let map = &self.geo.world.map;
        let (dt, margin) = (cfg.time.tick_s, cfg.planner.safety_margin_m);
        if plan_is_clear(map, self.st.drone, &plan, self.st.t, dt, &cfg.drone, margin) {
            self.st.plan = plan;
            return;
        }
        // Rejected. The plan in flight passed this check when it was adopted, and the drone
        // has flown exactly what the check flew, so it stays clear: keep it while it lasts.
        self.st.interventions += 1;
        let old = &self.st.plan;
        let old_end = old.t0 + old.dt * old.points.len().saturating_sub(1) as f64;
        if self.st.t >= old_end {
            // It has ended and the drone hovers: try to climb out to open air, above every
            // obstacle within a few metres, so that planning has room again.
            let p = self.st.drone.pos;
            let f = cfg.planner.chomp.limit_fraction;
            let z_safe = local_top(map, p, 6.0) + cfg.drone.radius + margin + 2.0;
            let bounds = cinedrone_planner::limits::plan_bounds(&scene, &req.as_request());
            let climb = brake_and_climb(p, self.st.drone.vel, z_safe, self.st.t, req.dt, req.shot.len() - 1, cfg.drone.max_speed * f, cfg.drone.max_accel * f, bounds);
            if plan_is_clear(map, self.st.drone, &climb, self.st.t, dt, &cfg.drone, margin) {
                self.st.plan = climb;
            }
        }
        let flown = self.st.plan.clone();
        self.st.planner.flown(&flown);
    }

    /// The frame a camera at `drone` films of the actor with feet at `feet` at time `t`:
    /// the metrics the reward scores, the collision rule and the exact clearance (what
    /// [`Env::step`] records each tick; a flight's vehicle simulator scores the same way).
    pub fn frame_at(&self, t: f64, drone: DVec3, feet: DVec2, heading: f64) -> FrameRecord {
        let (cfg, map) = (&self.cfg, &self.geo.world.map);
        let collision = collides(map, drone, cfg.drone.radius);
        let body = Body { feet, base: ground_under(map, feet) };
        let metrics = frame_metrics(map, drone, &body, &cfg.actor, &cfg.camera, collision);
        let clearance_m = frame_clearance(map, &self.geo.df, drone, cfg.drone.radius);
        FrameRecord { t, actor: body.feet.extend(body.base), heading, drone, metrics, clearance_m }
    }

    /// This environment with the actor's future replaced by a guess drawn from `seed`
    /// ([`Actor::guess`]): what a director that knows the map and has watched the actor, but
    /// not where it is going, can simulate.
    pub fn with_actor_guess(&self, seed: u64) -> Env {
        self.with_actor_guess_as(GuessKind::Goal, seed)
    }

    /// [`Env::with_actor_guess`] with a guess of the given kind ([`Actor::guess_as`]).
    pub fn with_actor_guess_as(&self, kind: GuessKind, seed: u64) -> Env {
        let mut env = self.clone();
        env.st.actor = self.st.actor.guess_as(kind, &self.geo.world.map, &self.geo.walk, &self.cfg.actor, ChaCha8Rng::seed_from_u64(seed));
        env
    }

    /// The actor's state.
    pub fn actor(&self) -> &Actor {
        &self.st.actor
    }

    /// Where an episode with the actor at `feet` heading `heading` starts the drone (the
    /// back shot's target, see [`Env::reset`]).
    pub fn start_position_for(&self, feet: DVec2, heading: f64) -> DVec3 {
        start_position(&self.cfg, &self.target_rules(), feet, heading)
    }

    /// Starts a flight (a real vehicle, see the `flight` crate): time 0, the actor observed
    /// at `feet` heading `heading`, the drone as measured, the back shot with count 0, and no
    /// end. From then on [`Env::flight_tick`], [`Env::decide`] and [`Env::replan_now`] run
    /// the loop of [`Env::step`] with the world outside supplying the actor and the drone.
    pub fn begin_flight(&mut self, feet: DVec2, heading: f64, drone: Drone) -> Observation {
        let actor = Actor::observed(feet, heading, 0.0);
        self.st = State::start(&self.cfg, actor, drone, heading + Shot::Back.azimuth_offset());
        self.observe()
    }

    /// One tick of a flight at time `t` (s since it began): the actor observed at `feet`,
    /// the drone as measured; the shot target's azimuth turns as in [`Env::step`].
    pub fn flight_tick(&mut self, t: f64, feet: DVec2, drone: Drone) {
        let dt = (t - self.st.t).max(1e-6);
        self.st.actor.observed_at(feet, &self.cfg.actor, t, dt);
        self.turn_target(self.st.shot, dt);
        self.st.drone = drone;
        self.st.t = t;
    }

    /// Takes the decision `action` for the next step, as [`Env::step`] does at its start;
    /// returns the repetition count c.
    pub fn decide(&mut self, action: Shot) -> u32 {
        let count = if action == self.st.shot { self.st.count + 1 } else { 1 };
        self.st.shot = action;
        self.st.count = count;
        self.st.step += 1;
        self.st.interventions = 0;
        count
    }

    /// Replans now, the safety layer checking the plan against the map before it is adopted
    /// (as [`Env::step`] does at 5 Hz); returns the plan to fly and whether the planner's
    /// own plan was rejected.
    pub fn replan_now(&mut self) -> (&Plan, bool) {
        let before = self.st.interventions;
        self.replan();
        (&self.st.plan, self.st.interventions > before)
    }

    /// Turns the shot target's azimuth toward `action`'s for one tick of `dt` seconds.
    fn turn_target(&mut self, action: Shot, dt: f64) {
        let rate = self.orbit_rate();
        self.st.az = turn_toward(self.st.az, self.st.actor.forecast_heading() + action.azimuth_offset(), rate * dt);
    }

    /// Flies `action` for one decision step.
    pub fn step(&mut self, action: Shot) -> StepOutcome {
        let cfg = self.cfg.clone();
        let prev = self.st.shot;
        let switched = action != prev;
        let count = if action == prev { self.st.count + 1 } else { 1 };
        if self.done() {
            let info = StepInfo { step: self.st.step, shot: prev, prev_shot: prev, count: self.st.count, switched: false, switch_180: false, reward: RewardBreakdown::default(), safety_interventions: 0, frames: vec![] };
            return StepOutcome { obs: self.observe(), reward: 0.0, terminated: self.st.terminated, truncated: self.st.truncated, info };
        }
        self.decide(action);
        let dt = cfg.time.tick_s;
        let replan_every = ((1.0 / (cfg.planner.replan_hz * dt)).round() as u64).max(1);
        let n = cfg.time.frames_per_step();
        let mut frames = Vec::with_capacity(n);
        for i in 0..n {
            // A new shot mode is planned at once; otherwise at the replanning rate.
            if i == 0 || self.st.tick.is_multiple_of(replan_every) {
                self.replan();
            }
            let map = &self.geo.world.map;
            self.st.actor.step(map, &self.geo.walk, &cfg.actor, self.st.t + dt, dt);
            self.turn_target(action, dt);
            self.st.drone.track(&self.st.plan, self.st.t, dt, &cfg.drone);
            self.st.t += dt;
            self.st.tick += 1;
            let frame = self.frame_at(self.st.t, self.st.drone.pos, self.st.actor.pos, self.st.actor.heading);
            let collision = frame.metrics.collision;
            frames.push(frame);
            if collision {
                break;
            }
        }
        let metrics: Vec<FrameMetrics> = frames.iter().map(|f| f.metrics).collect();
        let reward = step_reward(&cfg.reward, &metrics, count);
        self.st.terminated = reward.collided;
        self.st.truncated = !reward.collided && self.st.step >= cfg.time.steps_per_episode;
        let info = StepInfo { step: self.st.step, shot: action, prev_shot: prev, count, switched, switch_180: switched && prev.opposite(action), reward, safety_interventions: self.st.interventions, frames };
        StepOutcome { obs: self.observe(), reward: reward.total, terminated: self.st.terminated, truncated: self.st.truncated, info }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_world::{HeightMap, ObjectClass, World};
    use std::collections::BTreeMap;

    fn edge_world() -> World {
        // The west part of the map is unmapped (off-map): a back shot of an actor walking east
        // from near it would start over off-map cells.
        let mut map = HeightMap::flat(40, 60, 1.0);
        map.fill_rect(0.0, 0.0, 16.0, 40.0, 0.0, ObjectClass::Ground);
        for r in 0..40 {
            for c in 0..16 {
                map.set(r, c, 0.0, ObjectClass::OffMap);
            }
        }
        let mut routes = BTreeMap::new();
        routes.insert("east".into(), Route { points: vec![DVec2::new(17.0, 20.0), DVec2::new(58.0, 20.0)] });
        World { name: "edge".into(), description: String::new(), map: std::sync::Arc::new(map), routes, geo: None }
    }

    #[test]
    fn the_drone_starts_clear_even_next_to_unmapped_ground() {
        let cfg = Config::default();
        let geo = Arc::new(Geometry::new(edge_world(), &cfg));
        for route in ["east", "roam"] {
            let mut env = Env::new(geo.clone(), Arc::new(cfg.clone()), route).unwrap();
            for seed in 0..40 {
                env.reset(seed);
                let p = env.drone_pos();
                assert!(!collides(&geo.world.map, p, cfg.drone.radius), "{route} seed {seed}: starts in collision at {p:?}");
            }
        }
    }

    #[test]
    fn episodes_are_deterministic_and_clone_branches_agree() {
        let cfg = Config::default();
        let world = cinedrone_world::generate::builtin("blockworld-test1").unwrap();
        let geo = Arc::new(Geometry::new(world, &cfg));
        let mut a = Env::new(geo.clone(), Arc::new(cfg.clone()), "path").unwrap();
        let mut b = a.clone();
        a.reset(9);
        b.reset(9);
        let branch = a.clone();
        for shot in [Shot::Left, Shot::Left, Shot::Front] {
            let (ra, rb) = (a.step(shot), b.step(shot));
            assert_eq!(ra.reward.to_bits(), rb.reward.to_bits());
            assert_eq!(ra.obs, rb.obs);
        }
        // A clone taken earlier replays the same future.
        let mut c = branch;
        assert_eq!(c.step(Shot::Left).info.frames.last().unwrap().drone, {
            let mut d = Env::new(geo, Arc::new(cfg), "path").unwrap();
            d.reset(9);
            d.step(Shot::Left).info.frames.last().unwrap().drone
        });
    }

    #[test]
    fn motion_says_where_the_drone_is_around_the_actor() {
        let cfg = Config::default();
        let world = cinedrone_world::generate::builtin("blockworld-test1").unwrap();
        let geo = Arc::new(Geometry::new(world, &cfg));
        let mut env = Env::new(geo, Arc::new(cfg), "path").unwrap();
        let m = env.reset(4).motion;
        // At rest behind the actor, above its feet, the camera at the back shot's azimuth.
        assert!(m[0] < -0.5 && m[1].abs() < 0.3 && m[2] > 0.0, "{m:?}");
        assert_eq!((m[3], m[4]), (0.0, 0.0));
        assert!(m[8] < -0.95 && (m[7] * m[7] + m[8] * m[8] - 1.0).abs() < 1e-5, "{m:?}");
        // Two steps of the left shot: the camera a quarter turn round, the drone come round
        // to the actor's left (the crop's left), still catching up from behind, the actor
        // walking forward.
        env.step(Shot::Left);
        let left = env.step(Shot::Left).obs.motion;
        assert!(left[7] > 0.95 && left[1] > 0.2 && left[3] > 0.0, "{left:?}");
        assert!(left[5] > 0.5 && left[6].abs() < 0.3, "{left:?}");
        // Then the right shot: the camera swings to the other side, and the drone follows.
        env.step(Shot::Right);
        env.step(Shot::Right);
        let right = env.step(Shot::Right).obs.motion;
        assert!(right[7] < -0.95 && right[1] < -0.2, "{right:?}");
    }
}
