//! Shaded top-down maps (PNG): hill-shaded heights tinted by object class, routes as labelled
//! polylines and, for an episode, the actor's path, the drone's path coloured by shot mode,
//! red crosses at collisions and orange dots at occluded frames, with a legend.

use std::path::Path;

use cinedrone_sim::{FrameRecord, Shot, StepInfo};
use cinedrone_world::{DVec2, HeightMap, World};
use plotters::prelude::*;

/// Errors from drawing or writing a picture.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Drawing failed (fonts, backend).
    #[error("drawing {what}: {reason}")]
    Draw { what: String, reason: String },
    /// Writing the file failed.
    #[error("{path}: {reason}")]
    Write { path: String, reason: String },
}

/// What to draw besides the terrain.
#[derive(Default)]
pub struct MapOptions<'a> {
    /// Only this route (all when `None`).
    pub route: Option<&'a str>,
    /// An episode to overlay: its steps, as `run_episode` returns them.
    pub episode: Option<&'a [StepInfo]>,
    /// Occluded threshold for marking frames.
    pub occluded_threshold: f64,
    /// Title line.
    pub title: String,
}

/// Colour of a shot mode's drone path.
pub fn shot_color(s: Shot) -> RGBColor {
    match s {
        Shot::Back => RGBColor(30, 110, 230),
        Shot::Front => RGBColor(230, 170, 20),
        Shot::Left => RGBColor(200, 40, 200),
        Shot::Right => RGBColor(20, 200, 200),
    }
}

const ROUTE_COLORS: [RGBColor; 5] = [RGBColor(230, 30, 30), RGBColor(30, 30, 230), RGBColor(20, 160, 20), RGBColor(240, 200, 0), RGBColor(140, 0, 200)];

/// Hill-shaded RGB pixels of the map, `scale` pixels per cell.
fn shaded(map: &HeightMap, scale: usize) -> Vec<u8> {
    let (rows, cols) = (map.rows(), map.cols());
    let s = map.cell();
    let light = glam::DVec3::new(-1.0, 1.0, 1.4).normalize();
    let hmax = map.max_height().max(1.0);
    let mut px = vec![0u8; rows * cols * scale * scale * 3];
    let w = cols * scale;
    for r in 0..rows {
        for c in 0..cols {
            let h = |rr: usize, cc: usize| map.h(rr.min(rows - 1), cc.min(cols - 1));
            let dzdx = (h(r, c + 1) - h(r, c.saturating_sub(1))) / (2.0 * s);
            let dzdy = (h(r.saturating_sub(1), c) - h(r + 1, c)) / (2.0 * s);
            let n = glam::DVec3::new(-dzdx, -dzdy, 1.0).normalize();
            let shade = 0.45 + 0.55 * n.dot(light).max(0.0);
            let lift = 0.85 + 0.3 * (map.h(r, c) / hmax);
            let base = map.class(r, c).color();
            let rgb = base.map(|v| (v as f64 * shade * lift).clamp(0.0, 255.0) as u8);
            for dy in 0..scale {
                for dx in 0..scale {
                    let i = ((r * scale + dy) * w + c * scale + dx) * 3;
                    px[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }
    px
}

/// Draws `world` (and the options' overlays) to a PNG at `out`, written atomically.
pub fn draw_map(world: &World, opts: &MapOptions, out: &Path) -> Result<(), RenderError> {
    let map = &world.map;
    let scale = (1400 / map.cols().max(map.rows())).clamp(1, 6);
    let (w, h) = (map.cols() * scale, map.rows() * scale);
    let legend_h = 64usize;
    let (tw, th) = (w.max(780), h + legend_h);
    let mut buf = vec![255u8; tw * th * 3];
    let terrain = shaded(map, scale);
    for y in 0..h {
        buf[(y * tw) * 3..(y * tw + w) * 3].copy_from_slice(&terrain[y * w * 3..(y + 1) * w * 3]);
    }
    let draw_err = |e: &dyn std::fmt::Display| RenderError::Draw { what: out.display().to_string(), reason: e.to_string() };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (tw as u32, th as u32)).into_drawing_area();
        let to_px = |p: DVec2| -> (i32, i32) { ((p.x / map.cell() * scale as f64) as i32, ((map.depth_m() - p.y) / map.cell() * scale as f64) as i32) };
        let font = ("sans-serif", 14).into_font();
        for (i, (name, route)) in world.routes.iter().enumerate() {
            if opts.route.is_some_and(|r| r != name) {
                continue;
            }
            let color = ROUTE_COLORS[i % ROUTE_COLORS.len()];
            let pts: Vec<(i32, i32)> = route.points.iter().map(|p| to_px(*p)).collect();
            root.draw(&PathElement::new(pts.clone(), color.stroke_width(2))).map_err(|e| draw_err(&e))?;
            let (x, y) = pts[0];
            root.draw(&Circle::new((x, y), 4, color.filled())).map_err(|e| draw_err(&e))?;
            root.draw(&Text::new(name.clone(), (x + 6, y - 16), font.clone().color(&color))).map_err(|e| draw_err(&e))?;
        }
        if let Some(steps) = opts.episode {
            let frames: Vec<(&FrameRecord, Shot)> = steps.iter().flat_map(|s| s.frames.iter().map(move |f| (f, s.shot))).collect();
            let actor: Vec<(i32, i32)> = frames.iter().map(|(f, _)| to_px(f.actor.truncate())).collect();
            root.draw(&PathElement::new(actor, BLACK.stroke_width(3))).map_err(|e| draw_err(&e))?;
            for pair in frames.windows(2) {
                let (a, b) = (pair[0].0, pair[1].0);
                let seg = vec![to_px(a.drone.truncate()), to_px(b.drone.truncate())];
                root.draw(&PathElement::new(seg, shot_color(pair[1].1).stroke_width(3))).map_err(|e| draw_err(&e))?;
            }
            for (f, _) in &frames {
                let p = to_px(f.drone.truncate());
                if f.metrics.occlusion >= opts.occluded_threshold {
                    root.draw(&Circle::new(p, 3, RGBColor(255, 120, 0).filled())).map_err(|e| draw_err(&e))?;
                }
                if f.metrics.collision {
                    root.draw(&Cross::new(p, 8, RED.stroke_width(3))).map_err(|e| draw_err(&e))?;
                }
            }
            // Where each decision step began.
            for s in steps {
                if let Some(f) = s.frames.first() {
                    root.draw(&Circle::new(to_px(f.drone.truncate()), 4, shot_color(s.shot).filled())).map_err(|e| draw_err(&e))?;
                }
            }
        }
        // Legend strip.
        let y0 = h as i32 + 6;
        root.draw(&Text::new(opts.title.clone(), (6, y0), font.clone())).map_err(|e| draw_err(&e))?;
        let mut x = 6;
        let y1 = y0 + 26;
        if opts.episode.is_some() {
            root.draw(&PathElement::new(vec![(x, y1 + 7), (x + 24, y1 + 7)], BLACK.stroke_width(3))).map_err(|e| draw_err(&e))?;
            root.draw(&Text::new("actor", (x + 28, y1), font.clone())).map_err(|e| draw_err(&e))?;
            x += 80;
            for s in Shot::ALL {
                root.draw(&PathElement::new(vec![(x, y1 + 7), (x + 24, y1 + 7)], shot_color(s).stroke_width(3))).map_err(|e| draw_err(&e))?;
                root.draw(&Text::new(s.name(), (x + 28, y1), font.clone())).map_err(|e| draw_err(&e))?;
                x += 76;
            }
            root.draw(&Circle::new((x + 6, y1 + 7), 4, RGBColor(255, 120, 0).filled())).map_err(|e| draw_err(&e))?;
            root.draw(&Text::new("occluded", (x + 14, y1), font.clone())).map_err(|e| draw_err(&e))?;
            x += 90;
            root.draw(&Cross::new((x + 6, y1 + 7), 6, RED.stroke_width(3))).map_err(|e| draw_err(&e))?;
            root.draw(&Text::new("collision", (x + 16, y1), font.clone())).map_err(|e| draw_err(&e))?;
        } else {
            let text = format!("{:.0} x {:.0} m, {} m cells, max height {:.1} m", map.width_m(), map.depth_m(), map.cell(), map.max_height());
            root.draw(&Text::new(text, (x, y1), font.clone())).map_err(|e| draw_err(&e))?;
        }
        root.present().map_err(|e| draw_err(&e))?;
    }
    let img = image::RgbImage::from_raw(tw as u32, th as u32, buf).expect("buffer matches size");
    let tmp = out.with_extension(format!("tmp{}.png", std::process::id()));
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| RenderError::Write { path: dir.display().to_string(), reason: e.to_string() })?;
    }
    // The scratch file goes on every error path (a full disk leaves a partial or 0-byte PNG).
    let written = img.save_with_format(&tmp, image::ImageFormat::Png).map_err(|e| e.to_string()).and_then(|()| std::fs::rename(&tmp, out).map_err(|e| e.to_string()));
    if let Err(reason) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(RenderError::Write { path: out.display().to_string(), reason });
    }
    Ok(())
}
