//! Typed errors of the importers. Every message starts with the file it is about and then says
//! what is wrong with it, on one line, so the binary can print it as `error: ...` unchanged.

use std::path::PathBuf;

/// Errors from importing a point cloud or an elevation raster as a world.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file could not be opened or read (missing, permissions, an I/O failure).
    #[error("{}: {reason}", path.display())]
    Io { path: PathBuf, reason: String },
    /// The file is not what its extension says, or it is truncated or malformed.
    #[error("{}: {reason}", path.display())]
    Corrupt { path: PathBuf, reason: String },
    /// The file is well formed but uses something the importer does not handle (a point
    /// format, a coordinate system in degrees, a unit other than metre or foot, an extension).
    #[error("{}: {reason}", path.display())]
    Unsupported { path: PathBuf, reason: String },
    /// The file holds no usable data: an empty cloud, only noise points, only no-data cells.
    #[error("{}: {reason}", path.display())]
    Empty { path: PathBuf, reason: String },
    /// An import option is invalid for this file (cell size, window, a grid that is too large).
    #[error("{}: {option}: {reason}", path.display())]
    InvalidOption { path: PathBuf, option: String, reason: String },
    /// The imported world breaks a limit of `cinedrone_world::limits` (too small, too many
    /// cells, a surface too high); `field` is what breaks it (`cols`, `rows`, `heights`).
    #[error("{}: {field}: {reason}", path.display())]
    OutOfLimits { path: PathBuf, field: String, reason: String },
    /// A `--route` argument that does not parse.
    #[error("--route '{arg}': {reason}")]
    RouteArg { arg: String, reason: String },
    /// A route that is malformed or does not fit the imported map. `path` is the imported file,
    /// or the GeoJSON file the route came from; `field` is `routes.NAME` or `routes.NAME[i]`.
    #[error("{}: {field}: {reason}", path.display())]
    Route { path: PathBuf, field: String, reason: String },
}

impl ImportError {
    pub(crate) fn corrupt(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        ImportError::Corrupt { path: path.into(), reason: reason.into() }
    }
    pub(crate) fn unsupported(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        ImportError::Unsupported { path: path.into(), reason: reason.into() }
    }
    pub(crate) fn empty(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        ImportError::Empty { path: path.into(), reason: reason.into() }
    }
    pub(crate) fn io(path: impl Into<PathBuf>, e: impl std::fmt::Display) -> Self {
        ImportError::Io { path: path.into(), reason: e.to_string() }
    }
    pub(crate) fn option(path: impl Into<PathBuf>, option: impl Into<String>, reason: impl Into<String>) -> Self {
        ImportError::InvalidOption { path: path.into(), option: option.into(), reason: reason.into() }
    }
}
