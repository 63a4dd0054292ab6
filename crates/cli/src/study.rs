//! `cinedrone study make | serve | report | simulate`: the user study of the paper's §IV-C.
//! `make` flies and renders one clip per (scene, policy) with the code of `cinedrone film`
//! (no strip: it would show the shot mode, the reward and the policy's name) and writes the
//! study directory; `serve` runs the participant page and API of `cinedrone_web::study`;
//! `report` prints Table IV and the tests; `simulate` fills a study with clearly marked
//! synthetic participants through the real HTTP API, to show the report end to end.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail, ensure};
use cinedrone_render::{ClipWriter, write_png};
use cinedrone_web::study::spec::{CLIP_DIR, ClipSpec, DB_FILE, PAPER_ROWS, PolicySpec, SPEC_FILE, STUDY_VERSION, SceneSpec, StudyMeta, StudySpec, sha256_hex};
use cinedrone_web::study::{Db, Server, Study};
use clap::{Args, Subcommand};

use crate::common::{load_config, load_world, policy_factory, progress, write_text};
use crate::film::{ClipJob, FFMPEG_ENV, clip_options, fly_world, render_clip};

/// The paper's five scenes: two on the first block-world test map and three on the
/// neighborhood's test route, places the trained policies never saw. The seeds differ
/// across all five, so that the random policy does not repeat its shots in two scenes.
pub const DEFAULT_SCENES: [&str; 5] = ["blockworld-test1:path:1", "blockworld-test1:path:2", "neighborhood:test:3", "neighborhood:test:4", "neighborhood:test:5"];

#[derive(Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    cmd: StudyCmd,
}

#[derive(Subcommand)]
enum StudyCmd {
    /// Render one clip per (scene, policy) and write STUDY/study.toml and STUDY/study.sqlite.
    Make(MakeArgs),
    /// Serve the participant page and API; prints the admin and invite URLs.
    Serve(ServeArgs),
    /// Table IV (scores 0-10 per policy and scene) with Friedman, Wilcoxon-Holm, Kendall's W.
    Report(ReportArgs),
    /// Add simulated (synthetic, marked so) participants through the real HTTP API.
    ///
    /// Each scores every clip by its episode's mean hand-crafted reward per step plus
    /// Gaussian noise (--noise) and ranks the clips by that score, highest first.
    Simulate(SimulateArgs),
}

#[derive(Args)]
struct MakeArgs {
    /// The study directory to create.
    #[arg(long)]
    out: PathBuf,
    /// A policy of the study as LABEL=POLICY (POLICY: a built-in name or a trained model
    /// directory); repeat for each, 2 to 26.
    #[arg(long = "policy", required = true)]
    policies: Vec<String>,
    /// A scene as WORLD:ROUTE:SEED (repeat; default: the paper's five,
    /// blockworld-test1:path:1,2 and neighborhood:test:3,4,5).
    #[arg(long = "scene")]
    scenes: Vec<String>,
    /// Seconds of each clip, from the episode's start.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Frames per second of the clips.
    #[arg(long, default_value_t = 15.0)]
    fps: f64,
    /// Config file (TOML) of the simulator and camera.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Planner: chomp or direct (default from the config).
    #[arg(long)]
    planner: Option<String>,
    /// Seed of the clip orders shown to participants.
    #[arg(long, default_value_t = 0)]
    order_seed: u64,
    /// Which row of the paper's Table IV a policy stands for, as LABEL=ROW (ROW: hand-crafted,
    /// human, back, random); a LABEL that is a row's name stands for that row unless told.
    #[arg(long = "paper-row")]
    paper_rows: Vec<String>,
    /// Replace an existing study directory (its rankings are lost).
    #[arg(long)]
    force: bool,
}

#[derive(Args)]
struct ServeArgs {
    /// The study directory.
    study: PathBuf,
    /// Address to listen on (loopback by default; any other address prints a warning).
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: SocketAddr,
    /// Participant token (page, API, clips); default: the one stored by an earlier serve,
    /// else a random one. A flag shows in `ps`: prefer CINEDRONE_TOKEN or --token-file.
    #[arg(long, env = "CINEDRONE_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    token: Option<String>,
    /// A file holding the participant token (its first line).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Admin token (admin page, report); default: stored or random. Prefer
    /// CINEDRONE_ADMIN_TOKEN or --admin-token-file.
    #[arg(long, env = "CINEDRONE_ADMIN_TOKEN", hide_env_values = true, conflicts_with = "admin_token_file")]
    admin_token: Option<String>,
    /// A file holding the admin token (its first line).
    #[arg(long)]
    admin_token_file: Option<PathBuf>,
}

#[derive(Args)]
struct ReportArgs {
    /// The study directory.
    study: PathBuf,
    /// Print the report as one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Also write DIR/report.json, report.txt, rankings.csv, rank-histogram.svg, index.html.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct SimulateArgs {
    /// The study directory.
    study: PathBuf,
    /// Number of simulated participants.
    #[arg(long, default_value_t = 10)]
    participants: usize,
    /// Seed of their noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Standard deviation of the noise added to each clip's reward per step.
    #[arg(long, default_value_t = 0.1)]
    noise: f64,
}

pub fn run(a: StudyArgs) -> Result<()> {
    match a.cmd {
        StudyCmd::Make(a) => make(a),
        StudyCmd::Serve(a) => serve(a),
        StudyCmd::Report(a) => report(a),
        StudyCmd::Simulate(a) => simulate(a),
    }
}

/// Parses `LABEL=VALUE`.
fn pair<'a>(flag: &str, s: &'a str) -> Result<(&'a str, &'a str)> {
    let (l, v) = s.split_once('=').ok_or_else(|| anyhow!("{flag} {s}: expected LABEL=VALUE"))?;
    ensure!(!l.is_empty() && !v.is_empty(), "{flag} {s}: expected LABEL=VALUE with both sides non-empty");
    Ok((l, v))
}

/// Parses `WORLD:ROUTE:SEED` (the world may itself hold ':' only as a file path's drive, so
/// split from the right).
fn parse_scene(s: &str) -> Result<(String, String, u64)> {
    let mut it = s.rsplitn(3, ':');
    let (seed, route, world) = (it.next(), it.next(), it.next());
    let (Some(seed), Some(route), Some(world)) = (seed, route, world) else { bail!("--scene {s}: expected WORLD:ROUTE:SEED") };
    let seed = seed.parse().map_err(|_| anyhow!("--scene {s}: SEED '{seed}' is not a non-negative integer"))?;
    Ok((world.to_string(), route.to_string(), seed))
}

fn make(a: MakeArgs) -> Result<()> {
    ensure!(a.duration.is_finite() && a.duration > 0.0, "--duration: must be a number of seconds > 0, got {}", a.duration);
    let mut policies: Vec<PolicySpec> = vec![];
    for p in &a.policies {
        let (label, policy) = pair("--policy", p)?;
        // Fails now, not after an hour of rendering, when a model does not load.
        let _ = policy_factory(policy).with_context(|| format!("--policy {p}"))?;
        let paper_row = PAPER_ROWS.iter().find(|r| r.eq_ignore_ascii_case(label)).map(|r| r.to_string());
        policies.push(PolicySpec { label: label.into(), policy: policy.into(), paper_row });
    }
    for r in &a.paper_rows {
        let (label, row) = pair("--paper-row", r)?;
        ensure!(PAPER_ROWS.contains(&row), "--paper-row {r}: ROW must be one of {}", PAPER_ROWS.join(", "));
        let p = policies.iter_mut().find(|p| p.label == label).ok_or_else(|| anyhow!("--paper-row {r}: no --policy labelled '{label}'"))?;
        p.paper_row = Some(row.into());
    }
    let scene_args: Vec<String> = if a.scenes.is_empty() { DEFAULT_SCENES.iter().map(|s| s.to_string()).collect() } else { a.scenes.clone() };
    let mut scenes = vec![];
    for (i, s) in scene_args.iter().enumerate() {
        let (world, route, seed) = parse_scene(s)?;
        load_world(&world).with_context(|| format!("--scene {s}"))?.route(&route).with_context(|| format!("--scene {s}"))?;
        scenes.push(SceneSpec { id: format!("s{}", i + 1), world, route, seed });
    }
    let cfg = load_config(a.config.as_ref(), a.planner.as_deref())?;
    let mut spec = StudySpec { study: StudyMeta { version: STUDY_VERSION, duration_s: a.duration, fps: a.fps, order_seed: a.order_seed, made_by: format!("cinedrone {}", env!("CARGO_PKG_VERSION")) }, policies, scenes, clips: vec![] };
    // Check labels and counts before rendering (the clips are filled in below).
    let mut probe = spec.clone();
    for s in &spec.scenes {
        for p in &spec.policies {
            let n = probe.clips.len();
            probe.clips.push(ClipSpec {
                scene: s.id.clone(),
                policy: p.label.clone(),
                file: format!("c{n}.mp4"),
                sha256: String::new(),
                poster: format!("c{n}.png"),
                poster_sha256: String::new(),
                frames: 0,
                shots: vec![],
                mean_reward_per_step: 0.0,
                collided: false,
            });
        }
    }
    probe.validate("--policy/--scene").map_err(|e| anyhow!("{}: {}", e.field, e.reason))?;

    if a.out.exists() && !a.force {
        bail!("--out {}: already exists (a study's rankings would be lost); pass --force to replace it", a.out.display());
    }
    // Build the whole study beside its destination and rename it into place at the end, so
    // an interrupted make leaves no half study behind.
    let parent = a.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = a.out.file_name().ok_or_else(|| anyhow!("--out {}: not a directory path", a.out.display()))?.to_string_lossy().into_owned();
    let tmp = parent.join(format!(".{name}.partial.{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
    }
    let result = render_all(&mut spec, &cfg, &tmp, a.fps, a.duration);
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if a.out.exists() {
        let old = parent.join(format!(".{name}.old.{}", std::process::id()));
        std::fs::rename(&a.out, &old).with_context(|| format!("moving the old {} aside", a.out.display()))?;
        std::fs::remove_dir_all(&old).with_context(|| format!("removing {}", old.display()))?;
    }
    std::fs::rename(&tmp, &a.out).with_context(|| format!("renaming {} to {}", tmp.display(), a.out.display()))?;
    eprintln!("wrote {} ({} scenes x {} policies = {} clips of {} s); serve it with `cinedrone study serve {}`", a.out.display(), spec.scenes.len(), spec.policies.len(), spec.clips.len(), a.duration, a.out.display());
    Ok(())
}

/// Renders every clip into `dir` and writes the spec and an empty database there.
fn render_all(spec: &mut StudySpec, cfg: &cinedrone_sim::Config, dir: &Path, fps: f64, duration: f64) -> Result<()> {
    // The names' secret: random per study, written nowhere (the spec records each clip's
    // name), so nothing a participant has can recompute which name is which policy. (They
    // were a hash of the order seed, 0 by default, and conventional labels: anyone could
    // name the `back` clip of scene s1 in every study.)
    let secret = cinedrone_web::auth::random_token() + &cinedrone_web::auth::random_token();
    let clips = dir.join(CLIP_DIR);
    std::fs::create_dir_all(&clips).with_context(|| format!("creating {}", clips.display()))?;
    let frames_per_clip = (duration * fps).ceil().max(1.0) as u64;
    let pb = progress(frames_per_clip * (spec.scenes.len() * spec.policies.len()) as u64, "study make");
    let (w, h) = (cfg.camera.width, cfg.camera.height);
    let opts = clip_options();
    for s in spec.scenes.clone() {
        let world = load_world(&s.world)?;
        for p in spec.policies.clone() {
            pb.set_message(format!("{} {}", s.id, p.label));
            let tmp_mp4 = clips.join("clip.tmp.mp4");
            let clip = ClipWriter::create(&tmp_mp4, w, h, fps, &opts).with_context(|| format!("starting the MP4 encoder (ffmpeg program '{}'; set {FFMPEG_ENV} to use another)", opts.ffmpeg.display()))?;
            let (env, steps) = fly_world(world.clone(), Some(&s.route), &p.policy, s.seed, cfg.clone()).with_context(|| format!("scene {} ({}:{}:{}), policy {}", s.id, s.world, s.route, s.seed, p.label))?;
            let mut poster: Option<Vec<u8>> = None;
            let job = ClipJob { out: &tmp_mp4, fps, duration, strip_label: None };
            let frames = render_clip(&env, &steps, clip, &job, |rgb| {
                // The first frame is the poster: what the page shows before the clip plays.
                if poster.is_none() {
                    poster = Some(rgb.to_vec());
                }
                pb.inc(1);
            })?;
            let bytes = std::fs::read(&tmp_mp4).with_context(|| format!("reading {}", tmp_mp4.display()))?;
            let sha = sha256_hex(&bytes);
            // An opaque name, unique per (scene, policy) even when two policies fly the same
            // episode, that tells a participant nothing about the policy: a hash of the
            // study's secret, the scene and the label.
            let stem = &sha256_hex(format!("cinedrone-study\0{secret}\0{}\0{}", s.id, p.label).as_bytes())[..32];
            let file = format!("{stem}.mp4");
            std::fs::rename(&tmp_mp4, clips.join(&file)).with_context(|| format!("renaming {}", tmp_mp4.display()))?;
            let tmp_png = clips.join("poster.tmp.png");
            write_png(&tmp_png, w, h, poster.as_deref().expect("a clip has a frame"))?;
            let png = std::fs::read(&tmp_png).with_context(|| format!("reading {}", tmp_png.display()))?;
            let poster_sha = sha256_hex(&png);
            let poster_file = format!("{stem}.png");
            std::fs::rename(&tmp_png, clips.join(&poster_file)).with_context(|| format!("renaming {}", tmp_png.display()))?;
            let total: f64 = steps.iter().map(|x| x.reward.total).sum();
            spec.clips.push(ClipSpec {
                scene: s.id.clone(),
                policy: p.label.clone(),
                file,
                sha256: sha,
                poster: poster_file,
                poster_sha256: poster_sha,
                frames,
                shots: steps.iter().map(|x| x.shot.name().to_string()).collect(),
                mean_reward_per_step: total / steps.len().max(1) as f64,
                collided: steps.iter().any(|x| x.reward.collided),
            });
        }
    }
    pb.finish_and_clear();
    spec.validate(SPEC_FILE).map_err(|e| anyhow!("{e}"))?;
    let text = format!("# A user study made by `cinedrone study make`; clips are in {CLIP_DIR}/ under opaque names.\n{}", toml::to_string(spec).context("writing study.toml")?);
    write_text(&dir.join(SPEC_FILE), &text)?;
    let db = Db::open(&dir.join(DB_FILE)).map_err(|e| anyhow!("{e}"))?;
    db.set_meta("made_by", &spec.study.made_by).map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the async runtime")
}

fn serve(a: ServeArgs) -> Result<()> {
    let rt = runtime()?;
    rt.block_on(async {
        let token = crate::common::token_arg(a.token.as_deref(), a.token_file.as_deref(), "--token")?;
        let admin = crate::common::token_arg(a.admin_token.as_deref(), a.admin_token_file.as_deref(), "--admin-token")?;
        let server = Server::bind(&a.study, a.bind, token.as_deref(), admin.as_deref()).await.map_err(anyhow::Error::msg)?;
        if let Some(w) = cinedrone_web::auth::bind_warning(&server.addr) {
            eprintln!("{w}");
        }
        println!("admin (results; keep it to yourself): {}", server.admin_url());
        let invites = server.invite_urls();
        println!("participant invite (send this):        {}", invites[0]);
        for other in &invites[1..] {
            println!("                                 also: {other}");
        }
        eprintln!("serving {} on {}; Ctrl-C stops (every ranking is already saved)", a.study.display(), server.addr);
        server.run().await.context("serving")
    })
}

fn report(a: ReportArgs) -> Result<()> {
    let (study, r) = cinedrone_web::study::report(&a.study).map_err(anyhow::Error::msg)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", r.text());
    }
    if let Some(dir) = &a.out {
        write_report(&study, &r, dir)?;
        eprintln!("wrote {}/index.html, report.json, report.txt, rankings.csv, rank-histogram.svg", dir.display());
    }
    Ok(())
}

fn write_report(study: &Study, r: &cinedrone_web::study::Report, dir: &Path) -> Result<()> {
    write_text(&dir.join("report.json"), &(serde_json::to_string_pretty(r)? + "\n"))?;
    write_text(&dir.join("report.txt"), &r.text())?;
    write_text(&dir.join("rankings.csv"), &r.csv(&study.spec))?;
    write_text(&dir.join("rank-histogram.svg"), &r.histogram_svg()?)?;
    let extra = "<p><a href=\"rankings.csv\">Every ranking and comment (CSV)</a> &middot; <a href=\"report.json\">report.json</a></p>";
    write_text(&dir.join("index.html"), &r.html(&format!("User study: {}", study.dir.display()), extra))
}

fn simulate(a: SimulateArgs) -> Result<()> {
    ensure!(a.noise.is_finite() && a.noise >= 0.0, "--noise: must be >= 0, got {}", a.noise);
    let rt = runtime()?;
    rt.block_on(async {
        // A private server on an ephemeral loopback port with a fresh token: the simulated
        // participants use the same API as the page does.
        let token = cinedrone_web::auth::random_token();
        let admin = cinedrone_web::auth::random_token();
        let tokens = cinedrone_web::study::Tokens { participant: token, admin };
        let server = Server::bind_private(&a.study, "127.0.0.1:0".parse().expect("valid address"), tokens.clone()).await.map_err(anyhow::Error::msg)?;
        let addr = server.addr;
        let handle = tokio::spawn(server.run());
        let study = Study::open(&a.study, false).map_err(anyhow::Error::msg)?;
        let (n, seed, noise) = (a.participants, a.seed, a.noise);
        let done = tokio::task::spawn_blocking(move || cinedrone_web::study::simulate::simulate(&study, addr, &tokens, n, seed, noise)).await.context("simulated participants")?.map_err(anyhow::Error::msg)?;
        handle.abort();
        eprintln!("{} synthetic participants ranked {} scenes through the API (noise sd {} reward per step, seed {})", done.len(), done.iter().map(|d| d.scenes).sum::<usize>(), a.noise, a.seed);
        Ok(())
    })
}
