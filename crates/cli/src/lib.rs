//! `cinedrone`'s command-line front end as a library: it resolves flags and config files
//! into the library's config structs, runs the job, and prints tables, JSON or progress
//! bars. The binary (`main.rs`) is a thin wrapper; the Python module calls [`run_args`] and
//! the glue of [`common`], so both front doors resolve worlds, configs and policies, and
//! word their errors, the same way.

pub mod bench;
pub mod common;
pub mod eval;
pub mod film;
pub mod flight;
pub mod import;
pub mod maps;
pub mod rate;
pub mod reproduce;
pub mod study;
pub mod train;
pub mod worlds;

use clap::{Parser, Subcommand};

/// Autonomous aerial cinematography: simulate, evaluate and compare shot-selection policies.
#[derive(Parser)]
#[command(name = "cinedrone", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand)]
pub enum Cmd {
    /// List the built-in worlds and their routes.
    Worlds(worlds::WorldsArgs),
    /// Write a world (built-in or file) as a NAME.world.toml file with GeoTIFF rasters.
    Export(worlds::ExportArgs),
    /// Draw a shaded top-down map of a world with its routes, or of one episode.
    ///
    /// Without --route every route is drawn; with it, only that one (and the episode of
    /// --policy walks it).
    Map(maps::MapArgs),
    /// Evaluate policies on a world and route and print the evaluation record.
    Eval(eval::EvalArgs),
    /// Train the DQN shot-selection agent on a world and route (paper Algorithm 1).
    Train(train::TrainArgs),
    /// Train the DQN from live star ratings: a web page streams the drone camera, people rate
    /// every 6 s step 0-5 stars (paper §III-C).
    ///
    /// Prints the page's URL with its token. Ratings go to DIR/ratings.sqlite, committed
    /// before they are acknowledged; the [rate] table of the config sets the closing window,
    /// the unattended timeout and its fallback.
    Rate(rate::RateArgs),
    /// Measure the speed of the simulator, the planner, the camera renderer or the DQN.
    Bench(bench::BenchArgs),
    /// Film one episode as the drone's camera sees it: an MP4, a GIF or a folder of PNG frames.
    ///
    /// The config's `[camera]` width, height and hfov_deg set the picture.
    Film(film::FilmArgs),
    /// Render one frame of an episode, as the drone's camera sees it, to a PNG.
    ///
    /// The config's `[camera]` width, height and hfov_deg set the picture.
    Snapshot(film::SnapshotArgs),
    /// Import a LiDAR point cloud (LAS/LAZ) or an elevation raster (GeoTIFF, ESRI ASCII) as a world.
    Import(import::ImportArgs),
    /// The user study (paper §IV-C): make the clips, serve the ranking page, report Table IV.
    Study(study::StudyArgs),
    /// The paper's Tables I-III and Fig. 6 in one command, held out, cached, as a report:
    /// DIR/index.html, DIR/report.md, DIR/results.json.
    ///
    /// Every training and evaluation is cached under DIR/cache by its arguments, config and
    /// the code version, so a re-run only does what changed. --quick runs the same path with
    /// few episodes and one seed.
    Reproduce(reproduce::ReproduceArgs),
    /// Fly a director on a PX4/ArduPilot vehicle over MAVLink (the companion computer).
    ///
    /// Arms, takes off, films in OFFBOARD/GUIDED from the actor's GPS feed with the
    /// simulator's decision loop, and ends in HOLD (or lands). Exit 0 when filming ended
    /// (duration, actor feed ended, pilot took over), 2 when it refused to start, 3 when the
    /// vehicle link was lost.
    Fly(flight::FlyArgs),
    /// A MAVLink vehicle (PX4's or ArduPilot's interface) running the simulator, to test `fly`,
    /// MAVSDK or a ground station on.
    Sitl(flight::SitlArgs),
}

/// Runs one parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Worlds(a) => worlds::run(a),
        Cmd::Export(a) => worlds::export(a),
        Cmd::Map(a) => maps::run(a),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Train(a) => train::run(a),
        Cmd::Rate(a) => rate::run(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Film(a) => film::run(a),
        Cmd::Snapshot(a) => film::snapshot(a),
        Cmd::Import(a) => import::run(a),
        Cmd::Study(a) => study::run(a),
        Cmd::Reproduce(a) => reproduce::run(a),
        Cmd::Fly(a) => flight::fly(a),
        Cmd::Sitl(a) => flight::sitl(a),
    }
}

/// Parses `args` (without the program name) as the command line and runs the command.
pub fn run_args<I: IntoIterator<Item = String>>(args: I) -> anyhow::Result<()> {
    let cli = Cli::try_parse_from(std::iter::once("cinedrone".to_string()).chain(args))?;
    run(cli)
}

/// The exit code of a failed command: 3 when a flight lost its vehicle link, else 2.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<cinedrone_flight::FlightError>() {
        Some(cinedrone_flight::FlightError::Link(_)) => 3,
        _ => 2,
    }
}

/// An error as the binary prints it after `error: `: the outermost context first, then the
/// causes, on one line.
pub fn error_message(e: &anyhow::Error) -> String {
    e.chain().map(|c| c.to_string()).collect::<Vec<_>>().join(": ")
}
