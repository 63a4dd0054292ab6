//! The training reward curve (as the paper's Fig. 6): the episodes grouped by a fixed number
//! (30 by default) into one point each, the point being the group's total reward over its
//! decisions; drawn as SVG and PNG.

use std::path::Path;

use plotters::prelude::*;

use crate::error::AgentError;
use crate::log::{EpisodeLog, curve_points};

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, points: &[(f64, f64)], title: &str, per_point: u64) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let x_max = points.last().map(|p| p.0).unwrap_or(1.0).max(1.0);
    let (mut y_lo, mut y_hi) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    if !y_lo.is_finite() {
        (y_lo, y_hi) = (-1.0, 1.0);
    }
    let pad = ((y_hi - y_lo) * 0.1).max(0.05);
    let mut chart = ChartBuilder::on(&root).caption(title, ("sans-serif", 16)).margin(10).x_label_area_size(36).y_label_area_size(52).build_cartesian_2d(0.0..x_max * 1.02, (y_lo - pad)..(y_hi + pad)).map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc(format!("mean reward per step ({per_point} episodes a point)"))
        .label_style(("sans-serif", 12))
        .light_line_style(TRANSPARENT)
        .draw()
        .map_err(|e| e.to_string())?;
    let blue = RGBColor(31, 119, 180);
    chart.draw_series(LineSeries::new(points.iter().copied(), blue.stroke_width(2))).map_err(|e| e.to_string())?;
    chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, blue.filled()))).map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

/// Writes the reward curve of `log` as SVG to `svg` and PNG to `png` (640×400).
pub fn reward_curve(log: &[EpisodeLog], per_point: u64, title: &str, svg: &Path, png: &Path) -> Result<(), AgentError> {
    let points = curve_points(log, per_point);
    let size = (640u32, 400u32);
    let err = |p: &Path, e: String| AgentError::io(p, std::io::Error::other(format!("drawing the reward curve: {e}")));
    let mut text = String::new();
    draw(SVGBackend::with_string(&mut text, size).into_drawing_area(), &points, title, per_point).map_err(|e| err(svg, e))?;
    crate::weights::atomic_write(svg, text.as_bytes())?;
    let mut buf = vec![0u8; (size.0 * size.1 * 3) as usize];
    draw(BitMapBackend::with_buffer(&mut buf, size).into_drawing_area(), &points, title, per_point).map_err(|e| err(png, e))?;
    let img = image::RgbImage::from_raw(size.0, size.1, buf).expect("buffer matches size");
    let mut encoded = std::io::Cursor::new(Vec::new());
    img.write_to(&mut encoded, image::ImageFormat::Png).map_err(|e| err(png, e.to_string()))?;
    crate::weights::atomic_write(png, encoded.get_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_of_thirty() {
        let log: Vec<EpisodeLog> = (0..65).map(|i| EpisodeLog { episode: i, steps: 5, total_reward: if i < 30 { 0.0 } else { 2.5 }, rated_steps: 5, handcrafted_total: 0.0, epsilon: 0.0, loss: None, updates: 0, collided: false }).collect();
        let p = curve_points(&log, 30);
        assert_eq!(p, vec![(30.0, 0.0), (60.0, 0.5), (65.0, 0.5)]);
    }
}
