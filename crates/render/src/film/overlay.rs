//! The strip drawn over the bottom of every frame: time, step, shot mode and reward.

use super::*;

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
    let ends: Vec<f64> = strip
        .steps
        .iter()
        .scan(0.0, |last, s| {
            *last = s.frames.last().map(|f| f.t).unwrap_or(*last);
            Some(*last)
        })
        .collect();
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

pub(super) fn reward_text(s: &StepInfo) -> String {
    if s.reward.collided { format!("{:+.2} crash", s.reward.total) } else { format!("{:+.2}", s.reward.total) }
}
