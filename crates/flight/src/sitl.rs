//! `cinedrone sitl`: a MAVLink vehicle for testing without a drone. Behind PX4's (or
//! ArduPilot's) MAVLink interface runs the simulator: the drone follows setpoints with the
//! simulator's dynamics and limits (`Drone::track_reference`), collides by the simulator's
//! rule, and the actor walks the episode that `cinedrone eval --episodes 1 --seed S` has,
//! broadcast as FOLLOW_TARGET (with optional GPS noise) as a phone's "follow me" beacon would.
//!
//! Like a MAVLink router, it answers every peer that sends it a packet, so `fly`, pymavlink
//! and MAVSDK can all connect at once. The vehicle starts landed right below where `eval`'s
//! episode starts the drone; the actor's episode clock starts when offboard control begins,
//! and when the episode ends the flown frames are scored like `eval` (the record has the
//! fields of `eval --json`) and `sitl` exits.
//!
//! As PX4 does, it accepts OFFBOARD only once setpoints have streamed faster than 2 Hz for
//! more than a second, and falls back to HOLD on its own when they stop
//! (`offboard_loss_s`, 0.5 s by default; PX4's COM_OF_LOSS_T is 1 s).

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cinedrone_reward::step_reward;
use cinedrone_sim::drone::Drone;
use cinedrone_sim::eval::{episode_seed, summarize};
use cinedrone_sim::{Env, FrameRecord, Shot, StepInfo};
use cinedrone_world::{DVec2, DVec3, GeoRef};
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::frames::{LocalFrame, enu_to_ned, yaw_of_heading};
use crate::modes::{Autopilot, Mode};
use crate::{FlightError, MavMessage};

/// The vehicle's system id.
pub const VEHICLE_SYSID: u8 = 1;
/// The actor beacon's system id (a phone or tracker, another system on the link).
pub const BEACON_SYSID: u8 = 2;
/// The name of the NAMED_VALUE_INT with which `fly` announces its shot (0 back, 1 front,
/// 2 left, 3 right); a real autopilot ignores it, `sitl` scores the repetition count by it.
pub const SHOT_VALUE_NAME: &str = "shot";

/// How long after a step's start (s) a shot announcement still counts for that step.
const ANNOUNCE_SLACK_S: f64 = 0.5;

/// How `sitl` runs.
#[derive(Clone, Debug)]
pub struct SitlOptions {
    /// UDP address to listen on.
    pub listen: SocketAddr,
    /// Evaluation seed: the actor walks episode 0 of `eval --seed SEED`.
    pub seed: u64,
    /// Simulated seconds per wall second (default 1).
    pub speed: f64,
    /// Probability that a packet is dropped, each way (default 0).
    pub loss: f64,
    /// Latency added to every packet, each way, in s (default 0).
    pub latency_s: f64,
    /// Which flight stack to behave as.
    pub autopilot: Autopilot,
    /// Where the world lies on Earth.
    pub geo: GeoRef,
    /// FOLLOW_TARGET messages per simulated second (default 10).
    pub actor_rate_hz: f64,
    /// Standard deviation of the actor's GPS fixes per horizontal axis, in m (default 0).
    pub actor_noise_m: f64,
    /// Episode time (s) after which the actor beacon falls silent (a fault to test; default
    /// never).
    pub actor_feed_until_s: Option<f64>,
    /// Place the vehicle here (world x, y in m) instead of below the episode's start (a fault
    /// to test).
    pub start_at: Option<DVec2>,
    /// Simulated seconds without setpoints after which OFFBOARD falls back to HOLD (default 0.5).
    pub offboard_loss_s: f64,
    /// Wall seconds `sitl` keeps serving after the episode ended (default 2).
    pub linger_s: f64,
    /// Wall seconds to wait for offboard control to begin before giving up (default none).
    pub idle_timeout_s: Option<f64>,
    /// Where to write the evaluation record of the flown episode.
    pub record: Option<PathBuf>,
}

impl SitlOptions {
    /// Options with the defaults for `listen`, `seed`, PX4.
    pub fn new(listen: SocketAddr, seed: u64, geo: GeoRef) -> SitlOptions {
        SitlOptions {
            listen,
            seed,
            speed: 1.0,
            loss: 0.0,
            latency_s: 0.0,
            autopilot: Autopilot::Px4,
            geo,
            actor_rate_hz: 10.0,
            actor_noise_m: 0.0,
            actor_feed_until_s: None,
            start_at: None,
            offboard_loss_s: 0.5,
            linger_s: 2.0,
            idle_timeout_s: None,
            record: None,
        }
    }

    /// Checks the values; the error names the option.
    pub fn validate(&self) -> Result<(), FlightError> {
        let check = |field: &str, v: f64, lo: f64, hi: f64| cinedrone_world::Range::closed(lo, hi).check(v).map_err(|why| FlightError::invalid(field, why));
        check("--speed", self.speed, 0.01, 100.0)?;
        check("--loss", self.loss, 0.0, 0.9)?;
        check("--latency", self.latency_s * 1000.0, 0.0, 5000.0)?;
        check("--actor-rate", self.actor_rate_hz, 0.1, 100.0)?;
        check("--actor-noise", self.actor_noise_m, 0.0, 100.0)?;
        Ok(())
    }
}

/// Something that happened to the vehicle, for the record.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Event {
    /// Simulated time since boot (s).
    pub t: f64,
    /// Episode time (s), if the episode had begun.
    pub episode_t: Option<f64>,
    /// What: `armed`, `disarmed`, `mode`, `failsafe`, `collision`, `episode_start`, `episode_end`,
    /// `actor_feed_stopped`.
    pub kind: String,
    /// Details (the new mode, the sender's system id).
    pub detail: String,
}

/// How the run ended.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SitlOutcome {
    /// The record (the fields of `eval --json` plus `flight`), if the episode was flown.
    pub record: Option<serde_json::Value>,
    /// Events in order.
    pub events: Vec<Event>,
}

#[derive(Clone, Copy, Debug)]
struct Setpoint {
    p: Option<DVec3>,
    v: DVec3,
    a: DVec3,
    yaw: Option<f64>,
    /// Simulated time the setpoint is meant for (its `time_boot_ms`, or its arrival).
    t_ref: f64,
    /// Simulated time it arrived.
    t_recv: f64,
}

struct Episode {
    t0: f64,
    tick: usize,
    actor: cinedrone_sim::actor::Actor,
    frames: Vec<FrameRecord>,
    steps: Vec<StepInfo>,
    shot: Shot,
    done: bool,
}

/// The simulated vehicle.
struct Vehicle {
    drone: Drone,
    armed: bool,
    mode: Mode,
    landed: bool,
    home: DVec3,
    hold: DVec3,
    takeoff_z: f64,
    rtl_z: f64,
    yaw: f64,
    sp: Option<Setpoint>,
    sp_times: VecDeque<f64>,
    stream_since: Option<f64>,
    setpoints: u64,
}

struct Sitl<'a> {
    env: Env,
    opts: &'a SitlOptions,
    frame: LocalFrame,
    veh: Vehicle,
    ep: Option<Episode>,
    ep_actor: cinedrone_sim::actor::Actor,
    /// The shots `fly` announced, with the vehicle time of each decision.
    announced: Vec<(f64, Shot)>,
    tv: f64,
    socket: UdpSocket,
    /// Everyone who has sent us a packet (answered as a MAVLink router does).
    peers: Vec<SocketAddr>,
    rng: ChaCha8Rng,
    inbox: VecDeque<(Instant, Vec<u8>)>,
    outbox: VecDeque<(Instant, SocketAddr, Vec<u8>)>,
    seq: u8,
    beacon_seq: u8,
    intervals: Vec<(u32, f64, f64)>,
    events: Vec<Event>,
    started: Instant,
    record: Option<serde_json::Value>,
    ended_at: Option<Instant>,
    gimbal: Option<(f64, f64)>,
}

/// Message ids with their default intervals (s, simulated) and the next time due.
fn default_intervals(actor_rate_hz: f64) -> Vec<(u32, f64, f64)> {
    vec![
        (0, 1.0, 0.0),                   // HEARTBEAT
        (1, 1.0, 0.0),                   // SYS_STATUS
        (245, 1.0, 0.0),                 // EXTENDED_SYS_STATE
        (24, 0.2, 0.0),                  // GPS_RAW_INT
        (32, 0.05, 0.0),                 // LOCAL_POSITION_NED
        (33, 0.1, 0.0),                  // GLOBAL_POSITION_INT
        (30, 0.05, 0.0),                 // ATTITUDE
        (242, 2.0, 0.0),                 // HOME_POSITION
        (144, 1.0 / actor_rate_hz, 0.0), // FOLLOW_TARGET (from the beacon)
    ]
}

/// Runs the vehicle until the episode has been flown and `linger_s` has passed, or `stop` is
/// set. `on_listening` gets the bound address (useful with port 0).
pub fn run(env: Env, opts: &SitlOptions, stop: &AtomicBool, on_listening: impl FnOnce(SocketAddr)) -> Result<SitlOutcome, FlightError> {
    opts.validate()?;
    let socket = UdpSocket::bind(opts.listen).map_err(|e| FlightError::Link(format!("--listen {}: {e}", opts.listen)))?;
    socket.set_nonblocking(true).map_err(|e| FlightError::Link(e.to_string()))?;
    let local = socket.local_addr().map_err(|e| FlightError::Link(e.to_string()))?;
    let mut env = env;
    env.reset(episode_seed(opts.seed, 0));
    let map = &env.geometry().world.map;
    let start = env.drone_pos();
    let xy = opts.start_at.unwrap_or(start.truncate());
    let ground = {
        let h = map.height_at(xy);
        if h.is_finite() { h } else { 0.0 }
    };
    let radius = env.config().drone.radius;
    // Landed: the body's bottom on the surface below.
    let home = DVec3::new(xy.x, xy.y, ground + radius);
    let (lat, lon, alt) = opts.geo.to_geodetic(home);
    let frame = LocalFrame::from_home(&opts.geo, lat, lon, alt, DVec3::ZERO);
    let ep_actor = env.actor().clone();
    let veh = Vehicle {
        drone: Drone { pos: home, vel: DVec3::ZERO },
        armed: false,
        mode: Mode::Hold,
        landed: true,
        home,
        hold: home,
        takeoff_z: start.z,
        rtl_z: map.max_height() + 5.0,
        yaw: 0.0,
        sp: None,
        sp_times: VecDeque::new(),
        stream_since: None,
        setpoints: 0,
    };
    let mut s = Sitl {
        env,
        opts,
        frame,
        veh,
        ep: None,
        ep_actor,
        announced: vec![],
        tv: 0.0,
        socket,
        peers: vec![],
        rng: ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5171_u64),
        inbox: VecDeque::new(),
        outbox: VecDeque::new(),
        seq: 0,
        beacon_seq: 0,
        intervals: default_intervals(opts.actor_rate_hz),
        events: vec![],
        started: Instant::now(),
        record: None,
        ended_at: None,
        gimbal: None,
    };
    on_listening(local);
    s.main_loop(stop)?;
    Ok(SitlOutcome { record: s.record, events: s.events })
}

impl Sitl<'_> {
    fn main_loop(&mut self, stop: &AtomicBool) -> Result<(), FlightError> {
        let dt = self.env.config().time.tick_s;
        let mut buf = vec![0u8; 65536];
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let now = Instant::now();
            if let Some(end) = self.ended_at
                && now.duration_since(end).as_secs_f64() >= self.opts.linger_s
            {
                return Ok(());
            }
            if self.ep.is_none()
                && let Some(limit) = self.opts.idle_timeout_s
                && now.duration_since(self.started).as_secs_f64() > limit
            {
                return Err(FlightError::Vehicle(format!("no offboard control began within {limit} s")));
            }
            // Receive everything waiting; loss and latency apply here.
            loop {
                match self.socket.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        if !self.peers.contains(&from) {
                            self.peers.push(from);
                        }
                        if self.opts.loss > 0.0 && self.rng.random::<f64>() < self.opts.loss {
                            continue;
                        }
                        self.inbox.push_back((now + Duration::from_secs_f64(self.opts.latency_s), buf[..n].to_vec()));
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    // ICMP "port unreachable" from a peer that went away: ignore.
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused || e.kind() == std::io::ErrorKind::ConnectionReset => continue,
                    Err(e) => return Err(FlightError::Link(format!("receive: {e}"))),
                }
            }
            while self.inbox.front().is_some_and(|(due, _)| *due <= now) {
                let (_, bytes) = self.inbox.pop_front().expect("checked");
                let mut reader = MavlinkReader::new(&bytes[..]);
                while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
                    self.handle(h, m);
                }
            }
            // Physics up to the simulated time the wall clock has reached.
            let target = now.duration_since(self.started).as_secs_f64() * self.opts.speed;
            while self.tv + dt <= target + 1e-9 {
                self.tick(dt)?;
            }
            self.telemetry(target);
            let now = Instant::now();
            while self.outbox.front().is_some_and(|(due, _, _)| *due <= now) {
                let (_, to, bytes) = self.outbox.pop_front().expect("checked");
                let _ = self.socket.send_to(&bytes, to);
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    /// Queues `msg` to every peer, from the vehicle (or the beacon).
    fn send(&mut self, msg: &MavMessage, beacon: bool) {
        let header = if beacon {
            self.beacon_seq = self.beacon_seq.wrapping_add(1);
            MavHeader { system_id: BEACON_SYSID as u32, component_id: 1, sequence: self.beacon_seq }
        } else {
            self.seq = self.seq.wrapping_add(1);
            MavHeader { system_id: VEHICLE_SYSID as u32, component_id: 1, sequence: self.seq }
        };
        let mut bytes = vec![];
        if mavlink::write_v2_msg(&mut bytes, header, msg).is_err() {
            return;
        }
        let due = Instant::now() + Duration::from_secs_f64(self.opts.latency_s);
        for i in 0..self.peers.len() {
            if self.opts.loss > 0.0 && self.rng.random::<f64>() < self.opts.loss {
                continue;
            }
            self.outbox.push_back((due, self.peers[i], bytes.clone()));
        }
    }

    fn event(&mut self, kind: &str, detail: String) {
        let episode_t = self.ep.as_ref().map(|e| self.tv - e.t0);
        self.events.push(Event { t: self.tv, episode_t, kind: kind.into(), detail });
    }

    fn set_mode(&mut self, mode: Mode, by: &str) {
        if self.veh.mode == mode {
            return;
        }
        let p = self.veh.drone.pos;
        match mode {
            Mode::Hold | Mode::Position => self.veh.hold = p,
            Mode::Takeoff => self.veh.hold = DVec3::new(p.x, p.y, self.veh.takeoff_z.max(p.z)),
            Mode::Rtl => self.veh.rtl_z = self.veh.rtl_z.max(p.z),
            _ => {}
        }
        self.veh.mode = mode;
        self.event("mode", format!("{mode:?} by {by}"));
        // A mode change is announced at once, as PX4 does, so the companion sees it.
        self.send_heartbeat();
    }

    fn ack(&mut self, command: MavCmd, result: MavResult) {
        self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result }), false);
    }

    fn stream_ok(&self) -> bool {
        let recent = self.veh.sp_times.iter().filter(|t| self.tv - **t <= 1.0).count();
        self.veh.stream_since.is_some_and(|s| self.tv - s > 1.0) && recent > 2
    }

    fn handle(&mut self, h: MavHeader, m: MavMessage) {
        let by = format!("system {} component {}", h.system_id, h.component_id);
        match m {
            MavMessage::COMMAND_LONG(c) => self.command(c, &by),
            // PX4 and ArduPilot still take the deprecated SET_MODE; QGroundControl sends it.
            #[allow(deprecated)]
            MavMessage::SET_MODE(sm) => {
                if let Some(mode) = self.opts.autopilot.mode_of(sm.custom_mode) {
                    self.request_mode(mode, &by);
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => self.setpoint(&sp),
            MavMessage::NAMED_VALUE_INT(nv) if nv.name.to_str().map(|s| s.trim_end_matches('\0')) == Ok(SHOT_VALUE_NAME) => {
                // A value that names no shot is a peer's mistake: not announced, not fatal.
                if let Some(shot) = usize::try_from(nv.value).ok().and_then(|i| Shot::try_from(i).ok()) {
                    let stamped = nv.time_boot_ms as f64 / 1000.0;
                    let t = if nv.time_boot_ms > 0 && (stamped - self.tv).abs() < 2.0 { stamped } else { self.tv };
                    self.announced.push((t, shot));
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                let tc1 = (self.tv * 1e9) as i64;
                self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA { tc1, ts1: t.ts1 }), false);
            }
            MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(g) => self.gimbal = Some((g.pitch as f64, g.yaw as f64)),
            _ => {}
        }
    }

    /// A mode asked for by a command or SET_MODE; offboard only with a live setpoint stream.
    fn request_mode(&mut self, mode: Mode, by: &str) -> MavResult {
        match mode {
            Mode::Offboard => {
                if !self.veh.armed || self.veh.landed {
                    return MavResult::MAV_RESULT_DENIED;
                }
                if !self.stream_ok() {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
            }
            Mode::Takeoff if !self.veh.armed => return MavResult::MAV_RESULT_DENIED,
            _ => {}
        }
        self.set_mode(mode, by);
        MavResult::MAV_RESULT_ACCEPTED
    }

    // The deprecated commands are still what older ground stations and MAVSDK send.
    #[allow(deprecated)]
    fn command(&mut self, c: COMMAND_LONG_DATA, by: &str) {
        use MavCmd::*;
        let result = match c.command {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 >= 0.5 {
                    if self.veh.armed {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else if self.veh.landed {
                        self.veh.armed = true;
                        self.event("armed", by.to_string());
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    }
                } else if self.veh.landed || c.param2 == 21196.0 {
                    self.veh.armed = false;
                    self.event("disarmed", by.to_string());
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MAV_CMD_NAV_TAKEOFF => {
                if !self.veh.armed {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    // param7 is the altitude above mean sea level; NaN takes the default (the
                    // height of the episode's start).
                    if c.param7.is_finite() {
                        self.veh.takeoff_z = c.param7 as f64 - self.opts.geo.alt;
                    }
                    self.veh.landed = false;
                    self.set_mode(Mode::Takeoff, by);
                    MavResult::MAV_RESULT_ACCEPTED
                }
            }
            MAV_CMD_NAV_LAND => {
                self.set_mode(Mode::Land, by);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                self.set_mode(Mode::Rtl, by);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_DO_SET_MODE => match self.opts.autopilot.mode_of_params(c.param2 as u32, c.param3 as u32) {
                Some(Mode::Takeoff) if self.veh.landed && self.veh.armed => {
                    self.veh.landed = false;
                    self.request_mode(Mode::Takeoff, by)
                }
                Some(mode) => self.request_mode(mode, by),
                None => MavResult::MAV_RESULT_UNSUPPORTED,
            },
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let us = c.param2 as f64;
                match self.intervals.iter_mut().find(|e| e.0 == id) {
                    Some(e) => {
                        e.1 = if us < 0.0 {
                            f64::INFINITY
                        } else if us == 0.0 {
                            default_intervals(self.opts.actor_rate_hz).iter().find(|d| d.0 == id).map_or(1.0, |d| d.1)
                        } else {
                            (us / 1e6).max(0.01)
                        };
                        e.2 = self.tv;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MAV_CMD_REQUEST_MESSAGE => {
                if self.send_by_id(c.param1 as u32) {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                }
            }
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.send_by_id(148);
                MavResult::MAV_RESULT_ACCEPTED
            }
            MAV_CMD_GET_HOME_POSITION => {
                self.send_by_id(242);
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.ack(c.command, result);
    }

    fn setpoint(&mut self, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            return;
        }
        let m = sp.type_mask;
        let ignore = |f: PositionTargetTypemask| m.contains(f);
        use PositionTargetTypemask as T;
        let w = |x: f32, y: f32, z: f32| crate::frames::ned_to_enu(DVec3::new(x as f64, y as f64, z as f64));
        let p = (!ignore(T::POSITION_TARGET_TYPEMASK_X_IGNORE)).then(|| self.frame.to_world(DVec3::new(sp.x as f64, sp.y as f64, sp.z as f64)));
        let v = if ignore(T::POSITION_TARGET_TYPEMASK_VX_IGNORE) { DVec3::ZERO } else { w(sp.vx, sp.vy, sp.vz) };
        let a = if ignore(T::POSITION_TARGET_TYPEMASK_AX_IGNORE) { DVec3::ZERO } else { w(sp.afx, sp.afy, sp.afz) };
        let yaw = (!ignore(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE)).then_some(sp.yaw as f64);
        // A setpoint stamped ahead of (or a little behind) our clock is meant for that time.
        let stamped = sp.time_boot_ms as f64 / 1000.0;
        let t_ref = if sp.time_boot_ms > 0 && (stamped - self.tv).abs() < 1.0 { stamped } else { self.tv };
        let values = [p.map_or(0.0, |p| p.length()), v.length(), a.length()];
        if values.iter().any(|x| !x.is_finite()) {
            return;
        }
        self.veh.sp = Some(Setpoint { p, v, a, yaw, t_ref, t_recv: self.tv });
        self.veh.setpoints += 1;
        if self.veh.sp_times.back().is_none_or(|t| self.tv - t > 0.5) {
            self.veh.stream_since = Some(self.tv);
        }
        self.veh.sp_times.push_back(self.tv);
        while self.veh.sp_times.front().is_some_and(|t| self.tv - t > 1.0) {
            self.veh.sp_times.pop_front();
        }
    }

    /// One physics tick of `dt` simulated seconds.
    fn tick(&mut self, dt: f64) -> Result<(), FlightError> {
        let cfg = self.env.config().clone();
        let geo = self.env.geometry().clone();
        let ground = |p: DVec3| {
            let h = geo.world.map.height_at(p.truncate());
            (if h.is_finite() { h } else { 0.0 }) + cfg.drone.radius
        };
        // The vehicle's own failsafe: setpoints stopped in offboard.
        if self.veh.mode == Mode::Offboard && self.veh.sp.is_none_or(|s| self.tv - s.t_recv > self.opts.offboard_loss_s) {
            let last = self.veh.sp.map_or(f64::NAN, |s| s.t_recv);
            self.event("failsafe", format!("no setpoint for {} s (the last at {last:.2} s): HOLD", self.opts.offboard_loss_s));
            self.set_mode(Mode::Hold, "failsafe");
        }
        // The episode begins when offboard control does.
        if self.ep.is_none() && self.veh.mode == Mode::Offboard {
            self.ep = Some(Episode { t0: self.tv, tick: 0, actor: self.ep_actor.clone(), frames: vec![], steps: vec![], shot: Shot::Back, done: false });
            self.event("episode_start", String::new());
        }
        let p = self.veh.drone.pos;
        let zero = DVec3::ZERO;
        let (p_ref, v_ref, a_ref) = if !self.veh.armed || self.veh.landed {
            (p, zero, zero)
        } else {
            match self.veh.mode {
                Mode::Offboard => {
                    let sp = self.veh.sp.expect("offboard has a setpoint");
                    let tau = (self.tv + dt - sp.t_ref).clamp(0.0, 0.5);
                    let pr = sp.p.map_or(p + sp.v * dt, |q| q + sp.v * tau + sp.a * (0.5 * tau * tau));
                    if let Some(y) = sp.yaw {
                        self.veh.yaw = y;
                    }
                    (pr, sp.v + sp.a * tau, sp.a)
                }
                Mode::Hold | Mode::Position | Mode::Manual | Mode::Takeoff => (self.veh.hold, zero, zero),
                Mode::Land => {
                    let down = DVec3::new(0.0, 0.0, -1.0);
                    (DVec3::new(self.veh.hold.x, self.veh.hold.y, p.z - 1.0 * dt), down, zero)
                }
                Mode::Rtl => {
                    let home = self.veh.home;
                    let z = self.veh.rtl_z;
                    if (p.truncate() - home.truncate()).length() > 0.5 {
                        if p.z < z - 0.5 { (DVec3::new(p.x, p.y, z), zero, zero) } else { (DVec3::new(home.x, home.y, z), zero, zero) }
                    } else {
                        (DVec3::new(home.x, home.y, p.z - 1.0 * dt), DVec3::new(0.0, 0.0, -1.0), zero)
                    }
                }
            }
        };
        if self.veh.armed && !self.veh.landed {
            self.veh.drone.track_reference(p_ref, v_ref, a_ref, dt, &cfg.drone);
            let g = ground(self.veh.drone.pos);
            if self.veh.drone.pos.z < g {
                self.veh.drone.pos.z = g;
                self.veh.drone.vel.z = self.veh.drone.vel.z.max(0.0);
            }
            if self.veh.mode == Mode::Takeoff && (self.veh.drone.pos.z - self.veh.hold.z).abs() < 0.1 && self.veh.drone.vel.length() < 0.3 {
                self.set_mode(Mode::Hold, "takeoff complete");
            }
            if matches!(self.veh.mode, Mode::Land | Mode::Rtl) && self.veh.drone.pos.z - g < 0.05 && self.veh.drone.vel.z.abs() < 0.5 {
                self.veh.landed = true;
                self.veh.armed = false;
                self.veh.drone.vel = DVec3::ZERO;
                self.event("disarmed", "landed".into());
            }
            let v = self.veh.drone.vel.truncate();
            if self.veh.sp.is_none_or(|s| s.yaw.is_none()) && v.length() > 0.3 {
                self.veh.yaw = yaw_of_heading(v.y.atan2(v.x));
            }
        }
        self.tv += dt;
        self.episode_tick(dt)?;
        Ok(())
    }

    /// Walks the actor and records the frame, as `Env::step` does each tick.
    fn episode_tick(&mut self, dt: f64) -> Result<(), FlightError> {
        let Some(mut ep) = self.ep.take() else { return Ok(()) };
        if ep.done {
            self.ep = Some(ep);
            return Ok(());
        }
        let cfg = self.env.config().clone();
        let n = cfg.time.frames_per_step();
        let t_ep = ep.tick as f64 * dt;
        {
            let geo = self.env.geometry();
            ep.actor.step(&geo.world.map, &geo.walk, &cfg.actor, t_ep + dt, dt);
        }
        ep.tick += 1;
        let frame = self.env.frame_at(t_ep + dt, self.veh.drone.pos, ep.actor.pos, ep.actor.heading);
        let collision = frame.metrics.collision;
        ep.frames.push(frame);
        if collision {
            self.events.push(Event { t: self.tv, episode_t: Some(t_ep + dt), kind: "collision".into(), detail: format!("{:?}", self.veh.drone.pos) });
        }
        if collision || ep.tick.is_multiple_of(n) {
            // The step's shot: the last one `fly` decided before a little after the step began
            // (its clock and ours differ by a telemetry period or so).
            let step_start = ep.t0 + (((ep.tick - 1) / n) * n) as f64 * dt;
            ep.shot = self.announced.iter().rev().find(|(t, _)| *t <= step_start + ANNOUNCE_SLACK_S).map_or(Shot::Back, |a| a.1);
            let prev = ep.steps.last().map_or(Shot::Back, |s| s.shot);
            let frames = std::mem::take(&mut ep.frames);
            let metrics: Vec<_> = frames.iter().map(|f| f.metrics).collect();
            let count = ep.steps.last().map_or(1, |s| if s.shot == ep.shot { s.count + 1 } else { 1 });
            let reward = step_reward(&cfg.reward, &metrics, count);
            let switched = ep.shot != prev;
            ep.steps.push(StepInfo { step: ep.steps.len() as u32 + 1, shot: ep.shot, prev_shot: prev, count, switched, switch_180: switched && prev.opposite(ep.shot), reward, safety_interventions: 0, frames });
            if collision || ep.steps.len() >= cfg.time.steps_per_episode as usize {
                ep.done = true;
            }
        }
        let done = ep.done;
        self.ep = Some(ep);
        if done {
            self.finish()?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), FlightError> {
        let ep = self.ep.as_ref().expect("an episode");
        let world = self.env.geometry().world.name.clone();
        let rec = summarize(&self.env, &world, "flown", std::slice::from_ref(&ep.steps), self.opts.seed);
        let mut v = serde_json::to_value(&rec).map_err(|e| FlightError::Vehicle(e.to_string()))?;
        let shots: Vec<&str> = ep.steps.iter().map(|s| s.shot.name()).collect();
        let flight = serde_json::json!({
            "autopilot": self.opts.autopilot,
            "speed": self.opts.speed,
            "loss": self.opts.loss,
            "latency_ms": self.opts.latency_s * 1000.0,
            "actor_noise_m": self.opts.actor_noise_m,
            "actor_rate_hz": self.opts.actor_rate_hz,
            "setpoints_received": self.veh.setpoints,
            "last_setpoint_s": self.veh.sp.map(|s| s.t_recv),
            "offboard_started_s": ep.t0,
            "shots": shots,
            "step_rewards": ep.steps.iter().map(|s| s.reward.total).collect::<Vec<_>>(),
            "gimbal_commanded": self.gimbal.is_some(),
        });
        v.as_object_mut().expect("a record is an object").insert("flight".into(), flight);
        self.event("episode_end", String::new());
        let events = serde_json::to_value(&self.events).unwrap_or_default();
        v.as_object_mut().expect("object").insert("events".into(), events);
        if let Some(path) = &self.opts.record {
            let text = serde_json::to_string_pretty(&v).map_err(|e| FlightError::Vehicle(e.to_string()))? + "\n";
            cinedrone_world::file::atomic_write(path, |w| std::io::Write::write_all(w, text.as_bytes())).map_err(|e| FlightError::Io { path: path.clone(), source: std::io::Error::other(e.to_string()) })?;
        }
        self.record = Some(v);
        self.ended_at = Some(Instant::now());
        Ok(())
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.veh.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if self.veh.mode == Mode::Offboard {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.opts.autopilot.custom_mode(self.veh.mode),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.opts.autopilot.mav_autopilot(),
            base_mode: base,
            system_status: if self.veh.armed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY },
            mavlink_version: 3,
        })
    }

    fn send_heartbeat(&mut self) {
        let hb = self.heartbeat();
        self.send(&hb, false);
    }

    /// The vehicle's state extrapolated to simulated time `t`.
    fn state_at(&self, t: f64) -> (DVec3, DVec3) {
        let d = self.veh.drone;
        if !self.veh.armed || self.veh.landed {
            return (d.pos, DVec3::ZERO);
        }
        (d.pos + d.vel * (t - self.tv).clamp(0.0, 0.2), d.vel)
    }

    /// Sends message `id` now, if it is one we produce.
    fn send_by_id(&mut self, id: u32) -> bool {
        // Telemetry between physics ticks is stamped with the wall clock's simulated time and
        // extrapolated to it, so positions stream at their own rate.
        let t = self.tv.max(self.started.elapsed().as_secs_f64() * self.opts.speed);
        let ms = (t * 1000.0) as u32;
        let (pos, vel) = self.state_at(t);
        let local = self.frame.to_local(pos);
        let vned = enu_to_ned(vel);
        let (lat, lon, alt) = self.opts.geo.to_geodetic(pos);
        let home = self.veh.home;
        let (hlat, hlon, halt) = self.opts.geo.to_geodetic(home);
        let deg = |x: f64| (x * 1e7).round() as i32;
        let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS;
        let msg = match id {
            0 => self.heartbeat(),
            1 => MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: sensors,
                onboard_control_sensors_enabled: sensors,
                onboard_control_sensors_health: sensors,
                load: 300,
                voltage_battery: 16_200,
                current_battery: -1,
                battery_remaining: 90,
                ..Default::default()
            }),
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if self.veh.landed {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if self.veh.mode == Mode::Takeoff {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else if self.veh.mode == Mode::Land {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                },
            }),
            24 => MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: (t * 1e6) as u64,
                lat: deg(lat),
                lon: deg(lon),
                alt: (alt * 1000.0) as i32,
                eph: 80,
                epv: 120,
                vel: (vel.truncate().length() * 100.0) as u16,
                cog: 0,
                fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                satellites_visible: 14,
            }),
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { time_boot_ms: ms, x: local.x as f32, y: local.y as f32, z: local.z as f32, vx: vned.x as f32, vy: vned.y as f32, vz: vned.z as f32 }),
            33 => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: ms,
                lat: deg(lat),
                lon: deg(lon),
                alt: (alt * 1000.0) as i32,
                relative_alt: ((pos.z - home.z) * 1000.0) as i32,
                vx: (vned.x * 100.0) as i16,
                vy: (vned.y * 100.0) as i16,
                vz: (vned.z * 100.0) as i16,
                hdg: ((self.veh.yaw.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
            }),
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms: ms, roll: 0.0, pitch: 0.0, yaw: self.veh.yaw as f32, ..Default::default() }),
            242 => MavMessage::HOME_POSITION(HOME_POSITION_DATA { latitude: deg(hlat), longitude: deg(hlon), altitude: (halt * 1000.0) as i32, x: 0.0, y: 0.0, z: 0.0, q: [1.0, 0.0, 0.0, 0.0], ..Default::default() }),
            49 => MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA { latitude: deg(hlat), longitude: deg(hlon), altitude: (halt * 1000.0) as i32 }),
            148 => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                flight_sw_version: 0x010e_00ff,
                uid: 0x0C1D_E0D0_0001,
                ..Default::default()
            }),
            _ => return false,
        };
        self.send(&msg, false);
        true
    }

    fn telemetry(&mut self, now_v: f64) {
        for i in 0..self.intervals.len() {
            let (id, every, due) = self.intervals[i];
            if !every.is_finite() || now_v < due {
                continue;
            }
            self.intervals[i].2 = if now_v - due > every { now_v + every } else { due + every };
            if id == 144 {
                self.send_actor(now_v);
            } else {
                self.send_by_id(id);
            }
        }
    }

    /// The actor beacon's FOLLOW_TARGET: where the actor is (standing at its start until the
    /// episode begins), with GPS noise.
    fn send_actor(&mut self, now_v: f64) {
        let (actor, t_ep) = match &self.ep {
            Some(ep) if ep.done => return,
            Some(ep) => (&ep.actor, Some(now_v - ep.t0)),
            None => (&self.ep_actor, None),
        };
        if let (Some(until), Some(t)) = (self.opts.actor_feed_until_s, t_ep)
            && t > until
        {
            if !self.events.iter().any(|e| e.kind == "actor_feed_stopped") {
                self.event("actor_feed_stopped", String::new());
            }
            return;
        }
        let vel = if t_ep.is_some() { actor.vel } else { DVec2::ZERO };
        // Where the actor is now, between physics ticks (as a GPS fix is of the present).
        let mut p = actor.pos + vel * (now_v - self.tv).clamp(0.0, 0.2);
        let sigma = self.opts.actor_noise_m;
        if sigma > 0.0 {
            let n = Normal::new(0.0, sigma).expect("a valid sigma");
            p += DVec2::new(n.sample(&mut self.rng), n.sample(&mut self.rng));
        }
        let ground = {
            let h = self.env.geometry().world.map.height_at(actor.pos);
            if h.is_finite() { h } else { 0.0 }
        };
        let (lat, lon, alt) = self.opts.geo.to_geodetic(p.extend(ground));
        // The fix's own accuracy, as a phone's GPS states it: 1 cm for the exact feed.
        let var = (sigma * sigma).max(1e-4) as f32;
        let msg = MavMessage::FOLLOW_TARGET(FOLLOW_TARGET_DATA {
            timestamp: (now_v * 1000.0) as u64,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: alt as f32,
            vel: [vel.y as f32, vel.x as f32, 0.0],
            // The heading as the phone's compass gives it (NED yaw as a quaternion), which
            // tells which way a standing actor faces.
            attitude_q: {
                let yaw = yaw_of_heading(actor.heading);
                [(yaw * 0.5).cos() as f32, 0.0, 0.0, (yaw * 0.5).sin() as f32]
            },
            position_cov: [var, var, var],
            est_capabilities: 0b111,
            ..Default::default()
        });
        self.send(&msg, true);
    }
}
