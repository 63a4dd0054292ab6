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

/// Where the camera and the actor are at one instant of an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Time since the episode began (s).
    pub t: f64,
    /// Actor feet position (z = the ground under the actor).
    pub feet: DVec3,
    /// Actor heading (rad).
    pub heading: f64,
    /// Drone (camera) position.
    pub drone: DVec3,
    /// Index into the episode's steps of the step flown at this instant.
    pub step: usize,
}

/// The frames of an episode in time order, for sampling at any instant.
pub struct Timeline<'a> {
    steps: &'a [StepInfo],
    frames: Vec<(usize, &'a FrameRecord)>,
}

impl<'a> Timeline<'a> {
    /// The timeline of an episode's steps, as `run_episode` returns them.
    pub fn new(steps: &'a [StepInfo]) -> Result<Timeline<'a>, FilmError> {
        let frames: Vec<(usize, &FrameRecord)> = steps.iter().enumerate().flat_map(|(i, s)| s.frames.iter().map(move |f| (i, f))).collect();
        if frames.is_empty() {
            return Err(FilmError::EmptyEpisode);
        }
        Ok(Timeline { steps, frames })
    }

    /// The episode's steps.
    pub fn steps(&self) -> &'a [StepInfo] {
        self.steps
    }

    /// Time of the last recorded frame (s): the episode's length, shorter than planned if the
    /// drone collided.
    pub fn end(&self) -> f64 {
        self.frames.last().expect("a timeline has frames").1.t
    }

    /// The pose at time `t` (s since the episode began), interpolated linearly between the
    /// recorded frames around it (the heading the short way round). Before the first record
    /// (one tick in) it holds the first; `t` past the end is refused.
    pub fn pose(&self, t: f64) -> Result<Pose, FilmError> {
        let end = self.end();
        if !(t.is_finite() && t >= 0.0 && t <= end + 1e-9) {
            return Err(FilmError::TimeOutside { t, end });
        }
        // The first frame at or after t; its step is the one flown at t.
        let i = self.frames.partition_point(|(_, f)| f.t < t).min(self.frames.len() - 1);
        let (step, b) = self.frames[i];
        if i == 0 || b.t <= t {
            return Ok(Pose { t, feet: b.actor, heading: b.heading, drone: b.drone, step });
        }
        let a = self.frames[i - 1].1;
        let w = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
        let dh = (b.heading - a.heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        Ok(Pose { t, feet: a.actor.lerp(b.actor, w), heading: a.heading + dh * w, drone: a.drone.lerp(b.drone, w), step })
    }

    /// The recorded frame nearest to time `t` (with the simulator's metrics of that tick).
    pub fn nearest(&self, t: f64) -> &'a FrameRecord {
        let i = self.frames.partition_point(|(_, f)| f.t < t).min(self.frames.len() - 1);
        let best = if i > 0 && (t - self.frames[i - 1].1.t).abs() <= (self.frames[i].1.t - t).abs() { i - 1 } else { i };
        self.frames[best].1
    }

    /// Times of the frames of a clip at `fps` frames per second lasting `duration` seconds (cut
    /// to the episode's length): `k / fps` for k = 0, 1, …
    pub fn frame_times(&self, fps: f64, duration: f64) -> Vec<f64> {
        let length = duration.min(self.end());
        let n = (length * fps + 1e-9).floor().max(0.0) as usize;
        (0..n).map(|k| k as f64 / fps).collect()
    }
}

/// Renders the gimbal camera's view at `pose` into `frame`: the drone looking at the actor's
/// centre, the actor drawn as the simulator's body.
pub fn render_pose(scene: &Scene, pose: &Pose, actor: &ActorConfig, camera: &CameraConfig, frame: &mut Frame) {
    let view = View::gimbal(pose.drone, pose.feet, actor, camera);
    scene.render_into(&view, Some(&Figure::actor(pose.feet, actor)), frame);
}

/// What the strip at the bottom of a frame shows.
pub struct Strip<'a> {
    /// Time of the frame (s).
    pub t: f64,
    /// Index of the step flown at that time.
    pub step: usize,
    /// The episode's steps (shot, count and reward of each).
    pub steps: &'a [StepInfo],
    /// A label drawn at the right (world, route, policy), if it fits.
    pub label: &'a str,
}

/// Height of the strip in pixels for an image `height` pixels high.
pub fn strip_height(height: u32) -> u32 {
    (height / 7).clamp(14, 120).min(height)
}

/// Draws the strip over the bottom rows of an RGB image: the time, the step, its shot mode,
/// repetition count and reward on one line; below it a bar of the whole episode, one segment
/// per step in its shot's colour with its reward, and a playhead at the frame's time.
pub fn draw_strip(rgb: &mut [u8], width: u32, height: u32, strip: &Strip) -> Result<(), FilmError> {
    let expected = width as usize * height as usize * 3;
    if rgb.len() != expected {
        return Err(FilmError::FrameSize { width, height, expected, got: rgb.len() });
    }
    let sh = strip_height(height);
    let y0 = height - sh;
    // Darken the band so white text reads over any scene.
    for px in rgb[y0 as usize * width as usize * 3..].iter_mut() {
        *px = (*px as u32 * 3 / 10) as u8;
    }
    let draw_err = |e: &dyn std::fmt::Display| FilmError::Draw { reason: e.to_string() };
    let root = BitMapBackend::with_buffer(rgb, (width, height)).into_drawing_area();
    let font_px = (sh as f64 * 0.36).max(6.0);
    let font = ("sans-serif", font_px).into_font().color(&WHITE);
    let (w, y0) = (width as i32, y0 as i32);
    let pad = (sh as i32 / 6).max(2);
    let n = strip.steps.len();
    let cur = strip.steps.get(strip.step);
    let mut line = format!("{:5.1} s   step {}/{}", strip.t, (strip.step + 1).min(n), n);
    if let Some(s) = cur {
        line += &format!("   {} x{}   reward {}", s.shot.name(), s.count, reward_text(s));
    }
    let text_y = y0 + pad / 2 + (font_px * 0.55) as i32;
    root.draw(&Text::new(line.clone(), (pad, text_y), font.clone().pos(Pos::new(HPos::Left, VPos::Center)))).map_err(|e| draw_err(&e))?;
    if !strip.label.is_empty() {
        let (lw, _) = root.estimate_text_size(&line, &font).map_err(|e| draw_err(&e))?;
        let (labw, _) = root.estimate_text_size(strip.label, &font).map_err(|e| draw_err(&e))?;
        if pad + lw as i32 + 3 * pad + labw as i32 <= w - pad {
            root.draw(&Text::new(strip.label.to_string(), (w - pad, text_y), font.clone().pos(Pos::new(HPos::Right, VPos::Center)))).map_err(|e| draw_err(&e))?;
        }
    }
    // The episode bar: each step from the previous step's last frame to its own.
    let ends: Vec<f64> = strip.steps.iter().scan(0.0, |last, s| {
        *last = s.frames.last().map(|f| f.t).unwrap_or(*last);
        Some(*last)
    }).collect();
    let total = ends.last().copied().unwrap_or(0.0).max(1e-9);
    let (bx0, bx1) = (pad, w - pad);
    let (by0, by1) = (y0 + sh as i32 / 2 + 1, height as i32 - pad / 2 - 1);
    let to_x = |t: f64| bx0 + ((bx1 - bx0) as f64 * (t / total).clamp(0.0, 1.0)).round() as i32;
    let small = ("sans-serif", (font_px * 0.9).max(6.0)).into_font().color(&WHITE);
    let mut start = 0.0;
    for (i, (s, &end)) in strip.steps.iter().zip(&ends).enumerate() {
        let (xa, xb) = (to_x(start), to_x(end));
        start = end;
        let RGBColor(r, g, b) = shot_color(s.shot);
        // Steps other than the current one are drawn dimmer.
        let k = if i == strip.step { 1.0 } else { 0.55 };
        let fill = RGBColor((r as f64 * k) as u8, (g as f64 * k) as u8, (b as f64 * k) as u8);
        root.draw(&Rectangle::new([(xa, by0), (xb - 1, by1)], fill.filled())).map_err(|e| draw_err(&e))?;
        let text = reward_text(s);
        let (tw, _) = root.estimate_text_size(&text, &small).map_err(|e| draw_err(&e))?;
        if (tw as i32) < xb - xa - 4 {
            let color = if s.reward.collided { RGBColor(255, 60, 60) } else { WHITE };
            root.draw(&Text::new(text, ((xa + xb) / 2, (by0 + by1) / 2), small.clone().color(&color).pos(Pos::new(HPos::Center, VPos::Center)))).map_err(|e| draw_err(&e))?;
        }
    }
    let xp = to_x(strip.t);
    root.draw(&Rectangle::new([(xp - 1, by0 - 2), (xp + 1, by1 + 2)], WHITE.filled())).map_err(|e| draw_err(&e))?;
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

fn reward_text(s: &StepInfo) -> String {
    if s.reward.collided { format!("{:+.2} crash", s.reward.total) } else { format!("{:+.2}", s.reward.total) }
}

/// The kind of file a clip is written as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClipFormat {
    /// H.264 in an MP4 container, encoded by `ffmpeg`.
    Mp4,
    /// Animated GIF.
    Gif,
    /// A folder of PNG frames `frame_00000.png`, `frame_00001.png`, …
    PngFrames,
}

impl ClipFormat {
    /// The format an output path asks for: `.mp4`, `.gif`, or a folder (a path ending in `/`
    /// or without an extension).
    pub fn for_path(path: &Path) -> Result<ClipFormat, FilmError> {
        let s = path.to_string_lossy();
        if s.ends_with('/') || s.ends_with(std::path::MAIN_SEPARATOR) || path.is_dir() {
            return Ok(ClipFormat::PngFrames);
        }
        match path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()) {
            None => Ok(ClipFormat::PngFrames),
            Some(e) if e == "mp4" => Ok(ClipFormat::Mp4),
            Some(e) if e == "gif" => Ok(ClipFormat::Gif),
            Some(e) => Err(FilmError::UnsupportedFormat { path: path.display().to_string(), ext: e }),
        }
    }
}

/// How clips are encoded.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipOptions {
    /// The `ffmpeg` program: a name looked up on `PATH` or a path (default `ffmpeg`; the
    /// CLI takes it from the environment variable `CINEDRONE_FFMPEG` when set).
    pub ffmpeg: PathBuf,
    /// x264 constant rate factor: 0 lossless … 51 worst; 18–23 looks good (default 20).
    pub crf: u8,
    /// x264 preset, trading encoding speed for file size (default `medium`).
    pub preset: String,
    /// GIF colour quantisation speed, 1 (best, slowest) … 30 (fastest) (default 10).
    pub gif_speed: i32,
}

impl Default for ClipOptions {
    fn default() -> Self {
        ClipOptions { ffmpeg: PathBuf::from("ffmpeg"), crf: 20, preset: "medium".into(), gif_speed: 10 }
    }
}

enum Sink {
    Mp4 { child: Child, stdin: Option<ChildStdin>, stderr: Option<JoinHandle<String>>, tmp: PathBuf },
    Gif { enc: Option<gif::Encoder<BufWriter<File>>>, tmp: PathBuf, fps: f64, speed: i32 },
    /// Frames go to `tmp` (a scratch folder beside `dir`) and into `dir` only at the end.
    Pngs { dir: PathBuf, tmp: PathBuf },
    Done,
}

/// Writes the frames of a clip as they are pushed, in the format its path asks for.
/// Dropping a writer without [`ClipWriter::finish`] discards the partial output.
pub struct ClipWriter {
    path: PathBuf,
    width: u32,
    height: u32,
    frames: usize,
    sink: Sink,
}

/// The temporary file beside `path` that a clip is written to before it is renamed.
fn temp_beside(path: &Path) -> Result<PathBuf, FilmError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let name = path.file_name().ok_or_else(|| io_err(path, "not a file path"))?;
    Ok(dir.join(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id())))
}

impl ClipWriter {
    /// Starts a clip of `width × height` frames at `fps` frames per second at `path`. For MP4
    /// this starts `ffmpeg` at once, so a missing encoder is reported before any rendering.
    pub fn create(path: &Path, width: u32, height: u32, fps: f64, opts: &ClipOptions) -> Result<ClipWriter, FilmError> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 240.0) {
            return Err(FilmError::FrameRate { fps, reason: "must be a number of frames per second in (0, 240]".into() });
        }
        let format = ClipFormat::for_path(path)?;
        let sink = match format {
            ClipFormat::Mp4 => {
                let tmp = temp_beside(path)?;
                let mut cmd = Command::new(&opts.ffmpeg);
                cmd.args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
                    .args(["-s", &format!("{width}x{height}"), "-r", &format!("{fps}"), "-i", "-", "-an"])
                    .args(["-c:v", "libx264", "-preset", &opts.preset, "-crf", &opts.crf.to_string()])
                    // yuv420p (what players expect) needs even sides: pad odd ones by a pixel.
                    .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4"])
                    .arg(&tmp)
                    .stdin(Stdio::piped())
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped());
                let mut child = cmd.spawn().map_err(|e| match e.kind() {
                    std::io::ErrorKind::NotFound => FilmError::FfmpegMissing { program: opts.ffmpeg.display().to_string() },
                    _ => FilmError::Ffmpeg { reason: format!("starting '{}': {e}", opts.ffmpeg.display()) },
                })?;
                let stdin = child.stdin.take();
                // Read ffmpeg's messages as they come, so a full pipe never stalls it.
                let stderr = child.stderr.take().map(|mut err| {
                    std::thread::spawn(move || {
                        let mut s = String::new();
                        let _ = err.read_to_string(&mut s);
                        s
                    })
                });
                Sink::Mp4 { child, stdin, stderr, tmp }
            }
            ClipFormat::Gif => {
                if fps > 50.0 {
                    return Err(FilmError::FrameRate { fps, reason: "GIF frame delays are whole hundredths of a second: at most 50 frames per second".into() });
                }
                let (w, h) = (u16::try_from(width), u16::try_from(height));
                let (Ok(w), Ok(h)) = (w, h) else {
                    return Err(FilmError::Io { path: path.display().to_string(), reason: format!("{width}x{height} is too large for a GIF (at most 65535 a side)") });
                };
                let tmp = temp_beside(path)?;
                let file = File::create(&tmp).map_err(|e| io_err(&tmp, e))?;
                let mut enc = gif::Encoder::new(BufWriter::new(file), w, h, &[]).map_err(|e| io_err(&tmp, e))?;
                enc.set_repeat(gif::Repeat::Infinite).map_err(|e| io_err(&tmp, e))?;
                Sink::Gif { enc: Some(enc), tmp, fps, speed: opts.gif_speed.clamp(1, 30) }
            }
            ClipFormat::PngFrames => {
                // A scratch folder, so a failed clip (a full disk) leaves no partial frames.
                let dir = path.components().as_path().to_path_buf();
                if dir.exists() && !dir.is_dir() {
                    return Err(io_err(&dir, "exists and is not a folder"));
                }
                let tmp = temp_beside(&dir)?;
                let _ = std::fs::remove_dir_all(&tmp);
                std::fs::create_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
                Sink::Pngs { dir, tmp }
            }
        };
        Ok(ClipWriter { path: path.to_path_buf(), width, height, frames: 0, sink })
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Appends one frame of RGB bytes (row-major, `width × height × 3`).
    pub fn push(&mut self, rgb: &[u8]) -> Result<(), FilmError> {
        let expected = self.width as usize * self.height as usize * 3;
        if rgb.len() != expected {
            return Err(FilmError::FrameSize { width: self.width, height: self.height, expected, got: rgb.len() });
        }
        let k = self.frames;
        match &mut self.sink {
            Sink::Mp4 { stdin, .. } => {
                let pipe = stdin.as_mut().expect("open until finish");
                if let Err(e) = pipe.write_all(rgb) {
                    // ffmpeg has stopped: its own message says why.
                    let reason = self.stop_ffmpeg().unwrap_or_else(|| e.to_string());
                    return Err(FilmError::Ffmpeg { reason });
                }
            }
            Sink::Gif { enc, tmp, fps, speed } => {
                // Delays in hundredths of a second, rounded so that the clip keeps time:
                // at 15 fps they go 7, 7, 6, 7, 7, 6, …
                let cs = |i: usize| (i as f64 * 100.0 / *fps).round() as u64;
                let delay = (cs(k + 1) - cs(k)).clamp(1, u16::MAX as u64) as u16;
                let mut frame = gif::Frame::from_rgb_speed(self.width as u16, self.height as u16, rgb, *speed);
                frame.delay = delay;
                enc.as_mut().expect("open until finish").write_frame(&frame).map_err(|e| io_err(tmp, e))?;
            }
            Sink::Pngs { tmp, .. } => {
                write_png(&tmp.join(format!("frame_{k:05}.png")), self.width, self.height, rgb)?;
            }
            Sink::Done => unreachable!("a finished writer is consumed"),
        }
        self.frames += 1;
        Ok(())
    }

    /// Closes ffmpeg's input, waits for it and returns its message if it failed.
    fn stop_ffmpeg(&mut self) -> Option<String> {
        if let Sink::Mp4 { child, stdin, stderr, .. } = &mut self.sink {
            drop(stdin.take());
            let status = child.wait().ok();
            let msg = stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
            if status.is_some_and(|s| s.success()) {
                return None;
            }
            let msg = msg.trim();
            return Some(match status {
                Some(s) if msg.is_empty() => format!("exited with {s}"),
                Some(s) => format!("exited with {s}: {}", msg.lines().last().unwrap_or(msg)),
                None => "could not be waited for".into(),
            });
        }
        None
    }

    /// Completes the clip and moves it into place; returns the number of frames written. A
    /// folder of frames loses any `frame_NNNNN.png` left from a longer earlier clip.
    pub fn finish(mut self) -> Result<usize, FilmError> {
        let frames = self.frames;
        if let Some(reason) = self.stop_ffmpeg() {
            return Err(FilmError::Ffmpeg { reason });
        }
        match std::mem::replace(&mut self.sink, Sink::Done) {
            Sink::Mp4 { tmp, .. } => {
                std::fs::rename(&tmp, &self.path).map_err(|e| io_err(&self.path, e))?;
            }
            Sink::Gif { mut enc, tmp, .. } => {
                let result = (|| -> Result<(), String> {
                    let w = enc.take().expect("open until finish").into_inner().map_err(|e| e.to_string())?;
                    let f = w.into_inner().map_err(|e| e.error().to_string())?;
                    f.sync_all().map_err(|e| e.to_string())?;
                    std::fs::rename(&tmp, &self.path).map_err(|e| e.to_string())
                })();
                if let Err(reason) = result {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(FilmError::Io { path: self.path.display().to_string(), reason });
                }
            }
            Sink::Pngs { dir, tmp } => {
                let result = move_frames(&tmp, &dir, frames);
                let _ = std::fs::remove_dir_all(&tmp);
                result?;
            }
            Sink::Done => {}
        }
        Ok(frames)
    }
}

impl Drop for ClipWriter {
    fn drop(&mut self) {
        match std::mem::replace(&mut self.sink, Sink::Done) {
            Sink::Mp4 { mut child, stdin, tmp, .. } => {
                drop(stdin);
                let _ = child.kill();
                let _ = child.wait();
                let _ = std::fs::remove_file(tmp);
            }
            Sink::Gif { enc, tmp, .. } => {
                drop(enc);
                let _ = std::fs::remove_file(tmp);
            }
            Sink::Pngs { tmp, .. } => {
                let _ = std::fs::remove_dir_all(tmp);
            }
            Sink::Done => {}
        }
    }
}

/// Puts the finished frames of the scratch folder `tmp` into `dir`: a rename of the folder
/// when `dir` does not exist yet, else frame by frame (renames, which need no space), after
/// which any `frame_NNNNN.png` from a longer earlier clip is removed.
fn move_frames(tmp: &Path, dir: &Path, frames: usize) -> Result<(), FilmError> {
    if !dir.exists() {
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
        }
        return std::fs::rename(tmp, dir).map_err(|e| io_err(dir, e));
    }
    for k in 0..frames {
        let name = format!("frame_{k:05}.png");
        std::fs::rename(tmp.join(&name), dir.join(&name)).map_err(|e| io_err(&dir.join(&name), e))?;
    }
    let stale = std::fs::read_dir(dir).map_err(|e| io_err(dir, e))?;
    for entry in stale.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let index = name.strip_prefix("frame_").and_then(|n| n.strip_suffix(".png")).filter(|n| n.len() == 5).and_then(|n| n.parse::<usize>().ok());
        if index.is_some_and(|i| i >= frames) {
            std::fs::remove_file(entry.path()).map_err(|e| io_err(&entry.path(), e))?;
        }
    }
    Ok(())
}

/// Writes RGB bytes as a PNG, atomically (a temporary file renamed into place).
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), FilmError> {
    use image::ImageEncoder;
    let expected = width as usize * height as usize * 3;
    if rgb.len() != expected {
        return Err(FilmError::FrameSize { width, height, expected, got: rgb.len() });
    }
    cinedrone_world::file::atomic_write(path, |w| {
        image::codecs::png::PngEncoder::new(w).write_image(rgb, width, height, image::ExtendedColorType::Rgb8).map_err(std::io::Error::other)
    })
    .map_err(|e| FilmError::Io { path: path.display().to_string(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_reward::{FrameMetrics, RewardBreakdown};
    use cinedrone_sim::Shot;

    fn record(t: f64, x: f64, heading: f64) -> FrameRecord {
        FrameRecord {
            t,
            actor: DVec3::new(x, 0.0, 0.0),
            heading,
            drone: DVec3::new(x - 8.0, 0.0, 4.0),
            metrics: FrameMetrics { tilt: 0.0, presence: 0.0, occlusion: 0.0, collision: false },
        }
    }

    fn steps() -> Vec<StepInfo> {
        let step = |k: u32, shot: Shot, frames: Vec<FrameRecord>| StepInfo {
            step: k,
            shot,
            prev_shot: Shot::Back,
            count: 1,
            switched: false,
            switch_180: false,
            reward: RewardBreakdown { total: 0.5 * k as f64, ..RewardBreakdown::default() },
            frames,
        };
        vec![
            step(1, Shot::Back, (1..=10).map(|i| record(i as f64 * 0.1, i as f64, 3.0)).collect()),
            step(2, Shot::Left, (11..=20).map(|i| record(i as f64 * 0.1, i as f64, -3.0)).collect()),
        ]
    }

    #[test]
    fn poses_interpolate_between_ticks() {
        let s = steps();
        let tl = Timeline::new(&s).unwrap();
        assert!((tl.end() - 2.0).abs() < 1e-12);
        let p = tl.pose(0.55).unwrap();
        assert!((p.feet.x - 5.5).abs() < 1e-9 && (p.drone.x + 2.5).abs() < 1e-9);
        assert_eq!(p.step, 0);
        assert_eq!(tl.pose(1.05).unwrap().step, 1);
        // The heading turns the short way, through ±π, not through 0.
        let h = tl.pose(1.05).unwrap().heading;
        assert!(h.abs() > 3.0, "{h}");
        // Before the first tick: held; after the end: refused.
        assert_eq!(tl.pose(0.0).unwrap().feet.x, 1.0);
        assert!(matches!(tl.pose(2.5), Err(FilmError::TimeOutside { .. })));
        assert_eq!(tl.frame_times(10.0, 30.0).len(), 20);
        assert_eq!(tl.frame_times(15.0, 1.0).len(), 15);
    }

    #[test]
    fn formats_follow_the_path() {
        assert_eq!(ClipFormat::for_path(Path::new("a/clip.mp4")).unwrap(), ClipFormat::Mp4);
        assert_eq!(ClipFormat::for_path(Path::new("clip.GIF")).unwrap(), ClipFormat::Gif);
        assert_eq!(ClipFormat::for_path(Path::new("frames/")).unwrap(), ClipFormat::PngFrames);
        assert_eq!(ClipFormat::for_path(Path::new("frames")).unwrap(), ClipFormat::PngFrames);
        assert!(matches!(ClipFormat::for_path(Path::new("clip.avi")), Err(FilmError::UnsupportedFormat { .. })));
    }

    #[test]
    fn a_missing_ffmpeg_is_named_with_the_fix() {
        let dir = std::env::temp_dir().join(format!("cinedrone-film-test-{}", std::process::id()));
        let opts = ClipOptions { ffmpeg: PathBuf::from("/nonexistent/ffmpeg"), ..ClipOptions::default() };
        let err = ClipWriter::create(&dir.join("c.mp4"), 32, 18, 10.0, &opts).err().expect("no ffmpeg there");
        assert!(matches!(err, FilmError::FfmpegMissing { .. }));
        assert!(err.to_string().contains("apt-get install ffmpeg"), "{err}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn gif_keeps_time_and_png_folders_drop_stale_frames() {
        let dir = std::env::temp_dir().join(format!("cinedrone-film-gif-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (w, h) = (32u32, 18u32);
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        let gif_path = dir.join("c.gif");
        let mut clip = ClipWriter::create(&gif_path, w, h, 15.0, &ClipOptions::default()).unwrap();
        for k in 0..6 {
            rgb.iter_mut().for_each(|v| *v = (k * 40) as u8);
            clip.push(&rgb).unwrap();
        }
        assert!(!gif_path.exists(), "written in place only when finished");
        assert_eq!(clip.finish().unwrap(), 6);
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(File::open(&gif_path).unwrap()).unwrap();
        let mut delays = vec![];
        while let Some(f) = dec.read_next_frame().unwrap() {
            delays.push(f.delay);
        }
        assert_eq!(delays, [7, 6, 7, 7, 6, 7]);
        let frames = dir.join("frames");
        for n in [5, 3] {
            let mut clip = ClipWriter::create(&frames, w, h, 10.0, &ClipOptions::default()).unwrap();
            for _ in 0..n {
                clip.push(&rgb).unwrap();
            }
            clip.finish().unwrap();
        }
        let mut names: Vec<String> = std::fs::read_dir(&frames).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        assert_eq!(names, ["frame_00000.png", "frame_00001.png", "frame_00002.png"]);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_strip_draws_over_the_bottom_rows_only() {
        let s = steps();
        let (w, h) = (320u32, 180u32);
        let mut rgb = vec![200u8; (w * h * 3) as usize];
        draw_strip(&mut rgb, w, h, &Strip { t: 1.2, step: 1, steps: &s, label: "test" }).unwrap();
        let sh = strip_height(h);
        let row = |y: u32| &rgb[(y * w * 3) as usize..((y + 1) * w * 3) as usize];
        assert!(row(h - sh - 1).iter().all(|v| *v == 200), "above the strip untouched");
        assert!(row(h - sh).iter().all(|v| *v != 200), "the strip is darkened or drawn on");
        // Some pixels of the strip carry the step colours or text, not just the darkened band.
        let strip = &rgb[((h - sh) * w * 3) as usize..];
        assert!(strip.iter().any(|v| *v != 60), "something drawn");
    }
}
