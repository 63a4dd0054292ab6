//! The report of `reproduce`: `report.md` and a self-contained `index.html` (tables, the
//! reward curves as inline SVG, maps and clips inlined as base64), from the typed results.

use std::fmt::Write as _;

use anyhow::{Context, Result};
use base64::Engine;

use super::FRESH_WORLD;
use super::plan::Plan;
use super::results::{Behaviour, Curve, Gap, Generalisation, Results, Row};
use cinedrone_render::chart::{Series, line_chart_svg};
use cinedrone_render::html::escape as html_escape;

fn fmt(v: f64) -> String {
    format!("{v:.3}")
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(fmt).unwrap_or_else(|| "–".into())
}

/// Markdown of a table's rows: one line per (policy, planner), one column per (world, route).
fn md_table(rows: &[Row]) -> String {
    let mut cols: Vec<(&str, &str)> = vec![];
    let mut lines: Vec<(&str, &str)> = vec![];
    for r in rows {
        let c = (r.world.as_str(), r.route.as_str());
        if !cols.contains(&c) {
            cols.push(c);
        }
        let l = (r.policy.as_str(), r.planner.as_str());
        if !lines.contains(&l) {
            lines.push(l);
        }
    }
    let mut out = String::from("| policy | planner |");
    for (w, r) in &cols {
        let _ = write!(out, " {w} / {r} |");
    }
    out.push_str("\n|---|---|");
    out.push_str(&"---|".repeat(cols.len()));
    out.push('\n');
    for (pol, planner) in &lines {
        let _ = write!(out, "| {pol} | {planner} |");
        for (w, r) in &cols {
            match rows.iter().find(|x| x.policy == *pol && x.planner == *planner && x.world == *w && x.route == *r) {
                Some(x) => {
                    let paper = x.paper.map(|p| format!(" (paper {})", fmt(p))).unwrap_or_default();
                    let std = if x.seeds.len() > 1 { format!(" ± {}", fmt(x.std)) } else { String::new() };
                    let _ = write!(out, " {}{std} / {}{paper} |", fmt(x.mean), fmt(x.collision_rate));
                }
                None => out.push_str(" |"),
            }
        }
        out.push('\n');
    }
    out
}

fn md_gaps(gaps: &[Gap]) -> String {
    let mut out = String::from("| world | route | planner | trained | oracle | trained / oracle |\n|---|---|---|---|---|---|\n");
    for g in gaps {
        let _ = writeln!(out, "| {} | {} | {} | {} | {} | {:.1} % |", g.world, g.route, g.planner, fmt(g.trained), fmt(g.oracle), g.ratio * 100.0);
    }
    out
}

/// The held-out suite: one row per cell, reward per step (share of the oracle) per policy,
/// then each trained policy's mean and worst share.
fn md_generalisation(g: &Generalisation) -> String {
    let mut out = String::from("| world | route |");
    for p in &g.policies {
        let _ = write!(out, " {p} |");
    }
    out.push_str("\n|---|---|");
    out.push_str(&"---|".repeat(g.policies.len()));
    out.push('\n');
    for r in &g.rows {
        let _ = write!(out, "| {} | {} |", r.world, r.route);
        for (p, (v, f)) in g.policies.iter().zip(r.reward.iter().zip(&r.of_oracle)) {
            match f {
                Some(f) if p != "oracle" => {
                    let _ = write!(out, " {} ({:.0} %) |", fmt(*v), f * 100.0);
                }
                _ => {
                    let _ = write!(out, " {} |", fmt(*v));
                }
            }
        }
        out.push('\n');
    }
    for m in &g.summaries {
        let pct = |x: Option<f64>| x.map_or_else(|| "–".into(), |x| format!("{:.1} %", x * 100.0));
        let _ = writeln!(out, "| **{}** | mean {} of the oracle, worst {} ({}) | beats random in {}/{} cells, back in {}/{} |", m.policy, pct(m.mean_of_oracle), pct(m.worst_of_oracle), m.worst_cell, m.beats_random, m.cells, m.beats_back, m.cells);
    }
    out
}

fn md_behaviours(rows: &[Behaviour]) -> String {
    let mut out = String::from("| world | route | planner | policy | reward / step | 180° share of switches | shot length (steps) | switch rate | collisions | over obstacles | occluded |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for b in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            b.world,
            b.route,
            b.planner,
            b.policy,
            fmt(b.mean),
            fmt_opt(b.switch_180_share),
            fmt(b.mean_shot_length_steps),
            fmt(b.switch_rate),
            fmt(b.collision_rate),
            fmt(b.over_obstacle_frame_rate),
            fmt(b.occluded_frame_rate)
        );
    }
    out
}

/// The reward curves as inline SVG: one line per training run, drawn with plotters.
fn curves_svg(curves: &[Curve]) -> Result<String> {
    let series: Vec<Series> = curves.iter().map(|c| Series { label: format!("{}/{} s{}", c.world, c.route, c.seed), points: c.points.iter().enumerate().map(|(k, &y)| (((k + 1) * c.bin) as f64, y)).collect() }).collect();
    Ok(line_chart_svg("Reward curves (Fig. 6)", "episode", "mean reward per step", &series)?)
}

/// Markdown table → HTML table (the report's tables are the markdown's).
fn md_to_html(md: &str) -> String {
    let mut out = String::from("<table>");
    for (i, line) in md.lines().filter(|l| l.starts_with('|')).enumerate() {
        if i == 1 {
            continue;
        }
        let tag = if i == 0 { "th" } else { "td" };
        out.push_str("<tr>");
        for cell in line.trim_matches('|').split('|') {
            let _ = write!(out, "<{tag}>{}</{tag}>", md_inline(cell.trim()));
        }
        out.push_str("</tr>");
    }
    out.push_str("</table>");
    out
}

/// A markdown cell or title as HTML: escaped, with its `**bold**` and `` `code` `` spans as
/// `<strong>` and `<code>` (the summary rows are bold; unconverted, the page showed the
/// asterisks). A span left open is closed at the end, so the HTML stays well formed.
fn md_inline(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut bold = false;
    for (i, part) in html_escape(s).split("**").enumerate() {
        if i > 0 {
            out.push_str(if bold { "</strong>" } else { "<strong>" });
            bold = !bold;
        }
        let mut code = false;
        for (j, piece) in part.split('`').enumerate() {
            if j > 0 {
                out.push_str(if code { "</code>" } else { "<code>" });
                code = !code;
            }
            out.push_str(piece);
        }
        if code {
            out.push_str("</code>");
        }
    }
    if bold {
        out.push_str("</strong>");
    }
    out
}

/// `report.md` and `index.html` of a run's results.
pub fn report(p: &Plan, results: &Results, wall_s: f64) -> Result<(String, String)> {
    let meta = &results.meta;
    let fig6 = &results.fig6;
    let intro = format!(
        "Code version {}; training seeds {} (Tables II and III: the first); evaluation seed {} ({} episodes a cell, the oracle on the first {}); {}. Cells: mean reward per step / collision rate, the paper's number in brackets.",
        meta.code_version,
        serde_json::to_string(&meta.seeds)?,
        meta.eval_seed,
        p.scale.eval,
        p.scale.oracle,
        if meta.smoke {
            "SMOKE run (tiny episode counts: a test of the pipeline, not results)"
        } else if meta.quick {
            "QUICK run (few episodes, one seed: a check of the pipeline, not the paper's numbers)"
        } else {
            "full run"
        }
    );
    let sections = [
        ("Table I: block world", md_table(&results.table1)),
        ("Table II: bigmap, one policy per route (and the `long` policy on every route)", md_table(&results.table2)),
        ("Table III: neighborhood test route", md_table(&results.table3)),
        ("Optimality gap: trained / oracle on the oracle's episodes", md_gaps(&results.oracle_gap)),
        (
            &*format!(
                "Generalisation: the held-out suite (generated layouts of generator seeds 1000–1999, which no training may draw{}), {} episodes a cell and seed, evaluation seeds {:?}; reward per step (share of the oracle's)",
                if p.autzen.is_some() { ", and Autzen" } else { "" },
                results.generalisation.episodes,
                results.generalisation.seeds
            ),
            md_generalisation(&results.generalisation),
        ),
        ("Fig. 6: behaviours", md_behaviours(&fig6.behaviours)),
        (&*format!("Fig. 6: worlds no policy trained on ({FRESH_WORLD} roam, a fresh neighborhood layout; bigmap roam, whose routes some policies trained on; Autzen: {})", fig6.autzen), md_behaviours(&fig6.generalisation)),
    ];
    let mut md = format!("# cinedrone reproduce\n\n{intro}\n\nWall time of this run: {wall_s:.0} s.\n\n");
    for (title, body) in &sections {
        let _ = write!(md, "## {title}\n\n{body}\n");
    }
    md.push_str("## Reward curves\n\nIn `index.html` (inline SVG); the points are in `results.json` (`fig6.reward_curves`).\n");
    let mut html = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>cinedrone reproduce</title><style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}}table{{border-collapse:collapse;margin:1em 0;font-size:13px}}td,th{{border:1px solid #ccc;padding:3px 6px;text-align:left}}th{{background:#f3f3f3}}img,video{{max-width:100%}}</style></head><body><h1>cinedrone reproduce</h1><p>{}</p><p>Wall time of this run: {wall_s:.0} s.</p>",
        html_escape(&intro)
    );
    for (title, body) in &sections {
        let _ = write!(html, "<h2>{}</h2>{}", md_inline(title), md_to_html(body));
    }
    let _ = write!(html, "<h2>Fig. 6: reward curves</h2><p>Mean reward per step, {} episodes a point.</p>{}", p.scale.curve_bin, curves_svg(&fig6.reward_curves)?);
    html.push_str("<h2>Maps with trajectories</h2>");
    let b64 = base64::engine::general_purpose::STANDARD;
    for (label, path) in &p.maps {
        let bytes = std::fs::read(path).with_context(|| format!("{}: reading", path.display()))?;
        let _ = write!(html, "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{1}\"><figcaption>{0}</figcaption></figure>", html_escape(label), b64.encode(bytes));
    }
    if !p.clips.is_empty() {
        html.push_str("<h2>Clips</h2>");
    }
    for (label, path) in &p.clips {
        let bytes = std::fs::read(path).with_context(|| format!("{}: reading", path.display()))?;
        let _ = write!(html, "<figure><video controls src=\"data:video/mp4;base64,{1}\"></video><figcaption>{0}</figcaption></figure>", html_escape(label), b64.encode(bytes));
    }
    html.push_str("</body></html>\n");
    Ok((md, html))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_cells_become_html_without_their_markers() {
        let html = md_to_html("| policy | share |\n|---|---|\n| **generalist s1** | mean `90.1 %` <b> |\n| **open | x |");
        assert!(html.contains("<td><strong>generalist s1</strong></td>"), "{html}");
        assert!(html.contains("<td>mean <code>90.1 %</code> &lt;b&gt;</td>"), "{html}");
        // A span left open is closed in its cell.
        assert!(html.contains("<td><strong>open</strong></td>"), "{html}");
        assert!(!html.contains('*') && !html.contains('`'), "{html}");
    }
}
