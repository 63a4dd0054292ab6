//! The rewards of the paper as pure functions: the hand-crafted reward of Eq. 1–4 (shot
//! angle, presence ratio, shot-duration discount, collision punishment) and the mapping of a
//! human's star rating to a reward (§III-C).
//!
//! **Invariant:** every reward here is a pure function of the frame metrics and a
//! [`RewardConfig`]: no state, no randomness, no I/O.

use serde::{Deserialize, Serialize};

pub mod model;
pub mod raters;

/// What the camera saw in one frame (10 Hz), as the reward needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FrameMetrics {
    /// Tilt angle θ_t in radians: elevation of the camera seen from the actor's centre.
    pub tilt: f64,
    /// Presence ratio: visible actor area over image area, as a fraction (0.01 = 1 %).
    pub presence: f64,
    /// Fraction of the actor's sample points hidden from the camera (0 = fully visible).
    pub occlusion: f64,
    /// Whether the drone touched an obstacle or the ground, or left the map, in this frame.
    pub collision: bool,
}

/// Parameters of the hand-crafted reward. Angles in degrees and ratios in percent, as in
/// config files; the functions convert.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Optimal tilt angle θ_opt in degrees (default 20; valid [−90, 90]).
    pub theta_opt_deg: f64,
    /// Tilt tolerance θ_tol in degrees either side of θ_opt (default 15; valid (0, 90]).
    pub theta_tol_deg: f64,
    /// Lower bound of a good presence ratio, in percent of the image (default 0.25).
    pub pr_min_percent: f64,
    /// Upper bound of a good presence ratio, in percent of the image (default 2.0).
    pub pr_max_percent: f64,
    /// Ideal shot length c_opt in decision steps (default 2; valid [1, 12]).
    pub c_opt: f64,
    /// Reward of a frame outside the tilt or presence bounds (default −0.5; valid [−10, 1]).
    pub out_of_bounds: f64,
    /// Reward of a step with a collision (default −1.0; valid [−10, 0]).
    pub collision: f64,
    /// Clip a collision-free step's reward to [−1, 1] (default false: the paper's Eq. 4–5
    /// as written). Off, a negative R_avg divided by a small α_c reaches −0.5/α_c (−6.25 at
    /// c = 5 with c_opt = 2), far worse than the −1 of a collision, so a policy can gain by
    /// crashing early; on, a crash is always the worst step. Valid: true or false.
    pub clamp_step: bool,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig { theta_opt_deg: 20.0, theta_tol_deg: 15.0, pr_min_percent: 0.25, pr_max_percent: 2.0, c_opt: 2.0, out_of_bounds: -0.5, collision: -1.0, clamp_step: false }
    }
}

/// A bad reward configuration value: the workspace's one config error shape, section
/// `reward`.
pub type RewardConfigError = cinedrone_world::FieldError;

impl RewardConfig {
    /// Checks that every value is usable: finite, tolerances positive, bounds ordered.
    pub fn validate(&self) -> Result<(), RewardConfigError> {
        let err = |field: &str, reason: String| Err(RewardConfigError::new("reward", field, reason));
        for (field, v) in [
            ("theta_opt_deg", self.theta_opt_deg),
            ("theta_tol_deg", self.theta_tol_deg),
            ("pr_min_percent", self.pr_min_percent),
            ("pr_max_percent", self.pr_max_percent),
            ("c_opt", self.c_opt),
            ("out_of_bounds", self.out_of_bounds),
            ("collision", self.collision),
        ] {
            if !v.is_finite() {
                return err(field, format!("must be a finite number, got {v}"));
            }
        }
        if self.theta_tol_deg <= 0.0 {
            return err("theta_tol_deg", format!("must be > 0 degrees, got {}", self.theta_tol_deg));
        }
        if !(-90.0..=90.0).contains(&self.theta_opt_deg) {
            return err("theta_opt_deg", format!("must be within [-90, 90] degrees, got {}", self.theta_opt_deg));
        }
        if self.pr_min_percent < 0.0 {
            return err("pr_min_percent", format!("must be >= 0, got {}", self.pr_min_percent));
        }
        if self.pr_max_percent <= self.pr_min_percent || self.pr_max_percent > 100.0 {
            return err("pr_max_percent", format!("must be in (pr_min_percent, 100], got {}", self.pr_max_percent));
        }
        if !(1.0..=12.0).contains(&self.c_opt) {
            return err("c_opt", format!("must be 1-12 steps, got {}", self.c_opt));
        }
        if self.theta_tol_deg > 90.0 {
            return err("theta_tol_deg", format!("must be at most 90 degrees, got {}", self.theta_tol_deg));
        }
        // A frame out of bounds must not score better than a perfect one, and a crash must be
        // a punishment.
        if !(-10.0..=1.0).contains(&self.out_of_bounds) {
            return err("out_of_bounds", format!("must be within [-10, 1], got {}", self.out_of_bounds));
        }
        if !(-10.0..=0.0).contains(&self.collision) {
            return err("collision", format!("must be within [-10, 0], got {}", self.collision));
        }
        Ok(())
    }

    /// θ_opt in radians.
    pub fn theta_opt(&self) -> f64 {
        self.theta_opt_deg.to_radians()
    }

    /// Whether the tilt lies within θ_opt ± θ_tol.
    pub fn tilt_in_bounds(&self, tilt: f64) -> bool {
        (tilt - self.theta_opt()).abs() <= self.theta_tol_deg.to_radians()
    }

    /// Whether the presence ratio (a fraction) lies within [pr_min, pr_max].
    pub fn presence_in_bounds(&self, presence: f64) -> bool {
        let pct = presence * 100.0;
        pct >= self.pr_min_percent && pct <= self.pr_max_percent
    }
}

/// Shot-angle reward R_sa (Eq. 1): 1 at θ_opt, falling linearly to 0 at θ_opt ± θ_tol, and
/// the out-of-bounds value beyond.
pub fn shot_angle_reward(cfg: &RewardConfig, tilt: f64) -> f64 {
    let dev = (tilt - cfg.theta_opt()).abs();
    let tol = cfg.theta_tol_deg.to_radians();
    if dev <= tol { 1.0 - dev / tol } else { cfg.out_of_bounds }
}

/// Presence-ratio reward R_pr (Eq. 2): passes R_sa on when the presence ratio is inside the
/// bounds, the out-of-bounds value otherwise.
pub fn presence_reward(cfg: &RewardConfig, r_sa: f64, presence: f64) -> f64 {
    if cfg.presence_in_bounds(presence) { r_sa } else { cfg.out_of_bounds }
}

/// Per-frame reward R_pr,i for one frame's metrics.
pub fn frame_reward(cfg: &RewardConfig, m: &FrameMetrics) -> f64 {
    presence_reward(cfg, shot_angle_reward(cfg, m.tilt), m.presence)
}

/// Shot-duration coefficient α_c (Eq. 3): c/c_opt up to c_opt, c_opt/c² after.
pub fn alpha(c: u32, c_opt: f64) -> f64 {
    let c = c as f64;
    if c <= c_opt { c / c_opt } else { c_opt / (c * c) }
}

/// Discounted reward (Eq. 4): R_avg·α_c when R_avg ≥ 0, R_avg/α_c otherwise.
pub fn discounted(r_avg: f64, alpha: f64) -> f64 {
    if r_avg >= 0.0 { r_avg * alpha } else { r_avg / alpha }
}

/// The parts of one decision step's reward, kept for logging and analysis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardBreakdown {
    /// R_avg: the mean per-frame reward over the step.
    pub r_avg: f64,
    /// α_c for this step's repetition count.
    pub alpha: f64,
    /// R_discounted (clipped to [−1, 1] with `clamp_step`).
    pub r_discounted: f64,
    /// Whether the drone collided during the step.
    pub collided: bool,
    /// The step's reward R: the collision reward if it collided, R_discounted otherwise.
    pub total: f64,
}

/// The hand-crafted reward R of one decision step (Eq. 5) from its frames and the repetition
/// count `c` of the shot (this step included, so c ≥ 1). A step with a collision in any frame
/// gets the collision reward whatever else happened.
pub fn step_reward(cfg: &RewardConfig, frames: &[FrameMetrics], c: u32) -> RewardBreakdown {
    let n = frames.len().max(1) as f64;
    let r_avg = frames.iter().map(|f| frame_reward(cfg, f)).sum::<f64>() / n;
    let a = alpha(c.max(1), cfg.c_opt);
    let r_discounted = discounted(r_avg, a);
    let r_discounted = if cfg.clamp_step { r_discounted.clamp(-1.0, 1.0) } else { r_discounted };
    let collided = frames.iter().any(|f| f.collision);
    RewardBreakdown { r_avg, alpha: a, r_discounted, collided, total: if collided { cfg.collision } else { r_discounted } }
}

/// A star rating that is not 0–5.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("a rating is 0 (collision) or 1-5 stars, got {0}")]
pub struct BadRating(pub i64);

/// The human reward of a rating (§III-C): 1–5 stars map linearly to −0.5 … +1.0; 0 stars
/// (a collision) is −1.0.
pub fn stars_to_reward(stars: i64) -> Result<f64, BadRating> {
    match stars {
        0 => Ok(-1.0),
        1..=5 => Ok(-0.5 + (stars - 1) as f64 * 0.375),
        _ => Err(BadRating(stars)),
    }
}

/// The reward of a step's star ratings: the mean of their mapped values (SPEC "Human
/// reward"); `None` for no ratings, an error for a rating outside 0-5.
pub fn mean_rating_reward(stars: &[u8]) -> Result<Option<f64>, BadRating> {
    if stars.is_empty() {
        return Ok(None);
    }
    let mut sum = 0.0;
    for &s in stars {
        sum += stars_to_reward(s as i64)?;
    }
    Ok(Some(sum / stars.len() as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn alpha_matches_the_paper_for_c_opt_2() {
        assert!(close(alpha(1, 2.0), 0.5));
        assert!(close(alpha(2, 2.0), 1.0));
        assert!(close(alpha(3, 2.0), 2.0 / 9.0));
        assert!(close(alpha(4, 2.0), 1.0 / 8.0));
    }

    #[test]
    fn shot_angle_reward_decays_linearly_inside_tolerance() {
        let cfg = RewardConfig::default();
        assert!(close(shot_angle_reward(&cfg, 20f64.to_radians()), 1.0));
        // 27.5° is half the tolerance away: 0.5.
        assert!(close(shot_angle_reward(&cfg, 27.5f64.to_radians()), 0.5));
        assert!(close(shot_angle_reward(&cfg, 12.5f64.to_radians()), 0.5));
        assert!(shot_angle_reward(&cfg, 35f64.to_radians()).abs() < 1e-12);
        assert!(close(shot_angle_reward(&cfg, 36f64.to_radians()), -0.5));
        assert!(close(shot_angle_reward(&cfg, 4f64.to_radians()), -0.5));
    }

    #[test]
    fn presence_outside_bounds_overrides_angle() {
        let cfg = RewardConfig::default();
        assert!(close(presence_reward(&cfg, 0.8, 0.01), 0.8));
        assert!(close(presence_reward(&cfg, 0.8, 0.001), -0.5));
        assert!(close(presence_reward(&cfg, 0.8, 0.03), -0.5));
        // The bounds are inclusive.
        assert!(close(presence_reward(&cfg, 0.8, 0.0025), 0.8));
    }

    #[test]
    fn negative_average_is_divided_by_alpha() {
        assert!(close(discounted(-0.2, 0.5), -0.4));
        assert!(close(discounted(0.2, 0.5), 0.1));
        assert!(close(discounted(-0.3, 2.0 / 9.0), -1.35));
    }

    #[test]
    fn step_reward_worked_by_hand() {
        let cfg = RewardConfig::default();
        // 30 frames at the ideal angle and a good size, 30 frames half-tolerance off: R_avg = 0.75.
        let good = FrameMetrics { tilt: 20f64.to_radians(), presence: 0.007, occlusion: 0.0, collision: false };
        let half = FrameMetrics { tilt: 27.5f64.to_radians(), ..good };
        let frames: Vec<_> = std::iter::repeat_n(good, 30).chain(std::iter::repeat_n(half, 30)).collect();
        let r = step_reward(&cfg, &frames, 1);
        assert!(close(r.r_avg, 0.75));
        assert!(close(r.total, 0.375));
        assert!(close(step_reward(&cfg, &frames, 2).total, 0.75));
        assert!(close(step_reward(&cfg, &frames, 3).total, 0.75 * 2.0 / 9.0));
        // All frames lost (presence 0): R_avg = −0.5, c = 4: −0.5 / (1/8) = −4.
        let lost = FrameMetrics { presence: 0.0, ..good };
        assert!(close(step_reward(&cfg, &[lost; 60], 4).total, -4.0));
    }

    #[test]
    fn a_collision_step_is_minus_one_whatever_else_happened() {
        let cfg = RewardConfig::default();
        let good = FrameMetrics { tilt: 20f64.to_radians(), presence: 0.007, occlusion: 0.0, collision: false };
        let mut frames = vec![good; 60];
        frames[59].collision = true;
        let r = step_reward(&cfg, &frames, 2);
        assert!(r.collided);
        assert!(close(r.total, -1.0));
        assert!(close(r.r_discounted, 1.0));
    }

    #[test]
    fn clamp_step_makes_a_crash_the_worst_step() {
        let good = FrameMetrics { tilt: 20f64.to_radians(), presence: 0.007, occlusion: 0.0, collision: false };
        let lost = FrameMetrics { presence: 0.0, ..good };
        let mut cfg = RewardConfig::default();
        // Off (the paper): −0.5 / α_4 = −4, four times worse than crashing.
        assert!(close(step_reward(&cfg, &[lost; 60], 4).total, -4.0));
        cfg.clamp_step = true;
        assert!(close(step_reward(&cfg, &[lost; 60], 4).total, -1.0));
        // Inside [−1, 1] nothing changes, and a collision is still the collision reward.
        assert!(close(step_reward(&cfg, &[lost; 60], 2).total, -0.5));
        assert!(close(step_reward(&cfg, &[good; 60], 2).total, 1.0));
        let mut crash = [good; 60];
        crash[3].collision = true;
        assert!(close(step_reward(&cfg, &crash, 2).total, -1.0));
    }

    #[test]
    fn stars_map_linearly() {
        assert_eq!(stars_to_reward(0), Ok(-1.0));
        assert_eq!(stars_to_reward(1), Ok(-0.5));
        assert_eq!(stars_to_reward(3), Ok(0.25));
        assert_eq!(stars_to_reward(5), Ok(1.0));
        assert!(stars_to_reward(6).is_err());
        assert!(stars_to_reward(-1).is_err());
    }

    #[test]
    fn a_steps_reward_is_the_mean_of_its_mapped_ratings() {
        // 5 → 1.0, 3 → 0.25, 0 → −1.0: mean 0.25/3.
        assert!((mean_rating_reward(&[5, 3, 0]).unwrap().unwrap() - 0.25 / 3.0).abs() < 1e-12);
        assert_eq!(mean_rating_reward(&[]), Ok(None));
        assert_eq!(mean_rating_reward(&[4, 6]), Err(BadRating(6)));
    }

    #[test]
    fn validation_names_the_field() {
        let cfg = RewardConfig { theta_tol_deg: -1.0, ..Default::default() };
        assert_eq!(cfg.validate().unwrap_err().field, "theta_tol_deg");
        assert!(RewardConfig::default().validate().is_ok());
    }
}
