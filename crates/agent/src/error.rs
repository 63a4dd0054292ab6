//! What can go wrong: every error names the file and says what is wrong with it.

use std::path::PathBuf;

use cinedrone_sim::ConfigError;

/// An agent error.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A config file that could not be read or is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A weight file that is missing, truncated, corrupt or does not fit the network.
    #[error("{}: {reason}", path.display())]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A checkpoint that is missing, damaged or belongs to another run.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A training run's `metrics.csv` that cannot be read back.
    #[error("{}: {reason}", path.display())]
    Metrics {
        /// The file.
        path: PathBuf,
        /// What is wrong (the csv reader's message names the record and field).
        reason: String,
    },
    /// A file that could not be read or written.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause. (Not a `source`: the message already carries it, and an error chain
        /// printed link by link would say it twice.)
        cause: std::io::Error,
    },
    /// The world or route.
    #[error(transparent)]
    World(#[from] cinedrone_world::WorldError),
    /// The reward source could not go on (a rating run stopped, its database failed).
    #[error("{reason}")]
    Interrupted {
        /// What happened.
        reason: String,
    },
    /// The caller asked the run to stop (Ctrl-C in Python); its progress is saved.
    #[error("stopped after {episodes} episodes; the checkpoint in {} continues the run (--resume)", out.display())]
    Stopped {
        /// Episodes done and saved.
        episodes: u64,
        /// The run directory.
        out: PathBuf,
    },
}

impl AgentError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> AgentError {
        AgentError::Io { path: path.into(), cause: source }
    }
    pub(crate) fn weights(path: impl Into<PathBuf>, reason: impl Into<String>) -> AgentError {
        AgentError::Weights { path: path.into(), reason: reason.into() }
    }
    pub(crate) fn checkpoint(path: impl Into<PathBuf>, reason: impl Into<String>) -> AgentError {
        AgentError::Checkpoint { path: path.into(), reason: reason.into() }
    }
}
