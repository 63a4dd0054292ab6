//! The clip writer: raw RGB frames piped to an `ffmpeg` process for MP4, a GIF encoded here,
//! or a folder of PNG frames; each appears only when complete.

use super::*;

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

pub(super) enum Sink {
    Mp4 {
        child: Child,
        stdin: Option<ChildStdin>,
        stderr: Option<JoinHandle<String>>,
        tmp: PathBuf,
    },
    Gif {
        enc: Option<gif::Encoder<BufWriter<File>>>,
        tmp: PathBuf,
        fps: f64,
        speed: i32,
    },
    /// Frames go to `tmp` (a scratch folder beside `dir`) and into `dir` only at the end.
    Pngs {
        dir: PathBuf,
        tmp: PathBuf,
    },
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
pub(super) fn temp_beside(path: &Path) -> Result<PathBuf, FilmError> {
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
    pub(super) fn stop_ffmpeg(&mut self) -> Option<String> {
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
pub(super) fn move_frames(tmp: &Path, dir: &Path, frames: usize) -> Result<(), FilmError> {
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
    cinedrone_world::file::atomic_write(path, |w| image::codecs::png::PngEncoder::new(w).write_image(rgb, width, height, image::ExtendedColorType::Rgb8).map_err(std::io::Error::other))
        .map_err(|e| FilmError::Io { path: path.display().to_string(), reason: e.to_string() })
}
