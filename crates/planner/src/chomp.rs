//! CHOMP (Ratliff et al. 2009) for the camera, after Bonatti et al. 2018/2019 and `SPEC.md`
//! "Planner": waypoints every `dt` over the horizon, optimised by covariant gradient descent
//! on J = J_smooth + λ_obs·J_obs + λ_occ·J_occ + λ_shot·J_shot.
//!
//! - J_smooth = ½Σ (w_vel/dt)‖ξ_k − ξ_{k−1}‖² + ½Σ (w_acc/dt³)‖ξ_{k+1} − 2ξ_k + ξ_{k−1}‖²:
//!   velocity and acceleration integrals by finite differences, including the drone's current
//!   position and velocity as fixed boundary values (ξ_0 = p, ξ_{−1} = p − v·dt). Its Hessian
//!   is the constant pentadiagonal A = KᵀK.
//! - J_shot = ½Σ‖ξ_k − s_k‖²: the ideal shot positions for the forecast actor.
//! - J_obs = Σ_k c(d)·‖ξ̇‖dt, evaluated at `obs_substeps` points of each segment so a thin wall
//!   cannot hide between two waypoints; d is the clearance of the drone's body: the distance
//!   to the nearest obstacle, the ground or the map edge, minus the body radius.
//! - J_occ = Σ_k [∫₀¹ c(d(p(τ)))‖dp/dτ‖dτ]·‖ξ̇‖dt along the line of sight from ξ_k to the
//!   forecast actor's centre, stopping `actor_gap_m` short of the actor; d is the distance to
//!   obstacles only (the ground the actor stands on does not occlude).
//! - c is CHOMP's cost with clearance ε: 0 beyond ε, (d−ε)²/(2ε) inside, −d + ε/2 in collision.
//!
//! The speed ‖ξ̇‖ weighting the two integrals is floored at `min_speed` (so a hovering drone
//! still feels an obstacle). Every gradient here is the exact gradient of the discretised J,
//! which the tests check against finite differences.
//!
//! Each iteration takes ξ ← ξ − (1/η)·M⁻¹∇J with M = A + λ_shot·I, factored once per
//! configuration (banded Cholesky), shortened where needed so that no waypoint moves more
//! than a trust radius and J decreases (Armijo backtracking): the obstacle costs are steep
//! enough that a full step can diverge. A rejected trial's step is shortened to the minimum
//! of the parabola through J, its slope and the trial's J (safeguarded to 10–50 % of the
//! trial's step), not merely halved, so most iterations need one trial fewer. Plans
//! warm-start from the previous plan shifted in time, stop at an iteration cap or when the
//! largest waypoint update is below a threshold, are kept inside the map, and are finally
//! re-timed along their geometric path within a fraction of the drone's speed and
//! acceleration limits (`retime`), so what the controller receives is flyable with
//! authority to spare (the re-timing and the map bounds are in `limits`, shared with the
//! simulator's safety layer). With `braking_clearance` (off by
//! default), each segment also pays the obstacle cost at its stopping point, its braking
//! distance ahead. The distance field is read with its measured error against the exact
//! geometry subtracted.

use std::cell::RefCell;
use std::sync::Arc;

use cinedrone_world::distance::DF_OVERSTATEMENT;
use cinedrone_world::{DVec3, FieldError, Range};
use serde::{Deserialize, Serialize};

use crate::banded::{BandedCholesky, BandedSpd};
use crate::limits::{plan_bounds, within_limits};
use crate::{Plan, PlanRequest, Planner, Scene};

/// CHOMP weights and limits (the `[planner.chomp]` table). Valid ranges: weights (λ, w, η)
/// in [0, 1e6] (λ_shot, w_acc, η > 0), lengths and speeds in [0, 100] m or m/s (ε, steps and
/// tolerances > 0), counts as `validate` says.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChompConfig {
    /// Weight of the shot term λ_shot (default 1.0).
    pub lambda_shot: f64,
    /// Weight of the obstacle term λ_obs (default 100.0).
    pub lambda_obs: f64,
    /// Weight of the occlusion term λ_occ (default 10.0).
    pub lambda_occ: f64,
    /// Velocity weight of the smoothness term, in s (default 0.05).
    pub w_vel: f64,
    /// Acceleration weight of the smoothness term, in s³ (default 1.0).
    pub w_acc: f64,
    /// Obstacle clearance ε of the drone's body in m (default 1.5).
    pub epsilon_obs_m: f64,
    /// Line-of-sight clearance ε in m (default 1.0).
    pub epsilon_occ_m: f64,
    /// Step size divisor η of the covariant update (default 1.0).
    pub eta: f64,
    /// Trust region: the most any waypoint moves in one iteration, in m (default 2.0).
    pub max_step_m: f64,
    /// Iteration cap per plan (default 15).
    pub max_iterations: u32,
    /// Stop when no waypoint moves more than this in an iteration, in m (default 0.02).
    pub tolerance_m: f64,
    /// How the line search shortens a rejected trial's step (default `quadratic`):
    /// `quadratic` to the minimum of the parabola through J, its slope along the step and
    /// the trial's J, kept within 10–50 % of the rejected step; `halve` by half, the rule
    /// of the records before 2026-12-25 (more trials a plan, for the same or a higher J).
    pub backtrack: Backtrack,
    /// Points per segment at which the obstacle cost is evaluated (default 2).
    pub obs_substeps: u32,
    /// Samples along each line of sight (default 6).
    pub occ_samples: u32,
    /// The line of sight stops this far short of the actor's centre, in m (default 0.5).
    pub actor_gap_m: f64,
    /// Floor of the speed weighting the obstacle and occlusion integrals, in m/s (default 2.0):
    /// without it a slow drone would barely feel an obstacle or an occluder.
    pub min_speed: f64,
    /// Speed-dependent clearance (default false): every segment flown at speed v also pays
    /// the obstacle cost at its stopping point, its braking distance v²/2a ahead (a the
    /// drone's max acceleration), so there is at least radius + v²/2a + ε_obs of room along
    /// the direction of travel, and a fast segment keeps its distance from what is ahead of
    /// it but not from walls beside it. False: the obstacle cost of the papers alone, which
    /// is the default because the hard safety layer keeps every route collision-free without
    /// it and the term costs shot quality (docs/results.md, "Safety").
    pub braking_clearance: bool,
    /// Fraction of the drone's max speed and acceleration that plans are re-timed within,
    /// in (0, 1] (default 0.8): the rest is the tracker's authority to correct errors.
    pub limit_fraction: f64,
    /// Re-time the optimised path within the limits (default true): the plan stays on
    /// CHOMP's geometric path and keeps its schedule as closely as a speed profile within
    /// the limits allows (see `retime`). False: the older greedy pursuit of the waypoints,
    /// which cuts inside corners and overshoots outside them (for ablations).
    pub retime: bool,
}

impl Default for ChompConfig {
    fn default() -> Self {
        ChompConfig {
            lambda_shot: 1.0,
            lambda_obs: 100.0,
            lambda_occ: 10.0,
            w_vel: 0.05,
            w_acc: 1.0,
            epsilon_obs_m: 1.5,
            epsilon_occ_m: 1.0,
            eta: 1.0,
            max_step_m: 2.0,
            max_iterations: 15,
            tolerance_m: 0.02,
            backtrack: Backtrack::Quadratic,
            obs_substeps: 2,
            occ_samples: 6,
            actor_gap_m: 0.5,
            min_speed: 2.0,
            braking_clearance: false,
            limit_fraction: 0.8,
            retime: true,
        }
    }
}

impl ChompConfig {
    /// Checks every value; errors name the field as `planner.chomp.FIELD`.
    pub fn validate(&self) -> Result<(), FieldError> {
        let err = |f: &str, why: String| FieldError::new("planner", format!("chomp.{f}"), why);
        // Weights are valid up to 1e6 and lengths and speeds up to 100 (m, m/s): beyond that
        // the cost overflows or the plan is meaningless.
        let nonneg = [("lambda_obs", self.lambda_obs, 1e6), ("lambda_occ", self.lambda_occ, 1e6), ("w_vel", self.w_vel, 1e6), ("actor_gap_m", self.actor_gap_m, 100.0), ("min_speed", self.min_speed, 100.0)];
        for (f, v, max) in nonneg {
            Range::closed(0.0, max).check(v).map_err(|why| err(f, why))?;
        }
        let pos = [
            ("lambda_shot", self.lambda_shot, 1e6),
            ("w_acc", self.w_acc, 1e6),
            ("epsilon_obs_m", self.epsilon_obs_m, 100.0),
            ("epsilon_occ_m", self.epsilon_occ_m, 100.0),
            ("eta", self.eta, 1e6),
            ("max_step_m", self.max_step_m, 100.0),
            ("tolerance_m", self.tolerance_m, 100.0),
        ];
        for (f, v, max) in pos {
            Range::above(0.0, max).check(v).map_err(|why| err(f, why))?;
        }
        Range::above(0.0, 1.0).check(self.limit_fraction).map_err(|why| err("limit_fraction", why))?;
        if self.max_iterations == 0 || self.max_iterations > 10_000 {
            return Err(err("max_iterations", format!("must be 1-10000, got {}", self.max_iterations)));
        }
        if !(1..=64).contains(&self.obs_substeps) {
            return Err(err("obs_substeps", format!("must be 1-64, got {}", self.obs_substeps)));
        }
        if !(1..=256).contains(&self.occ_samples) {
            return Err(err("occ_samples", format!("must be 1-256, got {}", self.occ_samples)));
        }
        Ok(())
    }
}

/// How CHOMP's line search shortens a rejected step (`[planner.chomp] backtrack`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backtrack {
    /// The minimum of the quadratic model through J(0), J'(0) and the trial's J, within
    /// 10–50 % of the rejected step (Nocedal & Wright's safeguarded interpolation).
    #[default]
    Quadratic,
    /// Half the rejected step.
    Halve,
}

impl Backtrack {
    /// The next trial's step after a rejected trial at step `t`: `cost` is J at the current
    /// point, `slope` the decrease of J per unit step there (∇J·d > 0), and `seen` J at the
    /// trial or a lower bound of it above the acceptance threshold (what an evaluation that
    /// stopped early returns). A lower bound only makes the step longer than the model's
    /// minimum, never shorter.
    pub fn shorten(self, t: f64, cost: f64, slope: f64, seen: f64) -> f64 {
        match self {
            Backtrack::Halve => 0.5 * t,
            Backtrack::Quadratic => {
                // J(τ) ≈ cost − slope·τ + a·τ², through J(t) = seen; its minimum is at
                // slope / 2a. A rejected trial has seen > cost − 10⁻⁴·slope·t, so a > 0
                // whenever the step descends; anything else (NaN, no descent) halves.
                let a = (seen - cost + slope * t) / (t * t);
                let next = slope / (2.0 * a);
                if a > 0.0 && slope > 0.0 && next.is_finite() { next.clamp(0.1 * t, 0.5 * t) } else { 0.5 * t }
            }
        }
    }
}

/// Bound on how fast the interpolated distance field changes per metre, √3. The voxel
/// samples are distances, so two neighbours differ by at most the voxel size; each partial
/// derivative of the trilinear interpolant is a weighted mean of such differences over the
/// voxel size, so at most 1 in size, and the gradient, three of them, at most √3 in length.
/// The early exits below skip a sample only where this bound proves it clear of ε.
const LIPSCHITZ: f64 = 1.7320508075688772;

/// Slack (m) added to the distance in the early-exit bounds, for the rounding of a sample's
/// position (p0 + Δ·1 need not be p1 to the last bit).
const BOUND_SLACK_M: f64 = 1e-9;

/// CHOMP's cost of a clearance `d` with threshold `eps`, and its derivative.
#[inline]
pub fn clearance_cost(d: f64, eps: f64) -> (f64, f64) {
    if d >= eps {
        (0.0, 0.0)
    } else if d > 0.0 {
        ((d - eps) * (d - eps) / (2.0 * eps), (d - eps) / eps)
    } else {
        (-d + eps / 2.0, -1.0)
    }
}

/// The parts of J for one trajectory.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Costs {
    /// J_smooth.
    pub smooth: f64,
    /// J_shot (unweighted).
    pub shot: f64,
    /// J_obs (unweighted).
    pub obs: f64,
    /// J_occ (unweighted).
    pub occ: f64,
    /// J, weighted sum.
    pub total: f64,
}

/// The metric M = A + λ_shot·I for one horizon and waypoint spacing, factored.
#[derive(Debug)]
struct Metric {
    n: usize,
    dt: f64,
    a: BandedSpd,
    chol: BandedCholesky,
}

/// What the last plan took.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlanStats {
    /// Iterations run.
    pub iterations: u32,
    /// Evaluations of J that read the field (the initial one included): line-search trials
    /// that [`Problem::field_free_cost`] rejects are not counted.
    pub evaluations: u32,
    /// J of the initial (warm-start) trajectory.
    pub initial_cost: f64,
    /// J of the optimised trajectory (before the dynamic limits pass).
    pub final_cost: f64,
}

/// The CHOMP planner. Clones share the factored metric.
#[derive(Clone, Debug)]
pub struct ChompPlanner {
    cfg: ChompConfig,
    metric: Option<Arc<Metric>>,
    last: Option<Plan>,
    stats: PlanStats,
}

/// The problem of one plan: everything the cost needs.
pub struct Problem<'a> {
    scene: &'a Scene<'a>,
    req: &'a PlanRequest<'a>,
    cfg: &'a ChompConfig,
    /// ξ_{−1} and ξ_0: the fixed boundary.
    before: DVec3,
    start: DVec3,
    /// Body clearance at `start` (the value of [`Problem::body_clearance`]): the first
    /// segment's lower end in every evaluation's exact early-exit bounds.
    start_clearance: f64,
    /// The field readings of the last evaluation (buffers kept between evaluations).
    lookups: RefCell<Lookups>,
}

/// A line of sight from a waypoint to the forecast actor (see [`Problem::sight_line`]).
#[derive(Clone, Copy, Debug)]
struct Sight {
    /// Actor centre minus waypoint, its length and direction.
    dvec: DVec3,
    len: f64,
    e: DVec3,
    /// The sampled fraction of `dvec`, 1 − gap/len, and its length, len − gap.
    shrink: f64,
    seg: f64,
    /// The sampled part's midpoint.
    mid: DVec3,
}

/// One evaluation's field readings, in the order [`Problem::evaluate`] takes them.
#[derive(Default)]
struct Lookups {
    /// The field's distance at each free waypoint.
    df_at: Vec<f64>,
    /// Each waypoint's line of sight and the index of its midpoint in `mids`, if it has one.
    lines: Vec<Option<(Sight, usize)>>,
    mids: Vec<DVec3>,
    df_mid: Vec<f64>,
    /// Body clearance at each waypoint (from `df_at`), the early exits' upper ends, and the
    /// length of the segment that ends there.
    ends: Vec<(f64, f64)>,
    /// The speed weight of each segment and its derivative ([`Problem::speed_weight`]).
    speeds: Vec<(f64, DVec3)>,
    /// The obstacle term's sub-steps, then the line-of-sight samples, that need the field
    /// (one batch each), and its distance and gradient there.
    points: Vec<DVec3>,
    d: Vec<f64>,
    g: Vec<DVec3>,
}

impl<'a> Problem<'a> {
    /// The problem of planning `req` in `scene` with `cfg`.
    pub fn new(scene: &'a Scene<'a>, req: &'a PlanRequest<'a>, cfg: &'a ChompConfig) -> Self {
        let mut problem = Problem { scene, req, cfg, before: req.pos - req.vel * req.dt, start: req.pos, start_clearance: 0.0, lookups: RefCell::default() };
        problem.start_clearance = problem.body_clearance_from(scene.df.distance(req.pos), req.pos);
        problem
    }

    /// Number of free waypoints.
    pub fn n(&self) -> usize {
        self.req.shot.len() - 1
    }

    /// Waypoint k of the full sequence (−1, 0 fixed; 1..=n free, from `x[k − 1]`).
    #[inline]
    fn at(&self, x: &[DVec3], k: isize) -> DVec3 {
        match k {
            -1 => self.before,
            0 => self.start,
            _ => x[k as usize - 1],
        }
    }

    /// Clearance of the drone's body at `p` and its gradient, from the field's distance and
    /// gradient there (`df`): distance to obstacles, the ground or the map edge, whichever is
    /// nearest, minus the body radius.
    fn body_clearance(&self, p: DVec3, df: (f64, DVec3)) -> (f64, DVec3) {
        let (mut d, mut g) = df;
        // The field may overstate the exact clearance by up to DF_OVERSTATEMENT cells
        // (tested on every built-in world): plan against the worst case.
        d -= DF_OVERSTATEMENT * self.scene.map.cell();
        if p.z < d {
            d = p.z;
            g = DVec3::Z;
        }
        let map = self.scene.map;
        for (dist, grad) in [(p.x, DVec3::X), (map.width_m() - p.x, -DVec3::X), (p.y, DVec3::Y), (map.depth_m() - p.y, -DVec3::Y)] {
            if dist < d {
                d = dist;
                g = grad;
            }
        }
        (d - self.req.limits.radius, g)
    }

    /// The value of [`Problem::body_clearance`] at `p` from the field's distance `df` there
    /// (the same bits, from a value-only lookup), for the early-exit bounds.
    fn body_clearance_from(&self, df: f64, p: DVec3) -> f64 {
        let mut d = df - DF_OVERSTATEMENT * self.scene.map.cell();
        if p.z < d {
            d = p.z;
        }
        let map = self.scene.map;
        for dist in [p.x, map.width_m() - p.x, p.y, map.depth_m() - p.y] {
            if dist < d {
                d = dist;
            }
        }
        d - self.req.limits.radius
    }

    /// The floored speed weight S_k = sqrt(‖Δ‖² + (v_min·dt)²) of segment k and ∂S/∂Δ.
    #[inline]
    fn speed_weight(&self, delta: DVec3) -> (f64, DVec3) {
        let floor = self.cfg.min_speed * self.req.dt;
        let s = (delta.length_squared() + floor * floor).sqrt();
        if s > 0.0 { (s, delta / s) } else { (0.0, DVec3::ZERO) }
    }

    /// The line of sight from `p` to the actor centre `a`: `None` when it is shorter than the
    /// gap (no integral), else its direction, length and the midpoint of its sampled part.
    fn sight_line(&self, p: DVec3, a: DVec3) -> Option<Sight> {
        let gap = self.cfg.actor_gap_m;
        let dvec = a - p;
        let len = dvec.length();
        if len <= gap + 1e-9 {
            return None;
        }
        let shrink = 1.0 - gap / len;
        Some(Sight { dvec, len, e: dvec / len, shrink, seg: len - gap, mid: p + dvec * (0.5 * shrink) })
    }

    /// The parameters τ of the samples of a line of sight that need the field, from the
    /// distances at its start (`df_p`) and midpoint (`df_mid`). Early exits, exact: the
    /// interpolated field changes by at most √3 per metre (each voxel difference is at most
    /// one cell), so a sample that far clear of ε from a point whose distance is known costs
    /// nothing and has no gradient, and skipping it gives the same bits. `None` when no
    /// sample does: the samples lie at most (1 − 1/m)/2 of the segment from its midpoint, so
    /// if the midpoint is clear by that much, so is every sample.
    #[inline]
    fn sight_samples(&self, line: &Sight, df_p: f64, df_mid: f64) -> Option<impl Iterator<Item = f64> + use<>> {
        let m = self.cfg.occ_samples as usize;
        let eps = self.cfg.epsilon_occ_m;
        let seg = line.seg;
        if df_mid >= eps + LIPSCHITZ * (0.5 * (1.0 - 1.0 / m as f64) * seg + BOUND_SLACK_M) {
            return None;
        }
        Some((0..m).filter_map(move |j| {
            let tau = (j as f64 + 0.5) / m as f64;
            let clear = df_p >= eps + LIPSCHITZ * (tau * seg + BOUND_SLACK_M) || df_mid >= eps + LIPSCHITZ * ((tau - 0.5).abs() * seg + BOUND_SLACK_M);
            (!clear).then_some(tau)
        }))
    }

    /// Line-of-sight integral I along `line` and its gradient wrt its start, with the
    /// field's distance and gradient at each sample [`Problem::sight_samples`] lists taken in
    /// order from `looked`.
    fn sight(&self, line: &Sight, df_p: f64, df_mid: f64, looked: &mut impl Iterator<Item = (f64, DVec3)>) -> (f64, DVec3) {
        let Some(samples) = self.sight_samples(line, df_p, df_mid) else { return (0.0, DVec3::ZERO) };
        let gap = self.cfg.actor_gap_m;
        let m = self.cfg.occ_samples as usize;
        let eps = self.cfg.epsilon_occ_m;
        let Sight { len, e, seg, .. } = *line;
        let (mut csum, mut gsum) = (0.0, DVec3::ZERO);
        for tau in samples {
            let (d, gd) = looked.next().expect("a lookup for every listed sample");
            let (c, dc) = clearance_cost(d, eps);
            csum += c;
            if dc != 0.0 {
                // Jᵀ·v with J = (1 − τ·shrink)·I − τ·(gap/len)·e·eᵀ, the Jacobian of q wrt p.
                let v = gd * dc;
                gsum += v * (1.0 - tau * line.shrink) - e * (tau * gap / len * e.dot(v));
            }
        }
        let cmean = csum / m as f64;
        (seg * cmean, -e * cmean + gsum * (seg / m as f64))
    }

    /// Whether sub-step `f` of a segment of length `len` needs the field, from the body
    /// clearances at its ends: early exits as in [`Problem::sight_samples`] (body clearance is
    /// as Lipschitz as the field), a sub-step clear of ε by the bound from either end costs
    /// nothing and is skipped, with the same bits.
    #[inline]
    fn obs_needed(&self, d0: f64, d1: f64, f: f64, len: f64) -> bool {
        let eps = self.cfg.epsilon_obs_m;
        !(d0 >= eps + LIPSCHITZ * (f * len + BOUND_SLACK_M) || d1 >= eps + LIPSCHITZ * ((1.0 - f) * len + BOUND_SLACK_M))
    }

    /// J_smooth and J_shot (unweighted) at `x`, adding their gradients to `grad` if given:
    /// the terms that read no field.
    fn quadratic(&self, x: &[DVec3], grad: &mut Option<&mut [DVec3]>) -> (f64, f64) {
        let n = self.n();
        let cfg = self.cfg;
        let dt = self.req.dt;
        let add = |grad: &mut Option<&mut [DVec3]>, k: isize, v: DVec3| {
            if k >= 1
                && let Some(g) = grad.as_deref_mut()
            {
                g[k as usize - 1] += v;
            }
        };
        let (mut smooth, mut shot) = (0.0, 0.0);
        // Smoothness.
        let wv = cfg.w_vel / dt;
        let wa = cfg.w_acc / (dt * dt * dt);
        for k in 1..=n as isize {
            let d = self.at(x, k) - self.at(x, k - 1);
            smooth += 0.5 * wv * d.length_squared();
            add(grad, k, d * wv);
            add(grad, k - 1, -d * wv);
        }
        for k in 0..n as isize {
            let d = self.at(x, k + 1) - self.at(x, k) * 2.0 + self.at(x, k - 1);
            smooth += 0.5 * wa * d.length_squared();
            add(grad, k + 1, d * wa);
            add(grad, k, -d * (2.0 * wa));
            add(grad, k - 1, d * wa);
        }
        // Shot.
        for k in 1..=n {
            let e = x[k - 1] - self.req.shot[k];
            shot += 0.5 * e.length_squared();
            add(grad, k as isize, e * cfg.lambda_shot);
        }
        (smooth, shot)
    }

    /// J_smooth + λ_shot·J_shot at `x`, a lower bound of J there with the bits of J's first
    /// two terms: every term of J is non-negative and J sums them in this order, and adding
    /// a non-negative number never makes a rounded sum smaller.
    pub fn field_free_cost(&self, x: &[DVec3]) -> f64 {
        let (smooth, shot) = self.quadratic(x, &mut None);
        smooth + self.cfg.lambda_shot * shot
    }

    /// J and, if `grad` is given, ∇J (one entry per free waypoint).
    pub fn evaluate(&self, x: &[DVec3], grad: Option<&mut [DVec3]>) -> Costs {
        self.evaluate_below(x, grad, f64::INFINITY)
    }

    /// [`Problem::evaluate`] for a line-search trial that is only wanted if J ≤ `threshold`:
    /// where the terms summed so far already exceed it, the evaluation stops and `total` is
    /// that partial sum, a lower bound of J above the threshold (the costs and gradient
    /// are then incomplete). Otherwise the same bits as `evaluate`.
    fn evaluate_below(&self, x: &[DVec3], mut grad: Option<&mut [DVec3]>, threshold: f64) -> Costs {
        let n = self.n();
        let cfg = self.cfg;
        let dt = self.req.dt;
        if let Some(g) = grad.as_deref_mut() {
            g.iter_mut().for_each(|v| *v = DVec3::ZERO);
        }
        let add = |grad: &mut Option<&mut [DVec3]>, k: isize, v: DVec3| {
            if k >= 1
                && let Some(g) = grad.as_deref_mut()
            {
                g[k as usize - 1] += v;
            }
        };
        let mut costs = Costs::default();
        (costs.smooth, costs.shot) = self.quadratic(x, &mut grad);
        // Obstacles, arc-length weighted, at sub-steps of every segment.
        let m = cfg.obs_substeps as usize;
        // The braking term: a segment flown at speed v = ‖Δ‖/dt must leave room to stop
        // ahead of it, so its stopping point q = p1 + (v²/2a)·Δ/‖Δ‖ = p1 + β‖Δ‖Δ (a the
        // drone's max acceleration) pays the same clearance cost as the path. The room is
        // needed along the direction of travel only: a wall beside a fast segment costs no
        // more than beside a slow one, so the drone still flies down narrow streets.
        let beta = if cfg.braking_clearance { 1.0 / (2.0 * self.req.limits.max_accel * dt * dt) } else { 0.0 };
        let eps = cfg.epsilon_obs_m;
        // The field is read in batches (four points at a time, with the scalar lookup's
        // bits): the distance at every free waypoint, which the obstacle term's bounds and
        // the line of sight from the same waypoint both use; then every sub-step the early
        // exits do not skip. The costs are then summed in the order of the terms.
        let mut look = self.lookups.borrow_mut();
        let look = &mut *look;
        let df = self.scene.df;
        look.df_at.resize(n, 0.0);
        df.distances(x, &mut look.df_at);
        look.points.clear();
        look.ends.clear();
        look.speeds.clear();
        let mut d0 = self.start_clearance;
        for k in 1..=n as isize {
            let (p0, p1) = (self.at(x, k - 1), self.at(x, k));
            let delta = p1 - p0;
            let d1 = self.body_clearance_from(look.df_at[k as usize - 1], p1);
            let len = delta.length();
            for j in 1..=m {
                let f = j as f64 / m as f64;
                if self.obs_needed(d0, d1, f, len) {
                    look.points.push(p0 + delta * f);
                }
            }
            look.ends.push((d1, len));
            d0 = d1;
        }
        look.d.resize(look.points.len(), 0.0);
        look.g.resize(look.points.len(), DVec3::ZERO);
        df.distances_and_gradients(&look.points, &mut look.d, &mut look.g);
        // Obstacles.
        let mut next = 0;
        let mut d0 = self.start_clearance;
        for k in 1..=n as isize {
            let (p0, p1) = (self.at(x, k - 1), self.at(x, k));
            let delta = p1 - p0;
            let (s, ds) = self.speed_weight(delta);
            // The occlusion term weights its segment by the same speed.
            look.speeds.push((s, ds));
            let (mut cmean, mut g0, mut g1) = (0.0, DVec3::ZERO, DVec3::ZERO);
            let (d1, len) = look.ends[k as usize - 1];
            for j in 1..=m {
                let f = j as f64 / m as f64;
                if !self.obs_needed(d0, d1, f, len) {
                    continue;
                }
                let (d, gd) = self.body_clearance(look.points[next], (look.d[next], look.g[next]));
                next += 1;
                let (c, dc) = clearance_cost(d, eps);
                cmean += c / m as f64;
                if dc != 0.0 {
                    g1 += gd * (dc * f / m as f64);
                    g0 += gd * (dc * (1.0 - f) / m as f64);
                }
            }
            d0 = d1;
            costs.obs += s * cmean;
            add(&mut grad, k, (g1 * s + ds * cmean) * cfg.lambda_obs);
            add(&mut grad, k - 1, (g0 * s - ds * cmean) * cfg.lambda_obs);
            // The stopping point, β‖Δ‖² ahead of p1: skipped, exactly, when p1 is clear of ε
            // by that distance.
            let ahead = beta * len * len;
            if beta > 0.0 && len > 0.0 && d1 < eps + LIPSCHITZ * (ahead + BOUND_SLACK_M) {
                let q = p1 + delta * (beta * len);
                let (d, gd) = self.body_clearance(q, df.distance_and_gradient(q));
                let (c, dc) = clearance_cost(d, eps);
                if c != 0.0 || dc != 0.0 {
                    // ∂q/∂p1 = I + J and ∂q/∂p0 = −J, J = β(‖Δ‖·I + ΔΔᵀ/‖Δ‖) (symmetric).
                    let v = gd * dc;
                    let jv = (v * len + delta * (delta.dot(v) / len)) * beta;
                    costs.obs += s * c;
                    add(&mut grad, k, ((v + jv) * s + ds * c) * cfg.lambda_obs);
                    add(&mut grad, k - 1, (-jv * s - ds * c) * cfg.lambda_obs);
                }
            }
        }
        debug_assert_eq!(next, look.points.len());
        // A trial that already fails the caller's test stops here: the occlusion term is
        // non-negative and summed last, so it cannot bring J back below the threshold.
        let partial = costs.smooth + cfg.lambda_shot * costs.shot + cfg.lambda_obs * costs.obs;
        if partial > threshold {
            costs.total = partial;
            return costs;
        }
        // Occlusion: line of sight from every waypoint to the forecast actor, with the field
        // at the midpoint of every line, then at every sample the early exits do not skip.
        if cfg.lambda_occ > 0.0 {
            look.lines.clear();
            look.mids.clear();
            for k in 1..=n {
                let line = self.sight_line(x[k - 1], self.req.actor[k]);
                if let Some(l) = &line {
                    look.mids.push(l.mid);
                }
                look.lines.push(line.map(|l| (l, look.mids.len() - 1)));
            }
            look.df_mid.resize(look.mids.len(), 0.0);
            df.distances(&look.mids, &mut look.df_mid);
            look.points.clear();
            for (k, line) in look.lines.iter().enumerate() {
                if let Some((line, mid)) = line
                    && let Some(samples) = self.sight_samples(line, look.df_at[k], look.df_mid[*mid])
                {
                    let p = x[k];
                    look.points.extend(samples.map(|tau| p + line.dvec * (tau * line.shrink)));
                }
            }
            look.d.resize(look.points.len(), 0.0);
            look.g.resize(look.points.len(), DVec3::ZERO);
            df.distances_and_gradients(&look.points, &mut look.d, &mut look.g);
            let mut looked = look.d.iter().zip(&look.g).map(|(d, g)| (*d, *g));
            for k in 1..=n as isize {
                let (s, ds) = look.speeds[k as usize - 1];
                // A line shorter than the gap has no integral, and adds its zeros as before.
                let (i, gi) = match &look.lines[k as usize - 1] {
                    Some((line, mid)) => self.sight(line, look.df_at[k as usize - 1], look.df_mid[*mid], &mut looked),
                    None => (0.0, DVec3::ZERO),
                };
                costs.occ += i * s;
                add(&mut grad, k, (gi * s + ds * i) * cfg.lambda_occ);
                add(&mut grad, k - 1, (-ds * i) * cfg.lambda_occ);
            }
        }
        costs.total = costs.smooth + cfg.lambda_shot * costs.shot + cfg.lambda_obs * costs.obs + cfg.lambda_occ * costs.occ;
        costs
    }
}

impl ChompPlanner {
    /// A CHOMP planner with these settings.
    pub fn new(cfg: ChompConfig) -> Self {
        ChompPlanner { cfg, metric: None, last: None, stats: PlanStats::default() }
    }

    /// Statistics of the last plan.
    pub fn stats(&self) -> PlanStats {
        self.stats
    }

    /// The Hessian A of J_smooth over n free waypoints spaced dt, and M = A + λ_shot·I factored.
    fn metric(&mut self, n: usize, dt: f64) -> Arc<Metric> {
        if let Some(m) = &self.metric
            && m.n == n
            && m.dt == dt
        {
            return m.clone();
        }
        let wv = self.cfg.w_vel / dt;
        let wa = self.cfg.w_acc / (dt * dt * dt);
        let mut a = BandedSpd::zeros(n, 2);
        // Each finite-difference row r contributes w·r·rᵀ over the free waypoints it touches
        // (indices ≥ 1 of the full sequence map to 0-based i = k − 1).
        let mut add_row = |coef: &[(isize, f64)], w: f64| {
            for &(ki, ci) in coef {
                for &(kj, cj) in coef {
                    // `add` fills both (i, j) and (j, i), so visit each unordered pair once.
                    if ki >= 1 && kj >= 1 && ki >= kj {
                        a.add(ki as usize - 1, kj as usize - 1, w * ci * cj);
                    }
                }
            }
        };
        for k in 1..=n as isize {
            add_row(&[(k, 1.0), (k - 1, -1.0)], wv);
        }
        for k in 0..n as isize {
            add_row(&[(k + 1, 1.0), (k, -2.0), (k - 1, 1.0)], wa);
        }
        let mut m = a.clone();
        for i in 0..n {
            m.add(i, i, self.cfg.lambda_shot);
        }
        let chol = m.cholesky().expect("A + λ_shot·I is positive definite for λ_shot > 0");
        let metric = Arc::new(Metric { n, dt, a, chol });
        self.metric = Some(metric.clone());
        metric
    }

    /// The optimised free waypoints (before the dynamic limits pass) for `req`.
    pub fn optimize(&mut self, scene: &Scene, req: &PlanRequest) -> Vec<DVec3> {
        let n = req.shot.len() - 1;
        let metric = self.metric(n, req.dt);
        debug_assert_eq!(metric.a.n(), n);
        let cfg = self.cfg.clone();
        let problem = Problem::new(scene, req, &cfg);
        // Warm start: the last plan shifted to the new start time, else a straight blend from
        // the drone to the ideal shots.
        let mut x: Vec<DVec3> = match &self.last {
            Some(last) => (1..=n).map(|k| last.sample(req.t0 + k as f64 * req.dt).0).collect(),
            None => (1..=n).map(|k| req.pos.lerp(req.shot[k], k as f64 / n as f64)).collect(),
        };
        self.bound(scene, req, &mut x);
        let mut grad = vec![DVec3::ZERO; n];
        let mut cost = problem.evaluate(&x, Some(&mut grad)).total;
        let initial = cost;
        let mut iterations = 0;
        let mut evaluations = 1;
        let mut step = vec![DVec3::ZERO; n];
        let mut trial = vec![DVec3::ZERO; n];
        let mut trial_grad = vec![DVec3::ZERO; n];
        for _ in 0..cfg.max_iterations {
            iterations += 1;
            // The covariant direction M⁻¹∇J (M is the same for x, y and z, solved together).
            step.copy_from_slice(&grad);
            metric.chol.solve3(&mut step);
            for v in step.iter_mut() {
                *v /= cfg.eta;
            }
            // Trust region: the obstacle terms are not quadratic, and a full step into a
            // steep one can throw waypoints far away, so no waypoint moves more than
            // max_step_m in one iteration...
            let largest = step.iter().map(|v| v.length()).fold(0.0f64, f64::max);
            let mut scale = if largest > cfg.max_step_m { cfg.max_step_m / largest } else { 1.0 };
            // ...and the step is shortened until J decreases enough (Armijo), which makes
            // every iteration a descent step.
            let slope: f64 = grad.iter().zip(&step).map(|(g, d)| g.dot(*d)).sum();
            let mut accepted = false;
            for _ in 0..10 {
                for i in 0..n {
                    trial[i] = x[i] - step[i] * scale;
                }
                self.bound(scene, req, &mut trial);
                let threshold = cost - 1e-4 * scale * slope;
                // A trial whose smoothness and shot terms alone exceed the threshold fails
                // whatever its obstacle and occlusion terms (they are non-negative): it is
                // rejected without reading the field, with the decision the full cost makes.
                let mut seen = problem.field_free_cost(&trial);
                if seen <= threshold {
                    // The trial's gradient comes with its cost: most trials that get this far
                    // are accepted.
                    seen = problem.evaluate_below(&trial, Some(&mut trial_grad), threshold).total;
                    evaluations += 1;
                    if seen <= threshold {
                        accepted = true;
                        cost = seen;
                        break;
                    }
                }
                scale = cfg.backtrack.shorten(scale, cost, slope, seen);
            }
            if !accepted {
                break;
            }
            std::mem::swap(&mut x, &mut trial);
            std::mem::swap(&mut grad, &mut trial_grad);
            if largest * scale < cfg.tolerance_m {
                break;
            }
        }
        self.stats = PlanStats { iterations, evaluations, initial_cost: initial, final_cost: cost };
        x
    }

    /// Keeps waypoints inside [`plan_bounds`].
    fn bound(&self, scene: &Scene, req: &PlanRequest, x: &mut [DVec3]) {
        let b = plan_bounds(scene, req);
        for p in x.iter_mut() {
            if !p.is_finite() {
                *p = req.pos;
            }
            *p = p.clamp(b.lo, b.hi);
        }
    }
}

impl Planner for ChompPlanner {
    fn name(&self) -> &'static str {
        "chomp"
    }

    fn plan(&mut self, scene: &Scene, req: &PlanRequest) -> Plan {
        let x = self.optimize(scene, req);
        let bounds = plan_bounds(scene, req);
        let feasible = if self.cfg.retime {
            let f = self.cfg.limit_fraction;
            // The path re-timed within the reduced limits, then passed through the full
            // limits from the drone's actual state: on the path the second pass changes
            // nothing, and it absorbs a start velocity the path's tangent does not match.
            let reference = crate::retime::retime(req.pos, req.vel, &x, req.dt, req.limits.max_speed * f, req.limits.max_accel * f);
            within_limits(req.pos, req.vel, &reference, req.dt, req.limits.max_speed, req.limits.max_accel, bounds)
        } else {
            within_limits(req.pos, req.vel, &x, req.dt, req.limits.max_speed, req.limits.max_accel, bounds)
        };
        let mut points = Vec::with_capacity(feasible.len() + 1);
        points.push(req.pos);
        points.extend(feasible);
        let plan = Plan { t0: req.t0, dt: req.dt, points };
        self.last = Some(plan.clone());
        plan
    }

    fn reset(&mut self) {
        self.last = None;
    }

    fn flown(&mut self, plan: &Plan) {
        self.last = Some(plan.clone());
    }
}
