//! Re-timing a geometric path within speed and acceleration limits: a time-optimal path
//! parameterisation's velocity limit curve, tracked against the path's own schedule.
//!
//! CHOMP returns waypoints meant for the times t_k = k·dt, but its smoothness term is only a
//! soft cost, so the schedule can ask for more speed or acceleration than the drone has.
//! Pursuing the waypoints greedily (`within_limits` alone) then cuts inside corners and
//! overshoots outside them, off the path the optimiser checked against obstacles. Here the
//! drone stays on the path instead, and only its timing changes:
//!
//! 1. The path is the polyline drone → waypoints, with arc length s.
//! 2. The velocity limit curve V(s) (as in TOPP): at every vertex the speed at which the
//!    turn's centripetal acceleration stays within the lateral budget (the turning angle
//!    over the mean length of the two segments as curvature), the speed limit, and zero at
//!    the path's end; then a backward pass makes V reachable by braking at the tangential
//!    budget (v² grows by at most 2·a·Δs backward).
//! 3. The path parameter s(t) follows the schedule s_nom(t) (the waypoints' own timing) as
//!    closely as allowed: its speed is the schedule's speed plus a correction toward it,
//!    kept within [0, V(s)], within what still lets it brake to rest by the last waypoint's
//!    time (so every plan ends at rest, and what the tracker does after it is known), and
//!    changed by at most the tangential budget per unit time.
//!
//! The lateral and tangential budgets split the acceleration limit (0.6 and 0.8 of it, so
//! their vector sum is within it). Positions are sampled back at the waypoint times.

use cinedrone_world::DVec3;

/// Share of the acceleration limit for turning.
const LATERAL: f64 = 0.6;
/// Share of the acceleration limit along the path (LATERAL² + TANGENTIAL² = 1).
const TANGENTIAL: f64 = 0.8;
/// Integration substeps per waypoint interval.
const SUBSTEPS: usize = 10;
/// Gain (1/s) of the correction of s toward the schedule.
const GAIN: f64 = 2.0;

/// Re-times the free waypoints `x` (for times dt, 2·dt, … after the drone at `pos` with
/// velocity `vel`) along their path within `max_speed` and `max_accel`; returns as many
/// points, for the same times, all on the path.
pub fn retime(pos: DVec3, vel: DVec3, x: &[DVec3], dt: f64, max_speed: f64, max_accel: f64) -> Vec<DVec3> {
    let n = x.len();
    if n == 0 {
        return vec![];
    }
    // The polyline and its arc length at every vertex; the schedule s_nom(t_k) = s[k].
    let mut pts = Vec::with_capacity(n + 1);
    pts.push(pos);
    pts.extend_from_slice(x);
    let mut s = vec![0.0; n + 1];
    for k in 1..=n {
        s[k] = s[k - 1] + (pts[k] - pts[k - 1]).length();
    }
    let total = s[n];
    if total < 1e-9 {
        return vec![pos; n];
    }
    let a_lat = LATERAL * max_accel;
    let a_tan = TANGENTIAL * max_accel;
    // Velocity limit at the vertices.
    let mut v = vec![max_speed; n + 1];
    for k in 1..n {
        let (a, b) = (pts[k] - pts[k - 1], pts[k + 1] - pts[k]);
        let (la, lb) = (a.length(), b.length());
        if la < 1e-9 || lb < 1e-9 {
            continue;
        }
        let angle = (a.dot(b) / (la * lb)).clamp(-1.0, 1.0).acos();
        let kappa = angle / (0.5 * (la + lb));
        if kappa > 1e-9 {
            v[k] = v[k].min((a_lat / kappa).sqrt());
        }
    }
    v[n] = 0.0;
    // Backward (braking) pass: V is reachable by braking at the tangential budget. (A
    // forward pass is not needed: the integration below accelerates at that budget at most.)
    for k in (0..n).rev() {
        let l = s[k + 1] - s[k];
        v[k] = v[k].min((v[k + 1] * v[k + 1] + 2.0 * a_tan * l).sqrt());
    }
    // Start at the drone's speed along the path's first segment, within the curve (if the
    // drone is faster than the curve allows, the second pass through the full limits absorbs
    // the difference).
    let t0 = (pts[1] - pts[0]).try_normalize().unwrap_or(DVec3::ZERO);
    let v_start = vel.dot(t0).clamp(0.0, v[0]);
    // V(s) between vertices: v² linear in s (constant acceleration), which keeps the curve
    // consistent with the passes.
    let limit = |sq: f64, seg: usize| -> f64 {
        let l = s[seg + 1] - s[seg];
        if l < 1e-12 {
            return v[seg].min(v[seg + 1]);
        }
        let f = ((sq - s[seg]) / l).clamp(0.0, 1.0);
        (v[seg] * v[seg] * (1.0 - f) + v[seg + 1] * v[seg + 1] * f).max(0.0).sqrt()
    };
    let h = dt / SUBSTEPS as f64;
    let (mut sp, mut sd) = (0.0f64, v_start);
    let mut seg = 0usize;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        // The schedule over this interval: from s[k] to s[k + 1] at constant speed.
        let v_nom = (s[k + 1] - s[k]) / dt;
        for j in 0..SUBSTEPS {
            let t_frac = (j + 1) as f64 / SUBSTEPS as f64;
            let s_nom = s[k] + (s[k + 1] - s[k]) * t_frac;
            while seg + 1 < n && sp >= s[seg + 1] {
                seg += 1;
            }
            let want = (v_nom + GAIN * (s_nom - sp)).max(0.0);
            // Both the braking curve and the time left: every plan is at rest at its last
            // waypoint time, so what the tracker does after it is known.
            let t_left = (n - k) as f64 * dt - (j + 1) as f64 * h;
            let cap = limit(sp, seg).min(a_tan * t_left.max(0.0));
            let target = want.min(cap);
            // Speed changes by at most the tangential budget; the cap may force a faster
            // drop where the start speed was above the braking curve.
            let mut next = if target > sd { (sd + a_tan * h).min(target) } else { (sd - a_tan * h).max(target) };
            next = next.min(cap.max(0.0));
            sp = (sp + 0.5 * (sd + next) * h).min(total);
            sd = next;
        }
        while seg + 1 < n && sp >= s[seg + 1] {
            seg += 1;
        }
        let l = s[seg + 1] - s[seg];
        let f = if l > 1e-12 { ((sp - s[seg]) / l).clamp(0.0, 1.0) } else { 0.0 };
        out.push(pts[seg].lerp(pts[seg + 1], f));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn speeds(pos: DVec3, pts: &[DVec3], dt: f64) -> Vec<DVec3> {
        let mut prev = pos;
        pts.iter()
            .map(|p| {
                let v = (*p - prev) / dt;
                prev = *p;
                v
            })
            .collect()
    }

    #[test]
    fn a_feasible_schedule_is_kept_and_the_plan_ends_at_rest() {
        // 2 m/s east for 8 s: well within the limits.
        let x: Vec<DVec3> = (1..=40).map(|k| DVec3::new(0.4 * k as f64, 0.0, 3.0)).collect();
        let out = retime(DVec3::new(0.0, 0.0, 3.0), DVec3::new(2.0, 0.0, 0.0), &x, 0.2, 4.0, 2.4);
        for k in 0..30 {
            assert!((out[k] - x[k]).length() < 0.05, "{k}: {:?} vs {:?}", out[k], x[k]);
        }
        let v = speeds(DVec3::new(0.0, 0.0, 3.0), &out, 0.2);
        assert!(v.last().unwrap().length() < 0.5, "{:?}", v.last());
    }

    #[test]
    fn an_infeasible_corner_is_slowed_for_not_cut() {
        // A right-angle corner taken at 8 m/s: the re-timed points stay on the two legs and
        // within the limits.
        let pos = DVec3::new(0.0, 0.0, 3.0);
        let x: Vec<DVec3> = (1..=40).map(|k| if k <= 10 { DVec3::new(1.6 * k as f64, 0.0, 3.0) } else { DVec3::new(16.0, 1.6 * (k - 10) as f64, 3.0) }).collect();
        let (vmax, amax) = (4.0, 2.4);
        let out = retime(pos, DVec3::ZERO, &x, 0.2, vmax, amax);
        for p in &out {
            let on_leg = (p.y.abs() < 1e-9 && p.x <= 16.0 + 1e-9) || ((p.x - 16.0).abs() < 1e-9 && p.y >= -1e-9);
            assert!(on_leg, "off the path at {p:?}");
        }
        for v in speeds(pos, &out, 0.2) {
            assert!(v.length() <= vmax + 1e-6, "speed {}", v.length());
        }
        // It slows down for the corner.
        let corner = out.iter().position(|p| p.y > 0.0).unwrap_or_else(|| panic!("never turns: {out:?}"));
        let v = speeds(pos, &out, 0.2);
        assert!(v[corner].length() < 2.5, "through the corner at {}", v[corner].length());
    }
}
