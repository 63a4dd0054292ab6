//! `cinedrone`'s command-line front end as a library: it resolves flags and config files
//! into the library's config structs, runs the job, and prints tables, JSON or progress
//! bars. The binary (`main.rs`) is a thin wrapper; the Python module calls [`run_args`] and
//! the glue of [`common`], so both front doors resolve worlds, configs and policies, and
//! word their errors, the same way.

pub mod bench;
pub mod common;
pub mod eval;
pub mod film;
#[cfg(feature = "flight")]
pub mod flight;
#[cfg(feature = "import")]
pub mod import;
pub mod maps;
#[cfg(feature = "web")]
pub mod rate;
pub mod reproduce;
pub mod reward;
#[cfg(feature = "web")]
pub mod reward_fit;
#[cfg(feature = "web")]
pub mod study;
pub mod suite;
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
    /// Score policies against the exact oracle on a fixed suite of worlds no policy trains on:
    /// `validation` (for choosing knobs), `validation-roam` (roaming neighborhoods, to tune
    /// on) or `heldout` (for scoring).
    Suite(suite::SuiteArgs),
    /// Train the DQN shot-selection agent on a world and route (paper Algorithm 1).
    Train(train::TrainArgs),
    /// Train the DQN from live star ratings: a web page streams the drone camera, people rate
    /// every 6 s step 0-5 stars (paper §III-C).
    ///
    /// Prints the page's URL with its token. Ratings go to DIR/ratings.sqlite, committed
    /// before they are acknowledged; the [rate] table of the config sets the closing window,
    /// the unattended timeout and its fallback.
    #[cfg(feature = "web")]
    Rate(rate::RateArgs),
    /// Reward models learnt from people: fit one to star ratings and study rankings
    /// (`reward fit`), or measure policy quality against the number of ratings asked
    /// (`reward curve`).
    Reward(reward::RewardArgs),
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
    #[cfg(feature = "import")]
    Import(import::ImportArgs),
    /// The user study (paper §IV-C): make the clips, serve the ranking page, report Table IV.
    #[cfg(feature = "web")]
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
    #[cfg(feature = "flight")]
    Fly(flight::FlyArgs),
    /// A MAVLink vehicle (PX4's or ArduPilot's interface) running the simulator, to test `fly`,
    /// MAVSDK or a ground station on.
    #[cfg(feature = "flight")]
    Sitl(flight::SitlArgs),
    /// A command this build leaves out (the Python package's build has no servers, MAVLink
    /// or importers): answered with where to find it rather than "unrecognized".
    #[cfg(not(all(feature = "web", feature = "flight", feature = "import")))]
    #[command(external_subcommand)]
    Missing(Vec<String>),
}

/// The commands behind each optional feature, for the message of a build without it.
#[cfg(not(all(feature = "web", feature = "flight", feature = "import")))]
const OPTIONAL_COMMANDS: [(&str, &str); 5] = [("rate", "web"), ("study", "web"), ("fly", "flight"), ("sitl", "flight"), ("import", "import")];

/// Runs one parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    run_with(cli, &|| false)
}

/// Runs one parsed command; a training run asks `stop` after every episode and, when it says
/// yes, saves its checkpoint and ends with [`cinedrone_agent::AgentError::Stopped`] (the Python
/// package stops there on Ctrl-C).
pub fn run_with(cli: Cli, stop: &(dyn Fn() -> bool + Sync)) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Worlds(a) => worlds::run(a),
        Cmd::Export(a) => worlds::export(a),
        Cmd::Map(a) => maps::run(a),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Suite(a) => suite::run(a),
        Cmd::Train(a) => train::run(a, stop),
        #[cfg(feature = "web")]
        Cmd::Rate(a) => rate::run(a),
        Cmd::Reward(a) => reward::run(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Film(a) => film::run(a),
        Cmd::Snapshot(a) => film::snapshot(a),
        #[cfg(feature = "import")]
        Cmd::Import(a) => import::run(a),
        #[cfg(feature = "web")]
        Cmd::Study(a) => study::run(a),
        Cmd::Reproduce(a) => reproduce::run(a),
        #[cfg(feature = "flight")]
        Cmd::Fly(a) => flight::fly(a),
        #[cfg(feature = "flight")]
        Cmd::Sitl(a) => flight::sitl(a),
        #[cfg(not(all(feature = "web", feature = "flight", feature = "import")))]
        Cmd::Missing(args) => {
            let name = args.first().map(String::as_str).unwrap_or_default();
            match OPTIONAL_COMMANDS.iter().find(|(c, _)| *c == name) {
                Some((c, feature)) => anyhow::bail!("`cinedrone {c}` is not in this build (the Python package leaves out the '{feature}' feature to install fast); run it with the cinedrone binary: cargo install --path crates/cli"),
                None => anyhow::bail!("unrecognized subcommand '{name}' (see --help)"),
            }
        }
    }
}

/// Parses `args` (without the program name) as the command line, as the binary does: help
/// and version requests come back as clap errors of kind `DisplayHelp`/`DisplayVersion`.
pub fn parse_args<I: IntoIterator<Item = String>>(args: I) -> Result<Cli, clap::Error> {
    Cli::try_parse_from(std::iter::once("cinedrone".to_string()).chain(args))
}

/// Parses `args` (without the program name) as the command line and runs the command.
pub fn run_args<I: IntoIterator<Item = String>>(args: I) -> anyhow::Result<()> {
    run(parse_args(args)?)
}

/// The simulator's episode of a real flight's log (`fly --log DIR`), for `map --flight` and
/// `film --flight`.
pub fn flight_episode(world: cinedrone_world::World, cfg: cinedrone_sim::Config, dir: &std::path::Path) -> anyhow::Result<(cinedrone_sim::Env, Vec<cinedrone_sim::StepInfo>)> {
    #[cfg(feature = "flight")]
    return flight::flight_episode(world, cfg, dir);
    #[cfg(not(feature = "flight"))]
    {
        let _ = (world, cfg);
        anyhow::bail!("--flight {}: reading flight logs is not in this build (the 'flight' feature); run it with the cinedrone binary", dir.display())
    }
}

/// The exit code of a failed command: 3 when a flight lost its vehicle link, else 2.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    #[cfg(feature = "flight")]
    if let Some(cinedrone_flight::FlightError::Link(_)) = e.downcast_ref::<cinedrone_flight::FlightError>() {
        return 3;
    }
    let _ = e;
    2
}

/// An error as the binary prints it after `error: `: the outermost context first, then the
/// causes, on one line.
pub fn error_message(e: &anyhow::Error) -> String {
    e.chain().map(|c| c.to_string()).collect::<Vec<_>>().join(": ")
}
