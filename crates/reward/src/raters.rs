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
//! A second panel, [`Panel::B`], judges by another formula (see [`quality_b`]): other
//! preferences for angle and size, the worst moment of occlusion, longer holds. It exists so
//! that a reward model can be tested against raters it was never designed around: the model's
//! features are generic frame statistics, not panel A's three terms.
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

/// Which formula a panel's raters judge a step by.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Panel {
    /// Framing against θ_opt ± θ_tol, size in the reward's bounds, mean visibility; best
    /// after 2 steps ([`quality`]).
    #[default]
    A,
    /// Lower angles, a preferred size, the worst moment of occlusion; best after 3 steps
    /// ([`quality_b`]).
    B,
}

impl Panel {
    /// The step's quality in [0, 1] by this panel's formula.
    pub fn quality(self, cfg: &RewardConfig, step: &StepView) -> f64 {
        match self {
            Panel::A => quality(cfg, step),
            Panel::B => quality_b(step),
        }
    }

    /// Its name in config files (`a` or `b`).
    pub fn name(self) -> &'static str {
        match self {
            Panel::A => "a",
            Panel::B => "b",
        }
    }
}

/// One emulated rater's temperament.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rater {
    /// The formula the rater judges by.
    pub panel: Panel,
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

/// Panel B's rhythm factor: a shot held 3 steps is best, and a shot held on and on bores
/// (so never cutting, the `back` policy, is not nearly as good as cutting well).
pub fn rhythm_b(count: u32) -> f64 {
    match count {
        0 | 1 => 0.75,
        2 => 0.95,
        3 => 1.0,
        4 => 0.7,
        _ => 0.5,
    }
}

/// Panel B's quality of a step in [0, 1], independent of the reward's config. Per frame:
/// - angle: `exp(−½((θ − 12°)/10°)²)`, a lower camera than θ_opt and no hard tolerance;
/// - size: `exp(−½(log10(pr / 0.7 %) / 0.3)²)`, a preferred size instead of bounds (an actor
///   hidden entirely scores 0);
///
/// the frame score is `0.45·angle + 0.35·size`. The step adds `0.2·(1 − worst occlusion)`:
/// one bad moment spoils the shot. The sum is scaled by [`rhythm_b`] and by 0.65 for a 180°
/// switch.
pub fn quality_b(step: &StepView) -> f64 {
    if step.frames.is_empty() {
        return 0.0;
    }
    let per_frame: f64 = step
        .frames
        .iter()
        .map(|m| {
            let angle = (-0.5 * ((m.tilt.to_degrees() - 12.0) / 10.0).powi(2)).exp();
            let size = if m.presence > 0.0 { (-0.5 * ((m.presence / 0.007).log10() / 0.3).powi(2)).exp() } else { 0.0 };
            0.45 * angle + 0.35 * size
        })
        .sum::<f64>()
        / step.frames.len() as f64;
    let worst = step.frames.iter().map(|m| m.occlusion).fold(0.0f64, f64::max).clamp(0.0, 1.0);
    let cut = if step.switch_180 { 0.65 } else { 1.0 };
    ((per_frame + 0.2 * (1.0 - worst)) * rhythm_b(step.count) * cut).clamp(0.0, 1.0)
}

/// The rater's opinion of the step in stars before noise and rounding, `1 + 4·quality +
/// bias` clamped to 1–5; `None` for a crash (always 0 stars).
pub fn opinion(cfg: &RewardConfig, step: &StepView, rater: &Rater) -> Option<f64> {
    if step.frames.iter().any(|f| f.collision) {
        return None;
    }
    Some((1.0 + 4.0 * rater.panel.quality(cfg, step) + rater.bias).clamp(1.0, 5.0))
}

/// The stars `rater` gives the step, with `normal` a standard normal draw: 0 for a crash,
/// otherwise `round(1 + 4·quality + bias + noise·normal)` clamped to 1–5.
pub fn stars(cfg: &RewardConfig, step: &StepView, rater: &Rater, normal: f64) -> u8 {
    if step.frames.iter().any(|f| f.collision) {
        return 0;
    }
    let opinion = 1.0 + 4.0 * rater.panel.quality(cfg, step) + rater.bias + rater.noise * normal;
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
        let calm = Rater { panel: Panel::A, bias: 0.0, noise: 0.0 };
        assert_eq!(stars(&cfg, &view, &calm, 0.0), 5);
        // A cut after one step: 0.85 → 1 + 3.4 = 4.4 → 4 stars.
        let view1 = StepView { count: 1, ..view };
        assert!((quality(&cfg, &view1) - 0.85).abs() < 1e-12);
        assert_eq!(stars(&cfg, &view1, &calm, 0.0), 4);
        // Across the line of action: 0.85·0.8 = 0.68 → 3.72 → 4; with a −0.3 bias → 3.
        let flip = StepView { switch_180: true, ..view1 };
        assert!((quality(&cfg, &flip) - 0.68).abs() < 1e-12);
        assert_eq!(stars(&cfg, &flip, &Rater { panel: Panel::A, bias: -0.3, noise: 0.0 }, 0.0), 3);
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
        assert_eq!(stars(&cfg, &view, &Rater { panel: Panel::A, bias: -2.0, noise: 1.0 }, -3.0), 1);
    }

    #[test]
    fn panel_b_by_hand() {
        let cfg = RewardConfig::default();
        // 12° and 0.7 % are panel B's ideal: 0.45 + 0.35 + 0.2 = 1 per frame, held 3 steps.
        let frames = vec![frame(12.0, 0.007, 0.0); 20];
        let view = StepView { frames: &frames, count: 3, switch_180: false };
        assert!((Panel::B.quality(&cfg, &view) - 1.0).abs() < 1e-12);
        // Panel A sees the same step as 8° off θ_opt and held one step too long.
        assert!((Panel::A.quality(&cfg, &view) - (0.5 * (1.0 - 8.0 / 15.0) + 0.5) * 0.9).abs() < 1e-12);
        // A cut after one step across the line: 0.75 · 0.65.
        let flip = StepView { count: 1, switch_180: true, ..view };
        assert!((quality_b(&flip) - 0.4875).abs() < 1e-12);
        // Twice the size on the log scale (0.3 decades): size exp(-1/2); one frame half
        // hidden costs 0.2 · 0.5 for the whole step.
        let mut frames = vec![frame(12.0, 0.007 * 10f64.powf(0.3), 0.0); 20];
        frames[7].occlusion = 0.5;
        let q = quality_b(&StepView { frames: &frames, count: 3, switch_180: false });
        assert!((q - (0.45 + 0.35 * (-0.5f64).exp() + 0.1)).abs() < 1e-12, "{q}");
        let b = Rater { panel: Panel::B, bias: 0.3, noise: 0.0 };
        assert_eq!(opinion(&cfg, &view, &b), Some(5.0));
        assert!((opinion(&cfg, &flip, &b).unwrap() - (1.0 + 4.0 * 0.4875 + 0.3)).abs() < 1e-12);
    }

    #[test]
    fn crashes_are_zero_stars_whatever_the_noise() {
        let cfg = RewardConfig::default();
        let mut frames = vec![frame(20.0, 0.01, 0.0); 30];
        frames[29].collision = true;
        let view = StepView { frames: &frames, count: 2, switch_180: false };
        for normal in [-5.0, 0.0, 5.0] {
            assert_eq!(stars(&cfg, &view, &Rater { panel: Panel::A, bias: 2.0, noise: 1.0 }, normal), 0);
        }
    }

    #[test]
    fn bias_and_noise_shift_the_rating() {
        let cfg = RewardConfig::default();
        let frames = vec![frame(20.0, 0.01, 0.0); 10];
        let view = StepView { frames: &frames, count: 1, switch_180: false }; // opinion 4.4
        assert_eq!(stars(&cfg, &view, &Rater { panel: Panel::A, bias: 0.4, noise: 0.0 }, 0.0), 5);
        assert_eq!(stars(&cfg, &view, &Rater { panel: Panel::A, bias: 0.0, noise: 0.5 }, -2.0), 3);
        assert_eq!(stars(&cfg, &view, &Rater { panel: Panel::A, bias: 0.0, noise: 0.5 }, 10.0), 5);
    }
}
