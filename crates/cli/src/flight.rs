//! `cinedrone fly` and `cinedrone sitl`: flying the director on a MAVLink vehicle, and a
//! MAVLink vehicle to fly it on. The flight crate does the work; this resolves flags and the
//! config file (`[fly]` beside the simulator's tables) and prints what happened.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail, ensure};
use cinedrone_flight::fly::{FlyConfig, FlyOptions};
use cinedrone_flight::modes::Autopilot;
use cinedrone_flight::sitl::SitlOptions;
use cinedrone_world::{DVec2, GeoRef, geo::DEFAULT_ORIGIN};
use clap::Args;

use crate::common::{load_world, make_env, policy_factory};

/// `cinedrone sitl` arguments.
#[derive(Args)]
pub struct SitlArgs {
    /// World: a built-in name, NAME@SEED, or a NAME.world.toml file.
    #[arg(long)]
    world: String,
    /// Route the actor walks (`roam` to roam).
    #[arg(long)]
    route: String,
    /// Where to listen: udp:ADDR:PORT. Every peer that sends a packet is answered.
    #[arg(long, default_value = "udp:127.0.0.1:14540")]
    listen: String,
    /// Evaluation seed: the actor walks the episode `eval --episodes 1 --seed S` has.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Share of packets dropped, each way (0-0.9).
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Latency added to every packet, each way, in ms.
    #[arg(long, default_value_t = 0.0)]
    latency: f64,
    /// Which flight stack to behave as: px4 or ardupilot.
    #[arg(long, default_value = "px4", value_parser = parse_autopilot)]
    autopilot: Autopilot,
    /// Write the evaluation record of what flew (the fields of `eval --json`) here.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Config file (TOML): the simulator's tables.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Actor beacon (FOLLOW_TARGET) messages per second.
    #[arg(long, default_value_t = 10.0)]
    actor_rate: f64,
    /// Standard deviation of the actor's GPS fixes per axis, in m.
    #[arg(long, default_value_t = 0.0)]
    actor_noise: f64,
    /// Stop the actor beacon this many seconds into the episode (a fault to test).
    #[arg(long)]
    actor_feed_until: Option<f64>,
    /// Place the vehicle at world X,Y (m) instead of below the episode's start (a fault to test).
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    start_at: Option<String>,
    /// Where the world's (0, 0, 0) lies, LAT,LON,ALT (default: the world's [geo], else PX4 SITL's home).
    #[arg(long, value_parser = parse_origin)]
    origin: Option<GeoRef>,
    /// Give up (exit 2) if offboard control has not begun after this many wall seconds.
    #[arg(long)]
    timeout: Option<f64>,
}

/// `cinedrone fly` arguments.
#[derive(Args)]
pub struct FlyArgs {
    /// The vehicle: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    connect: String,
    /// The pre-mapped world: a NAME.world.toml (with its [geo] reference), or a built-in.
    #[arg(long)]
    world: String,
    /// The director: a trained model (DIR or DIR/model.safetensors) or back, front, left, right, random.
    #[arg(long)]
    policy: String,
    /// Config file (TOML): the simulator's tables and [fly].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write DIR/flight.jsonl (a row per control tick) and DIR/summary.json.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Takeoff height above the ground, m (default: where `eval` starts the drone).
    #[arg(long)]
    takeoff_alt: Option<f64>,
    /// Take over a vehicle already hovering instead of arming and taking off.
    #[arg(long)]
    no_arm: bool,
    /// Seconds of filming (default: until the actor feed ends).
    #[arg(long)]
    duration: Option<f64>,
    /// Seed of a random policy's draws (as `eval`'s episode 0 of this seed).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where the world's (0, 0, 0) lies, LAT,LON,ALT (default: the world's [geo], else PX4 SITL's home).
    #[arg(long, value_parser = parse_origin)]
    origin: Option<GeoRef>,
}

fn parse_autopilot(s: &str) -> Result<Autopilot, String> {
    Autopilot::parse(s).ok_or_else(|| format!("{s:?}: expected px4 or ardupilot"))
}

fn parse_origin(s: &str) -> Result<GeoRef, String> {
    GeoRef::parse(s).map_err(|e| e.to_string())
}

/// The simulator's config and the `[fly]` table of an optional config file.
fn load_configs(file: Option<&PathBuf>) -> Result<(cinedrone_sim::Config, FlyConfig)> {
    let Some(path) = file else { return Ok((cinedrone_sim::Config::default(), FlyConfig::default())) };
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut table: toml::Table = cinedrone_world::file::from_toml(&text).map_err(|(field, reason)| anyhow::anyhow!("{}: {field}: {reason}", path.display()))?;
    let fly: FlyConfig = match table.remove("fly") {
        None => FlyConfig::default(),
        Some(toml::Value::Table(t)) => cinedrone_agent::config::table_into(t, "fly", Some(path))?,
        Some(_) => bail!("{}: fly: must be a table", path.display()),
    };
    fly.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let rest = toml::to_string(&table).expect("a table serialises");
    let sim = cinedrone_agent::TrainConfig::from_toml(&rest, Some(path))?.sim;
    Ok((sim, fly))
}

fn parse_xy(s: &str) -> Result<DVec2> {
    let v: Vec<f64> = s.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().with_context(|| format!("--start-at {s:?}: expected X,Y in metres"))?;
    if v.len() != 2 || !v.iter().all(|x| x.is_finite()) {
        bail!("--start-at {s:?}: expected X,Y in metres");
    }
    Ok(DVec2::new(v[0], v[1]))
}

/// Runs `cinedrone sitl`.
pub fn sitl(a: SitlArgs) -> Result<()> {
    let listen = a.listen.strip_prefix("udp:").with_context(|| format!("--listen {}: expected udp:ADDR:PORT", a.listen))?;
    let listen: std::net::SocketAddr = listen.parse().with_context(|| format!("--listen {}: expected udp:ADDR:PORT", a.listen))?;
    let world = load_world(&a.world)?;
    let geo = a.origin.or(world.geo).unwrap_or(DEFAULT_ORIGIN);
    let (cfg, _) = load_configs(a.config.as_ref())?;
    let env = make_env(world, cfg, Some(&a.route))?;
    let mut opts = SitlOptions::new(listen, a.seed, geo);
    opts.speed = a.speed;
    opts.loss = a.loss;
    opts.latency_s = a.latency / 1000.0;
    opts.autopilot = a.autopilot;
    opts.record = a.record.clone();
    opts.actor_rate_hz = a.actor_rate;
    opts.actor_noise_m = a.actor_noise;
    opts.actor_feed_until_s = a.actor_feed_until;
    opts.start_at = a.start_at.as_deref().map(parse_xy).transpose()?;
    opts.idle_timeout_s = a.timeout;
    let stop = AtomicBool::new(false);
    let out = cinedrone_flight::sitl::run(env, &opts, &stop, |addr| {
        eprintln!("sitl: {:?} vehicle on udp:{addr} (world {}, route {}, seed {}, speed {}x)", a.autopilot, a.world, a.route, a.seed, a.speed);
    })?;
    match &out.record {
        Some(r) => {
            println!("flown: {} steps, reward per step {:.4}, collisions {}, shots {}", r["decisions"], r["mean_reward_per_step"].as_f64().unwrap_or(f64::NAN), r["collision_rate"], r["flight"]["shots"]);
            if let Some(p) = &a.record {
                println!("wrote {}", p.display());
            }
        }
        None => println!("no episode was flown"),
    }
    Ok(())
}

/// Runs `cinedrone fly`.
pub fn fly(a: FlyArgs) -> Result<()> {
    if a.policy == "oracle" {
        bail!("--policy oracle: the oracle searches the simulator's future, which a real flight does not have; use a trained model or a fixed shot");
    }
    let world = load_world(&a.world)?;
    let geo = a.origin.or(world.geo).unwrap_or(DEFAULT_ORIGIN);
    let (mut cfg, fly_cfg) = load_configs(a.config.as_ref())?;
    cfg.planner.safety_margin_m = cfg.planner.safety_margin_m.max(fly_cfg.safety_margin_m);
    let policy = policy_factory(&a.policy)?();
    let env = make_env(world, cfg, Some("roam"))?;
    let opts = FlyOptions { connect: a.connect.clone(), duration_s: a.duration, takeoff_alt: a.takeoff_alt, no_arm: a.no_arm, seed: a.seed, geo, cfg: fly_cfg };
    let stop = AtomicBool::new(false);
    eprintln!("fly: connecting to {}", a.connect);
    let report = cinedrone_flight::fly::run(env, policy, &opts, a.log.as_deref(), &stop)?;
    let us = |v: Option<(f64, f64)>| v.map_or("-".into(), |(m, p)| format!("median {m:.0} µs, p99 {p:.0} µs"));
    println!("ended: {:?} after {:.1} s of filming; shots {}", report.ended, report.filmed_s, report.shots.join(","));
    println!("decision (crop + policy): {}, {} late (on the director's thread; the setpoints streamed on); plan (CHOMP + safety): {}", us(report.decision_us), report.late_decisions, us(report.plan_us));
    println!("setpoints {}, geofenced {}, safety rejections {}; link: {} received, {} lost, {} sent", report.setpoints, report.geofenced, report.safety_rejections, report.link.received, report.link.lost, report.link.sent);
    if let Some(d) = &a.log {
        println!("wrote {}/flight.jsonl, {}/summary.json", d.display(), d.display());
    }
    Ok(())
}

/// The filmed part of a flight log (`fly --log DIR`) as the steps of an episode, so `map` and
/// `film` draw and render a real flight as they do a simulated one: each logged tick's vehicle
/// position and actor estimate become a frame scored by `Env::frame_at`, grouped into the
/// decision steps of the config, each with the shot `fly` flew.
pub fn flight_episode(world: cinedrone_world::World, cfg: cinedrone_sim::Config, dir: &std::path::Path) -> Result<(cinedrone_sim::Env, Vec<cinedrone_sim::StepInfo>)> {
    use cinedrone_sim::{Shot, StepInfo};
    let rows = cinedrone_flight::log::read(dir)?;
    let film: Vec<_> = rows.iter().filter(|r| r.phase == "film" && r.actor.is_some()).collect();
    ensure!(!film.is_empty(), "{}: no filming rows in the flight log", dir.join(cinedrone_flight::log::FLIGHT_LOG).display());
    let env = make_env(world, cfg.clone(), Some("roam"))?;
    let step_s = cfg.time.step_s;
    let mut steps: Vec<StepInfo> = vec![];
    let mut prev_actor: Option<DVec2> = None;
    let mut heading = 0.0;
    for r in film {
        let k = (r.t / step_s).floor().max(0.0) as u32 + 1;
        let shot = Shot::parse(&r.shot).with_context(|| format!("{}: unknown shot {:?}", dir.display(), r.shot))?;
        let actor = r.actor.map(|a| DVec2::new(a[0], a[1])).expect("filtered");
        if let Some(p) = prev_actor
            && (actor - p).length() > 1e-3
        {
            heading = (actor - p).y.atan2((actor - p).x);
        }
        prev_actor = Some(actor);
        let frame = env.frame_at(r.t, cinedrone_world::DVec3::from_array(r.pos), actor, heading);
        if steps.last().is_none_or(|s| s.step != k) {
            let prev = steps.last().map_or(Shot::Back, |s| s.shot);
            let count = steps.last().map_or(1, |s| if s.shot == shot { s.count + 1 } else { 1 });
            let switched = shot != prev;
            steps.push(StepInfo { step: k, shot, prev_shot: prev, count, switched, switch_180: switched && prev.opposite(shot), reward: Default::default(), safety_interventions: 0, frames: vec![] });
        }
        let s = steps.last_mut().expect("pushed");
        s.safety_interventions += r.safety_rejected as u32;
        s.frames.push(frame);
    }
    for s in &mut steps {
        let metrics: Vec<_> = s.frames.iter().map(|f| f.metrics).collect();
        s.reward = cinedrone_reward::step_reward(&cfg.reward, &metrics, s.count);
    }
    Ok((env, steps))
}
