//! Typed errors of the world layer. Every message names what was wrong and where, so the
//! binary can print it on one line.

use std::path::PathBuf;

/// Errors from building, loading, saving or validating worlds.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A built-in world name that does not exist.
    #[error("unknown world '{name}' (built-in worlds: {valid}; or give a path to a NAME.world.toml file)")]
    UnknownWorld { name: String, valid: String },
    /// A route name the world does not have.
    #[error("world '{world}' has no route '{route}' (routes: {valid})")]
    UnknownRoute { world: String, route: String, valid: String },
    /// A file could not be read or written.
    #[error("{}: {reason}", path.display())]
    Io { path: PathBuf, reason: String },
    /// A field of a world file (or a raster it names) is missing or invalid.
    #[error("{}: {field}: {reason}", path.display())]
    Invalid { path: PathBuf, field: String, reason: String },
    /// A height map or route built in memory is inconsistent.
    #[error("{field}: {reason}")]
    Inconsistent { field: String, reason: String },
}

/// A config value outside its documented range: the one shape of every config error in
/// the workspace (`reward`, `planner`, `render`, and the simulator's own tables), printed
/// `SECTION.FIELD: reason`. A config read from a file adds the file in front
/// (`cinedrone_sim::ConfigError`: `FILE: SECTION.FIELD: reason`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{section}.{field}: {reason}")]
pub struct FieldError {
    /// The config table (`reward`, `planner`, `render`, ...).
    pub section: &'static str,
    /// The field inside it (dotted for nested tables: `chomp.eta`).
    pub field: String,
    /// What is wrong, with the valid range.
    pub reason: String,
}

impl FieldError {
    /// A field error of `section`.
    pub fn new(section: &'static str, field: impl Into<String>, reason: impl Into<String>) -> Self {
        FieldError { section, field: field.into(), reason: reason.into() }
    }
    /// The dotted path `section.field`.
    pub fn path(&self) -> String {
        format!("{}.{}", self.section, self.field)
    }
}

impl WorldError {
    /// Shorthand for an [`WorldError::Invalid`] error.
    pub fn invalid(path: impl Into<PathBuf>, field: impl Into<String>, reason: impl Into<String>) -> Self {
        WorldError::Invalid { path: path.into(), field: field.into(), reason: reason.into() }
    }

    /// Shorthand for an [`WorldError::Inconsistent`] error.
    pub fn inconsistent(field: impl Into<String>, reason: impl Into<String>) -> Self {
        WorldError::Inconsistent { field: field.into(), reason: reason.into() }
    }
}
