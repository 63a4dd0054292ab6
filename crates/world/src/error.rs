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

/// The interval a config number must lie in, as its field's doc states it (`(0, 100] m`,
/// `[0.1, 3600] s`), and the one way every validator in the workspace checks and reports it:
/// a number outside it, or one that is not finite, is refused with the interval in the
/// message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    lo: f64,
    hi: f64,
    lo_open: bool,
    unit: &'static str,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64) -> Range {
        Range { lo, hi, lo_open: false, unit: "" }
    }
    /// `(lo, hi]`: above `lo`, up to `hi`.
    pub const fn above(lo: f64, hi: f64) -> Range {
        Range { lo, hi, lo_open: true, unit: "" }
    }
    /// The same interval with a unit in its message (`m`, `s`, `Hz`).
    pub const fn unit(self, unit: &'static str) -> Range {
        Range { unit, ..self }
    }
    /// Whether `v` lies in it (never for NaN or an infinity).
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite() && v <= self.hi && if self.lo_open { v > self.lo } else { v >= self.lo }
    }
    /// `Ok` for a value inside; else the reason, `must be in (0, 100] m, got 120`.
    pub fn check(&self, v: f64) -> Result<(), String> {
        if self.contains(v) {
            return Ok(());
        }
        let unit = if self.unit.is_empty() { String::new() } else { format!(" {}", self.unit) };
        Err(format!("must be in {}{}, {}]{unit}, got {v}", if self.lo_open { "(" } else { "[" }, self.lo, self.hi))
    }
}

#[cfg(test)]
mod tests {
    use super::Range;

    #[test]
    fn a_range_refuses_what_lies_outside_and_says_the_interval() {
        let r = Range::above(0.0, 100.0).unit("m");
        assert!(r.check(100.0).is_ok() && r.check(1e-9).is_ok());
        assert_eq!(r.check(0.0).unwrap_err(), "must be in (0, 100] m, got 0");
        assert_eq!(r.check(f64::NAN).unwrap_err(), "must be in (0, 100] m, got NaN");
        assert_eq!(Range::closed(0.1, 3600.0).check(4000.0).unwrap_err(), "must be in [0.1, 3600], got 4000");
        assert!(Range::closed(-1.0, 1.0).check(-1.0).is_ok() && !Range::closed(-1.0, 1.0).contains(f64::INFINITY));
    }
}
