//! The actor tracker: a constant-velocity Kalman filter over noisy position fixes (a phone's
//! or a tracker's GPS at about 1 Hz), independent in x and y. It gives the actor's position
//! at any time since the last fix (the prediction), which `fly` feeds to the simulator's
//! actor model at its control rate, so the planner's forecast and the policy's crop come
//! from the same code as in simulation.

use cinedrone_world::DVec2;

/// The filter's settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Standard deviation of the actor's acceleration, the process noise, in m/s² (default
    /// 0.3: a walker's starts, stops and turns. Chosen on the validation map blockworld-val,
    /// seeds 700-702, 2 m / 1 Hz fixes with 5 % loss and 50 ms latency: 1.0 gave 0.197 reward
    /// per step, 0.3 gave 0.449, 0.1 gave 0.457, within noise of 0.3 and slower in turns).
    pub accel_sigma: f64,
    /// Standard deviation of a fix, in m, when the fix does not state its own (default 2.0;
    /// FOLLOW_TARGET's `position_cov` is used when it is positive).
    pub fix_sigma_m: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig { accel_sigma: 0.3, fix_sigma_m: 2.0 }
    }
}

/// One axis: position and velocity with their 2×2 covariance.
#[derive(Clone, Copy, Debug)]
struct Axis {
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl Axis {
    fn predict(&mut self, dt: f64, q: f64) {
        let [x, v] = self.x;
        self.x = [x + v * dt, v];
        let p = self.p;
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        self.p = [[p[0][0] + dt * (p[1][0] + p[0][1]) + dt2 * p[1][1] + q * dt4 / 4.0, p[0][1] + dt * p[1][1] + q * dt3 / 2.0], [p[1][0] + dt * p[1][1] + q * dt3 / 2.0, p[1][1] + q * dt2]];
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.p[0][0] + r;
        let k = [self.p[0][0] / s, self.p[1][0] / s];
        let y = z - self.x[0];
        self.x = [self.x[0] + k[0] * y, self.x[1] + k[1] * y];
        let p = self.p;
        self.p = [[(1.0 - k[0]) * p[0][0], (1.0 - k[0]) * p[0][1]], [p[1][0] - k[1] * p[0][0], p[1][1] - k[1] * p[0][1]]];
    }
}

/// The actor's estimated state.
#[derive(Clone, Debug)]
pub struct Estimator {
    cfg: EstimatorConfig,
    axes: Option<[Axis; 2]>,
    /// Time of the state (s).
    t: f64,
    /// Time of the last fix (s).
    last_fix: Option<f64>,
}

impl Estimator {
    /// A filter with no fix yet.
    pub fn new(cfg: EstimatorConfig) -> Estimator {
        Estimator { cfg, axes: None, t: 0.0, last_fix: None }
    }

    /// Takes a fix `z` at time `t` with standard deviation `sigma` (or the config's when
    /// `None`); fixes older than the state are ignored.
    pub fn fix(&mut self, t: f64, z: DVec2, sigma: Option<f64>) {
        let r = sigma.filter(|s| *s > 0.0).unwrap_or(self.cfg.fix_sigma_m).max(1e-3).powi(2);
        match &mut self.axes {
            None => {
                let axis = |x: f64| Axis { x: [x, 0.0], p: [[r, 0.0], [0.0, 4.0]] };
                self.axes = Some([axis(z.x), axis(z.y)]);
                self.t = t;
            }
            Some(axes) => {
                if t < self.t {
                    return;
                }
                let q = self.cfg.accel_sigma.powi(2);
                for (a, zi) in axes.iter_mut().zip([z.x, z.y]) {
                    a.predict(t - self.t, q);
                    a.update(zi, r);
                }
                self.t = t;
            }
        }
        self.last_fix = Some(t);
    }

    /// Position and velocity predicted at time `t`, `None` before the first fix.
    pub fn at(&self, t: f64) -> Option<(DVec2, DVec2)> {
        let [ax, ay] = self.axes?;
        let dt = (t - self.t).max(0.0);
        Some((DVec2::new(ax.x[0] + ax.x[1] * dt, ay.x[0] + ay.x[1] * dt), DVec2::new(ax.x[1], ay.x[1])))
    }

    /// Time of the last fix.
    pub fn last_fix(&self) -> Option<f64> {
        self.last_fix
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn noisy_fixes_of_a_walker_give_its_position_and_speed() {
        let mut e = Estimator::new(EstimatorConfig::default());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 2.0).unwrap();
        let truth = |t: f64| DVec2::new(10.0 + 1.4 * t, 5.0);
        let (mut err, mut raw) = (vec![], vec![]);
        for k in 0..120 {
            let t = k as f64;
            let z = truth(t) + DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng));
            e.fix(t, z, Some(2.0));
            if k >= 20 {
                // Half a second ahead of the last fix, against the fix itself now.
                let (p, _) = e.at(t + 0.5).unwrap();
                err.push((p - truth(t + 0.5)).length());
                raw.push((z - truth(t)).length());
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!(mean(&err) < 0.7 * mean(&raw), "mean error {} against {} for the raw fixes", mean(&err), mean(&raw));
        let (_, v) = e.at(120.0).unwrap();
        assert!((v - DVec2::new(1.4, 0.0)).length() < 0.5, "{v:?}");
    }

    #[test]
    fn exact_fixes_are_followed_exactly() {
        let mut e = Estimator::new(EstimatorConfig::default());
        for k in 0..50 {
            let t = k as f64 * 0.1;
            e.fix(t, DVec2::new(t, 2.0 * t), Some(0.001));
            let (p, _) = e.at(t).unwrap();
            assert!((p - DVec2::new(t, 2.0 * t)).length() < 0.01);
        }
    }
}
