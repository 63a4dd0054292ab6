//! Flying the director on a real drone over MAVLink 2 (`common` dialect).
//!
//! - [`fly`]: the companion computer's loop. It reads the vehicle's state and the actor's
//!   position from the field, runs the simulator's decision loop on them ([`cinedrone_sim::Env`]
//!   driven from outside: a shot every decision step from the pre-mapped world's crop, CHOMP
//!   replanning at 5 Hz, the safety layer checking every plan) and streams position setpoints
//!   in OFFBOARD (PX4) or GUIDED (ArduPilot) mode, with a geofence and failsafes.
//! - [`sitl`]: a MAVLink vehicle for testing without a drone: the simulator's dynamics,
//!   collision rule and actor behind PX4's (or ArduPilot's) MAVLink interface, scoring what
//!   really flew with the hand-crafted reward.
//! - [`estimator`]: the constant-velocity Kalman filter that turns noisy GPS fixes of the
//!   actor into the position the planner and the policy need.
//! - [`modes`]: the autopilots' custom flight modes; [`frames`]: the vehicle's local NED
//!   frame tied to the world's metres; [`log`]: the flight log.
//!
//! **Invariant:** `fly` never sends a setpoint outside the world's map (less the drone's
//! radius) or its altitude band, and after the vehicle leaves the mode `fly` put it in, `fly`
//! sends no further setpoint or mode command.

pub mod estimator;
pub mod fly;
pub mod frames;
pub mod link;
pub mod log;
pub mod modes;
pub mod sitl;

pub use mavlink::dialects::common::MavMessage;

/// A flight that could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    /// A bad option or config value: the field and the reason.
    #[error("{field}: {reason}")]
    Invalid {
        /// The option or config field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The vehicle is not in a state to fly from (outside the map, in an obstacle, no
    /// position, no actor): `fly` refuses to start.
    #[error("refusing to fly: {0}")]
    Refused(String),
    /// The MAVLink link failed or went silent.
    #[error("vehicle link: {0}")]
    Link(String),
    /// The vehicle refused or did not carry out a command.
    #[error("vehicle: {0}")]
    Vehicle(String),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

impl FlightError {
    /// Shorthand for [`FlightError::Invalid`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> FlightError {
        FlightError::Invalid { field: field.into(), reason: reason.into() }
    }
}
