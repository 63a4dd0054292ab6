//! End-to-end tests of `cinedrone film` and `cinedrone snapshot`: an MP4 whose container
//! holds the expected number of frames (read from its boxes, no ffprobe needed), the clear
//! error and exit code 2 when ffmpeg is missing while GIF and PNG output still work, and a
//! snapshot of the configured size. Clips are short and small (2 s at 10 fps, 160×90) so the
//! suite stays fast.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn cinedrone(args: &[&str], env: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cinedrone"));
    cmd.args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.env_remove("CINEDRONE_FFMPEG");
    cmd.output().expect("cinedrone runs")
}

/// A config file with a small picture, and the temporary folder holding it.
fn small_config() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, "[camera]\nwidth = 160\nheight = 90\n").unwrap();
    (dir, cfg)
}

fn film_args<'a>(out: &'a str, cfg: &'a str) -> Vec<&'a str> {
    vec!["film", "--world", "blockworld-train", "--route", "path", "--policy", "back", "--seed", "0", "--duration", "2", "--fps", "10", "--config", cfg, "--out", out]
}

fn ffmpeg_on_path() -> bool {
    Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success())
}

/// The top-level boxes of an MP4 file, in order, as (type, offset of the payload, size).
fn boxes(data: &[u8], start: usize, end: usize) -> Vec<(String, usize, usize)> {
    let mut out = vec![];
    let mut i = start;
    while i + 8 <= end {
        let mut size = u32::from_be_bytes(data[i..i + 4].try_into().unwrap()) as usize;
        let kind = String::from_utf8_lossy(&data[i + 4..i + 8]).into_owned();
        let mut header = 8;
        if size == 1 {
            size = u64::from_be_bytes(data[i + 8..i + 16].try_into().unwrap()) as usize;
            header = 16;
        } else if size == 0 {
            size = end - i;
        }
        assert!(size >= header && i + size <= end, "malformed box {kind} at {i}");
        out.push((kind, i + header, size - header));
        i += size;
    }
    out
}

/// The payload of the box at `path` (e.g. moov/trak/mdia/minf/stbl/stsz).
fn find<'a>(data: &'a [u8], path: &[&str]) -> &'a [u8] {
    let (mut start, mut end) = (0, data.len());
    for name in path {
        let (_, off, len) = boxes(data, start, end).into_iter().find(|(k, _, _)| k == name).unwrap_or_else(|| panic!("no {name} box"));
        start = off;
        end = off + len;
    }
    &data[start..end]
}

#[test]
fn mp4_clip_holds_the_expected_frames() {
    if !ffmpeg_on_path() {
        eprintln!("skipped: ffmpeg is not installed (apt-get install ffmpeg)");
        return;
    }
    let (dir, cfg) = small_config();
    let out = dir.path().join("clip.mp4");
    let o = cinedrone(&film_args(out.to_str().unwrap(), cfg.to_str().unwrap()), &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let data = std::fs::read(&out).unwrap();
    let top: Vec<String> = boxes(&data, 0, data.len()).into_iter().map(|b| b.0).collect();
    assert_eq!(top[0], "ftyp", "{top:?}");
    // +faststart: the index comes before the media data.
    let (moov, mdat) = (top.iter().position(|k| k == "moov").unwrap(), top.iter().position(|k| k == "mdat").unwrap());
    assert!(moov < mdat, "{top:?}");
    // stsz: version/flags (4), sample size (4), sample count (4).
    let stsz = find(&data, &["moov", "trak", "mdia", "minf", "stbl", "stsz"]);
    let count = u32::from_be_bytes(stsz[8..12].try_into().unwrap());
    assert_eq!(count, 20, "2 s at 10 fps");
    // tkhd of a video track carries the picture size as 16.16 fixed point at its end.
    let tkhd = find(&data, &["moov", "trak", "tkhd"]);
    let n = tkhd.len();
    let (w, h) = (u32::from_be_bytes(tkhd[n - 8..n - 4].try_into().unwrap()) >> 16, u32::from_be_bytes(tkhd[n - 4..].try_into().unwrap()) >> 16);
    assert_eq!((w, h), (160, 90));
    // Nothing temporary left beside it.
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left.len(), 2, "{left:?}");
}

#[test]
fn a_missing_ffmpeg_is_a_clear_error_and_gif_and_png_output_still_work() {
    let (dir, cfg) = small_config();
    let empty = tempfile::tempdir().unwrap();
    let cfg = cfg.to_str().unwrap();
    let mp4 = dir.path().join("clip.mp4");
    let o = cinedrone(&film_args(mp4.to_str().unwrap(), cfg), &[("PATH", empty.path())]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("ffmpeg not found") && err.contains("apt-get install ffmpeg"), "{err}");
    assert!(err.contains("CINEDRONE_FFMPEG"), "{err}");
    assert!(!mp4.exists());
    // The override names a program that is not there: the same error.
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cinedrone"));
    let o = cmd.args(film_args(mp4.to_str().unwrap(), cfg)).env("CINEDRONE_FFMPEG", "/nonexistent/ffmpeg").output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("tried '/nonexistent/ffmpeg'"));

    let gif = dir.path().join("clip.gif");
    let o = cinedrone(&film_args(gif.to_str().unwrap(), cfg), &[("PATH", empty.path())]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let data = std::fs::read(&gif).unwrap();
    assert_eq!(&data[..6], b"GIF89a");
    assert_eq!(u16::from_le_bytes([data[6], data[7]]), 160);
    assert_eq!(u16::from_le_bytes([data[8], data[9]]), 90);

    let frames = dir.path().join("frames");
    let o = cinedrone(&film_args(&format!("{}/", frames.display()), cfg), &[("PATH", empty.path())]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_dir(&frames).unwrap().count(), 20);
    assert!(frames.join("frame_00019.png").is_file());
    // Only the files asked for: no temporary files left anywhere.
    let mut left: Vec<String> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    left.sort();
    assert_eq!(left, ["clip.gif", "frames", "small.toml"]);
}

#[test]
fn snapshot_writes_one_frame_of_the_configured_size() {
    let (dir, cfg) = small_config();
    let out = dir.path().join("frame.png");
    let args = ["snapshot", "--world", "blockworld-train", "--policy", "back", "--seed", "2", "--t", "12.5", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let o = cinedrone(&args, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let png = std::fs::read(&out).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // IHDR: width and height, big-endian, right after the chunk header.
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 160);
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 90);
    // A time past the episode is refused with exit code 2.
    let late = ["snapshot", "--world", "blockworld-train", "--policy", "back", "--t", "99", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let o = cinedrone(&late, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("outside the episode"));
}
