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
use cinedrone_world::{DVec2, DVec3, DistanceField, Route, StateCrop, World, obstacle_distance, state_crop};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::actor::{Actor, Walkable};
use crate::camera::{Body, frame_metrics, occlusion};
use crate::config::Config;
use crate::drone::{Drone, collides};
use crate::safety::{brake_and_climb, plan_is_clear};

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

/// A world with everything derived from it once: distance field and walkable components.
#[derive(Debug)]
pub struct Geometry {
    /// The world.
    pub world: World,
    /// Signed distance to obstacles.
    pub df: DistanceField,
    /// Walkable components for roaming.
    pub walk: Walkable,
}

/// Metres of headroom the distance field stores above the tallest obstacle.
const DF_HEADROOM_M: f64 = 10.0;

impl Geometry {
    /// Derives the geometry of `world` for actors configured by `cfg`.
    pub fn new(world: World, cfg: &Config) -> Geometry {
        let df = DistanceField::new(&world.map, DF_HEADROOM_M);
        let walk = Walkable::new(&world.map, cfg.actor.walkable_max_height);
        Geometry { world, df, walk }
    }
}

/// The four shot modes (the action space), in action-index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Shot {
    /// Behind the actor (azimuth ψ + π).
    Back = 0,
    /// In front of the actor (azimuth ψ).
    Front = 1,
    /// On the actor's left (azimuth ψ + π/2).
    Left = 2,
    /// On the actor's right (azimuth ψ − π/2).
    Right = 3,
}

impl Shot {
    /// All shots, by action index.
    pub const ALL: [Shot; 4] = [Shot::Back, Shot::Front, Shot::Left, Shot::Right];

    /// Action index.
    pub fn index(self) -> usize {
        self as usize
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Shot::Back => "back",
            Shot::Front => "front",
            Shot::Left => "left",
            Shot::Right => "right",
        }
    }
    /// Parses a name.
    pub fn parse(s: &str) -> Option<Shot> {
        Shot::ALL.into_iter().find(|x| x.name() == s)
    }
    /// Azimuth of the camera around the actor relative to its heading (radians).
    pub fn azimuth_offset(self) -> f64 {
        use std::f64::consts::{FRAC_PI_2, PI};
        match self {
            Shot::Back => PI,
            Shot::Front => 0.0,
            Shot::Left => FRAC_PI_2,
            Shot::Right => -FRAC_PI_2,
        }
    }
    /// Whether switching between the two is a 180° switch.
    pub fn opposite(self, other: Shot) -> bool {
        matches!((self, other), (Shot::Back, Shot::Front) | (Shot::Front, Shot::Back) | (Shot::Left, Shot::Right) | (Shot::Right, Shot::Left))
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
}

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

/// An action index that names no shot (the shots are 0–3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("action {0} is not a shot: must be 0-3 (0 back, 1 front, 2 left, 3 right)")]
pub struct NotAShot(pub usize);

impl TryFrom<usize> for Shot {
    type Error = NotAShot;

    /// The shot of an action index: 0 back, 1 front, 2 left, 3 right.
    fn try_from(i: usize) -> Result<Shot, NotAShot> {
        Shot::ALL.get(i).copied().ok_or(NotAShot(i))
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
        let mut planner = AnyPlanner::from_config(&cfg.planner);
        planner.reset();
        self.st = State {
            t: 0.0,
            tick: 0,
            step: 0,
            actor,
            drone: Drone { pos, vel: DVec3::ZERO },
            planner,
            plan: Plan { t0: 0.0, dt: cfg.planner.waypoint_dt_s, points: vec![pos, pos] },
            shot: Shot::Back,
            count: 0,
            terminated: false,
            truncated: false,
            az: 0.0,
            interventions: 0,
        };
        self.st.az = self.st.actor.forecast_heading() + Shot::Back.azimuth_offset();
        self.observe()
    }

    /// The current observation.
    pub fn observe(&self) -> Observation {
        let crop = state_crop(&self.geo.world.map, self.st.actor.pos, self.st.actor.heading);
        Observation { crop, shot: self.st.shot, count: self.st.count, count_norm: (self.st.count as f32 / self.cfg.time.steps_per_episode as f32).min(1.0) }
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
            let hidden = |p: DVec3| occlusion(map, p, &body, &cfg.actor, &cfg.camera);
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
            let bounds = cinedrone_planner::chomp::plan_bounds(&scene, &req.as_request());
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
        let cfg = &self.cfg;
        let mut planner = AnyPlanner::from_config(&cfg.planner);
        planner.reset();
        let actor = Actor::observed(feet, heading, 0.0);
        self.st = State {
            t: 0.0,
            tick: 0,
            step: 0,
            actor,
            drone,
            planner,
            plan: Plan { t0: 0.0, dt: cfg.planner.waypoint_dt_s, points: vec![drone.pos, drone.pos] },
            shot: Shot::Back,
            count: 0,
            terminated: false,
            truncated: false,
            az: 0.0,
            interventions: 0,
        };
        self.st.az = heading + Shot::Back.azimuth_offset();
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

/// Where the drone starts: the back shot's target by `rules` (the ideal back shot, or a
/// place near it with room and a view of the actor) where the body has room there with the
/// safety margin; else the ideal back shot raised until it is clear of obstacles. Where
/// that is impossible (over off-map cells, which are walls of unbounded height, or inside a
/// tree row), the nearest clear place on the way from there toward the actor, then the same
/// for the other shots; the raised back shot if nothing is clear.
fn start_position(cfg: &Config, rules: &TargetRules, feet: DVec2, heading: f64) -> DVec3 {
    let map = rules.map;
    // With the safety layer the start must pass its check (radius plus margin) too.
    let r = cfg.drone.radius + if cfg.planner.safety { cfg.planner.safety_margin_m } else { 0.0 };
    // The drone starts where the back shot's targets will be, so that the first frames film
    // the actor. (Raising the ideal alone could park it on a roof edge that hides the
    // actor until it has flown to its first target.)
    let centre = ideal_shot(cfg, map, feet, heading, Shot::Back);
    let body = Body { feet, base: ground_under(map, feet) };
    let target = rules.target(&body, |p| occlusion(map, p, &body, &cfg.actor, &cfg.camera), centre, heading + Shot::Back.azimuth_offset());
    let fits = |v: f64, size: f64| v >= r + 0.1 && v <= size - r - 0.1;
    if fits(target.x, map.width_m()) && fits(target.y, map.depth_m()) && !collides(map, target, r) {
        return target;
    }
    let ceiling = map.max_height() + 10.0;
    let raised = |mut p: DVec3| {
        // Inside the map by the body's radius where the map is wide enough; its middle
        // where it is not (the collision rule then ends the episode at once).
        let inside = |v: f64, size: f64| if size > 2.0 * (r + 0.1) { v.clamp(r + 0.1, size - r - 0.1) } else { size * 0.5 };
        p.x = inside(p.x, map.width_m());
        p.y = inside(p.y, map.depth_m());
        while collides(map, p, r) && p.z < ceiling {
            p.z += 0.5;
        }
        p
    };
    let first = raised(centre);
    if !collides(map, first, r) {
        return first;
    }
    for shot in [Shot::Back, Shot::Left, Shot::Right, Shot::Front] {
        let ideal = ideal_shot(cfg, map, feet, heading, shot);
        for frac in [1.0, 0.8, 0.6, 0.45] {
            let p = raised(DVec3::new(feet.x + (ideal.x - feet.x) * frac, feet.y + (ideal.y - feet.y) * frac, ideal.z));
            if !collides(map, p, r) {
                return p;
            }
        }
    }
    first
}

/// Height of the walkable surface under a point (0 off the map).
fn ground_under(map: &cinedrone_world::HeightMap, p: DVec2) -> f64 {
    let h = map.height_at(p);
    if h.is_finite() { h } else { 0.0 }
}

/// `from` turned toward `to` (radians) by at most `max`, the short way round.
pub fn turn_toward(from: f64, to: f64, max: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let diff = (to - from + PI).rem_euclid(TAU) - PI;
    let out = if diff.abs() <= max { from + diff } else { from + max * diff.signum() };
    // Keep the angle bounded so long episodes do not lose precision.
    (out + PI).rem_euclid(TAU) - PI
}

/// The camera position at azimuth `az` around an actor with feet at `feet`: at the shot
/// distance horizontally, at elevation θ_opt above the actor's centre.
fn shot_at(cfg: &Config, map: &cinedrone_world::HeightMap, feet: DVec2, az: f64) -> DVec3 {
    let d = cfg.shot.distance;
    let centre_z = ground_under(map, feet) + cfg.actor.height * 0.5;
    DVec3::new(feet.x + d * az.cos(), feet.y + d * az.sin(), centre_z + d * cfg.reward.theta_opt().tan())
}

/// How many metres of turn round the actor one metre of climb weighs in the order of a
/// moved target's places. Climbing changes the tilt, which the reward scores, and a turn at
/// the shot distance does not, so a turn is preferred: 1 m of climb weighs as much as 16 m
/// of arc (115° at 8 m). (Ordering by plain displacement preferred climbing over a block to
/// turning past it and cost the side shots a third of their in-bounds tilt on the block
/// worlds. On the validation seed 777, `back` on neighborhood `roam`: weights 4 and 8 left
/// more occluded frames than 16, 0.049 and 0.045 against 0.039, at about the same in-bounds
/// tilt; a strict height-first order left fewer, 0.033, but lost 0.012 of in-bounds tilt.)
const CLIMB_COST: f64 = 16.0;

/// How many clear places the search for a moved target examines for the least occluded
/// view (it stops early at a view with nothing hidden).
const TARGET_VIEWS: usize = 24;

/// Moves of a blocked target, nearest first: azimuth offsets every 7.5° round the actor at
/// the shot distance `d`, and height offsets every 0.5 m up to `max_up`, ordered by the arc
/// length of the turn plus `CLIMB_COST` times the climb.
fn target_moves(max_up: f64, d: f64) -> Vec<(f64, f64)> {
    let mut v = vec![];
    let steps_up = (max_up / 0.5).ceil().max(0.0) as usize;
    for j in -24i32..24 {
        let daz = j as f64 * 7.5f64.to_radians();
        for i in 0..=steps_up {
            let dz = i as f64 * 0.5;
            v.push((d * daz.abs() + CLIMB_COST * dz, dz, daz));
        }
    }
    // A total order keeps the choice deterministic.
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.total_cmp(&b.2)));
    v.into_iter().map(|(_, z, a)| (a, z)).collect()
}

/// Where shot targets go: the map, the candidate moves, and the rules a target must meet.
struct TargetRules<'a> {
    map: &'a cinedrone_world::HeightMap,
    /// The candidate moves of `target_moves`.
    moves: &'a [(f64, f64)],
    /// Shot distance in m.
    d: f64,
    /// Room the drone must have at a target, in m (body radius plus the target clearance).
    clear_r: f64,
    /// Hidden fraction of the actor from which a frame counts as occluded.
    occluded: f64,
}

impl TargetRules<'_> {
    /// The shot target for the ideal place `ideal` (at azimuth `az` from the body's feet).
    /// The ideal itself where the drone has `clear_r` of room and less than `occluded` of
    /// the actor is hidden from it (`hidden` gives the hidden fraction of the camera's
    /// visibility samples). Otherwise, of the first `TARGET_VIEWS` places with room at the
    /// same distance or above on the map, in the order of `moves`, the first from which
    /// nothing is hidden, else the one that hides least; a clear but occluded ideal is
    /// kept unless one of them hides less. `ideal` itself if no place has room.
    fn target(&self, body: &Body, hidden: impl Fn(DVec3) -> f64, ideal: DVec3, az: f64) -> DVec3 {
        let (map, clear_r) = (self.map, self.clear_r);
        let inside = |p: DVec3| p.x >= clear_r && p.y >= clear_r && p.x <= map.width_m() - clear_r && p.y <= map.depth_m() - clear_r;
        let mut best: Option<(f64, DVec3)> = None;
        if inside(ideal) && !collides(map, ideal, clear_r) {
            let h = hidden(ideal);
            if h < self.occluded {
                return ideal;
            }
            best = Some((h, ideal));
        }
        // The search goes on past the first clear place for one that also sees the actor:
        // a target turned round a corner behind another building films a wall. (The
        // nearest clear place alone raised the occluded-frame rate of the roaming routes;
        // looking for a view from a clear but occluded ideal too brought it below the rate
        // before the targets were moved at all.)
        let mut seen = 0;
        for &(daz, dz) in self.moves {
            let a = az + daz;
            let p = DVec3::new(body.feet.x + self.d * a.cos(), body.feet.y + self.d * a.sin(), ideal.z + dz);
            if inside(p) && !collides(map, p, clear_r) {
                let h = hidden(p);
                if h == 0.0 {
                    return p;
                }
                if best.is_none_or(|(b, _)| h < b) {
                    best = Some((h, p));
                }
                seen += 1;
                if seen == TARGET_VIEWS {
                    break;
                }
            }
        }
        best.map_or(ideal, |(_, p)| p)
    }
}

/// The highest obstacle top within `radius` (m) of `p` horizontally (0 over bare ground).
fn local_top(map: &cinedrone_world::HeightMap, p: DVec3, radius: f64) -> f64 {
    let s = map.cell();
    let (c0, c1) = (((p.x - radius) / s).floor().max(0.0) as usize, (((p.x + radius) / s).floor().max(0.0) as usize).min(map.cols() - 1));
    let (y0, y1) = (((p.y - radius) / s).floor().max(0.0) as usize, (((p.y + radius) / s).floor().max(0.0) as usize).min(map.rows() - 1));
    let mut top = 0.0f64;
    for ys in y0..=y1 {
        for c in c0..=c1 {
            top = top.max(map.h(map.rows() - 1 - ys, c));
        }
    }
    top
}

/// The exact clearance of the body at `p` from obstacles (ground and border excluded), in
/// m. The search for the nearest column is bounded by the distance field (it understates the
/// exact distance by less than two cells, a test in `distance.rs` holds it) and by 30 m;
/// farther frames read the field's value.
pub fn frame_clearance(map: &cinedrone_world::HeightMap, df: &DistanceField, p: DVec3, radius: f64) -> f64 {
    const FAR_M: f64 = 30.0;
    let approx = df.distance(p);
    if approx > FAR_M {
        return approx - radius;
    }
    let bound = (approx + 2.0 * map.cell()).clamp(map.cell(), FAR_M + 2.0 * map.cell());
    obstacle_distance(map, p, bound) - radius
}

/// The ideal camera position of `shot` for an actor with feet at `feet` and heading
/// `heading`: at the shot distance horizontally, at elevation θ_opt above the actor's centre.
pub fn ideal_shot(cfg: &Config, map: &cinedrone_world::HeightMap, feet: DVec2, heading: f64, shot: Shot) -> DVec3 {
    let az = heading + shot.azimuth_offset();
    let d = cfg.shot.distance;
    let centre_z = ground_under(map, feet) + cfg.actor.height * 0.5;
    DVec3::new(feet.x + d * az.cos(), feet.y + d * az.sin(), centre_z + d * cfg.reward.theta_opt().tan())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_world::{HeightMap, ObjectClass};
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

    /// The target rules on a 40 m × 40 m flat map with `blocks` (x0, y0, x1, y1, height)
    /// for an actor at (20, 20) filmed from the west (azimuth π): the ideal is (12, 20).
    fn target_on(blocks: &[(f64, f64, f64, f64, f64)]) -> (HeightMap, DVec3, DVec3) {
        let cfg = Config::default();
        let mut map = HeightMap::flat(40, 40, 1.0);
        for &(x0, y0, x1, y1, h) in blocks {
            map.fill_rect(x0, y0, x1, y1, h, ObjectClass::Building);
        }
        let feet = DVec2::new(20.0, 20.0);
        let az = std::f64::consts::PI;
        let ideal = shot_at(&cfg, &map, feet, az);
        let moves = target_moves(map.max_height() + 3.0, cfg.shot.distance);
        let body = Body { feet, base: 0.0 };
        let clear_r = cfg.drone.radius + cfg.planner.target_clearance_m;
        let rules = TargetRules { map: &map, moves: &moves, d: cfg.shot.distance, clear_r, occluded: cfg.camera.occluded_threshold };
        let target = rules.target(&body, |p| hidden(&map, p), ideal, az);
        assert!(!collides(&map, target, clear_r), "target {target:?} has no room");
        let horizontal = (target.truncate() - feet).length();
        assert!((horizontal - cfg.shot.distance).abs() < 1e-9 && target.z >= ideal.z - 1e-9, "target {target:?} is not at the shot distance or above");
        (map, ideal, target)
    }

    /// The hidden fraction of the actor at (20, 20) from `p`.
    fn hidden(map: &HeightMap, p: DVec3) -> f64 {
        let cfg = Config::default();
        occlusion(map, p, &Body { feet: DVec2::new(20.0, 20.0), base: 0.0 }, &cfg.actor, &cfg.camera)
    }

    #[test]
    fn a_clear_target_in_view_is_the_ideal_itself() {
        let (_, ideal, target) = target_on(&[(30.0, 30.0, 34.0, 34.0, 6.0)]);
        assert_eq!(target, ideal);
    }

    #[test]
    fn a_clear_target_behind_a_wall_moves_to_a_view_of_the_actor() {
        // A 4 m wall 3 m east of the ideal hides the actor from it, though the drone has room.
        let (map, ideal, target) = target_on(&[(15.0, 17.0, 16.0, 23.0, 4.0)]);
        assert!(hidden(&map, ideal) >= 0.5, "the test needs an occluded ideal");
        assert_ne!(target, ideal);
        assert_eq!(hidden(&map, target), 0.0, "target {target:?}");
    }

    #[test]
    fn a_blocked_target_passes_a_clear_place_without_a_view_for_one_with_it() {
        // A tall block covers the ideal. The nearest places with room are 30° either way;
        // the northern one (first in the order) is hidden from the actor by a wall.
        let blocks = [(9.0, 18.0, 15.0, 22.0, 30.0), (16.0, 21.0, 17.0, 25.0, 5.0)];
        let (map, _, target) = target_on(&blocks);
        let north = DVec3::new(20.0 + 8.0 * (std::f64::consts::PI - 30f64.to_radians()).cos(), 20.0 + 8.0 * (std::f64::consts::PI - 30f64.to_radians()).sin(), target.z);
        assert!(!collides(&map, north, 1.5) && hidden(&map, north) >= 0.5, "the test needs a clear but occluded first place");
        assert!(target.y < 20.0, "target {target:?} should be the southern place");
        assert_eq!(hidden(&map, target), 0.0, "target {target:?}");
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
}
