//! Synthetic raters: a panel of emulated people who give every decision step 1–5 stars (0 for
//! a crash), so the human-reward pipeline (paper §III-C) can be trained, tested and studied
//! when nobody is at hand. They are a model, not people: everything they produce is labelled
//! synthetic.
//!
//! The model. A rater looks at the step's frames and judges three things a viewer notices:
//! - framing: the camera's tilt near θ_opt, scored `max(0, 1 − |θ_t − θ_opt| / θ_tol)`;
//! - the actor's size: the presence ratio inside [pr_min, pr_max] (too small, too large or
//!   hidden all fail);
//! - visibility: the unoccluded share of the actor, `1 − occlusion`.
//!
//! The step's quality is the frame mean of `0.5·framing + 0.3·size + 0.2·visibility`, in
//! [0, 1], times a rhythm factor for the cut: a shot held 2 steps (c = 2) is best (1.0), a cut
//! after one step 0.85, 3 steps 0.9, longer 0.75; a 180° switch (crossing the line of action)
//! costs another factor 0.8. A rater's private opinion is `1 + 4·quality` stars; they add
//! their own bias (stars, e.g. +0.4 for a lenient rater) and Gaussian noise of their own
//! standard deviation, round to the nearest star and clamp to 1–5. A step in which the drone
//! crashed always gets 0 (the SPEC's collision rating), whatever the noise.
//!
//! **Invariant:** like the rest of this crate the model is pure: the noise is an argument (a
//! standard normal draw the caller makes from its own seeded generator).

use crate::{FrameMetrics, RewardConfig};

/// What a rater sees of one decision step.
#[derive(Clone, Copy, Debug)]
pub struct StepView<'a> {
    /// The step's frames, in order.
    pub frames: &'a [FrameMetrics],
    /// Repetition count c of the step's shot (this step included).
    pub count: u32,
    /// Whether the step switched the shot by 180°.
    pub switch_180: bool,
}

/// One emulated rater's temperament.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rater {
    /// Added to every opinion before rounding, in stars.
    pub bias: f64,
    /// Standard deviation of the rater's noise, in stars.
    pub noise: f64,
}

/// A standard normal draw from two uniform draws in [0, 1) (Box–Muller); `1 − u1` keeps
/// the logarithm finite.
pub fn box_muller(u1: f64, u2: f64) -> f64 {
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The rhythm factor of a shot flown `count` steps in a row.
pub fn rhythm(count: u32) -> f64 {
    match count {
        0 | 1 => 0.85,
        2 => 1.0,
        3 => 0.9,
        _ => 0.75,
    }
}

/// The step's quality in [0, 1] as the model's raters judge it (before bias and noise).
pub fn quality(cfg: &RewardConfig, step: &StepView) -> f64 {
    if step.frames.is_empty() {
        return 0.0;
    }
    let tol = cfg.theta_tol_deg.to_radians();
    let per_frame: f64 = step
        .frames
        .iter()
        .map(|m| {
            let framing = (1.0 - (m.tilt - cfg.theta_opt()).abs() / tol).max(0.0);
            let size = if cfg.presence_in_bounds(m.presence) { 1.0 } else { 0.0 };
            let visible = (1.0 - m.occlusion).clamp(0.0, 1.0);
            0.5 * framing + 0.3 * size + 0.2 * visible
        })
        .sum::<f64>()
        / step.frames.len() as f64;
    let cut = if step.switch_180 { 0.8 } else { 1.0 };
    (per_frame * rhythm(step.count) * cut).clamp(0.0, 1.0)
}

/// The stars `rater` gives the step, with `normal` a standard normal draw: 0 for a crash,
/// otherwise `round(1 + 4·quality + bias + noise·normal)` clamped to 1–5.
pub fn stars(cfg: &RewardConfig, step: &StepView, rater: &Rater, normal: f64) -> u8 {
    if step.frames.iter().any(|f| f.collision) {
        return 0;
    }
    let opinion = 1.0 + 4.0 * quality(cfg, step) + rater.bias + rater.noise * normal;
    if opinion.is_nan() {
        return 1;
    }
    opinion.round().clamp(1.0, 5.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(tilt_deg: f64, presence: f64, occlusion: f64) -> FrameMetrics {
        FrameMetrics { tilt: tilt_deg.to_radians(), presence, occlusion, collision: false }
    }

    #[test]
    fn a_perfect_step_held_twice_is_five_stars_and_quality_one() {
        let cfg = RewardConfig::default();
        let frames = vec![frame(20.0, 0.01, 0.0); 60];
        let view = StepView { frames: &frames, count: 2, switch_180: false };
        assert!((quality(&cfg, &view) - 1.0).abs() < 1e-12);
        let calm = Rater { bias: 0.0, noise: 0.0 };
        assert_eq!(stars(&cfg, &view, &calm, 0.0), 5);
        // A cut after one step: 0.85 → 1 + 3.4 = 4.4 → 4 stars.
        let view1 = StepView { count: 1, ..view };
        assert!((quality(&cfg, &view1) - 0.85).abs() < 1e-12);
        assert_eq!(stars(&cfg, &view1, &calm, 0.0), 4);
        // Across the line of action: 0.85·0.8 = 0.68 → 3.72 → 4; with a −0.3 bias → 3.
        let flip = StepView { switch_180: true, ..view1 };
        assert!((quality(&cfg, &flip) - 0.68).abs() < 1e-12);
        assert_eq!(stars(&cfg, &flip, &Rater { bias: -0.3, noise: 0.0 }, 0.0), 3);
    }

    #[test]
    fn components_by_hand() {
        let cfg = RewardConfig::default();
        // Tilt 27.5° is half way to the tolerance: framing 0.5. Presence 5 % is too large: 0.
        // Half occluded: 0.5. Per frame 0.25 + 0 + 0.1 = 0.35; c = 3 → ·0.9 = 0.315.
        let frames = vec![frame(27.5, 0.05, 0.5); 10];
        let q = quality(&cfg, &StepView { frames: &frames, count: 3, switch_180: false });
        assert!((q - 0.315).abs() < 1e-12, "{q}");
        // Way out of tolerance, hidden and tiny: quality 0 → 1 star, never below.
        let frames = vec![frame(80.0, 0.0, 1.0); 10];
        let view = StepView { frames: &frames, count: 6, switch_180: true };
        assert_eq!(quality(&cfg, &view), 0.0);
        assert_eq!(stars(&cfg, &view, &Rater { bias: -2.0, noise: 1.0 }, -3.0), 1);
    }

    #[test]
    fn crashes_are_zero_stars_whatever_the_noise() {
        let cfg = RewardConfig::default();
        let mut frames = vec![frame(20.0, 0.01, 0.0); 30];
        frames[29].collision = true;
        let view = StepView { frames: &frames, count: 2, switch_180: false };
        for normal in [-5.0, 0.0, 5.0] {
            assert_eq!(stars(&cfg, &view, &Rater { bias: 2.0, noise: 1.0 }, normal), 0);
        }
    }

    #[test]
    fn bias_and_noise_shift_the_rating() {
        let cfg = RewardConfig::default();
        let frames = vec![frame(20.0, 0.01, 0.0); 10];
        let view = StepView { frames: &frames, count: 1, switch_180: false }; // opinion 4.4
        assert_eq!(stars(&cfg, &view, &Rater { bias: 0.4, noise: 0.0 }, 0.0), 5);
        assert_eq!(stars(&cfg, &view, &Rater { bias: 0.0, noise: 0.5 }, -2.0), 3);
        assert_eq!(stars(&cfg, &view, &Rater { bias: 0.0, noise: 0.5 }, 10.0), 5);
    }
}
