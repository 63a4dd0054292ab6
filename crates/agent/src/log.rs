//! The training log: what each episode gave ([`EpisodeLog`]), the run's `metrics.csv` (written
//! and read back), and the summaries drawn from it (recent means, the reward curve's points).
//! The learner writes it, reward sources and the web's rating loop read it; it imports
//! nothing else of the crate, so none of them import each other through it.

use std::fmt::Write as _;
use std::path::Path;

use serde::Deserialize;

use crate::error::AgentError;

/// What one training episode gave.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeLog {
    /// Episode index, from 0.
    pub episode: u64,
    /// Decisions taken.
    pub steps: u32,
    /// Sum of the step rewards from the run's reward source, over the rated steps.
    pub total_reward: f64,
    /// Decisions whose transition was stored (all of them unless a reward source skipped some).
    pub rated_steps: u32,
    /// Sum of the hand-crafted rewards of all decisions (equal to `total_reward` when the
    /// source is the hand-crafted reward), for comparing runs across sources.
    pub handcrafted_total: f64,
    /// ε used in the episode.
    pub epsilon: f64,
    /// Mean Huber loss of the update round after the episode, if there was one.
    pub loss: Option<f64>,
    /// Minibatch updates in that round.
    pub updates: u32,
    /// Whether the drone collided.
    pub collided: bool,
}

impl EpisodeLog {
    /// The source's reward per rated step.
    pub fn mean_reward_per_step(&self) -> f64 {
        if self.rated_steps == 0 { 0.0 } else { self.total_reward / self.rated_steps as f64 }
    }
    /// The hand-crafted reward per decision.
    pub fn mean_handcrafted_per_step(&self) -> f64 {
        if self.steps == 0 { 0.0 } else { self.handcrafted_total / self.steps as f64 }
    }
}

/// The `metrics.csv` text of a log.
///
/// `mean_reward_per_step` and `return` are the reward the agent learnt from (its source's:
/// hand-crafted, synthetic raters or people) over the rated steps; `rated_steps` counts
/// those; `mean_handcrafted_reward_per_step` is the paper's hand-crafted reward over all
/// steps, whatever the source, so runs can be compared on one metric.
pub fn metrics_csv(log: &[EpisodeLog]) -> String {
    let mut s = String::from("episode,steps,mean_reward_per_step,return,epsilon,loss,updates,collided,rated_steps,mean_handcrafted_reward_per_step\n");
    for e in log {
        let loss = e.loss.map(|l| l.to_string()).unwrap_or_default();
        let _ = writeln!(s, "{},{},{},{},{},{},{},{},{},{}", e.episode + 1, e.steps, e.mean_reward_per_step(), e.total_reward, e.epsilon, loss, e.updates, e.collided as u8, e.rated_steps, e.mean_handcrafted_per_step());
    }
    s
}

/// Mean reward per step of the last `n` episodes of `log`.
pub fn recent_reward(log: &[EpisodeLog], n: usize) -> f64 {
    let tail = &log[log.len().saturating_sub(n.max(1))..];
    let steps: u32 = tail.iter().map(|e| e.rated_steps).sum();
    if steps == 0 { 0.0 } else { tail.iter().map(|e| e.total_reward).sum::<f64>() / steps as f64 }
}

/// Mean hand-crafted reward per step of the last `n` episodes of `log`.
pub fn recent_handcrafted(log: &[EpisodeLog], n: usize) -> f64 {
    let tail = &log[log.len().saturating_sub(n.max(1))..];
    let steps: u32 = tail.iter().map(|e| e.steps).sum();
    if steps == 0 { 0.0 } else { tail.iter().map(|e| e.handcrafted_total).sum::<f64>() / steps as f64 }
}

/// The reward curve's points (the paper's Fig. 6): the episodes in groups of `per_point`,
/// each group one point (last episode of the group, counting from 1; the source's reward per
/// rated step over the group, as [`recent_reward`] counts it). A last, incomplete group makes
/// a point too. The one definition of the curve: the plot and `reproduce` both use it.
pub fn curve_points(log: &[EpisodeLog], per_point: u64) -> Vec<(f64, f64)> {
    log.chunks(per_point.max(1) as usize)
        .map(|g| {
            let steps: u32 = g.iter().map(|e| e.rated_steps).sum();
            let total: f64 = g.iter().map(|e| e.total_reward).sum();
            let last = g.last().map(|e| e.episode + 1).unwrap_or(0);
            (last as f64, if steps == 0 { 0.0 } else { total / steps as f64 })
        })
        .collect()
}

/// One row of `metrics.csv`, by column name.
#[derive(Deserialize)]
struct MetricsRow {
    episode: u64,
    steps: u32,
    #[serde(rename = "return")]
    total_reward: f64,
    epsilon: f64,
    loss: Option<f64>,
    updates: u32,
    collided: u8,
    rated_steps: u32,
    mean_handcrafted_reward_per_step: f64,
}

/// Reads a run's `metrics.csv` back into its log (columns by name, so a column added later
/// does not shift the others). The hand-crafted totals come back as mean × steps, within
/// rounding of what was logged.
pub fn read_metrics_csv(path: &Path) -> Result<Vec<EpisodeLog>, AgentError> {
    let bad = |why: String| AgentError::Metrics { path: path.to_path_buf(), reason: why };
    let mut rd = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let mut log = vec![];
    for row in rd.deserialize::<MetricsRow>() {
        let r = row.map_err(|e| bad(e.to_string()))?;
        if r.episode == 0 {
            return Err(bad(format!("episode 0 in row {}: episodes count from 1", log.len() + 1)));
        }
        log.push(EpisodeLog {
            episode: r.episode - 1,
            steps: r.steps,
            total_reward: r.total_reward,
            rated_steps: r.rated_steps,
            handcrafted_total: r.mean_handcrafted_reward_per_step * r.steps as f64,
            epsilon: r.epsilon,
            loss: r.loss,
            updates: r.updates,
            collided: r.collided != 0,
        });
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(i: u64, total: f64, rated: u32) -> EpisodeLog {
        EpisodeLog { episode: i, steps: 5, total_reward: total, rated_steps: rated, handcrafted_total: 1.25, epsilon: 0.5, loss: if i == 0 { None } else { Some(0.125) }, updates: 3, collided: i == 2 }
    }

    #[test]
    fn metrics_csv_reads_back_into_the_same_log() {
        let log = vec![entry(0, 1.0, 5), entry(1, -0.3, 4), entry(2, 2.5e-9, 5)];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        std::fs::write(&p, metrics_csv(&log)).unwrap();
        assert_eq!(read_metrics_csv(&p).unwrap(), log);
    }

    #[test]
    fn a_bad_metrics_file_names_the_file_and_the_row() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        let mut text = metrics_csv(&[entry(0, 1.0, 5)]);
        text.push_str("2,5,x,y,0.5,,3,0,5,0.25\n");
        std::fs::write(&p, text).unwrap();
        let e = read_metrics_csv(&p).unwrap_err().to_string();
        assert!(e.contains("metrics.csv") && e.contains("record 2"), "{e}");
    }

    #[test]
    fn the_curve_is_reward_per_rated_step_over_each_group() {
        // Group 1: (1.0 + 2.0) / (5 + 5); group 2: 3.0 / 2 rated steps (the rest skipped).
        let log = vec![entry(0, 1.0, 5), entry(1, 2.0, 5), entry(2, 3.0, 2)];
        assert_eq!(curve_points(&log, 2), vec![(2.0, 0.3), (3.0, 1.5)]);
    }
}
