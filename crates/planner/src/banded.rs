//! A symmetric positive definite banded matrix and its Cholesky factor: CHOMP's metric
//! M = A + λ_shot·I is pentadiagonal, so it is factored once in O(n·b²) and every covariant
//! step is two triangular sweeps — never a dense inverse.

use cinedrone_world::DVec3;

/// Lower band of a symmetric matrix: `band[i][j]` is entry (i, i − j) for j in 0..=bw.
#[derive(Clone, Debug, PartialEq)]
pub struct BandedSpd {
    n: usize,
    bw: usize,
    band: Vec<f64>,
}

impl BandedSpd {
    /// An n×n zero matrix with `bw` sub-diagonals.
    pub fn zeros(n: usize, bw: usize) -> Self {
        BandedSpd { n, bw, band: vec![0.0; n * (bw + 1)] }
    }

    /// Size.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Adds `v` to entries (i, j) and (j, i); |i − j| must be within the band.
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        assert!(i - j <= self.bw, "entry ({i}, {j}) outside the band");
        self.band[i * (self.bw + 1) + (i - j)] += v;
    }

    /// Entry (i, j).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        if i - j > self.bw { 0.0 } else { self.band[i * (self.bw + 1) + (i - j)] }
    }

    /// y = self · x.
    #[cfg(test)]
    pub fn mul(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate().take(self.n) {
            let lo = i.saturating_sub(self.bw);
            let hi = (i + self.bw).min(self.n - 1);
            *yi = (lo..=hi).map(|j| self.get(i, j) * x[j]).sum();
        }
    }

    /// The Cholesky factor L (lower, same band) with self = L·Lᵀ, or `None` if the matrix is
    /// not positive definite.
    pub fn cholesky(&self) -> Option<BandedCholesky> {
        let (n, bw) = (self.n, self.bw);
        let mut l = BandedSpd::zeros(n, bw);
        for i in 0..n {
            let lo = i.saturating_sub(bw);
            for j in lo..=i {
                let mut s = self.get(i, j);
                let klo = i.saturating_sub(bw).max(j.saturating_sub(bw));
                for k in klo..j {
                    s -= l.get(i, k) * l.get(j, k);
                }
                if i == j {
                    if s <= 0.0 {
                        return None;
                    }
                    l.band[i * (bw + 1)] = s.sqrt();
                } else {
                    l.band[i * (bw + 1) + (i - j)] = s / l.get(j, j);
                }
            }
        }
        Some(BandedCholesky { l })
    }
}

/// A banded Cholesky factor.
#[derive(Clone, Debug, PartialEq)]
pub struct BandedCholesky {
    l: BandedSpd,
}

impl BandedCholesky {
    /// Solves (L·Lᵀ) x = b in place.
    // The band's index arithmetic reads as the textbook forward and back substitution;
    // iterator chains over `b` would hide it. The planner solves three sides at once
    // (`solve3`); this one is its reference in the tests.
    #[cfg(test)]
    #[allow(clippy::needless_range_loop)]
    pub fn solve(&self, b: &mut [f64]) {
        let (n, bw) = (self.l.n, self.l.bw);
        let at = |i: usize, j: usize| self.l.band[i * (bw + 1) + (i - j)];
        for i in 0..n {
            let mut s = b[i];
            for k in i.saturating_sub(bw)..i {
                s -= at(i, k) * b[k];
            }
            b[i] = s / at(i, i);
        }
        for i in (0..n).rev() {
            let mut s = b[i];
            for k in i + 1..=(i + bw).min(n - 1) {
                s -= at(k, i) * b[k];
            }
            b[i] = s / at(i, i);
        }
    }

    /// [`BandedCholesky::solve`] for three right-hand sides at once, the x, y and z of `b`:
    /// each component takes the operations `solve` takes on it, so the bits are those of three
    /// solves, in one sweep over the factor instead of three.
    #[allow(clippy::needless_range_loop)]
    pub fn solve3(&self, b: &mut [DVec3]) {
        let (n, bw) = (self.l.n, self.l.bw);
        let at = |i: usize, j: usize| self.l.band[i * (bw + 1) + (i - j)];
        for i in 0..n {
            let mut s = b[i];
            for k in i.saturating_sub(bw)..i {
                s -= b[k] * at(i, k);
            }
            b[i] = s / at(i, i);
        }
        for i in (0..n).rev() {
            let mut s = b[i];
            for k in i + 1..=(i + bw).min(n - 1) {
                s -= b[k] * at(k, i);
            }
            b[i] = s / at(i, i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_pentadiagonal_system() {
        let n = 12;
        let mut m = BandedSpd::zeros(n, 2);
        for i in 0..n {
            m.add(i, i, 6.0 + i as f64 * 0.1);
            if i >= 1 {
                m.add(i, i - 1, -4.0 * 0.5);
            }
            if i >= 2 {
                m.add(i, i - 2, 1.0 * 0.5);
            }
        }
        let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
        let mut b = vec![0.0; n];
        m.mul(&x, &mut b);
        let chol = m.cholesky().unwrap();
        // Three right-hand sides at once give the bits of three solves.
        let mut b3: Vec<DVec3> = b.iter().enumerate().map(|(i, v)| DVec3::new(*v, -2.5 * v + i as f64, (i as f64).cos() / 3.0)).collect();
        let mut axes: Vec<Vec<f64>> = (0..3).map(|a| b3.iter().map(|v| v[a]).collect()).collect();
        chol.solve3(&mut b3);
        for (a, col) in axes.iter_mut().enumerate() {
            chol.solve(col);
            for i in 0..n {
                assert_eq!(b3[i][a].to_bits(), col[i].to_bits(), "axis {a}, row {i}");
            }
        }
        chol.solve(&mut b);
        for i in 0..n {
            assert!((b[i] - x[i]).abs() < 1e-10);
        }
    }
}
