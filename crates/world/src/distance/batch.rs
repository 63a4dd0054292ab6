//! Field lookups for many points at once: the planner's inner loop. [`DistanceField::distances`]
//! and [`DistanceField::distances_and_gradients`] give, point for point, the bits of the
//! scalar [`DistanceField::distance`] and [`DistanceField::distance_and_gradient`], four points
//! at a time in AVX2 registers where the CPU has it (chosen at run time, so the binary still
//! runs on any x86-64), the scalar code elsewhere and for the last few points.
//!
//! Why the bits are the same: each lane runs the scalar code's operations in the scalar
//! code's order (Rust never fuses a multiply and an add by itself, and neither does this), the
//! clamps are written as the comparisons `f64::clamp` makes, the eight samples are gathered
//! from the same indices and widened from f32 exactly, and the edge cases (a grid one voxel
//! thick, points off the map or above the top level) select what the scalar code computes.
//! A group of four with a NaN coordinate, and a field too large for 32-bit indices, take the
//! scalar code. A test holds the two to the same bits on random points in and around worlds
//! of both cell kinds.

use crate::DVec3;

use super::DistanceField;

impl DistanceField {
    /// `out[i] = self.distance(ps[i])` for every point (`out` as long as `ps`).
    pub fn distances(&self, ps: &[DVec3], out: &mut [f64]) {
        assert_eq!(ps.len(), out.len(), "one output per point");
        let done = self.batch::<false>(ps, out, &mut []);
        for (p, o) in ps[done..].iter().zip(&mut out[done..]) {
            *o = self.distance(*p);
        }
    }

    /// `(d[i], g[i]) = self.distance_and_gradient(ps[i])` for every point (`d` and `g` as
    /// long as `ps`).
    pub fn distances_and_gradients(&self, ps: &[DVec3], d: &mut [f64], g: &mut [DVec3]) {
        assert!(ps.len() == d.len() && ps.len() == g.len(), "one output per point");
        let done = self.batch::<true>(ps, d, g);
        for i in done..ps.len() {
            (d[i], g[i]) = self.distance_and_gradient(ps[i]);
        }
    }

    /// Runs the vector kernel over the leading groups of four points it can take and returns
    /// how many points it did (the caller does the rest with the scalar code).
    fn batch<const GRAD: bool>(&self, ps: &[DVec3], d: &mut [f64], g: &mut [DVec3]) -> usize {
        #[cfg(target_arch = "x86_64")]
        {
            // Indices are computed in 32-bit lanes.
            if ps.len() >= 4 && self.data.len() < i32::MAX as usize && std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                return unsafe { if self.inv_pow2 != 0.0 { avx2::lookups::<true, GRAD>(self, ps, d, g) } else { avx2::lookups::<false, GRAD>(self, ps, d, g) } };
            }
        }
        let _ = (ps, d, g);
        0
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use crate::DVec3;

    use super::DistanceField;

    /// The groups of four of `ps` (all but the last `len % 4` points; a group with a NaN
    /// coordinate takes the scalar code): their distances into `d` and, with `GRAD`, their
    /// gradients into `g`. Returns the points done.
    ///
    /// # Safety
    /// The CPU must have AVX2; `field.data.len()` must be below `i32::MAX`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn lookups<const POW2: bool, const GRAD: bool>(field: &DistanceField, ps: &[DVec3], d: &mut [f64], g: &mut [DVec3]) -> usize {
        let (cols, rows, levels) = (field.cols, field.rows, field.levels);
        let inv = _mm256_set1_pd(field.inv_pow2);
        let cell = _mm256_set1_pd(field.cell);
        let half = _mm256_set1_pd(0.5);
        let zero = _mm256_setzero_pd();
        let (umax, vmax, wmax) = (_mm256_set1_pd((cols - 1) as f64), _mm256_set1_pd((rows - 1) as f64), _mm256_set1_pd((levels - 1) as f64));
        // `split`'s upper bound on the lower index, n − 2 saturated at 0.
        let lim = |n: usize| _mm_set1_epi32(n.saturating_sub(2) as i32);
        let (cmax, rmax, kmax) = (lim(cols), lim(rows), lim(levels));
        let one_i = _mm_set1_epi32(1);
        let (cols_i, rows_i, levels_i) = (_mm_set1_epi32(cols as i32), _mm_set1_epi32(rows as i32), _mm_set1_epi32(levels as i32));
        let plane_i = _mm_set1_epi32((rows * cols) as i32);
        let per_cell = |x: __m256d| if POW2 { _mm256_mul_pd(x, inv) } else { _mm256_div_pd(x, cell) };
        // f64::clamp(x, 0, hi): `if x < 0 { 0 }`, then `if x > hi { hi }`. `max_pd(a, b)` is
        // `a > b ? a : b` and `min_pd(a, b)` is `a < b ? a : b`, so these make the same
        // choices, signed zeros included.
        let clamp = |x: __m256d, hi: __m256d| _mm256_min_pd(hi, _mm256_max_pd(zero, x));
        // `split`: the truncated index, at most n − 2, and the fraction above it.
        let split = |x: __m256d, lim: __m128i| {
            let i = _mm_min_epi32(_mm256_cvttpd_epi32(x), lim);
            (i, _mm256_sub_pd(x, _mm256_cvtepi32_pd(i)))
        };
        let lerp = |a: __m256d, b: __m256d, t: __m256d| _mm256_add_pd(a, _mm256_mul_pd(_mm256_sub_pd(b, a), t));
        let data = field.data.as_ptr();
        // SAFETY: every index is base + (0 or 1) + (0 or cols) + (0 or rows·cols) with the
        // lower indices clamped so that the upper neighbour exists where the stride is not 0:
        // the eight samples lie inside `data`, as the scalar lookup's slice does.
        let gather = |idx: __m128i| _mm256_cvtps_pd(unsafe { _mm_i32gather_ps::<4>(data, idx) });
        // SAFETY: four f64 lanes into a [f64; 4].
        let store = |v: __m256d| {
            let mut out = [0.0f64; 4];
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
            out
        };
        let mut i = 0;
        while i + 4 <= ps.len() {
            let p = &ps[i..i + 4];
            let x = _mm256_setr_pd(p[0].x, p[1].x, p[2].x, p[3].x);
            let y = _mm256_setr_pd(p[0].y, p[1].y, p[2].y, p[3].y);
            let z = _mm256_setr_pd(p[0].z, p[1].z, p[2].z, p[3].z);
            let nan = _mm256_or_pd(_mm256_or_pd(_mm256_cmp_pd::<_CMP_UNORD_Q>(x, x), _mm256_cmp_pd::<_CMP_UNORD_Q>(y, y)), _mm256_cmp_pd::<_CMP_UNORD_Q>(z, z));
            if _mm256_movemask_pd(nan) != 0 {
                for j in i..i + 4 {
                    if GRAD {
                        (d[j], g[j]) = field.distance_and_gradient(ps[j]);
                    } else {
                        d[j] = field.distance(ps[j]);
                    }
                }
                i += 4;
                continue;
            }
            let ux = _mm256_sub_pd(per_cell(x), half);
            let vy = _mm256_sub_pd(per_cell(y), half);
            let wz = _mm256_sub_pd(per_cell(z), half);
            let (c0, fu) = split(clamp(ux, umax), cmax);
            let (r0, fv) = split(clamp(vy, vmax), rmax);
            let (k0, fw) = split(clamp(wz, wmax), kmax);
            // The strides to the upper neighbours, 0 where there is none (a grid one voxel
            // thick along that axis).
            let mu = _mm_cmplt_epi32(_mm_add_epi32(c0, one_i), cols_i);
            let mv = _mm_cmplt_epi32(_mm_add_epi32(r0, one_i), rows_i);
            let mw = _mm_cmplt_epi32(_mm_add_epi32(k0, one_i), levels_i);
            let sx = _mm_and_si128(mu, one_i);
            let sy = _mm_and_si128(mv, cols_i);
            let sz = _mm_and_si128(mw, plane_i);
            let base = _mm_add_epi32(_mm_mullo_epi32(_mm_add_epi32(_mm_mullo_epi32(k0, rows_i), r0), cols_i), c0);
            let bx = _mm_add_epi32(base, sx);
            let by = _mm_add_epi32(base, sy);
            let bxy = _mm_add_epi32(bx, sy);
            let d000 = gather(base);
            let d100 = gather(bx);
            let d010 = gather(by);
            let d110 = gather(bxy);
            let d001 = gather(_mm_add_epi32(base, sz));
            let d101 = gather(_mm_add_epi32(bx, sz));
            let d011 = gather(_mm_add_epi32(by, sz));
            let d111 = gather(_mm_add_epi32(bxy, sz));
            let x00 = lerp(d000, d100, fu);
            let x10 = lerp(d010, d110, fu);
            let x01 = lerp(d001, d101, fu);
            let x11 = lerp(d011, d111, fu);
            let y0 = lerp(x00, x10, fv);
            let y1 = lerp(x01, x11, fv);
            let dist = lerp(y0, y1, fw);
            let above = _mm256_cmp_pd::<_CMP_GT_OQ>(wz, wmax);
            let dist = _mm256_blendv_pd(dist, _mm256_add_pd(dist, _mm256_mul_pd(_mm256_sub_pd(wz, wmax), cell)), above);
            d[i..i + 4].copy_from_slice(&store(dist));
            if GRAD {
                let du = lerp(lerp(_mm256_sub_pd(d100, d000), _mm256_sub_pd(d110, d010), fv), lerp(_mm256_sub_pd(d101, d001), _mm256_sub_pd(d111, d011), fv), fw);
                let dv = lerp(lerp(_mm256_sub_pd(d010, d000), _mm256_sub_pd(d110, d100), fu), lerp(_mm256_sub_pd(d011, d001), _mm256_sub_pd(d111, d101), fu), fw);
                let dw = _mm256_sub_pd(y1, y0);
                // A partial derivative counts inside the grid along its axis and where the
                // upper neighbour is another voxel; above the top level ∂d/∂z is 1.
                let inside = |a: __m256d, hi: __m256d| _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(a, zero), _mm256_cmp_pd::<_CMP_LE_OQ>(a, hi));
                let moves = |m: __m128i| _mm256_castsi256_pd(_mm256_cvtepi32_epi64(m));
                let gx = _mm256_and_pd(_mm256_and_pd(inside(ux, umax), moves(mu)), per_cell(du));
                let gy = _mm256_and_pd(_mm256_and_pd(inside(vy, vmax), moves(mv)), per_cell(dv));
                let gz = _mm256_and_pd(_mm256_and_pd(inside(wz, wmax), moves(mw)), per_cell(dw));
                let gz = _mm256_blendv_pd(gz, _mm256_set1_pd(1.0), above);
                let (ox, oy, oz) = (store(gx), store(gy), store(gz));
                for j in 0..4 {
                    g[i + j] = DVec3::new(ox[j], oy[j], oz[j]);
                }
            }
            i += 4;
        }
        i
    }
}
