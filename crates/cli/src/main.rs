//! `cinedrone`: the command-line front end. It resolves flags and config files into the
//! library's config structs, runs the job, and prints tables, JSON or progress bars. Exit
//! codes: 0 success, 2 bad input or a failed job (the message says which file, field and
//! reason), 101 only for a bug.

mod bench;
mod common;
mod eval;
mod maps;
mod worlds;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
    Map(maps::MapArgs),
    /// Evaluate policies on a world and route and print the evaluation record.
    Eval(eval::EvalArgs),
    /// Measure the speed of the simulator.
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Worlds(a) => worlds::run(a),
        Cmd::Export(a) => worlds::export(a),
        Cmd::Map(a) => maps::run(a),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Bench(a) => bench::run(a),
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
