//! Tests of the film module: timeline sampling, the strip, and the clip writer.

use super::*;
use cinedrone_reward::{FrameMetrics, RewardBreakdown};
use cinedrone_sim::Shot;

fn record(t: f64, x: f64, heading: f64) -> FrameRecord {
    FrameRecord { t, actor: DVec3::new(x, 0.0, 0.0), heading, drone: DVec3::new(x - 8.0, 0.0, 4.0), metrics: FrameMetrics { tilt: 0.0, presence: 0.0, occlusion: 0.0, collision: false }, clearance_m: 5.0 }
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
        safety_interventions: 0,
        frames,
    };
    vec![step(1, Shot::Back, (1..=10).map(|i| record(i as f64 * 0.1, i as f64, 3.0)).collect()), step(2, Shot::Left, (11..=20).map(|i| record(i as f64 * 0.1, i as f64, -3.0)).collect())]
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
