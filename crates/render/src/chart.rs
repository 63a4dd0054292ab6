//! Charts for reports, drawn with plotters as SVG text: a line chart (the reward curves of
//! `reproduce`) and a grouped bar chart (the study's rank histogram). Report pages inline
//! the text, so a report stays one self-contained file.

use plotters::prelude::*;

use crate::map::RenderError;

/// The palette of every series, in order (matplotlib's tab10, which readers know).
const COLOURS: [RGBColor; 10] =
    [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40), RGBColor(148, 103, 189), RGBColor(140, 86, 75), RGBColor(227, 119, 194), RGBColor(127, 127, 127), RGBColor(188, 189, 34), RGBColor(23, 190, 207)];

/// One named series of points.
pub struct Series {
    /// The legend's label.
    pub label: String,
    /// (x, y) points in x order; non-finite points are left out.
    pub points: Vec<(f64, f64)>,
}

fn err(what: &str) -> impl Fn(&dyn std::fmt::Display) -> RenderError + '_ {
    move |e| RenderError::Draw { what: what.to_string(), reason: e.to_string() }
}

/// A line chart of `series` (640 × 320), as SVG text.
pub fn line_chart_svg(title: &str, x_desc: &str, y_desc: &str, series: &[Series]) -> Result<String, RenderError> {
    let e = err(title);
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| s.points.iter().filter(finite).copied()).collect();
    let (x_lo, x_hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y_lo, y_hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (x_lo, x_hi) = if x_lo.is_finite() && x_hi > x_lo { (x_lo, x_hi) } else { (0.0, x_lo.max(0.0) + 1.0) };
    let (y_lo, y_hi) = if y_lo.is_finite() && y_hi > y_lo { (y_lo, y_hi) } else { (y_lo.min(0.0) - 1.0, y_hi.max(0.0) + 1.0) };
    let pad = (y_hi - y_lo) * 0.08;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (640, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(&root).caption(title, ("sans-serif", 15)).margin(10).x_label_area_size(34).y_label_area_size(50).build_cartesian_2d(x_lo..x_hi, (y_lo - pad)..(y_hi + pad)).map_err(|x| e(&x))?;
        chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style(("sans-serif", 11)).light_line_style(TRANSPARENT).draw().map_err(|x| e(&x))?;
        for (i, s) in series.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let pts: Vec<(f64, f64)> = s.points.iter().filter(finite).copied().collect();
            chart.draw_series(LineSeries::new(pts, c.stroke_width(2))).map_err(|x| e(&x))?.label(s.label.as_str()).legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
        }
        if !series.is_empty() {
            chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK.mix(0.3)).label_font(("sans-serif", 11)).position(SeriesLabelPosition::LowerRight).draw().map_err(|x| e(&x))?;
        }
        root.present().map_err(|x| e(&x))?;
    }
    Ok(text)
}

/// A grouped bar chart (640 × 320), as SVG text: one group per entry of `groups`, one bar
/// per series in each (`series[k].points[g].1` is the height of series k in group g).
pub fn bar_chart_svg(title: &str, y_desc: &str, groups: &[String], series: &[Series]) -> Result<String, RenderError> {
    let e = err(title);
    let y_hi = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).filter(|v| v.is_finite()).fold(0.0f64, f64::max).max(1.0);
    let n = series.len().max(1) as f64;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (640, 320)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(&root).caption(title, ("sans-serif", 14)).margin(10).x_label_area_size(30).y_label_area_size(44).build_cartesian_2d(0.0..groups.len().max(1) as f64, 0.0..y_hi * 1.1).map_err(|x| e(&x))?;
        let label = |x: &f64| groups.get(x.floor() as usize).filter(|_| (x.fract() - 0.5).abs() < 1e-6).cloned().unwrap_or_default();
        // Bars count things: ticks on whole numbers only, never 2.5 rankings.
        let y_ticks = ((y_hi * 1.1).floor() as usize + 1).min(11);
        let whole = |y: &f64| if (y - y.round()).abs() < 1e-9 { format!("{y:.0}") } else { String::new() };
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&label)
            .y_labels(y_ticks)
            .y_label_formatter(&whole)
            .y_desc(y_desc)
            .label_style(("sans-serif", 11))
            .light_line_style(TRANSPARENT)
            .draw()
            .map_err(|x| e(&x))?;
        for (k, s) in series.iter().enumerate() {
            let c = COLOURS[k % COLOURS.len()];
            let bars = s.points.iter().enumerate().map(move |(g, p)| {
                let x0 = g as f64 + 0.1 + 0.8 * k as f64 / n;
                Rectangle::new([(x0, 0.0), (x0 + 0.8 / n * 0.95, p.1.max(0.0))], c.filled())
            });
            chart.draw_series(bars).map_err(|x| e(&x))?.label(s.label.as_str()).legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], c.filled()));
        }
        if !series.is_empty() {
            chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK.mix(0.3)).label_font(("sans-serif", 11)).position(SeriesLabelPosition::UpperRight).draw().map_err(|x| e(&x))?;
        }
        root.present().map_err(|x| e(&x))?;
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `<rect>`s of an SVG text with a given fill.
    fn rects_filled(svg: &str, colour: RGBColor) -> usize {
        let fill = format!("fill=\"#{:02X}{:02X}{:02X}\"", colour.0, colour.1, colour.2);
        svg.split("<rect").skip(1).filter(|r| r.split('>').next().unwrap_or("").contains(&fill)).count()
    }

    #[test]
    fn a_line_chart_draws_each_series_with_its_label() {
        let series = vec![Series { label: "run a".into(), points: vec![(1.0, 0.1), (2.0, 0.3), (3.0, f64::NAN), (4.0, 0.5)] }, Series { label: "run <b>".into(), points: vec![(1.0, 0.2), (4.0, -0.1)] }];
        let svg = line_chart_svg("Fig. 6", "episode", "reward", &series).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        // In each series' colour: its line (the NaN point left out) and its legend's line.
        let lines = |c: RGBColor| -> Vec<usize> {
            let stroke = format!("stroke=\"#{:02X}{:02X}{:02X}\"", c.0, c.1, c.2);
            svg.split("<polyline").skip(1).filter(|l| l.split('>').next().unwrap().contains(&stroke)).map(|l| l.split("points=\"").nth(1).unwrap().split('"').next().unwrap().split_whitespace().count()).collect()
        };
        assert_eq!((lines(COLOURS[0]), lines(COLOURS[1])), (vec![3, 2], vec![2, 2]), "{svg}");
        for text in ["Fig. 6", "episode", "reward", "run a", "run &lt;b&gt;"] {
            assert!(svg.contains(text), "{text} missing: {svg}");
        }
    }

    #[test]
    fn a_bar_chart_has_one_bar_per_group_and_series() {
        let groups: Vec<String> = vec!["rank 1".into(), "rank 2".into(), "rank 3".into()];
        let series = vec![Series { label: "hc".into(), points: vec![(0.0, 4.0), (1.0, 1.0), (2.0, 0.0)] }, Series { label: "random".into(), points: vec![(0.0, 0.0), (1.0, 2.0), (2.0, 3.0)] }];
        let svg = bar_chart_svg("Rank histogram", "rankings", &groups, &series).unwrap();
        // Three bars and a legend swatch per series.
        assert_eq!((rects_filled(&svg, COLOURS[0]), rects_filled(&svg, COLOURS[1])), (4, 4), "{svg}");
        for text in ["Rank histogram", "rank 1", "rank 3", "hc", "random"] {
            assert!(svg.contains(text), "{text} missing: {svg}");
        }
        // The y ticks are whole counts (0, 1, 2, 3, 4), never 0.5 or 2.5.
        let ticks: Vec<&str> = svg.split("<text").filter(|t| t.contains("text-anchor=\"end\"")).filter_map(|t| t.split('>').nth(1)).map(|t| t.trim().trim_end_matches("</text").trim()).filter(|t| !t.is_empty()).collect();
        assert!(!ticks.is_empty() && ticks.iter().all(|t| t.parse::<u32>().is_ok()), "{ticks:?}");
    }
}
