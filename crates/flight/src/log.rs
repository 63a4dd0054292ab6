//! The flight log: `DIR/flight.jsonl`, one JSON object per control tick, written line by
//! line as the flight goes (so a crash loses at most the last line), and `DIR/summary.json`
//! at the end (written atomically). `cinedrone map --flight` and `film --flight` read it back.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::FlightError;

/// The log's file name inside the log directory.
pub const FLIGHT_LOG: &str = "flight.jsonl";
/// The summary's file name inside the log directory.
pub const SUMMARY: &str = "summary.json";

/// One control tick.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FlightRow {
    /// Seconds since filming began (negative before).
    pub t: f64,
    /// The vehicle's clock (s since boot, from its telemetry).
    pub vehicle_t: f64,
    /// What `fly` was doing: `takeoff`, `stream`, `film`, `hover`, `end`.
    pub phase: String,
    /// Vehicle position, world metres.
    pub pos: [f64; 3],
    /// Vehicle velocity, m/s.
    pub vel: [f64; 3],
    /// The position setpoint sent, world metres (none when nothing was sent).
    pub setpoint: Option<[f64; 3]>,
    /// The velocity setpoint sent, m/s.
    pub setpoint_vel: Option<[f64; 3]>,
    /// The actor's estimated feet position, world metres.
    pub actor: Option<[f64; 2]>,
    /// The last raw fix of the actor, world metres.
    pub actor_fix: Option<[f64; 2]>,
    /// Seconds since that fix.
    pub fix_age_s: Option<f64>,
    /// The shot being flown.
    pub shot: String,
    /// Time of the decision (crop + policy) taken at this tick, in µs.
    pub decision_us: Option<f64>,
    /// Time of the plan made at this tick, in µs.
    pub plan_us: Option<f64>,
    /// The planner's plan was rejected by the safety layer at this tick (a verified fallback
    /// was flown instead).
    pub safety_rejected: bool,
    /// The setpoint had to be clamped to the geofence.
    pub geofenced: bool,
    /// Messages received, lost (by sequence numbers) and sent so far.
    pub link: [u64; 3],
    /// The last round trip, ms.
    pub rtt_ms: Option<f64>,
}

/// Appends rows to `DIR/flight.jsonl`.
pub struct FlightLog {
    out: Option<BufWriter<File>>,
    path: PathBuf,
    /// Every row, kept for the summary.
    pub rows: Vec<FlightRow>,
}

impl FlightLog {
    /// A log in `dir` (created), or one that only keeps rows in memory.
    pub fn create(dir: Option<&Path>) -> Result<FlightLog, FlightError> {
        let Some(dir) = dir else { return Ok(FlightLog { out: None, path: PathBuf::new(), rows: vec![] }) };
        std::fs::create_dir_all(dir).map_err(|source| FlightError::Io { path: dir.to_path_buf(), source })?;
        let path = dir.join(FLIGHT_LOG);
        let f = File::create(&path).map_err(|source| FlightError::Io { path: path.clone(), source })?;
        Ok(FlightLog { out: Some(BufWriter::new(f)), path, rows: vec![] })
    }

    /// Appends a row.
    pub fn push(&mut self, row: FlightRow) -> Result<(), FlightError> {
        if let Some(out) = &mut self.out {
            let line = serde_json::to_string(&row).expect("a row serialises");
            writeln!(out, "{line}").map_err(|source| FlightError::Io { path: self.path.clone(), source })?;
            // A line per tick reaches the disk within a second (20 rows).
            if self.rows.len().is_multiple_of(20) {
                out.flush().map_err(|source| FlightError::Io { path: self.path.clone(), source })?;
            }
        }
        self.rows.push(row);
        Ok(())
    }

    /// Flushes what is buffered.
    pub fn flush(&mut self) -> Result<(), FlightError> {
        if let Some(out) = &mut self.out {
            out.flush().map_err(|source| FlightError::Io { path: self.path.clone(), source })?;
        }
        Ok(())
    }
}

/// Reads `DIR/flight.jsonl`; the error names the file and line.
pub fn read(dir: &Path) -> Result<Vec<FlightRow>, FlightError> {
    let path = dir.join(FLIGHT_LOG);
    let f = File::open(&path).map_err(|source| FlightError::Io { path: path.clone(), source })?;
    let mut rows = vec![];
    for (i, line) in BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|source| FlightError::Io { path: path.clone(), source })?;
        if line.trim().is_empty() {
            continue;
        }
        let row: FlightRow = serde_json::from_str(&line).map_err(|e| FlightError::invalid(format!("{}: line {}", path.display(), i + 1), e.to_string()))?;
        rows.push(row);
    }
    Ok(rows)
}

/// Median and 99th percentile of `v` (nearest rank), `None` when empty.
pub fn median_p99(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    Some((rank(0.5), rank(0.99)))
}
