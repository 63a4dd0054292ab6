//! `cinedrone`: the command-line binary. Everything but the allocator and the exit code
//! lives in the library (`lib.rs`). Exit codes: 0 success, 2 bad input or a failed job (the
//! message says which file, field and reason), 3 a flight's lost vehicle link, 101 only for a bug.

use std::process::ExitCode;

use clap::Parser;

// mimalloc: burn allocates for every tensor operation, and the DQN forward pass runs ~1.4-1.8x faster with mimalloc than with the system allocator.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    quiet_on_closed_pipe();
    let cli = cinedrone_cli::Cli::parse();
    match cinedrone_cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", cinedrone_cli::error_message(&e));
            ExitCode::from(cinedrone_cli::exit_code(&e))
        }
    }
}

/// A reader that stops early (`cinedrone worlds | head`) ends the process quietly, exit 0, as
/// it does ripgrep. Rust ignores SIGPIPE, so a print to a closed pipe panics ("failed
/// printing to stdout: Broken pipe"); this hook turns exactly that panic into the quiet exit
/// and leaves every other panic (a bug) to the default hook. SIGPIPE itself stays ignored,
/// so the servers and MAVLink links still see a closed socket as an error, not a kill.
fn quiet_on_closed_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info.payload_as_str().unwrap_or_default();
        if msg.starts_with("failed printing to std") && msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info)
    }));
}
