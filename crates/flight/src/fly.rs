//! `cinedrone fly`: the companion computer's loop on a real (or simulated) PX4/ArduPilot
//! vehicle.
//!
//! 1. Waits for the vehicle's HEARTBEAT, asks for the telemetry it needs
//!    (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE) and ties the vehicle's local NED frame to the
//!    world through HOME_POSITION and the world's geodetic reference.
//! 2. Refuses to start (nothing commanded) when the vehicle or the actor is outside the
//!    world's map, the vehicle is not clear of obstacles, or there is no position or fix.
//! 3. Arms and takes off to where `eval`'s episode would start the drone (or `--takeoff-alt`),
//!    or with `--no-arm` takes over a vehicle already hovering; streams hover setpoints for
//!    1.5 s, then asks for OFFBOARD (PX4) / GUIDED (ArduPilot).
//! 4. Films: the simulator's loop, driven from outside ([`Env::begin_flight`]): a shot every
//!    decision step from the crop around the estimated actor, a plan at 5 Hz checked by the
//!    safety layer, a position + velocity + acceleration + yaw setpoint at `setpoint_hz`
//!    (geofenced to the map and the altitude band), the gimbal pointed at the actor.
//! 5. Ends after `--duration` (HOLD, or LAND with `at_end = "land"`), when the actor feed is
//!    lost (hover, then `on_actor_lost`), or when the pilot takes the vehicle out of the
//!    offboard mode (it stops commanding at once and never takes control back). A silent link
//!    is an error.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cinedrone_sim::drone::{Drone, collides};
use cinedrone_sim::{Env, Forecast, Policy, Shot};
use cinedrone_world::{DVec2, DVec3, GeoRef};
use mavlink::dialects::common::*;
use serde::{Deserialize, Serialize};

use crate::estimator::{Estimator, EstimatorConfig};
use crate::frames::{LocalFrame, enu_to_ned, ned_to_enu, yaw_of_heading};
use crate::link::Link;
use crate::log::{FlightLog, FlightRow, median_p99};
use crate::modes::{Autopilot, Mode};
use crate::sitl::{SHOT_VALUE_NAME, VEHICLE_SYSID};
use crate::{FlightError, MavMessage};

/// What the vehicle does when filming ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AtEnd {
    /// Hover in place (HOLD / LOITER).
    Hold,
    /// Land where it is.
    Land,
}

/// What the vehicle does when the actor feed is lost.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnActorLost {
    /// Hover in place.
    Hold,
    /// Land where it is.
    Land,
    /// Return to launch.
    Rtl,
}

/// The `[fly]` table of a config file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlyConfig {
    /// What to do at the end of filming: "hold" or "land" (default "hold").
    pub at_end: AtEnd,
    /// What to do when the actor feed is lost: "hold", "land" or "rtl" (default "hold").
    pub on_actor_lost: OnActorLost,
    /// Seconds without an actor fix after which the feed counts as lost (default 3.0; valid
    /// [0.5, 60]).
    pub actor_timeout_s: f64,
    /// Seconds the vehicle hovers after losing the actor before `on_actor_lost` (default 2.0;
    /// valid [0, 60]); a fix in that time resumes filming.
    pub actor_lost_hover_s: f64,
    /// Wall seconds without any message from the vehicle after which the link counts as lost
    /// (default 3.0; valid [0.5, 60]).
    pub link_timeout_s: f64,
    /// Setpoints per second (default 20; valid [20, 100]: PX4 needs more than 2 Hz, and 20 Hz
    /// keeps a tracking error small).
    pub setpoint_hz: f64,
    /// Lowest setpoint, in world metres above height 0 (default 1.0; valid [0, 1000]).
    pub min_altitude_m: f64,
    /// Highest setpoint, in world metres (default 60; valid (min_altitude_m, 2000]).
    pub max_altitude_m: f64,
    /// Wall seconds to wait for the vehicle's heartbeat, position and the first actor fix
    /// (default 10; valid [1, 600]).
    pub wait_s: f64,
    /// Simulated seconds the takeoff may take (default 30; valid [5, 600]).
    pub takeoff_timeout_s: f64,
    /// The safety layer's margin in flight, in m (default 0.5; valid [0, 2]): `cinedrone fly`
    /// raises `[planner] safety_margin_m` to it. The check simulates the simulator's tracker,
    /// whose error it contains; a real vehicle adds its own position error and the link's
    /// latency and lost setpoints (one collision in 30 noisy flights with the simulator's
    /// 0.1 m, neighborhood `test`, seed 6067, 2 m / 1 Hz fixes, 5 % loss, 50 ms latency).
    pub safety_margin_m: f64,
    /// Our MAVLink system id (default 1, the vehicle's: a companion computer is a component
    /// of the vehicle's system; valid 1-255).
    pub system_id: u8,
    /// Our MAVLink component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The actor tracker.
    pub estimator: EstimatorConfig,
}

impl Default for FlyConfig {
    fn default() -> Self {
        FlyConfig {
            at_end: AtEnd::Hold,
            on_actor_lost: OnActorLost::Hold,
            actor_timeout_s: 3.0,
            actor_lost_hover_s: 2.0,
            link_timeout_s: 3.0,
            setpoint_hz: 20.0,
            min_altitude_m: 1.0,
            max_altitude_m: 60.0,
            wait_s: 10.0,
            takeoff_timeout_s: 30.0,
            safety_margin_m: 0.5,
            system_id: 1,
            component_id: 191,
            estimator: EstimatorConfig::default(),
        }
    }
}

impl FlyConfig {
    /// Checks every value; the error names the field (`fly.FIELD`).
    pub fn validate(&self) -> Result<(), FlightError> {
        for (field, v, lo, hi) in [
            ("actor_timeout_s", self.actor_timeout_s, 0.5, 60.0),
            ("actor_lost_hover_s", self.actor_lost_hover_s, 0.0, 60.0),
            ("link_timeout_s", self.link_timeout_s, 0.5, 60.0),
            ("setpoint_hz", self.setpoint_hz, 20.0, 100.0),
            ("min_altitude_m", self.min_altitude_m, 0.0, 1000.0),
            ("max_altitude_m", self.max_altitude_m, self.min_altitude_m + 1.0, 2000.0),
            ("wait_s", self.wait_s, 1.0, 600.0),
            ("takeoff_timeout_s", self.takeoff_timeout_s, 5.0, 600.0),
            ("safety_margin_m", self.safety_margin_m, 0.0, 2.0),
            ("estimator.accel_sigma", self.estimator.accel_sigma, 0.01, 50.0),
            ("estimator.fix_sigma_m", self.estimator.fix_sigma_m, 0.001, 100.0),
        ] {
            cinedrone_world::Range::closed(lo, hi).check(v).map_err(|why| FlightError::invalid(format!("fly.{field}"), why))?;
        }
        if self.system_id == 0 {
            return Err(FlightError::invalid("fly.system_id", "must be 1-255"));
        }
        Ok(())
    }
}

/// How to fly.
#[derive(Clone, Debug)]
pub struct FlyOptions {
    /// The `--connect` address.
    pub connect: String,
    /// Seconds of filming (default: until the actor feed ends).
    pub duration_s: Option<f64>,
    /// Takeoff height above the ground under the vehicle, m (default: the height `eval`'s
    /// episode starts the drone at).
    pub takeoff_alt: Option<f64>,
    /// Take over a vehicle already hovering instead of arming and taking off.
    pub no_arm: bool,
    /// Seed of the policy's own randomness (as `eval`'s episode 0 of this seed).
    pub seed: u64,
    /// Where the world lies on Earth.
    pub geo: GeoRef,
    /// The `[fly]` table.
    pub cfg: FlyConfig,
}

/// Why filming ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ended {
    /// `--duration` passed.
    Duration,
    /// The actor feed was lost (or ended) and `on_actor_lost` was carried out.
    ActorLost,
    /// The pilot took the vehicle out of the offboard mode.
    Pilot,
    /// Stopped from outside (the stop flag).
    Stopped,
}

/// What a flight did.
#[derive(Clone, Debug, Serialize)]
pub struct FlyReport {
    /// Why it ended.
    pub ended: Ended,
    /// Seconds of filming.
    pub filmed_s: f64,
    /// The shots chosen, in order.
    pub shots: Vec<String>,
    /// Decision time (crop + policy): median and p99, in µs.
    pub decision_us: Option<(f64, f64)>,
    /// Decisions that took longer than [`DECISION_WAIT`]: the setpoints went on with the shot
    /// before, and the new shot took effect at the first tick after the director answered.
    pub late_decisions: u32,
    /// Plan time (CHOMP + safety check): median and p99, in µs.
    pub plan_us: Option<(f64, f64)>,
    /// Plans the safety layer rejected.
    pub safety_rejections: u32,
    /// Setpoints clamped by the geofence.
    pub geofenced: u32,
    /// Setpoints sent.
    pub setpoints: u64,
    /// Link statistics at the end.
    pub link: crate::link::LinkStats,
}

/// What we know of the vehicle.
#[derive(Clone, Debug, Default)]
struct VehicleState {
    autopilot: Option<Autopilot>,
    custom_mode: Option<u32>,
    armed: bool,
    /// The vehicle's clock, s since boot (from LOCAL_POSITION_NED).
    t: f64,
    local: Option<(DVec3, DVec3)>,
    home: Option<(f64, f64, f64, DVec3)>,
    landed: Option<bool>,
    last_msg: Option<Instant>,
}

/// How long the setpoint loop waits for a decision before it streams on without it (wall
/// time). A network's decision takes microseconds and lands on the tick it was asked at, as in
/// [`Env::step`]; a lookahead search takes 100 ms or more (over a second when deep, or on a
/// loaded companion computer), longer than PX4's offboard timeout allows the setpoints to pause.
pub const DECISION_WAIT: Duration = Duration::from_millis(10);

/// The director on a thread of its own, so that no decision, however slow, holds up the
/// setpoint stream. It is asked with a snapshot of the environment at the decision's tick (the
/// policy observes and searches that, as it would have on the loop) and answers with the shot
/// and the time it took. Dropping it lets the thread finish its decision and end, without the
/// loop waiting for it: the pilot's takeover and the stop flag are never delayed by a search.
struct Director {
    ask: mpsc::Sender<Env>,
    answers: mpsc::Receiver<(Shot, f64)>,
    /// A decision is being taken.
    busy: bool,
}

impl Director {
    fn start(mut policy: Box<dyn Policy>) -> Result<Director, FlightError> {
        let (ask, asked) = mpsc::channel::<Env>();
        let (answer, answers) = mpsc::channel();
        std::thread::Builder::new()
            .name("director".into())
            .spawn(move || {
                for env in asked {
                    let clock = Instant::now();
                    let obs = env.observe();
                    // A director that searches guessed futures (`lookahead:`) flies them from
                    // the flight's own state: the map, the measured drone and the actor as
                    // observed.
                    let shot = policy.act_with_forecast(&obs, &Forecast::of(&env));
                    if answer.send((shot, clock.elapsed().as_secs_f64() * 1e6)).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| FlightError::Vehicle(format!("could not start the director's thread: {e}")))?;
        Ok(Director { ask, answers, busy: false })
    }

    /// Asks for the decision on `env` and waits up to `wait` for it.
    fn ask(&mut self, env: Env, wait: Duration) -> Result<Option<(Shot, f64)>, FlightError> {
        self.ask.send(env).map_err(|_| Self::gone())?;
        self.busy = true;
        match self.answers.recv_timeout(wait) {
            Ok(a) => {
                self.busy = false;
                Ok(Some(a))
            }
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(Self::gone()),
        }
    }

    /// The answer to the decision asked, if it has come.
    fn answer(&mut self) -> Result<Option<(Shot, f64)>, FlightError> {
        if !self.busy {
            return Ok(None);
        }
        match self.answers.try_recv() {
            Ok(a) => {
                self.busy = false;
                Ok(Some(a))
            }
            Err(mpsc::TryRecvError::Empty) => Ok(None),
            Err(mpsc::TryRecvError::Disconnected) => Err(Self::gone()),
        }
    }

    fn gone() -> FlightError {
        FlightError::Vehicle("the director's thread stopped (its policy failed)".into())
    }
}

struct Fly<'a> {
    env: Env,
    /// The policy until filming starts; then it lives on the director's thread.
    policy: Option<Box<dyn Policy>>,
    opts: &'a FlyOptions,
    link: Link,
    veh: VehicleState,
    frame: Option<LocalFrame>,
    est: Estimator,
    fix: Option<(f64, DVec2)>,
    log: FlightLog,
    report: FlyReport,
    decisions: Vec<f64>,
    plans: Vec<f64>,
    stop: &'a AtomicBool,
    last_timesync: Instant,
    /// Metres the local frame was raised to put a landed vehicle on the map's ground.
    tie_dz: f64,
    /// The way the actor faces, from the beacon's attitude (ENU heading, rad), if it says.
    beacon_heading: Option<f64>,
}

/// Flies `policy` with `env`'s world and config over `opts.connect`, logging to `log_dir`.
/// Returns once filming has ended; a refusal to start, a link loss or a vehicle that does not
/// obey is an error.
pub fn run(env: Env, policy: Box<dyn Policy>, opts: &FlyOptions, log_dir: Option<&std::path::Path>, stop: &AtomicBool) -> Result<FlyReport, FlightError> {
    opts.cfg.validate()?;
    if let Some(d) = opts.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        return Err(FlightError::invalid("--duration", format!("must be a number of seconds > 0, got {d}")));
    }
    if let Some(a) = opts.takeoff_alt
        && !(a.is_finite() && (1.0..=opts.cfg.max_altitude_m).contains(&a))
    {
        return Err(FlightError::invalid("--takeoff-alt", format!("must be in [1, {}] m, got {a}", opts.cfg.max_altitude_m)));
    }
    let link = Link::open(&opts.connect, opts.cfg.system_id, opts.cfg.component_id)?;
    let log = FlightLog::create(log_dir)?;
    let mut f = Fly {
        env,
        policy: Some(policy),
        opts,
        link,
        veh: VehicleState::default(),
        frame: None,
        est: Estimator::new(opts.cfg.estimator),
        fix: None,
        log,
        report: FlyReport { ended: Ended::Stopped, filmed_s: 0.0, shots: vec![], decision_us: None, late_decisions: 0, plan_us: None, safety_rejections: 0, geofenced: 0, setpoints: 0, link: Default::default() },
        decisions: vec![],
        plans: vec![],
        stop,
        last_timesync: Instant::now(),
        tie_dz: 0.0,
        beacon_heading: None,
    };
    let result = f.fly();
    f.report.decision_us = median_p99(&f.decisions);
    f.report.plan_us = median_p99(&f.plans);
    f.report.link = f.link.stats.clone();
    f.log.flush()?;
    if let Some(dir) = log_dir {
        let text = serde_json::to_string_pretty(&serde_json::json!({ "report": &f.report, "error": result.as_ref().err().map(|e| e.to_string()) })).expect("serialises") + "\n";
        let path = dir.join(crate::log::SUMMARY);
        cinedrone_world::file::atomic_write(&path, |w| std::io::Write::write_all(w, text.as_bytes())).map_err(|e| FlightError::Io { path, source: std::io::Error::other(e.to_string()) })?;
    }
    result.map(|_| f.report)
}

impl Fly<'_> {
    fn autopilot(&self) -> Autopilot {
        self.veh.autopilot.unwrap_or(Autopilot::Px4)
    }

    fn mode(&self) -> Option<Mode> {
        self.veh.custom_mode.and_then(|m| self.autopilot().mode_of(m))
    }

    /// Handles one message (or waits up to `timeout` for one); true when a new vehicle
    /// position arrived.
    fn pump(&mut self, timeout: Duration) -> Result<bool, FlightError> {
        if self.stop.load(Ordering::Relaxed) {
            return Err(FlightError::Link("stopped".into()));
        }
        if self.last_timesync.elapsed() > Duration::from_secs(1) {
            self.last_timesync = Instant::now();
            self.link.timesync()?;
            // Every MAVLink component announces itself at 1 Hz; routers and the autopilot's
            // onboard-computer-lost check rely on it.
            self.link.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }))?;
        }
        let Some((h, m, at)) = self.link.recv(timeout)? else {
            return self.check_link().map(|_| false);
        };
        let moved = self.handle(&h, &m, at);
        self.check_link()?;
        Ok(moved)
    }

    /// Takes what a message says about the vehicle or the actor; true when it is a new vehicle
    /// position.
    fn handle(&mut self, h: &mavlink::MavHeader, m: &MavMessage, at: Instant) -> bool {
        let from_vehicle = h.system_id == VEHICLE_SYSID as u32 && h.component_id != self.opts.cfg.component_id;
        if from_vehicle {
            self.veh.last_msg = Some(at);
        }
        let mut moved = false;
        match m {
            MavMessage::HEARTBEAT(hb) if from_vehicle && hb.mavtype != MavType::MAV_TYPE_GCS => {
                self.veh.autopilot = Autopilot::from_mav(hb.autopilot).or(self.veh.autopilot);
                self.veh.custom_mode = Some(hb.custom_mode);
                self.veh.armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::LOCAL_POSITION_NED(p) if from_vehicle => {
                let t = p.time_boot_ms as f64 / 1000.0;
                if t >= self.veh.t {
                    self.veh.t = t;
                    self.veh.local = Some((DVec3::new(p.x as f64, p.y as f64, p.z as f64), DVec3::new(p.vx as f64, p.vy as f64, p.vz as f64)));
                    moved = true;
                }
            }
            MavMessage::HOME_POSITION(hp) if from_vehicle => {
                let home = (hp.latitude as f64 / 1e7, hp.longitude as f64 / 1e7, hp.altitude as f64 / 1000.0, DVec3::new(hp.x as f64, hp.y as f64, hp.z as f64));
                self.veh.home = Some(home);
                let mut frame = LocalFrame::from_home(&self.opts.geo, home.0, home.1, home.2, home.3);
                // The ground tie made at preflight outlives the home updates that follow.
                frame.origin.z += self.tie_dz;
                self.frame = Some(frame);
            }
            MavMessage::EXTENDED_SYS_STATE(s) if from_vehicle => {
                self.veh.landed = Some(s.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND);
            }
            MavMessage::FOLLOW_TARGET(ft) => self.follow_target(ft),
            // A tracker the actor carries: another system's position.
            MavMessage::GLOBAL_POSITION_INT(g) if h.system_id != VEHICLE_SYSID as u32 => {
                let w = self.opts.geo.to_world(g.lat as f64 / 1e7, g.lon as f64 / 1e7, g.alt as f64 / 1000.0).truncate();
                self.take_fix(w, None);
            }
            _ => {}
        }
        moved
    }

    /// A FOLLOW_TARGET fix: stamped with its own time when that is on the vehicle's clock
    /// (within a second of it), else with its arrival.
    fn follow_target(&mut self, ft: &FOLLOW_TARGET_DATA) {
        let w = self.opts.geo.to_world(ft.lat as f64 / 1e7, ft.lon as f64 / 1e7, ft.alt as f64).truncate();
        let sigma = (ft.position_cov[0] > 0.0).then(|| (ft.position_cov[0] as f64).sqrt());
        let stamped = ft.timestamp as f64 / 1000.0;
        let t = if (stamped - self.veh.t).abs() < 1.0 { stamped } else { self.veh.t };
        self.take_fix_at(t, w, sigma);
        // Bit 2: the beacon states its attitude; its yaw is the way the actor faces.
        if ft.est_capabilities & 0b100 != 0 {
            let [qw, qx, qy, qz] = ft.attitude_q.map(|v| v as f64);
            let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
            if yaw.is_finite() && (qw * qw + qx * qx + qy * qy + qz * qz - 1.0).abs() < 0.1 {
                self.beacon_heading = Some(std::f64::consts::FRAC_PI_2 - yaw);
            }
        }
    }

    fn take_fix(&mut self, w: DVec2, sigma: Option<f64>) {
        let t = self.veh.t;
        self.take_fix_at(t, w, sigma);
    }

    fn take_fix_at(&mut self, t: f64, w: DVec2, sigma: Option<f64>) {
        if w.is_finite() {
            self.est.fix(t, w, sigma);
            self.fix = Some((t, w));
        }
    }

    fn check_link(&self) -> Result<(), FlightError> {
        if let Some(at) = self.veh.last_msg
            && at.elapsed().as_secs_f64() > self.opts.cfg.link_timeout_s
        {
            return Err(FlightError::Link(format!("no message from the vehicle for {:.1} s", at.elapsed().as_secs_f64())));
        }
        Ok(())
    }

    /// Pumps until `done` holds, at most `wall_s` seconds.
    fn wait_for(&mut self, wall_s: f64, what: &str, done: impl Fn(&Fly) -> bool) -> Result<(), FlightError> {
        let start = Instant::now();
        while !done(self) {
            if start.elapsed().as_secs_f64() > wall_s {
                return Err(FlightError::Refused(format!("no {what} within {wall_s} s")));
            }
            self.pump(Duration::from_millis(50))?;
        }
        Ok(())
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7]) -> Result<MavResult, FlightError> {
        for attempt in 0..3u8 {
            let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA { param1: p[0], param2: p[1], param3: p[2], param4: p[3], param5: p[4], param6: p[5], param7: p[6], command, target_system: VEHICLE_SYSID, target_component: 1, confirmation: attempt });
            self.link.send(&msg)?;
            let start = Instant::now();
            while start.elapsed() < Duration::from_millis(1000) {
                if let Some((_, MavMessage::COMMAND_ACK(a), _)) = self.recv_any(Duration::from_millis(50))?
                    && a.command == command
                {
                    return Ok(a.result);
                }
            }
        }
        Err(FlightError::Vehicle(format!("no COMMAND_ACK for {command:?}")))
    }

    /// Like `pump`, but hands back the message too (for the acks of commands).
    fn recv_any(&mut self, timeout: Duration) -> Result<Option<crate::link::Received>, FlightError> {
        let got = self.link.recv(timeout)?;
        if let Some((h, m, at)) = &got {
            self.handle(h, m, *at);
        }
        self.check_link()?;
        Ok(got)
    }

    /// Asks for `mode`; a HEARTBEAT in that mode counts as the answer when the ack is lost.
    fn set_mode(&mut self, mode: Mode) -> Result<MavResult, FlightError> {
        let (main, sub) = self.autopilot().set_mode_params(mode);
        for attempt in 0..5u8 {
            let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                param2: main as f32,
                param3: sub as f32,
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                target_system: VEHICLE_SYSID,
                target_component: 1,
                confirmation: attempt,
                ..Default::default()
            });
            self.link.send(&msg)?;
            let start = Instant::now();
            while start.elapsed() < Duration::from_millis(700) {
                if self.mode() == Some(mode) {
                    return Ok(MavResult::MAV_RESULT_ACCEPTED);
                }
                if let Some((_, MavMessage::COMMAND_ACK(a), _)) = self.recv_any(Duration::from_millis(50))?
                    && a.command == MavCmd::MAV_CMD_DO_SET_MODE
                {
                    return Ok(a.result);
                }
            }
        }
        Err(FlightError::Vehicle(format!("the vehicle did not enter {mode:?} (no acknowledgement, no heartbeat in that mode)")))
    }

    fn request_interval(&mut self, id: u32, hz: f64) -> Result<(), FlightError> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA { param1: id as f32, param2: (1e6 / hz) as f32, command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, target_system: VEHICLE_SYSID, target_component: 1, ..Default::default() });
        self.link.send(&msg)
    }

    fn drone(&self) -> Option<Drone> {
        let (frame, (p, v)) = (self.frame?, self.veh.local?);
        Some(Drone { pos: frame.to_world(p), vel: ned_to_enu(v) })
    }

    /// The geofence: the map less the body's radius, and the altitude band.
    fn fence(&self, p: DVec3, v: DVec3) -> (DVec3, DVec3, bool) {
        let map = &self.env.geometry().world.map;
        let r = self.env.config().drone.radius + 0.1;
        let c = &self.opts.cfg;
        let q = DVec3::new(p.x.clamp(r, map.width_m() - r), p.y.clamp(r, map.depth_m() - r), p.z.clamp(c.min_altitude_m, c.max_altitude_m));
        let clamped = (q - p).length() > 1e-9;
        let mut v = v;
        if clamped {
            // No velocity pushing further out.
            for i in 0..3 {
                if (q[i] - p[i]) * v[i] < 0.0 {
                    v[i] = 0.0;
                }
            }
        }
        (q, v, clamped)
    }

    fn send_setpoint(&mut self, p: DVec3, v: DVec3, a: DVec3, yaw: f64, t_ref: f64) -> Result<(DVec3, DVec3, bool), FlightError> {
        let frame = self.frame.expect("a frame before setpoints");
        let (p, v, fenced) = self.fence(p, v);
        let a = if fenced { DVec3::ZERO } else { a };
        let l = frame.to_local(p);
        let (vn, an) = (enu_to_ned(v), enu_to_ned(a));
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (t_ref * 1000.0).round().max(0.0) as u32,
            x: l.x as f32,
            y: l.y as f32,
            z: l.z as f32,
            vx: vn.x as f32,
            vy: vn.y as f32,
            vz: vn.z as f32,
            afx: an.x as f32,
            afy: an.y as f32,
            afz: an.z as f32,
            yaw: yaw as f32,
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            target_system: VEHICLE_SYSID,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        });
        self.link.send(&msg)?;
        self.report.setpoints += 1;
        if fenced {
            self.report.geofenced += 1;
        }
        Ok((p, v, fenced))
    }

    fn row(&self, t: f64, phase: &str, sp: Option<(DVec3, DVec3)>, actor: Option<DVec2>) -> FlightRow {
        let d = self.drone().unwrap_or(Drone { pos: DVec3::ZERO, vel: DVec3::ZERO });
        let s = &self.link.stats;
        FlightRow {
            t,
            vehicle_t: self.veh.t,
            phase: phase.into(),
            pos: d.pos.to_array(),
            vel: d.vel.to_array(),
            setpoint: sp.map(|s| s.0.to_array()),
            setpoint_vel: sp.map(|s| s.1.to_array()),
            actor: actor.map(|a| a.to_array()),
            actor_fix: self.fix.map(|f| f.1.to_array()),
            fix_age_s: self.fix.map(|f| self.veh.t - f.0),
            shot: self.env.shot_and_count().0.name().into(),
            decision_us: None,
            plan_us: None,
            safety_rejected: false,
            geofenced: false,
            link: [s.received, s.lost, s.sent],
            rtt_ms: s.rtt_ms,
        }
    }

    fn fly(&mut self) -> Result<(), FlightError> {
        let cfg = self.opts.cfg.clone();
        // 1. The vehicle and its telemetry.
        self.wait_for(cfg.wait_s, "HEARTBEAT from the vehicle", |f| f.veh.custom_mode.is_some())?;
        for (id, hz) in [(32u32, 50.0), (33, 10.0), (30, 20.0), (1, 1.0), (245, 1.0), (242, 0.5)] {
            self.request_interval(id, hz)?;
        }
        let req = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA { param1: 242.0, command: MavCmd::MAV_CMD_REQUEST_MESSAGE, target_system: VEHICLE_SYSID, target_component: 1, ..Default::default() });
        self.link.send(&req)?;
        self.wait_for(cfg.wait_s, "position from the vehicle (HOME_POSITION and LOCAL_POSITION_NED)", |f| f.frame.is_some() && f.veh.local.is_some())?;
        // 2. Refuse what cannot be flown safely, before commanding anything.
        let map = self.env.geometry().world.map.clone();
        let r = self.env.config().drone.radius;
        let d = self.drone().expect("a position");
        let inside = |p: DVec2| p.x >= 0.0 && p.y >= 0.0 && p.x <= map.width_m() && p.y <= map.depth_m();
        if !inside(d.pos.truncate()) {
            return Err(FlightError::Refused(format!("the vehicle is at world ({:.1}, {:.1}) m, outside the map (0-{:.0} m × 0-{:.0} m); check the world's [geo] reference and the vehicle's GPS", d.pos.x, d.pos.y, map.width_m(), map.depth_m())));
        }
        let surface = {
            let h = map.height_at(d.pos.truncate());
            if h.is_finite() { h } else { f64::INFINITY }
        };
        let on_ground = self.veh.landed.unwrap_or(!self.veh.armed);
        // A vehicle on the ground stands on the map's surface: that ties the vertical, which
        // GPS and the world's [geo] altitude know only to metres.
        // (Only over bare ground: a vehicle that GPS puts on a roof or in a tree is refused
        // below, not lifted onto it.)
        let bare = map.cell_of(d.pos.truncate()).is_some_and(|(r, c)| matches!(map.class(r, c), cinedrone_world::ObjectClass::Ground | cinedrone_world::ObjectClass::Road));
        if on_ground && !self.opts.no_arm && surface.is_finite() && bare {
            let dz = surface + r - d.pos.z;
            self.tie_dz += dz;
            if let Some(f) = &mut self.frame {
                f.origin.z += dz;
            }
        }
        let d = self.drone().expect("a position");
        let landed = on_ground && d.pos.z < surface + r + 0.5;
        if self.opts.no_arm {
            if landed {
                return Err(FlightError::Refused("--no-arm takes over a vehicle already hovering, this one is on the ground".into()));
            }
            if collides(&map, d.pos, r + self.env.config().planner.safety_margin_m) {
                return Err(FlightError::Refused(format!("the vehicle at world ({:.1}, {:.1}, {:.1}) m is not clear of obstacles", d.pos.x, d.pos.y, d.pos.z)));
            }
        } else if collides(&map, DVec3::new(d.pos.x, d.pos.y, d.pos.z.max(surface + r) + 0.5), r) || !surface.is_finite() || d.pos.z + 1.0 < surface {
            return Err(FlightError::Refused(format!("the vehicle at world ({:.1}, {:.1}, {:.1}) m is not clear of obstacles (the map's surface there is {:.1} m)", d.pos.x, d.pos.y, d.pos.z, surface)));
        }
        self.wait_for(cfg.wait_s, "actor position (FOLLOW_TARGET, or GLOBAL_POSITION_INT from another system)", |f| f.fix.is_some())?;
        let (actor, _) = self.est.at(self.veh.t).expect("a fix");
        if !inside(actor) {
            return Err(FlightError::Refused(format!("the actor is at world ({:.1}, {:.1}) m, outside the map", actor.x, actor.y)));
        }
        // A standing actor faces the way its beacon says, else away from the drone (so the
        // first shot is the back shot).
        let heading = |f: &Fly, actor: DVec2, drone: DVec3| f.actor_heading(actor, drone);
        // 3. Arm and take off, or take over.
        let mut takeoff_target = None;
        if !self.opts.no_arm {
            let h0 = heading(self, actor, d.pos);
            let start = self.env.start_position_for(actor, h0);
            let z = match self.opts.takeoff_alt {
                Some(a) => surface + a,
                None => start.z.max(surface + 1.0),
            }
            .min(cfg.max_altitude_m);
            self.log.push(self.row(-1.0, "takeoff", None, Some(actor)))?;
            match self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])? {
                MavResult::MAV_RESULT_ACCEPTED => {}
                r => return Err(FlightError::Vehicle(format!("arming refused ({r:?})"))),
            }
            // PX4 takes the takeoff altitude above mean sea level: home's, plus the climb from
            // home in the (ground-tied) world frame.
            let (_, _, home_amsl, home_local) = self.veh.home.expect("a home position");
            let home_z = self.frame.expect("a frame").to_world(home_local).z;
            let amsl = (home_amsl + (z - home_z)) as f32;
            match self.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl])? {
                MavResult::MAV_RESULT_ACCEPTED => {}
                r => return Err(FlightError::Vehicle(format!("takeoff refused ({r:?})"))),
            }
            let t_start = self.veh.t;
            loop {
                self.pump(Duration::from_millis(50))?;
                let d = self.drone().expect("a position");
                if (d.pos.z - z).abs() < 0.3 && d.vel.length() < 0.3 {
                    takeoff_target = Some(DVec3::new(d.pos.x, d.pos.y, z));
                    break;
                }
                if self.veh.t - t_start > cfg.takeoff_timeout_s {
                    return Err(FlightError::Vehicle(format!("the takeoff to {z:.1} m did not finish within {} s", cfg.takeoff_timeout_s)));
                }
            }
        }
        // Streams hover setpoints (at the takeoff's target, so the vehicle settles exactly where
        // `eval`'s episode starts the drone), then asks for the offboard mode.
        let hover = takeoff_target.unwrap_or(self.drone().expect("a position").pos);
        let dt_sp = 1.0 / cfg.setpoint_hz;
        let yaw0 = yaw_of_heading((actor - hover.truncate()).y.atan2((actor - hover.truncate()).x));
        let (mut last_sp, mut asked) = (f64::NEG_INFINITY, None::<f64>);
        let t_stream = self.veh.t;
        loop {
            let moved = self.pump(Duration::from_millis(20))?;
            if moved && self.veh.t >= last_sp + dt_sp - 1e-6 {
                // On a grid of the setpoint period, so telemetry at any rate gives the full rate.
                last_sp = if last_sp.is_finite() { (last_sp + dt_sp).max(self.veh.t - dt_sp) } else { self.veh.t };
                let t_ref = self.veh.t;
                let sp = self.send_setpoint(hover, DVec3::ZERO, DVec3::ZERO, yaw0, t_ref)?;
                self.log.push(self.row(-0.5, "stream", Some((sp.0, sp.1)), self.est.at(self.veh.t).map(|e| e.0)))?;
            }
            if self.mode() == Some(Mode::Offboard) && (self.autopilot() == Autopilot::Px4 || asked.is_some()) {
                break;
            }
            if self.veh.t - t_stream > 1.5 && asked.is_none_or(|t| self.veh.t - t > 1.0) {
                asked = Some(self.veh.t);
                // The mode command's ack arrives while setpoints keep streaming.
                let (main, sub) = self.autopilot().set_mode_params(Mode::Offboard);
                let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA { param1: 1.0, param2: main as f32, param3: sub as f32, command: MavCmd::MAV_CMD_DO_SET_MODE, target_system: VEHICLE_SYSID, target_component: 1, ..Default::default() });
                self.link.send(&msg)?;
            }
            if self.veh.t - t_stream > 15.0 {
                return Err(FlightError::Vehicle(format!("the vehicle did not enter {} within 15 s", self.autopilot().offboard_name())));
            }
        }
        self.film()
    }

    /// Filming in the offboard mode.
    fn film(&mut self) -> Result<(), FlightError> {
        let cfg = self.opts.cfg.clone();
        let sim = self.env.config().clone();
        let t0 = self.veh.t;
        let (actor, _) = self.est.at(t0).expect("a fix");
        let drone = self.drone().expect("a position");
        let heading = self.actor_heading(actor, drone.pos);
        self.env.begin_flight(actor, heading, drone);
        let mut policy = self.policy.take().expect("filming starts once");
        policy.reset(cinedrone_sim::eval::policy_seed(self.opts.seed, 0));
        let mut director = Director::start(policy)?;
        let (dt_sp, step_s, plan_every) = (1.0 / cfg.setpoint_hz, sim.time.step_s, 1.0 / sim.planner.replan_hz);
        let (mut next_decision, mut next_plan, mut last_sp, mut next_gimbal) = (0.0, 0.0, f64::NEG_INFINITY, 0.0);
        let mut lost_since: Option<f64> = None;
        let mut hover: Option<DVec3> = None;
        loop {
            let moved = match self.pump(Duration::from_millis(20)) {
                Ok(m) => m,
                Err(e) => {
                    self.report.filmed_s = self.veh.t - t0;
                    return Err(e);
                }
            };
            let t = self.veh.t - t0;
            // The pilot always wins: out of the offboard mode, we stop at once, for good.
            if self.mode() != Some(Mode::Offboard) {
                self.report.ended = Ended::Pilot;
                self.report.filmed_s = t;
                self.log.push(self.row(t, "end", None, None))?;
                return Ok(());
            }
            if !moved || self.veh.t < last_sp + dt_sp - 1e-6 {
                continue;
            }
            last_sp = if last_sp.is_finite() { (last_sp + dt_sp).max(self.veh.t - dt_sp) } else { self.veh.t };
            if let Some(d) = self.opts.duration_s
                && t >= d
            {
                self.report.ended = Ended::Duration;
                self.report.filmed_s = t;
                self.log.push(self.row(t, "end", None, None))?;
                match cfg.at_end {
                    AtEnd::Hold => self.set_mode(Mode::Hold)?,
                    AtEnd::Land => self.command(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN])?,
                };
                return Ok(());
            }
            let drone = self.drone().expect("a position");
            let fix_age = self.est.last_fix().map_or(f64::INFINITY, |f| self.veh.t - f);
            if fix_age > cfg.actor_timeout_s {
                // Actor lost: hover where we are, then the configured action.
                let since = *lost_since.get_or_insert(t);
                let at = *hover.get_or_insert(drone.pos);
                let yaw = yaw_of_heading(self.env.actor_pose().1);
                let sp = self.send_setpoint(at, DVec3::ZERO, DVec3::ZERO, yaw, self.veh.t)?;
                self.log.push(self.row(t, "hover", Some((sp.0, sp.1)), None))?;
                if t - since >= cfg.actor_lost_hover_s {
                    self.report.ended = Ended::ActorLost;
                    self.report.filmed_s = t;
                    match cfg.on_actor_lost {
                        OnActorLost::Hold => self.set_mode(Mode::Hold)?,
                        OnActorLost::Land => self.command(MavCmd::MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN])?,
                        OnActorLost::Rtl => self.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7])?,
                    };
                    self.log.push(self.row(t, "end", None, None))?;
                    return Ok(());
                }
                continue;
            }
            if lost_since.take().is_some() {
                // The feed is back: plan again from where we hover.
                hover = None;
                next_plan = t;
            }
            let (actor, _) = self.est.at(self.veh.t).expect("a fix");
            self.env.flight_tick(t, actor, drone);
            // The decision: asked on the tick it is due, it takes effect on that tick when the
            // director answers within DECISION_WAIT, else on the first tick after it answers.
            let mut answer = director.answer()?;
            if answer.is_none() && !director.busy && t >= next_decision - 1e-6 {
                next_decision += step_s;
                answer = director.ask(self.env.clone(), DECISION_WAIT)?;
                self.report.late_decisions += answer.is_none() as u32;
            }
            let mut row_decision = None;
            if let Some((shot, us)) = answer {
                row_decision = Some(us);
                self.decisions.push(us);
                self.env.decide(shot);
                self.report.shots.push(shot.name().into());
                self.announce(shot)?;
                next_plan = t;
            }
            let mut row_plan = None;
            let mut rejected = false;
            if t >= next_plan - 1e-6 {
                let clock = Instant::now();
                let (_, r) = self.env.replan_now();
                rejected = r;
                row_plan = Some(clock.elapsed().as_secs_f64() * 1e6);
                self.plans.push(row_plan.expect("set"));
                self.report.safety_rejections += r as u32;
                while next_plan <= t + 1e-6 {
                    next_plan += plan_every;
                }
            }
            // The setpoint for one tick ahead, which the vehicle's tracker aims at, as the
            // simulator's drone aims at the plan's next sample.
            let lead = sim.time.tick_s;
            let (p, v, a) = self.env.plan().sample(t + lead);
            let (feet, _) = self.env.actor_pose();
            let to_actor = feet - p.truncate();
            let yaw = yaw_of_heading(to_actor.y.atan2(to_actor.x));
            let (sp_p, sp_v, fenced) = self.send_setpoint(p, v, a, yaw, t0 + t + lead)?;
            if t >= next_gimbal {
                next_gimbal = t + 0.2;
                self.point_gimbal(drone.pos, feet)?;
            }
            let mut row = self.row(t, "film", Some((sp_p, sp_v)), Some(actor));
            row.decision_us = row_decision;
            row.plan_us = row_plan;
            row.safety_rejected = rejected;
            row.geofenced = fenced;
            self.log.push(row)?;
        }
    }

    /// The actor's heading (ENU, rad) at the start: of its motion when it walks, else the
    /// way its beacon says it faces, else away from the drone at `drone`.
    fn actor_heading(&self, actor: DVec2, drone: DVec3) -> f64 {
        let v = self.est.at(self.veh.t).map_or(DVec2::ZERO, |e| e.1);
        if v.length() > 0.3 {
            return v.y.atan2(v.x);
        }
        if let Some(h) = self.beacon_heading {
            return h;
        }
        let d = actor - drone.truncate();
        if d.length() > 1e-6 { d.y.atan2(d.x) } else { 0.0 }
    }

    /// Announces the shot (NAMED_VALUE_INT, for the log on the ground and `sitl`'s score).
    fn announce(&mut self, shot: Shot) -> Result<(), FlightError> {
        let msg = MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA { time_boot_ms: (self.veh.t * 1000.0) as u32, value: shot.index() as i32, name: SHOT_VALUE_NAME.into() });
        self.link.send(&msg)
    }

    /// Points the camera at the actor's centre with the gimbal protocol v2 (earth-frame yaw);
    /// the vehicle's yaw setpoint does the same for a camera without a gimbal.
    fn point_gimbal(&mut self, drone: DVec3, feet: DVec2) -> Result<(), FlightError> {
        let map = &self.env.geometry().world.map;
        let ground = {
            let h = map.height_at(feet);
            if h.is_finite() { h } else { 0.0 }
        };
        let centre = feet.extend(ground + self.env.config().actor.height * 0.5);
        let d = centre - drone;
        let pitch = d.z.atan2(d.truncate().length());
        let yaw = yaw_of_heading(d.y.atan2(d.x));
        let msg = MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(GIMBAL_MANAGER_SET_PITCHYAW_DATA {
            flags: GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME | GimbalManagerFlags::GIMBAL_MANAGER_FLAGS_YAW_LOCK,
            pitch: pitch as f32,
            yaw: yaw as f32,
            pitch_rate: f32::NAN,
            yaw_rate: f32::NAN,
            target_system: VEHICLE_SYSID,
            target_component: 1,
            gimbal_device_id: 0,
        });
        self.link.send(&msg)
    }
}
