//! `cinedrone film`, `cinedrone snapshot` and `cinedrone bench render`: what the drone's
//! camera sees during one episode of a policy — a clip (MP4 through ffmpeg, GIF, or a folder
//! of PNG frames), a single frame, or the renderer's speed.
//!
//! The episode is the one `map --policy` draws and `eval --seed S` runs first. The clip
//! samples the simulator's per-tick record at its own frame rate, interpolating between
//! ticks, and renders each frame with the camera of the `[camera]` config table.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use cinedrone_render::{ClipFormat, ClipOptions, ClipWriter, Frame, RenderConfig, Scene, Strip, Timeline, draw_strip, render_pose, write_png};
use cinedrone_sim::eval::{episode_seed, policy_seed, run_episode};
use cinedrone_sim::{Config, Env, StepInfo};
use clap::Args;

use crate::common::{EpisodeArgs, SceneArgs, load_world, make_env, policy_factory, progress};

/// Environment variable naming the ffmpeg program to use instead of `ffmpeg` on PATH.
pub const FFMPEG_ENV: &str = "CINEDRONE_FFMPEG";

/// Frame rate the real-time ratios of `bench render` are given against (the default clip rate).
const BENCH_REAL_TIME_FPS: f64 = 15.0;

#[derive(Args)]
pub struct FilmArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Output: NAME.mp4 (H.264, needs ffmpeg), NAME.gif, or a folder (a path ending in `/` or
    /// without an extension) for PNG frames.
    #[arg(long)]
    out: PathBuf,
    /// Frames per second of the clip (at most 50 for GIF).
    #[arg(long, default_value_t = 15.0)]
    fps: f64,
    /// Length of the clip in seconds, from the episode's start (cut to the episode's length).
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Leave out the strip with the time, shot mode and rewards.
    #[arg(long)]
    no_strip: bool,
    /// Render what the camera saw on a real flight: the poses logged by `fly --log DIR`
    /// (instead of flying --policy in the simulator).
    #[arg(long, value_name = "DIR", conflicts_with = "policy")]
    flight: Option<PathBuf>,
}

#[derive(Args)]
pub struct SnapshotArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Time of the frame in seconds since the episode began.
    #[arg(long = "t", default_value_t = 0.0)]
    t: f64,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Leave out the strip with the time, shot mode and rewards.
    #[arg(long)]
    no_strip: bool,
}

/// Encoder options, with the ffmpeg program from `CINEDRONE_FFMPEG` when it is set.
pub fn clip_options() -> ClipOptions {
    let mut opts = ClipOptions::default();
    if let Some(p) = std::env::var_os(FFMPEG_ENV).filter(|p| !p.is_empty()) {
        opts.ffmpeg = PathBuf::from(p);
    }
    opts
}

/// Flies episode 0 of `seed` with `policy` and returns the environment (for its world and
/// config) and the steps.
fn fly(scene: &SceneArgs, episode: &EpisodeArgs, cfg: Config) -> Result<(Env, Vec<StepInfo>)> {
    let world = load_world(&scene.world)?;
    fly_world(world, scene.route.as_deref(), episode.policy()?, episode.seed, cfg)
}

/// Flies episode 0 of `seed` with the policy named `policy` on `world` and `route` (the
/// world's first route when `None`): the episode `film`, `map --policy` and `eval --seed`
/// (first episode) all show.
pub fn fly_world(world: cinedrone_world::World, route: Option<&str>, policy: &str, seed: u64, cfg: Config) -> Result<(Env, Vec<StepInfo>)> {
    if let Some(r) = route {
        world.route(r)?;
    }
    let make = policy_factory(policy)?;
    let mut env = make_env(world, cfg, route)?;
    let mut p = make();
    let steps = run_episode(&mut env, p.as_mut(), episode_seed(seed, 0), policy_seed(seed, 0));
    Ok((env, steps))
}

/// What [`render_clip`] makes: the clip's path (for messages), its frame rate and length,
/// and the strip's label (`None`: no strip).
pub struct ClipJob<'a> {
    pub out: &'a std::path::Path,
    pub fps: f64,
    pub duration: f64,
    pub strip_label: Option<&'a str>,
}

/// Renders the first `job.duration` seconds of an episode at `job.fps` into `clip` (with the
/// strip when `job.strip_label` is given), calling `on_frame` with each frame's RGB bytes
/// after it is pushed; finishes the clip and returns its frame count. The caller has started
/// `clip` (so that a missing encoder is reported before the episode is flown).
pub fn render_clip(env: &Env, steps: &[StepInfo], mut clip: ClipWriter, job: &ClipJob, mut on_frame: impl FnMut(&[u8])) -> Result<usize> {
    let ClipJob { out, fps, duration, strip_label } = *job;
    let cfg = env.config();
    let (w, h) = (cfg.camera.width, cfg.camera.height);
    let timeline = Timeline::new(steps)?;
    let scene = scene(env)?;
    let times = timeline.frame_times(fps, duration);
    ensure!(!times.is_empty(), "--duration {duration} at --fps {fps} gives no frame (the episode lasts {:.1} s)", timeline.end());
    let mut frame = Frame::new(w, h);
    for &t in &times {
        let pose = timeline.pose(t)?;
        render_pose(&scene, &pose, &cfg.actor, &cfg.camera, &mut frame);
        if let Some(label) = strip_label {
            draw_strip(&mut frame.rgb, w, h, &Strip { t, step: pose.step, steps, label })?;
        }
        clip.push(&frame.rgb).with_context(|| format!("writing {}", out.display()))?;
        on_frame(&frame.rgb);
    }
    clip.finish().with_context(|| format!("writing {}", out.display()))
}

/// The label at the right of the strip.
fn label(env: &Env, episode: &EpisodeArgs) -> String {
    format!("{} / {}   {}   seed {}", env.geometry().world.name, env.route_name(), episode.policy.as_deref().unwrap_or("flight"), episode.seed)
}

fn scene(env: &Env) -> Result<Scene> {
    Ok(Scene::new(env.geometry().world.map.clone(), &RenderConfig::default())?)
}

/// `cinedrone film`.
pub fn run(a: FilmArgs) -> Result<()> {
    ensure!(a.duration.is_finite() && a.duration > 0.0, "--duration: must be a number of seconds > 0, got {}", a.duration);
    let format = ClipFormat::for_path(&a.out)?;
    let cfg = a.scene.config()?;
    let (w, h) = (cfg.camera.width, cfg.camera.height);
    // Start the encoder first: a missing ffmpeg should not cost a simulated episode.
    let opts = clip_options();
    let clip = ClipWriter::create(&a.out, w, h, a.fps, &opts).with_context(|| match format {
        ClipFormat::Mp4 => format!("starting the MP4 encoder for {} (ffmpeg program '{}'; set {FFMPEG_ENV} to use another)", a.out.display(), opts.ffmpeg.display()),
        _ => format!("creating {}", a.out.display()),
    })?;
    let (env, steps) = match &a.flight {
        Some(dir) => crate::flight_episode(load_world(&a.scene.world)?, cfg, dir)?,
        None => fly(&a.scene, &a.episode, cfg)?,
    };
    let timeline = Timeline::new(&steps)?;
    let label = match &a.flight {
        Some(dir) => format!("{}   flight {}", env.geometry().world.name, dir.display()),
        None => label(&env, &a.episode),
    };
    let pb = progress(timeline.frame_times(a.fps, a.duration).len() as u64, "film");
    let job = ClipJob { out: &a.out, fps: a.fps, duration: a.duration, strip_label: (!a.no_strip).then_some(label.as_str()) };
    let n = render_clip(&env, &steps, clip, &job, |_| pb.inc(1))?;
    pb.finish_and_clear();
    let shots: Vec<&str> = steps.iter().map(|s| s.shot.name()).collect();
    let total: f64 = steps.iter().map(|s| s.reward.total).sum();
    eprintln!("wrote {} ({n} frames, {:.1} s at {} fps, {w}x{h}); shots {} -> {:.3} per step", a.out.display(), n as f64 / a.fps, a.fps, shots.join(" "), total / steps.len().max(1) as f64);
    if timeline.end() + 1e-9 < a.duration {
        eprintln!("note: the episode lasts {:.1} s, shorter than --duration {}", timeline.end(), a.duration);
    }
    Ok(())
}

/// `cinedrone snapshot`.
pub fn snapshot(a: SnapshotArgs) -> Result<()> {
    let ext = a.out.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    if ext.as_deref() != Some("png") {
        bail!("--out {}: a snapshot is written as PNG; give a path ending in .png", a.out.display());
    }
    let cfg = a.scene.config()?;
    let (env, steps) = fly(&a.scene, &a.episode, cfg)?;
    let cfg = env.config();
    let timeline = Timeline::new(&steps)?;
    let pose = timeline.pose(a.t).context("--t")?;
    let scene = scene(&env)?;
    let (w, h) = (cfg.camera.width, cfg.camera.height);
    let mut frame = Frame::new(w, h);
    render_pose(&scene, &pose, &cfg.actor, &cfg.camera, &mut frame);
    let presence = frame.presence();
    if !a.no_strip {
        draw_strip(&mut frame.rgb, w, h, &Strip { t: a.t, step: pose.step, steps: &steps, label: &label(&env, &a.episode) })?;
    }
    write_png(&a.out, w, h, &frame.rgb).with_context(|| format!("writing {}", a.out.display()))?;
    let rec = timeline.nearest(a.t);
    eprintln!(
        "wrote {} (t {:.2} s, step {}, shot {}); actor on {:.3} % of the picture (the simulator's presence at t {:.1} s: {:.3} %)",
        a.out.display(),
        a.t,
        pose.step + 1,
        steps[pose.step].shot.name(),
        presence * 100.0,
        rec.t,
        rec.metrics.presence * 100.0
    );
    Ok(())
}

/// `cinedrone bench render`: frames per second of the camera renderer at 640×360 on one
/// thread and on all threads, over poses of one episode (the `back` policy) on three worlds,
/// with the ratio against real time at 15 fps.
pub fn bench_render() -> Result<()> {
    let cases = [("blockworld-train", "path"), ("neighborhood", "train"), ("bigmap", "long")];
    let frames = 60usize;
    let threads = rayon::current_num_threads();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("starting a one-thread pool")?;
    println!("camera renderer, 640x360, {frames} frames of the back policy's episode each; real time = {BENCH_REAL_TIME_FPS} fps");
    println!("{:<18} {:<8} {:>12} {:>10} {:>14} {:>10}", "world", "route", "fps 1 thread", "real-time x", format!("fps {threads} threads"), "real-time x");
    let (mut wall1, mut walln) = (0.0, 0.0);
    for (world, route) in cases {
        let args = SceneArgs { world: world.into(), route: Some(route.into()), planner: None, config: None };
        let (env, steps) = fly(&args, &EpisodeArgs { policy: Some("back".into()), seed: 0 }, Config::default())?;
        let cfg = env.config();
        let camera = cinedrone_sim::config::CameraConfig { width: 640, height: 360, ..cfg.camera.clone() };
        let timeline = Timeline::new(&steps)?;
        let poses = (0..frames).map(|k| timeline.pose(timeline.end() * (k as f64 + 0.5) / frames as f64)).collect::<Result<Vec<_>, _>>()?;
        let scene = scene(&env)?;
        let mut frame = Frame::new(camera.width, camera.height);
        let time = |f: &mut Frame| {
            let t = Instant::now();
            for p in &poses {
                render_pose(&scene, p, &cfg.actor, &camera, f);
            }
            t.elapsed().as_secs_f64()
        };
        let s1 = one.install(|| time(&mut frame));
        let sn = time(&mut frame);
        wall1 += s1;
        walln += sn;
        let (f1, fn_) = (frames as f64 / s1, frames as f64 / sn);
        println!("{world:<18} {route:<8} {f1:>12.1} {:>10.2} {fn_:>14.1} {:>10.2}", f1 / BENCH_REAL_TIME_FPS, fn_ / BENCH_REAL_TIME_FPS);
    }
    let n = (frames * cases.len()) as f64;
    let (f1, fn_) = (n / wall1, n / walln);
    println!("{:<18} {:<8} {f1:>12.1} {:>10.2} {fn_:>14.1} {:>10.2}", "all", "", f1 / BENCH_REAL_TIME_FPS, fn_ / BENCH_REAL_TIME_FPS);
    Ok(())
}
