//! `cinedrone`: the command-line front end. It resolves flags and config files into the
//! library's config structs, runs the job, and prints tables, JSON or progress bars. Exit
//! codes: 0 success, 2 bad input or a failed job (the message says which file, field and
//! reason), 101 only for a bug.

mod bench;
mod common;
mod eval;
mod film;
mod import;
mod maps;
mod rate;
mod study;
mod train;
mod worlds;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

// mimalloc: burn allocates for every tensor operation, and the DQN forward pass runs ~1.4-1.8x faster with mimalloc than with the system allocator.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Autonomous aerial cinematography: simulate, evaluate and compare shot-selection policies.
#[derive(Parser)]
#[command(name = "cinedrone", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.cmd {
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the outermost context first, then the causes.
            let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            eprintln!("error: {}", msg.join(": "));
            ExitCode::from(2)
        }
    }
}
