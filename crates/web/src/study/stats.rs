//! The statistics of the user study, written out by hand (no statistics crate): midranks,
//! the paper's 0–10 score, the Friedman test, Wilcoxon signed-rank tests with Holm's
//! correction, Kendall's W, and the distribution functions they need (log-gamma,
//! regularized incomplete gamma, hence chi-square and normal tails).
//!
//! Every formula follows scipy's (`scipy.stats.friedmanchisquare`, `scipy.stats.wilcoxon`)
//! so that the numbers can be checked against it; the tests hold them to values scipy gave
//! for fixed fixtures.

/// Ranks of `xs`, 1 = smallest, ties given the mean of the ranks they span (midranks).
pub fn midranks(xs: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..xs.len()).collect();
    idx.sort_by(|&a, &b| xs[a].total_cmp(&xs[b]));
    let mut ranks = vec![0.0; xs.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && xs[idx[j + 1]] == xs[idx[i]] {
            j += 1;
        }
        // Positions i..=j (0-based) share the mean of ranks i+1..=j+1.
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            ranks[k] = r;
        }
        i = j + 1;
    }
    ranks
}

/// Σ (t³ − t) over the groups of tied values in `xs` (0 without ties): the tie term of the
/// Friedman, Kendall and Wilcoxon corrections.
pub fn tie_term(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let mut sum = 0.0;
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[i] {
            j += 1;
        }
        let t = (j - i + 1) as f64;
        sum += t * t * t - t;
        i = j + 1;
    }
    sum
}

/// The paper's score of a mean rank among `k` policies (rank 1 = best): the linear map of
/// [1, k] onto [10, 0], 10 · (k − mean rank) / (k − 1).
pub fn score(mean_rank: f64, k: usize) -> f64 {
    assert!(k >= 2, "a score needs at least two policies");
    10.0 * (k as f64 - mean_rank) / (k as f64 - 1.0)
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; about 15 significant digits).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] =
        [0.999_999_999_999_809_9, 676.520_368_121_885_1, -1_259.139_216_722_402_8, 771.323_428_777_653_1, -176.615_029_162_140_6, 12.507_343_278_686_905, -0.138_571_095_265_720_12, 9.984_369_578_019_572e-6, 1.505_632_735_149_311_6e-7];
    if x < 0.5 {
        // Reflection: Γ(x)Γ(1−x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularized upper incomplete gamma function Q(a, x) = Γ(a, x) / Γ(a), for a > 0,
/// x ≥ 0: the series of P below x < a + 1, Lentz's continued fraction above (the split of
/// Numerical Recipes, where each converges fast).
pub fn gamma_q(a: f64, x: f64) -> f64 {
    assert!(a > 0.0 && x >= 0.0, "gamma_q({a}, {x}) is outside its domain");
    if x == 0.0 {
        return 1.0;
    }
    let ln_pre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let (mut sum, mut term, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        1.0 - sum * ln_pre.exp()
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        ln_pre.exp() * h
    }
}

/// The chi-square survival function P(X ≥ x) with `df` degrees of freedom.
pub fn chi2_sf(x: f64, df: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    gamma_q(df / 2.0, x / 2.0)
}

/// erfc(x), through erfc(x) = Q(1/2, x²) for x ≥ 0 and erfc(−x) = 2 − erfc(x).
pub fn erfc(x: f64) -> f64 {
    if x >= 0.0 { gamma_q(0.5, x * x) } else { 2.0 - gamma_q(0.5, x * x) }
}

/// The standard normal survival function P(Z ≥ z).
pub fn norm_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// The result of a test: its statistic and p-value.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Test {
    pub statistic: f64,
    pub p_value: f64,
}

/// The Friedman test of `blocks` (each a row of k values, one per treatment; values are
/// ranked within their row, ties by midranks) with scipy's tie correction: χ² =
/// [12/(n k (k+1)) Σ R_j² − 3 n (k+1)] / [1 − Σ(t³ − t) / (n k (k² − 1))], p from the
/// chi-square distribution with k − 1 degrees of freedom. `None` with fewer than 2 blocks or
/// treatments, or when every row is all ties (the statistic is then undefined).
pub fn friedman(blocks: &[Vec<f64>]) -> Option<Test> {
    let n = blocks.len();
    let k = blocks.first()?.len();
    if n < 2 || k < 2 || blocks.iter().any(|b| b.len() != k) {
        return None;
    }
    let (nf, kf) = (n as f64, k as f64);
    let mut sums = vec![0.0; k];
    let mut ties = 0.0;
    for b in blocks {
        for (s, r) in sums.iter_mut().zip(midranks(b)) {
            *s += r;
        }
        ties += tie_term(b);
    }
    let ssq: f64 = sums.iter().map(|r| r * r).sum();
    let c = 1.0 - ties / (nf * kf * (kf * kf - 1.0));
    if c <= 0.0 {
        return None;
    }
    let chi2 = (12.0 / (nf * kf * (kf + 1.0)) * ssq - 3.0 * nf * (kf + 1.0)) / c;
    Some(Test { statistic: chi2, p_value: chi2_sf(chi2, kf - 1.0) })
}

/// Kendall's coefficient of concordance W of `raters` (each a row ranking the same k
/// objects; values ranked within the row, ties by midranks), with the tie correction
/// W = 12 S / (m² (k³ − k) − m Σ T), S = Σ (R_j − R̄)². 0 = no agreement, 1 = all raters
/// give the same order. `None` with fewer than 2 raters or objects, or all ties.
pub fn kendall_w(raters: &[Vec<f64>]) -> Option<f64> {
    let m = raters.len();
    let k = raters.first()?.len();
    if m < 2 || k < 2 || raters.iter().any(|r| r.len() != k) {
        return None;
    }
    let (mf, kf) = (m as f64, k as f64);
    let mut sums = vec![0.0; k];
    let mut ties = 0.0;
    for r in raters {
        for (s, x) in sums.iter_mut().zip(midranks(r)) {
            *s += x;
        }
        ties += tie_term(r);
    }
    let mean = mf * (kf + 1.0) / 2.0;
    let s: f64 = sums.iter().map(|r| (r - mean) * (r - mean)).sum();
    let den = mf * mf * (kf * kf * kf - kf) - mf * ties;
    (den > 0.0).then(|| 12.0 * s / den)
}

/// How a Wilcoxon signed-rank p-value was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WilcoxonMethod {
    /// The exact null distribution of the signed-rank sum (no zeros, no ties, n ≤ 50).
    Exact,
    /// The normal approximation with the tie correction of the variance and a continuity
    /// correction of 0.5.
    Normal,
}

/// A two-sided Wilcoxon signed-rank test.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Wilcoxon {
    /// min(W+, W−), scipy's two-sided statistic.
    pub statistic: f64,
    pub p_value: f64,
    /// Pairs left after dropping zero differences.
    pub n: usize,
    pub method: WilcoxonMethod,
}

/// The two-sided Wilcoxon signed-rank test of paired differences `d`, as scipy's
/// `wilcoxon(d, zero_method='wilcox', correction=True)` with `method='exact'` when no
/// difference is zero or tied and at most 50 remain, `method='approx'` otherwise: zero
/// differences are dropped; |d| are midranked; the statistic is T = min(W+, W−). Exact: p =
/// min(1, 2·P(W ≤ T)) from the counts of the 2ⁿ sign patterns. Normal: z = (T − μ + ½) / σ with
/// μ = n(n+1)/4 and σ² = n(n+1)(2n+1)/24 − Σ(t³ − t)/48, p = 2·P(Z ≥ |z|). `None` when every
/// difference is zero.
pub fn wilcoxon(d: &[f64]) -> Option<Wilcoxon> {
    let had_zeros = d.contains(&0.0);
    let nz: Vec<f64> = d.iter().copied().filter(|&x| x != 0.0).collect();
    let n = nz.len();
    if n == 0 {
        return None;
    }
    let abs: Vec<f64> = nz.iter().map(|x| x.abs()).collect();
    let ranks = midranks(&abs);
    let w_plus: f64 = nz.iter().zip(&ranks).filter(|(x, _)| **x > 0.0).map(|(_, r)| r).sum();
    let w_minus: f64 = nz.iter().zip(&ranks).filter(|(x, _)| **x < 0.0).map(|(_, r)| r).sum();
    // Rust sums an empty run of floats to −0.0; + 0.0 makes it 0 (the report said `T = -0.0`
    // when every difference had one sign).
    let t = w_plus.min(w_minus) + 0.0;
    let ties = tie_term(&abs);
    if !had_zeros && ties == 0.0 && n <= 50 {
        // counts[s] = number of subsets of {1..n} summing to s: the null distribution of W+.
        let max = n * (n + 1) / 2;
        let mut counts = vec![0.0f64; max + 1];
        counts[0] = 1.0;
        for r in 1..=n {
            for s in (r..=max).rev() {
                counts[s] += counts[s - r];
            }
        }
        let total = 2f64.powi(n as i32);
        let below: f64 = counts[..=(t as usize)].iter().sum();
        let p = (2.0 * below / total).min(1.0);
        return Some(Wilcoxon { statistic: t, p_value: p, n, method: WilcoxonMethod::Exact });
    }
    let nf = n as f64;
    let mu = nf * (nf + 1.0) / 4.0;
    let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - ties / 48.0;
    let p = if var <= 0.0 {
        1.0
    } else {
        // T ≤ μ always (it is the smaller sum), so the continuity correction moves it up.
        let diff = t - mu;
        let corr = if diff < 0.0 {
            0.5
        } else if diff > 0.0 {
            -0.5
        } else {
            0.0
        };
        let z = (diff + corr) / var.sqrt();
        (2.0 * norm_sf(z.abs())).min(1.0)
    };
    Some(Wilcoxon { statistic: t, p_value: p, n, method: WilcoxonMethod::Normal })
}

/// Holm's step-down adjustment of `p` (same order out as in): the i-th smallest becomes
/// max over j ≤ i of min(1, (m − j + 1)·p_(j)).
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut idx: Vec<usize> = (0..m).collect();
    idx.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut out = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (j, &i) in idx.iter().enumerate() {
        running = running.max(((m - j) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol * b.abs().max(1e-300), "{a} vs {b} (relative tolerance {tol})");
    }

    #[test]
    fn a_one_sided_sample_has_t_of_plus_zero() {
        let w = wilcoxon(&[-1.0, -2.0, -3.0, -0.5]).unwrap();
        assert!(w.statistic == 0.0 && w.statistic.is_sign_positive(), "{:?}", w.statistic);
        assert_eq!(format!("{:.1}", w.statistic), "0.0");
    }

    #[test]
    fn midranks_and_ties() {
        assert_eq!(midranks(&[3.0, 1.0, 2.0]), vec![3.0, 1.0, 2.0]);
        assert_eq!(midranks(&[1.0, 2.0, 2.0, 4.0]), vec![1.0, 2.5, 2.5, 4.0]);
        assert_eq!(midranks(&[5.0, 5.0, 5.0]), vec![2.0, 2.0, 2.0]);
        assert_eq!(tie_term(&[1.0, 2.0, 2.0, 4.0]), 6.0);
        assert_eq!(tie_term(&[5.0, 5.0, 5.0]), 24.0);
        assert_eq!(tie_term(&[1.0, 2.0]), 0.0);
    }

    #[test]
    fn score_maps_best_to_ten_and_worst_to_zero() {
        assert_eq!(score(1.0, 4), 10.0);
        assert_eq!(score(4.0, 4), 0.0);
        assert_eq!(score(2.5, 4), 5.0);
        // The paper's hand-crafted average 8.2 is a mean rank of 1.54 among four.
        close(score(1.54, 4), 8.2, 1e-12);
        assert_eq!(score(1.0, 2), 10.0);
        assert_eq!(score(2.0, 2), 0.0);
    }

    #[test]
    fn distribution_functions_match_scipy() {
        // Values from scipy 1.17.1 (scipy.special.gammaln, gammaincc, erfc; scipy.stats).
        close(ln_gamma(0.5), 0.5723649429247, 1e-13);
        close(ln_gamma(10.0), 12.801827480081469, 1e-13);
        close(ln_gamma(123.4), 469.3360974421906, 1e-13);
        close(gamma_q(1.5, 0.7), 0.7055347312040912, 1e-12);
        close(gamma_q(3.0, 9.0), 0.006232195106377317, 1e-11);
        close(chi2_sf(7.815, 3.0), 0.049993902974883875, 1e-11);
        close(chi2_sf(30.0, 3.0), 1.3800570312932553e-06, 1e-10);
        close(erfc(0.3), 0.6713732405408726, 1e-13);
        close(erfc(-1.2), 1.9103139782296354, 1e-13);
        close(norm_sf(1.959963984540054), 0.025, 1e-10);
        close(norm_sf(4.0), 3.167124183311986e-05, 1e-10);
    }

    /// The fixture of the study tests: 7 (participant, scene) blocks ranking 4 policies
    /// (columns), the last from a participant who ranked one scene only.
    fn fixture() -> Vec<Vec<f64>> {
        [[1, 2, 3, 4], [2, 1, 3, 4], [1, 3, 2, 4], [1, 2, 4, 3], [2, 1, 3, 4], [1, 2, 3, 4], [3, 1, 2, 4]].iter().map(|r| r.iter().map(|&x| x as f64).collect()).collect()
    }

    #[test]
    fn friedman_and_kendall_match_scipy_on_the_fixture() {
        // scipy.stats.friedmanchisquare(*R.T); W by its formula in numpy.
        let f = friedman(&fixture()).unwrap();
        close(f.statistic, 14.48571428571428, 1e-12);
        close(f.p_value, 0.002313313073732614, 1e-10);
        let w = kendall_w(&fixture()).unwrap();
        close(w, 0.689795918367347, 1e-12);
        // χ²_F = m (k − 1) W.
        close(f.statistic, 7.0 * 3.0 * w, 1e-12);
    }

    #[test]
    fn friedman_and_kendall_correct_for_ties() {
        let t = vec![vec![1.0, 2.5, 2.5, 4.0], vec![1.0, 2.0, 3.0, 4.0], vec![2.0, 2.0, 2.0, 4.0], vec![1.0, 3.0, 2.0, 4.0]];
        let f = friedman(&t).unwrap();
        close(f.statistic, 10.542857142857136, 1e-12);
        close(f.p_value, 0.01447297298590896, 1e-10);
        close(kendall_w(&t).unwrap(), 0.8785714285714286, 1e-12);
        // All ties: undefined, not a division by zero.
        assert!(friedman(&[vec![1.0, 1.0], vec![2.0, 2.0]]).is_none());
        assert!(kendall_w(&[vec![1.0, 1.0], vec![2.0, 2.0]]).is_none());
        assert!(friedman(&fixture()[..1]).is_none());
    }

    #[test]
    fn pairwise_wilcoxon_with_holm_matches_scipy_on_the_fixture() {
        // scipy.stats.wilcoxon(R[:, i] - R[:, j], zero_method='wilcox', correction=True,
        // method='approx') (rank differences are tied, so the normal approximation applies);
        // Holm by hand over the six p-values.
        let r = fixture();
        let want = [(12.5, 0.8604904229558006), (2.5, 0.05783127734199193), (0.0, 0.02060029908628238), (2.5, 0.05643751148657404), (0.0, 0.021067886715212817), (3.0, 0.06498314450821076)];
        let mut ps = vec![];
        let mut w = want.iter();
        for i in 0..4 {
            for j in i + 1..4 {
                let d: Vec<f64> = r.iter().map(|b| b[i] - b[j]).collect();
                let got = wilcoxon(&d).unwrap();
                let (stat, p) = w.next().unwrap();
                assert_eq!(got.method, WilcoxonMethod::Normal);
                assert!((got.statistic - stat).abs() < 1e-12, "{} vs {stat}", got.statistic);
                close(got.p_value, *p, 1e-10);
                ps.push(got.p_value);
            }
        }
        let adj = holm(&ps);
        let want = [0.8604904229558006, 0.22575004594629616, 0.12360179451769428, 0.22575004594629616, 0.12360179451769428, 0.22575004594629616];
        for (a, b) in adj.iter().zip(want) {
            close(*a, b, 1e-10);
        }
    }

    #[test]
    fn wilcoxon_exact_and_with_zeros_match_scipy() {
        // scipy.stats.wilcoxon(d, method='exact').
        let d = [1.5, -0.3, 2.2, 3.1, -0.7, 4.4, 0.9, 2.8];
        let w = wilcoxon(&d).unwrap();
        assert_eq!(w.method, WilcoxonMethod::Exact);
        assert_eq!((w.statistic, w.n), (3.0, 8));
        close(w.p_value, 0.0390625, 1e-12);
        // Zeros dropped (zero_method='wilcox'), ties: the normal approximation.
        let d = [1.0, -2.0, 0.0, 3.0, 3.0, -1.0, 4.0, 2.0, 5.0, 0.0, 1.0];
        let w = wilcoxon(&d).unwrap();
        assert_eq!((w.method, w.n), (WilcoxonMethod::Normal, 9));
        close(w.statistic, 6.5, 1e-12);
        close(w.p_value, 0.06488884618515063, 1e-10);
        assert!(wilcoxon(&[0.0, 0.0]).is_none());
    }

    #[test]
    fn holm_step_down() {
        // By hand: sorted 0.01, 0.02, 0.03, 0.04 → 0.04, 0.06, 0.06 (monotone), 0.06.
        let adj = holm(&[0.03, 0.01, 0.04, 0.02]);
        let want = [0.06, 0.04, 0.06, 0.06];
        for (a, w) in adj.iter().zip(want) {
            close(*a, w, 1e-12);
        }
        assert_eq!(holm(&[0.5, 0.9]), vec![1.0, 1.0]);
        assert!(holm(&[]).is_empty());
    }
}
