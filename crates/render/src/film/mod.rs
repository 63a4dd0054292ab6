//! Film clips of episodes: the simulator records the actor and the drone every tick (10 Hz by
//! default); a clip samples that record at its own frame rate, interpolating between ticks,
//! renders what the gimbal camera sees, overlays a strip with the time, the shot mode and the
//! reward of every step, and writes the frames as
//! - an H.264 MP4 (`.mp4`), by piping raw RGB frames to `ffmpeg` (libx264, yuv420p,
//!   `+faststart` so players can start before the whole file is read);
//! - an animated GIF (`.gif`), encoded here, so no external program is needed;
//! - a folder of PNG frames (a path without an extension or ending in `/`).
//!
//! Every output appears atomically: MP4 and GIF are written to a temporary file beside the
//! target and renamed into place when complete; PNG frames go to a scratch folder beside the
//! target folder and are moved into it when the clip is complete, so a failed clip leaves none.

mod clip;
mod overlay;
#[cfg(test)]
mod tests;
mod timeline;

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::thread::JoinHandle;

use cinedrone_sim::config::{ActorConfig, CameraConfig};
use cinedrone_sim::{FrameRecord, StepInfo};
use cinedrone_world::DVec3;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::camera::{Figure, Frame, Scene, View};
use crate::map::shot_color;

pub use clip::{ClipFormat, ClipOptions, ClipWriter, write_png};
pub use overlay::{Strip, draw_strip, strip_height};
pub use timeline::{Pose, Timeline, render_pose};

/// Errors from sampling an episode or writing a clip.
#[derive(Debug, thiserror::Error)]
pub enum FilmError {
    /// The episode has no frames to film.
    #[error("the episode has no frames to film")]
    EmptyEpisode,
    /// A time outside the recorded episode.
    #[error("time {t} s is outside the episode, which lasts {end:.2} s (0 to {end:.2})")]
    TimeOutside {
        /// The time asked for (s).
        t: f64,
        /// The episode's last frame (s).
        end: f64,
    },
    /// A frame rate that cannot be written.
    #[error("frame rate {fps}: {reason}")]
    FrameRate {
        /// The frame rate asked for (frames per second).
        fps: f64,
        /// Why it cannot be used.
        reason: String,
    },
    /// The output path names a format that is not supported.
    #[error("{path}: unsupported clip format '.{ext}' (use .mp4, .gif, or a folder path without an extension for PNG frames)")]
    UnsupportedFormat {
        /// The output path.
        path: String,
        /// Its extension.
        ext: String,
    },
    /// The `ffmpeg` program could not be found.
    #[error("ffmpeg not found (tried '{program}'): MP4 output needs it; install it with `apt-get install ffmpeg` (Debian, Ubuntu), or write a .gif or a folder of PNG frames instead, which need no ffmpeg")]
    FfmpegMissing {
        /// The program that was tried.
        program: String,
    },
    /// `ffmpeg` failed to start or to encode.
    #[error("ffmpeg: {reason}")]
    Ffmpeg {
        /// What went wrong, with ffmpeg's own message where it gave one.
        reason: String,
    },
    /// A frame of the wrong size was pushed.
    #[error("frame of {got} bytes pushed to a {width}x{height} clip (expected {expected})")]
    FrameSize {
        /// Clip width.
        width: u32,
        /// Clip height.
        height: u32,
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// Drawing the overlay failed (fonts).
    #[error("drawing the overlay: {reason}")]
    Draw {
        /// The drawing backend's message.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> FilmError {
    FilmError::Io { path: path.display().to_string(), reason: e.to_string() }
}
