//! The study's report: the paper's Table IV (per policy the score of its mean rank, overall
//! and per scene, beside the paper's numbers when the policies are the paper's four) and
//! what the paper left out — the Friedman test over (participant, scene) blocks, pairwise
//! Wilcoxon signed-rank tests with Holm's correction, Kendall's W — as a text table, JSON,
//! a CSV of every ranking and comment, a rank histogram (SVG) and an HTML page.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::db::{ParticipantRow, RankingRow};
use super::spec::{PAPER_ROWS, PAPER_TABLE, StudySpec};
use super::stats::{self, Test, Wilcoxon};

/// One row of Table IV.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PolicyRow {
    pub label: String,
    pub policy: String,
    /// Mean rank over all blocks (1 = best).
    pub mean_rank: Option<f64>,
    /// The score of the mean rank: 10 · (k − mean rank) / (k − 1).
    pub average: Option<f64>,
    /// The score per scene, in study order (`None` where no one ranked the scene yet).
    pub scenes: Vec<Option<f64>>,
    /// The paper's row this policy stands for and its numbers (average, scenes 1–5).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperRow>,
    /// How often the policy got rank 1, 2, ..., k.
    pub rank_counts: Vec<usize>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PaperRow {
    pub row: String,
    pub average: f64,
    pub scenes: Vec<f64>,
}

/// A pairwise comparison of two policies over the blocks.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Pairwise {
    pub a: String,
    pub b: String,
    /// Mean of rank(a) − rank(b) over the blocks (negative: a ranked better).
    pub mean_rank_difference: f64,
    pub wilcoxon: Option<Wilcoxon>,
    /// The p-value after Holm's correction over all pairs.
    pub p_holm: Option<f64>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SceneInfo {
    pub id: String,
    pub world: String,
    pub route: String,
    pub seed: u64,
    /// Complete rankings of the scene.
    pub rankings: usize,
    pub kendall_w: Option<f64>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FriedmanResult {
    pub chi2: f64,
    pub df: usize,
    pub p_value: f64,
}

/// The whole report.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    /// Number of policies k.
    pub k: usize,
    pub participants: usize,
    pub synthetic_participants: usize,
    /// Participants who ranked every scene.
    pub complete_participants: usize,
    /// (participant, scene) blocks with a complete ranking.
    pub blocks: usize,
    pub scenes: Vec<SceneInfo>,
    pub table: Vec<PolicyRow>,
    pub friedman: Option<FriedmanResult>,
    /// Kendall's W over all blocks (each block a rater).
    pub kendall_w: Option<f64>,
    pub pairwise: Vec<Pairwise>,
    /// How the statistics were computed, in words.
    pub methods: Vec<String>,
    /// Every ranking and comment.
    pub rankings: Vec<RankingRow>,
}

/// The blocks: per (participant, scene) with a complete ranking, the rank of each policy in
/// policy order. Incomplete blocks (a policy missing) are left out.
fn blocks(spec: &StudySpec, rows: &[RankingRow]) -> Vec<(String, Vec<f64>)> {
    let labels: Vec<&str> = spec.policies.iter().map(|p| p.label.as_str()).collect();
    let mut by: BTreeMap<(i64, usize), Vec<Option<f64>>> = BTreeMap::new();
    for r in rows {
        let Some(si) = spec.scenes.iter().position(|s| s.id == r.scene) else {
            continue;
        };
        let Some(pi) = labels.iter().position(|l| *l == r.policy) else {
            continue;
        };
        by.entry((r.participant_seq, si)).or_insert_with(|| vec![None; labels.len()])[pi] = Some(r.rank);
    }
    by.into_iter().filter_map(|((_, si), ranks)| ranks.into_iter().collect::<Option<Vec<f64>>>().map(|r| (spec.scenes[si].id.clone(), r))).collect()
}

impl Report {
    /// The report of `rows` (every ranking stored) for the study `spec`.
    pub fn new(spec: &StudySpec, participants: &[ParticipantRow], rows: &[RankingRow]) -> Report {
        let k = spec.policies.len();
        let blocks = blocks(spec, rows);
        let all: Vec<Vec<f64>> = blocks.iter().map(|(_, r)| stats::midranks(r)).collect();
        let mean = |set: &[&Vec<f64>], j: usize| (!set.is_empty()).then(|| set.iter().map(|r| r[j]).sum::<f64>() / set.len() as f64);
        let all_refs: Vec<&Vec<f64>> = all.iter().collect();
        let per_scene: Vec<Vec<&Vec<f64>>> = spec.scenes.iter().map(|s| blocks.iter().zip(&all).filter(|((id, _), _)| id == &s.id).map(|(_, r)| r).collect()).collect();
        let paper_set = spec.is_paper_set();
        let table = spec
            .policies
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let mr = mean(&all_refs, j);
                let mut counts = vec![0; k];
                for r in &all {
                    // Midranks of ties fall between positions; count them at the better one.
                    let pos = (r[j].floor() as usize).clamp(1, k);
                    counts[pos - 1] += 1;
                }
                let paper = p.paper_row.as_ref().filter(|_| paper_set).map(|row| {
                    let i = PAPER_ROWS.iter().position(|r| r == row).expect("validated");
                    PaperRow { row: row.clone(), average: PAPER_TABLE[i][0], scenes: PAPER_TABLE[i][1..].to_vec() }
                });
                PolicyRow { label: p.label.clone(), policy: p.policy.clone(), mean_rank: mr, average: mr.map(|m| stats::score(m, k)), scenes: per_scene.iter().map(|s| mean(s, j).map(|m| stats::score(m, k))).collect(), paper, rank_counts: counts }
            })
            .collect();
        let friedman = stats::friedman(&all).map(|Test { statistic, p_value }| FriedmanResult { chi2: statistic, df: k - 1, p_value });
        let mut pairwise = vec![];
        for a in 0..k {
            for b in a + 1..k {
                let d: Vec<f64> = all.iter().map(|r| r[a] - r[b]).collect();
                let md = if d.is_empty() { 0.0 } else { d.iter().sum::<f64>() / d.len() as f64 };
                pairwise.push(Pairwise { a: spec.policies[a].label.clone(), b: spec.policies[b].label.clone(), mean_rank_difference: md, wilcoxon: stats::wilcoxon(&d), p_holm: None });
            }
        }
        let tested: Vec<usize> = (0..pairwise.len()).filter(|&i| pairwise[i].wilcoxon.is_some()).collect();
        let adj = stats::holm(&tested.iter().map(|&i| pairwise[i].wilcoxon.unwrap().p_value).collect::<Vec<_>>());
        for (&i, p) in tested.iter().zip(adj) {
            pairwise[i].p_holm = Some(p);
        }
        let scenes = spec
            .scenes
            .iter()
            .zip(&per_scene)
            .map(|(s, set)| SceneInfo { id: s.id.clone(), world: s.world.clone(), route: s.route.clone(), seed: s.seed, rankings: set.len(), kendall_w: stats::kendall_w(&set.iter().map(|r| (*r).clone()).collect::<Vec<_>>()) })
            .collect();
        let complete = participants.iter().filter(|p| p.scenes_ranked >= spec.scenes.len()).count();
        let methods = vec![
            format!("score = 10 * (k - mean rank) / (k - 1) with k = {k} policies and rank 1 = most pleasing (the paper's linear map); Average is the score of the mean rank over all blocks"),
            "a block is one participant's ranking of one scene; incomplete participants contribute the scenes they ranked".into(),
            "Friedman test over the blocks, chi-square with the tie correction, df = k - 1 (as scipy.stats.friedmanchisquare)".into(),
            "pairwise two-sided Wilcoxon signed-rank tests of the rank differences over the blocks: zero differences dropped (zero_method='wilcox'); exact null distribution when no difference is zero or tied and n <= 50, else the normal approximation with tie-corrected variance and continuity correction; Holm step-down correction over all pairs".into(),
            "Kendall's W with tie correction, each block a rater (overall) or each participant a rater (per scene); chi2_F = blocks * (k - 1) * W".into(),
        ];
        Report {
            k,
            participants: participants.len(),
            synthetic_participants: participants.iter().filter(|p| p.synthetic).count(),
            complete_participants: complete,
            blocks: blocks.len(),
            scenes,
            table,
            friedman,
            kendall_w: stats::kendall_w(&all),
            pairwise,
            methods,
            rankings: rows.to_vec(),
        }
    }

    /// The participants line: how many, how many simulated.
    pub fn participants_line(&self) -> String {
        let mut s = format!("{} participants ({} ranked every scene), {} rankings (participant x scene)", self.participants, self.complete_participants, self.blocks);
        if self.synthetic_participants > 0 {
            let _ = write!(s, "; {} of the participants are SYNTHETIC (simulated by `cinedrone study simulate`, not people)", self.synthetic_participants);
        }
        s
    }

    /// Table IV and the tests as plain text.
    pub fn text(&self) -> String {
        let f1 = |x: Option<f64>| x.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
        let mut s = String::new();
        let _ = writeln!(s, "Table IV: score of each policy's mean rank, 0 (always last) to 10 (always first)");
        let _ = writeln!(s, "{}", self.participants_line());
        let w = self.table.iter().map(|r| r.label.len()).max().unwrap_or(6).max(6);
        let _ = write!(s, "{:<w$} {:>8}", "policy", "average");
        for (i, _) in self.scenes.iter().enumerate() {
            let _ = write!(s, " {:>8}", format!("scene {}", i + 1));
        }
        let paper = self.table.iter().any(|r| r.paper.is_some());
        if paper {
            let _ = write!(s, "   | paper row     average  scenes 1-5");
        }
        let _ = writeln!(s);
        for r in &self.table {
            let _ = write!(s, "{:<w$} {:>8}", r.label, f1(r.average));
            for x in &r.scenes {
                let _ = write!(s, " {:>8}", f1(*x));
            }
            if let Some(p) = &r.paper {
                let _ = write!(s, "   | {:<13} {:>7.1}  {}", p.row, p.average, p.scenes.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>().join(" "));
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s, "scenes: {}", self.scenes.iter().enumerate().map(|(i, sc)| format!("{} = {}/{} seed {}", i + 1, sc.world, sc.route, sc.seed)).collect::<Vec<_>>().join("; "));
        let _ = writeln!(s);
        match &self.friedman {
            Some(f) => _ = writeln!(s, "Friedman test: chi2 = {:.3}, df = {}, p = {}", f.chi2, f.df, fmt_p(f.p_value)),
            None => _ = writeln!(s, "Friedman test: not defined (fewer than 2 rankings, or all ties)"),
        }
        let _ = writeln!(s, "Kendall's W (agreement, 0..1): {} overall; per scene {}", fmt_opt(self.kendall_w), self.scenes.iter().map(|sc| fmt_opt(sc.kendall_w)).collect::<Vec<_>>().join(", "));
        let _ = writeln!(s, "pairwise Wilcoxon signed-rank tests (Holm-corrected):");
        for p in &self.pairwise {
            match &p.wilcoxon {
                Some(wx) => {
                    _ = writeln!(
                        s,
                        "  {:<w$} vs {:<w$} mean rank diff {:+.2}  T = {:.1}  n = {}  p = {}  p_holm = {} ({:?})",
                        p.a,
                        p.b,
                        p.mean_rank_difference,
                        wx.statistic,
                        wx.n,
                        fmt_p(wx.p_value),
                        p.p_holm.map(fmt_p).unwrap_or_default(),
                        wx.method
                    )
                }
                None => _ = writeln!(s, "  {:<w$} vs {:<w$} no non-zero difference", p.a, p.b),
            }
        }
        s
    }

    /// Every ranking and comment as CSV (RFC 4180 quoting; what people typed neutralised
    /// against formula injection, see `csv_out`).
    pub fn csv(&self, spec: &StudySpec) -> String {
        use crate::csv_out::{Cell, CsvDoc, plain};
        let mut d = CsvDoc::new(&["participant", "participant_seq", "synthetic", "scene", "world", "route", "seed", "label", "policy", "rank", "comment", "submitted_at"]);
        for r in &self.rankings {
            let sc = spec.scene(&r.scene);
            // Names from the study's spec file are the experimenter's, but they are text
            // in a spreadsheet all the same: every text cell is neutralised.
            d.row(&[
                Cell::Typed(&r.participant),
                plain(r.participant_seq),
                plain(r.synthetic),
                Cell::Typed(&r.scene),
                Cell::Typed(sc.map(|x| x.world.as_str()).unwrap_or("")),
                Cell::Typed(sc.map(|x| x.route.as_str()).unwrap_or("")),
                plain(sc.map(|x| x.seed).unwrap_or(0)),
                Cell::Typed(&r.label),
                Cell::Typed(&r.policy),
                plain(r.rank),
                Cell::Typed(&r.comment),
                plain(r.submitted_at),
            ]);
        }
        d.finish()
    }

    /// The rank histogram: per rank position, one bar per policy (how many blocks gave that
    /// policy that rank), drawn with plotters.
    pub fn histogram_svg(&self) -> Result<String, cinedrone_render::map::RenderError> {
        use cinedrone_render::chart::{Series, bar_chart_svg};
        let groups: Vec<String> = (0..self.k).map(|r| if r == 0 { "rank 1 (best)".to_string() } else { format!("rank {}", r + 1) }).collect();
        let series: Vec<Series> = self.table.iter().map(|row| Series { label: row.label.clone(), points: row.rank_counts.iter().enumerate().map(|(g, &c)| (g as f64, c as f64)).collect() }).collect();
        bar_chart_svg(&format!("Rank histogram ({} rankings): how often each policy got each rank", self.blocks), "rankings", &groups, &series)
    }

    /// A self-contained HTML page of the report (the histogram inline); `extra` is HTML put
    /// after the tables (the admin page's participant list).
    pub fn html(&self, title: &str, extra: &str) -> String {
        let f1 = |x: Option<f64>| x.map(|v| format!("{v:.1}")).unwrap_or_else(|| "&ndash;".into());
        let mut s = format!(
            "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title><style>body{{font-family:sans-serif;margin:2em;max-width:70em}}table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:4px 8px;text-align:right}}td:first-child,th:first-child{{text-align:left}}.synthetic{{background:#fff3cd;border:1px solid #e0c060;padding:.5em 1em}}.paper{{color:#666}}</style></head><body>\n<h1>{t}</h1>\n",
            t = xml(title)
        );
        let _ = writeln!(s, "<p>{}</p>", xml(&self.participants_line()));
        if self.synthetic_participants > 0 {
            let _ = writeln!(
                s,
                "<p class=\"synthetic\"><b>Synthetic data.</b> {} of {} participants are simulated, not people: each scores every clip by its episode's mean hand-crafted reward per step plus Gaussian noise and ranks by that score. Nothing here says what people prefer.</p>",
                self.synthetic_participants, self.participants
            );
        }
        let _ = writeln!(s, "<h2>Table IV: scores (0 worst, 10 best)</h2><table><tr><th>policy</th><th>Average</th>");
        for (i, sc) in self.scenes.iter().enumerate() {
            let _ = write!(s, "<th title=\"{}/{} seed {}\">Scene {}</th>", xml(&sc.world), xml(&sc.route), sc.seed, i + 1);
        }
        let paper = self.table.iter().any(|r| r.paper.is_some());
        if paper {
            s.push_str("<th class=\"paper\">paper row</th><th class=\"paper\">paper Average</th><th class=\"paper\">paper Scenes 1&ndash;5</th>");
        }
        s.push_str("</tr>\n");
        for r in &self.table {
            let _ = write!(s, "<tr><td>{} <small>({})</small></td><td><b>{}</b></td>", xml(&r.label), xml(&r.policy), f1(r.average));
            for x in &r.scenes {
                let _ = write!(s, "<td>{}</td>", f1(*x));
            }
            if let Some(p) = &r.paper {
                let _ = write!(s, "<td class=\"paper\">{}</td><td class=\"paper\">{:.1}</td><td class=\"paper\">{}</td>", xml(&p.row), p.average, p.scenes.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>().join(" "));
            } else if paper {
                s.push_str("<td></td><td></td><td></td>");
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</table>\n<h2>Tests</h2>\n<ul>\n");
        match &self.friedman {
            Some(f) => _ = writeln!(s, "<li>Friedman: &chi;&sup2; = {:.3}, df = {}, p = {}</li>", f.chi2, f.df, fmt_p(f.p_value)),
            None => s.push_str("<li>Friedman: not defined yet</li>\n"),
        }
        let _ = writeln!(s, "<li>Kendall's W: {} overall; per scene {}</li></ul>", fmt_opt(self.kendall_w), self.scenes.iter().map(|sc| fmt_opt(sc.kendall_w)).collect::<Vec<_>>().join(", "));
        s.push_str("<table><tr><th>pair</th><th>mean rank diff</th><th>T</th><th>n</th><th>p</th><th>p (Holm)</th><th>method</th></tr>\n");
        for p in &self.pairwise {
            match &p.wilcoxon {
                Some(w) => {
                    _ = writeln!(
                        s,
                        "<tr><td>{} vs {}</td><td>{:+.2}</td><td>{:.1}</td><td>{}</td><td>{}</td><td>{}</td><td>{:?}</td></tr>",
                        xml(&p.a),
                        xml(&p.b),
                        p.mean_rank_difference,
                        w.statistic,
                        w.n,
                        fmt_p(w.p_value),
                        p.p_holm.map(fmt_p).unwrap_or_default(),
                        w.method
                    )
                }
                None => _ = writeln!(s, "<tr><td>{} vs {}</td><td>{:+.2}</td><td colspan=\"5\">no non-zero difference</td></tr>", xml(&p.a), xml(&p.b), p.mean_rank_difference),
            }
        }
        s.push_str("</table>\n<h2>Rank histogram</h2>\n");
        match self.histogram_svg() {
            Ok(svg) => s.push_str(&svg),
            Err(e) => s.push_str(&format!("<p>(the rank histogram could not be drawn: {})</p>", xml(&e.to_string()))),
        }
        s.push_str(extra);
        s.push_str("<h2>Methods</h2><ul>");
        for m in &self.methods {
            let _ = write!(s, "<li>{}</li>", xml(m));
        }
        s.push_str("</ul></body></html>\n");
        s
    }
}

fn fmt_p(p: f64) -> String {
    if p < 1e-4 { format!("{p:.2e}") } else { format!("{p:.4}") }
}

fn fmt_opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into())
}

pub use cinedrone_render::html::escape as xml;

#[cfg(test)]
mod tests {
    use super::super::spec::tests::spec;
    use super::*;

    /// The stats fixture as stored rows: participants 1–3 rank both scenes, participant 4
    /// only scene 1 (incomplete); columns hc, human, back, random.
    fn rows() -> (Vec<ParticipantRow>, Vec<RankingRow>) {
        let blocks = [(1, "s1", [1, 2, 3, 4]), (1, "s2", [2, 1, 3, 4]), (2, "s1", [1, 3, 2, 4]), (2, "s2", [1, 2, 4, 3]), (3, "s1", [2, 1, 3, 4]), (3, "s2", [1, 2, 3, 4]), (4, "s1", [3, 1, 2, 4])];
        let labels = ["hc", "human", "back", "random"];
        let mut rows = vec![];
        for (seq, scene, ranks) in blocks {
            for (l, r) in labels.iter().zip(ranks) {
                rows.push(RankingRow { participant: format!("p{seq}"), participant_seq: seq, synthetic: seq == 4, scene: scene.into(), label: "A".into(), policy: l.to_string(), rank: r as f64, comment: format!("c, \"{l}\""), submitted_at: 0 });
            }
        }
        let parts = (1..=4).map(|seq| ParticipantRow { id: format!("p{seq}"), seq, synthetic: seq == 4, created_at: 0, scenes_ranked: if seq == 4 { 1 } else { 2 } }).collect();
        (parts, rows)
    }

    #[test]
    fn table_iv_and_tests_on_the_fixture() {
        let mut s = spec(2, &["hc", "human", "back", "random"]);
        for (p, row) in s.policies.iter_mut().zip(PAPER_ROWS) {
            p.paper_row = Some(row.into());
        }
        let (parts, rows) = rows();
        let r = Report::new(&s, &parts, &rows);
        assert_eq!((r.blocks, r.participants, r.complete_participants, r.synthetic_participants), (7, 4, 3, 1));
        // hc: ranks 1,2,1,1,2,1,3 → mean 11/7, score 10·(4 − 11/7)/3 = 170/21.
        let hc = &r.table[0];
        assert!((hc.mean_rank.unwrap() - 11.0 / 7.0).abs() < 1e-12);
        assert!((hc.average.unwrap() - 170.0 / 21.0).abs() < 1e-12);
        // Scene 1: hc ranks 1, 1, 2, 3 → mean 7/4 → 7.5; scene 2: 2, 1, 1 → 4/3 → 8.888...
        assert!((hc.scenes[0].unwrap() - 7.5).abs() < 1e-12);
        assert!((hc.scenes[1].unwrap() - 80.0 / 9.0).abs() < 1e-12);
        // random: ranks 4,4,4,3,4,4,4 → mean 27/7 → 10·(1/7)/3.
        assert!((r.table[3].average.unwrap() - 10.0 / 21.0).abs() < 1e-12);
        assert_eq!(hc.rank_counts, vec![4, 2, 1, 0]);
        assert_eq!(r.scenes[0].rankings, 4);
        assert_eq!(r.scenes[1].rankings, 3);
        // The same numbers as stats.rs's scipy fixture.
        let f = r.friedman.as_ref().unwrap();
        assert!((f.chi2 - 14.48571428571428).abs() < 1e-10 && f.df == 3);
        assert!((r.kendall_w.unwrap() - 0.689795918367347).abs() < 1e-12);
        assert!((r.pairwise[2].p_holm.unwrap() - 0.12360179451769428).abs() < 1e-10);
        assert_eq!(r.table[0].paper.as_ref().unwrap().average, 8.2);
        let text = r.text();
        assert!(text.contains("SYNTHETIC"), "{text}");
        assert!(text.contains("hand-crafted"), "{text}");
        let csv = r.csv(&s);
        assert_eq!(csv.lines().count(), 1 + 28);
        assert!(csv.contains("\"c, \"\"hc\"\"\""), "{csv}");
        let svg = r.histogram_svg().unwrap();
        // The background, one bar per (rank, policy), a legend swatch per policy and the
        // legend's box and border: each rank's bars are drawn (the chart's tests count them by colour).
        assert_eq!(svg.matches("<rect").count(), 1 + r.k * r.table.len() + r.table.len() + 2, "{svg}");
        for row in &r.table {
            assert!(svg.contains(&xml(&row.label)), "{} missing", row.label);
        }
        assert!(svg.contains("rank 1 (best)") && svg.contains(&format!("({} rankings)", r.blocks)), "{svg}");
        assert!(r.html("t", "").contains("Synthetic data"));
    }

    #[test]
    fn comments_a_spreadsheet_would_run_are_neutralised_in_the_csv() {
        // Issue 22, item 2: these went into rankings.csv as formulas, the NUL raw.
        let s = spec(1, &["a", "b"]);
        let comments = ["=HYPERLINK(\"http://evil\",\"x\")", "+cmd|' /C calc'!A0", "nul\0byte"];
        let rows: Vec<RankingRow> = comments
            .iter()
            .enumerate()
            .map(|(k, c)| RankingRow { participant: format!("p{k}"), participant_seq: k as i64, synthetic: false, scene: "s1".into(), label: "A".into(), policy: "a".into(), rank: 1.0, comment: c.to_string(), submitted_at: 0 })
            .collect();
        let csv = Report::new(&s, &[], &rows).csv(&s);
        let got: Vec<String> = csv::Reader::from_reader(csv.as_bytes()).records().map(|r| r.unwrap()[10].to_string()).collect();
        assert_eq!(got, ["'=HYPERLINK(\"http://evil\",\"x\")", "'+cmd|' /C calc'!A0", "nulbyte"], "{csv}");
    }

    #[test]
    fn ties_incomplete_blocks_and_no_data() {
        let s = spec(1, &["a", "b", "c"]);
        // A block missing a policy is not a block; tied ranks count as midranks.
        let row = |seq: i64, policy: &str, rank: f64| RankingRow { participant: format!("p{seq}"), participant_seq: seq, synthetic: false, scene: "s1".into(), label: "A".into(), policy: policy.into(), rank, comment: String::new(), submitted_at: 0 };
        let rows = vec![row(1, "a", 1.0), row(1, "b", 2.5), row(1, "c", 2.5), row(2, "a", 1.0), row(2, "b", 2.0)];
        let r = Report::new(&s, &[], &rows);
        assert_eq!(r.blocks, 1);
        assert_eq!(r.table[0].average, Some(10.0));
        assert_eq!(r.table[1].average, Some(2.5));
        assert_eq!(r.table[1].rank_counts, vec![0, 1, 0]);
        assert!(r.friedman.is_none(), "one block is no test");
        let empty = Report::new(&s, &[], &[]);
        assert_eq!(empty.table[0].average, None);
        assert!(empty.text().contains("not defined"));
        assert!(r.table[0].paper.is_none());
    }
}
