//! An exact Euclidean signed distance field of the obstacles of a height map, sampled on a 3D
//! voxel grid and read back by trilinear interpolation (value and analytic gradient).
//!
//! Voxels are cubes of the map's cell size. A voxel is occupied when any of it lies below the
//! surface of its column and the column is not bare ground (conservative: roofs read up to a
//! voxel higher than they are, never lower), so the flat ground the actor walks
//! on is *not* an obstacle here: the planner adds the ground and the map border itself where it
//! wants them (obstacle cost) and leaves them out where it does not (line-of-sight cost).
//! Off-map cells are occupied at every height. The squared distances are computed exactly by
//! the separable lower-envelope transform of Felzenszwalb & Huttenlocher (2012), once for the
//! free space and once for the occupied space, so the field is signed: positive outside,
//! negative inside, zero on the surface (half a voxel from the voxel centres).

mod batch;

use crate::{DVec3, HeightMap, ObjectClass};

/// Signed distance to the nearest obstacle, in metres, on a voxel grid over a height map.
#[derive(Clone, Debug)]
pub struct DistanceField {
    cols: usize,
    rows: usize,
    levels: usize,
    cell: f64,
    /// 1 / `cell` when `cell` is a power of two, where multiplying by it gives the bits of
    /// dividing by `cell` (both round the same exact value): the lookups below divide by
    /// the cell six times, and a division costs several multiplications. 0 otherwise.
    inv_pow2: f64,
    /// Signed distance at voxel centres, index `(k * rows + ys) * cols + c` with `ys` counted
    /// from the south edge.
    data: Vec<f32>,
}

const INF: f32 = 1e20;

/// How far, in cells, the field may overstate the exact clearance of
/// `collision::obstacle_distance` (a test measures it on every built-in world): the voxel
/// occupancy is conservative, so what is left is the trilinear interpolation rounding edges
/// and corners: measured at most 0.41 cells (0.76 before occupancy was made conservative,
/// and 2.3 m on bigmap's hills, whose low cells the field did not see at all).
pub const DF_OVERSTATEMENT: f64 = 0.5;

impl DistanceField {
    /// Builds the field for `map`, with voxel levels up to `headroom` metres above the tallest
    /// obstacle. Above that the field grows linearly with height, which is exact enough for a
    /// cost that is zero beyond a few metres of clearance.
    pub fn new(map: &HeightMap, headroom: f64) -> DistanceField {
        let (rows, cols, s) = (map.rows(), map.cols(), map.cell());
        let levels = (((map.max_height() + headroom.max(s)) / s).ceil() as usize).max(2);
        let n = rows * cols * levels;
        let mut occupied = vec![false; n];
        for r in 0..rows {
            let ys = rows - 1 - r;
            for c in 0..cols {
                let off = map.class(r, c) == ObjectClass::OffMap;
                let h = map.h(r, c);
                if !off && h <= 0.0 {
                    continue;
                }
                for k in 0..levels {
                    // A voxel that the column fills even partly is occupied, so the field
                    // never sees through a column lower than half a voxel (gentle hills)
                    // and never puts a roof lower than it is.
                    let z_bottom = k as f64 * s;
                    if off || z_bottom < h {
                        occupied[(k * rows + ys) * cols + c] = true;
                    }
                }
            }
        }
        let outside = squared_edt(&occupied, true, cols, rows, levels);
        let inside = squared_edt(&occupied, false, cols, rows, levels);
        let half = 0.5 * s as f32;
        let sf = s as f32;
        let data = (0..n)
            .map(|i| {
                if occupied[i] {
                    -(inside[i].sqrt() * sf - half)
                } else if outside[i] >= INF * 0.5 {
                    // No obstacle anywhere: a large but finite clearance.
                    1e6
                } else {
                    outside[i].sqrt() * sf - half
                }
            })
            .collect();
        let pow2 = s.is_normal() && s.to_bits() & ((1u64 << 52) - 1) == 0;
        DistanceField { cols, rows, levels, cell: s, inv_pow2: if pow2 { 1.0 / s } else { 0.0 }, data }
    }

    /// Height in metres of the highest voxel centre the field stores.
    pub fn top(&self) -> f64 {
        (self.levels as f64 - 0.5) * self.cell
    }

    /// `x / cell`, exactly: by the multiplication when `POW2` (the caller has checked
    /// `inv_pow2`), so that neither path computes both and selects.
    #[inline(always)]
    fn per_cell<const POW2: bool>(&self, x: f64) -> f64 {
        if POW2 { x * self.inv_pow2 } else { x / self.cell }
    }

    /// The eight voxel samples around `p` and its fractional position between them, shared by
    /// both lookups so they read the field the same way.
    #[inline(always)]
    fn corners<const POW2: bool>(&self, p: DVec3) -> Corners {
        let (ux, vy) = (self.per_cell::<POW2>(p.x) - 0.5, self.per_cell::<POW2>(p.y) - 0.5);
        let u = ux.clamp(0.0, (self.cols - 1) as f64);
        let v = vy.clamp(0.0, (self.rows - 1) as f64);
        let wz = self.per_cell::<POW2>(p.z) - 0.5;
        let wmax = (self.levels - 1) as f64;
        let w = wz.clamp(0.0, wmax);
        let (c0, fu) = split(u, self.cols);
        let (r0, fv) = split(v, self.rows);
        let (k0, fw) = split(w, self.levels);
        // The upper neighbour along each axis is one voxel on, except on a grid one voxel
        // thick, where it is the same voxel. The eight samples are read from one base index
        // and three strides: this lookup is CHOMP's inner loop.
        let moves = [c0 + 1 < self.cols, r0 + 1 < self.rows, k0 + 1 < self.levels];
        let sx = moves[0] as usize;
        let sy = if moves[1] { self.cols } else { 0 };
        let sz = if moves[2] { self.rows * self.cols } else { 0 };
        let base = (k0 * self.rows + r0) * self.cols + c0;
        // All eight lie in one slice, from the base to the farthest (the last one read).
        let d = &self.data[base..=base + sx + sy + sz];
        let at = |i: usize| d[i] as f64;
        Corners { d: [at(0), at(sx), at(sy), at(sx + sy), at(sz), at(sx + sz), at(sy + sz), at(sx + sy + sz)], f: [fu, fv, fw], ux, vy, wz, wmax, moves }
    }

    /// Signed distance (m) from `p` to the nearest obstacle: positive in free space.
    #[inline]
    pub fn distance(&self, p: DVec3) -> f64 {
        if self.inv_pow2 != 0.0 { self.distance_in::<true>(p) } else { self.distance_in::<false>(p) }
    }

    #[inline(always)]
    fn distance_in<const POW2: bool>(&self, p: DVec3) -> f64 {
        // The value of `distance_and_gradient` without the gradient, with the same
        // arithmetic in the same order, so the two agree bit for bit (a test holds them).
        let Corners { d: [d000, d100, d010, d110, d001, d101, d011, d111], f: [fu, fv, fw], wz, wmax, .. } = self.corners::<POW2>(p);
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let x00 = lerp(d000, d100, fu);
        let x10 = lerp(d010, d110, fu);
        let x01 = lerp(d001, d101, fu);
        let x11 = lerp(d011, d111, fu);
        let y0 = lerp(x00, x10, fv);
        let y1 = lerp(x01, x11, fv);
        let mut d = lerp(y0, y1, fw);
        if wz > wmax {
            d += (wz - wmax) * self.cell;
        }
        d
    }

    /// Signed distance and its gradient (∂d/∂x, ∂d/∂y, ∂d/∂z) at `p`, from the trilinear
    /// interpolant of the voxel samples. Points beyond the map edge read the nearest edge
    /// voxel; points above the top level add their height above it.
    pub fn distance_and_gradient(&self, p: DVec3) -> (f64, DVec3) {
        if self.inv_pow2 != 0.0 { self.distance_and_gradient_in::<true>(p) } else { self.distance_and_gradient_in::<false>(p) }
    }

    #[inline(always)]
    fn distance_and_gradient_in<const POW2: bool>(&self, p: DVec3) -> (f64, DVec3) {
        let s = self.cell;
        let Corners { d: [d000, d100, d010, d110, d001, d101, d011, d111], f: [fu, fv, fw], ux, vy, wz, wmax, moves: [mu, mv, mw] } = self.corners::<POW2>(p);
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let x00 = lerp(d000, d100, fu);
        let x10 = lerp(d010, d110, fu);
        let x01 = lerp(d001, d101, fu);
        let x11 = lerp(d011, d111, fu);
        let y0 = lerp(x00, x10, fv);
        let y1 = lerp(x01, x11, fv);
        let mut d = lerp(y0, y1, fw);
        // Derivatives of the interpolant with respect to the (unclamped) index coordinates.
        let inside_u = ux >= 0.0 && ux <= (self.cols - 1) as f64;
        let inside_v = vy >= 0.0 && vy <= (self.rows - 1) as f64;
        let inside_w = wz >= 0.0 && wz <= wmax;
        let du = {
            let a = lerp(d100 - d000, d110 - d010, fv);
            let b = lerp(d101 - d001, d111 - d011, fv);
            lerp(a, b, fw)
        };
        let dv = {
            let a = lerp(d010 - d000, d110 - d100, fu);
            let b = lerp(d011 - d001, d111 - d101, fu);
            lerp(a, b, fw)
        };
        let dw = y1 - y0;
        let mut g = DVec3::new(if inside_u && mu { self.per_cell::<POW2>(du) } else { 0.0 }, if inside_v && mv { self.per_cell::<POW2>(dv) } else { 0.0 }, if inside_w && mw { self.per_cell::<POW2>(dw) } else { 0.0 });
        if wz > wmax {
            d += (wz - wmax) * s;
            g.z = 1.0;
        }
        (d, g)
    }
}

/// What [`DistanceField::corners`] reads around a point.
struct Corners {
    /// Samples d000, d100, d010, d110, d001, d101, d011, d111 (x fastest).
    d: [f64; 8],
    /// Fractions along x, y, z between the samples.
    f: [f64; 3],
    /// Unclamped index coordinates along x and y.
    ux: f64,
    vy: f64,
    /// Unclamped height index and the top level's index.
    wz: f64,
    wmax: f64,
    /// Whether the upper samples differ from the lower ones along x, y, z (not at an edge).
    moves: [bool; 3],
}

#[inline]
fn split(x: f64, n: usize) -> (usize, f64) {
    // x is clamped to [0, n − 1] by the callers, where truncation is the floor: the cast
    // avoids a libm call (5 % of a CHOMP-heavy run) and gives the same index.
    debug_assert!(x >= 0.0 || x.is_nan());
    let i = (x as usize).min(n.saturating_sub(2));
    (i, x - i as f64)
}

/// Squared Euclidean distance (in voxels²) from every voxel to the nearest voxel whose
/// `occupied` flag equals `target`.
fn squared_edt(occupied: &[bool], target: bool, nx: usize, ny: usize, nz: usize) -> Vec<f32> {
    let mut d: Vec<f32> = occupied.iter().map(|&o| if o == target { 0.0 } else { INF }).collect();
    let longest = nx.max(ny).max(nz);
    let mut f = vec![0f32; longest];
    let mut out = vec![0f32; longest];
    let mut v = vec![0usize; longest];
    let mut z = vec![0f32; longest + 1];
    // Along x. The input is still 0 or INF, so each row's transform is the squared distance
    // to its nearest target voxel, found by two scans (the same bits as the envelope's, see
    // `edt_1d_binary`).
    for k in 0..nz {
        for y in 0..ny {
            let base = (k * ny + y) * nx;
            f[..nx].copy_from_slice(&d[base..base + nx]);
            edt_1d_binary(&f[..nx], &mut out[..nx], &mut v, &mut z);
            d[base..base + nx].copy_from_slice(&out[..nx]);
        }
    }
    // Along y.
    for k in 0..nz {
        for x in 0..nx {
            for y in 0..ny {
                f[y] = d[(k * ny + y) * nx + x];
            }
            edt_1d(&f[..ny], &mut out[..ny], &mut v, &mut z);
            for y in 0..ny {
                d[(k * ny + y) * nx + x] = out[y];
            }
        }
    }
    // Along z.
    for y in 0..ny {
        for x in 0..nx {
            for k in 0..nz {
                f[k] = d[(k * ny + y) * nx + x];
            }
            edt_1d(&f[..nz], &mut out[..nz], &mut v, &mut z);
            for k in 0..nz {
                d[(k * ny + y) * nx + x] = out[k];
            }
        }
    }
    d
}

/// Rows up to this long get the exact shortcuts below: their squared distances and the
/// envelope's intersections, (q + p)/2, are exact in f32 (q² < 2²⁴).
const EXACT_ROW: usize = 4096;

/// [`edt_1d`] of a row whose every value is 0 or INF (the first pass): the squared distance
/// to the nearest 0, INF where there is none. The envelope's choice among the zeros is a
/// nearest one (its breakpoints (q + p)/2 are exact on such rows), so this gives its bits;
/// a test holds them equal. Longer rows take the envelope.
fn edt_1d_binary(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    if n > EXACT_ROW {
        return edt_1d(f, out, v, z);
    }
    // Forward: the distance to the nearest zero at or before q.
    let mut last: Option<usize> = None;
    for q in 0..n {
        if f[q] < INF {
            last = Some(q);
        }
        out[q] = match last {
            Some(p) => {
                let dq = q as f32 - p as f32;
                dq * dq
            }
            None => INF,
        };
    }
    // Backward: a nearer zero after q.
    let mut next: Option<usize> = None;
    for q in (0..n).rev() {
        if f[q] < INF {
            next = Some(q);
        }
        if let Some(p) = next {
            let dq = p as f32 - q as f32;
            let d = dq * dq;
            if d < out[q] {
                out[q] = d;
            }
        }
    }
}

/// One-dimensional squared distance transform of a sampled function (lower envelope of
/// parabolas), Felzenszwalb & Huttenlocher. `out[q] = min_p (q − p)² + f[p]`.
fn edt_1d(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    // A row of zeros (free space far from any obstacle, or the inside transform above the
    // roofs) is its own transform: every q has its own parabola at 0.
    if n <= EXACT_ROW && f.iter().all(|&x| x == 0.0) {
        out.fill(0.0);
        return;
    }
    edt_1d_envelope(f, out, v, z);
}

/// [`edt_1d`] by the lower envelope itself, for every row.
fn edt_1d_envelope(f: &[f32], out: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    // Skip parabolas at infinity: they never form part of the envelope.
    let mut k: isize = -1;
    for q in 0..n {
        if f[q] >= INF {
            continue;
        }
        if k < 0 {
            k = 0;
            v[0] = q;
            z[0] = -INF;
            z[1] = INF;
            continue;
        }
        loop {
            let p = v[k as usize];
            let s = ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q as f32 - p as f32));
            if s <= z[k as usize] {
                k -= 1;
                if k < 0 {
                    break;
                }
            } else {
                k += 1;
                v[k as usize] = q;
                z[k as usize] = s;
                z[k as usize + 1] = INF;
                break;
            }
        }
        if k < 0 {
            k = 0;
            v[0] = q;
            z[0] = -INF;
            z[1] = INF;
        }
    }
    if k < 0 {
        out.iter_mut().for_each(|o| *o = INF);
        return;
    }
    let mut j = 0usize;
    for (q, o) in out.iter_mut().enumerate().take(n) {
        while z[j + 1] < q as f32 {
            j += 1;
        }
        let p = v[j];
        let dq = q as f32 - p as f32;
        *o = dq * dq + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_shortcuts_give_the_envelopes_bits() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n_max = 300;
        let (mut v, mut z) = (vec![0usize; n_max], vec![0f32; n_max + 1]);
        let (mut a, mut b) = (vec![0f32; n_max], vec![0f32; n_max]);
        for trial in 0..2000 {
            let n = rng.random_range(1..n_max);
            // Rows of 0 and INF at every density, all-INF and all-zero ones included.
            let p = [0.0, 1.0, 0.5, 0.02, 0.98][trial % 5];
            let f: Vec<f32> = (0..n).map(|_| if rng.random_bool(p) { 0.0 } else { INF }).collect();
            edt_1d_envelope(&f, &mut a[..n], &mut v, &mut z);
            edt_1d_binary(&f, &mut b[..n], &mut v, &mut z);
            assert_eq!(a[..n].iter().map(|x| x.to_bits()).collect::<Vec<_>>(), b[..n].iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "{f:?}");
            edt_1d(&f, &mut b[..n], &mut v, &mut z);
            assert_eq!(a[..n].iter().map(|x| x.to_bits()).collect::<Vec<_>>(), b[..n].iter().map(|x| x.to_bits()).collect::<Vec<_>>(), "{f:?}");
        }
    }

    #[test]
    fn distance_to_a_block_matches_geometry() {
        let mut m = HeightMap::flat(40, 40, 1.0);
        // A block 10 m tall covering x in [10, 20), y in [10, 20).
        m.fill_rect(10.0, 10.0, 20.0, 20.0, 10.0, ObjectClass::Building);
        let df = DistanceField::new(&m, 8.0);
        // 5 m east of the east face, at mid height.
        let d = df.distance(DVec3::new(25.0, 15.0, 5.0));
        assert!((d - 5.0).abs() < 0.3, "{d}");
        // Diagonal from the corner (20, 20) at 3 m, 4 m: distance 5.
        let d = df.distance(DVec3::new(23.0, 24.0, 5.0));
        assert!((d - 5.0).abs() < 0.3, "{d}");
        // Above the roof by 4 m.
        let d = df.distance(DVec3::new(15.0, 15.0, 14.0));
        assert!((d - 4.0).abs() < 0.3, "{d}");
        // Inside the block: negative, about −2 m from the nearest face.
        let d = df.distance(DVec3::new(12.0, 15.0, 5.0));
        assert!(d < -1.5 && d > -2.5, "{d}");
        // The ground is not an obstacle.
        let d = df.distance(DVec3::new(35.0, 35.0, 0.2));
        assert!(d > 10.0, "{d}");
    }

    #[test]
    fn distance_is_the_value_of_distance_and_gradient_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut m = HeightMap::flat(30, 40, 0.5);
        m.fill_rect(5.0, 5.0, 9.0, 8.0, 3.3, ObjectClass::Building);
        let df = DistanceField::new(&m, 4.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for _ in 0..20_000 {
            let p = DVec3::new(rng.random_range(-2.0..22.0), rng.random_range(-2.0..17.0), rng.random_range(-1.0..12.0));
            assert_eq!(df.distance(p).to_bits(), df.distance_and_gradient(p).0.to_bits(), "{p:?}");
        }
    }

    /// The batched lookups against the scalar ones, bit for bit: points on, off and above
    /// the map, on a power-of-two cell (the multiplication path) and an odd one (division),
    /// a grid one voxel thick along x, point counts that leave a remainder, and NaN.
    #[test]
    fn batched_lookups_give_the_scalar_bits() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        for (rows, cols, cell) in [(30, 40, 0.5), (25, 33, 0.7), (12, 1, 1.0), (1, 9, 2.0)] {
            let mut m = HeightMap::flat(rows, cols, cell);
            let (w, h) = (m.width_m(), m.depth_m());
            m.fill_rect(0.2 * w, 0.3 * h, 0.5 * w, 0.6 * h, 3.3, ObjectClass::Building);
            m.fill_rect(0.6 * w, 0.1 * h, 0.9 * w, 0.4 * h, 1.1, ObjectClass::Tree);
            let df = DistanceField::new(&m, 4.0);
            for n in [0, 1, 3, 4, 7, 64, 2001] {
                let mut ps: Vec<DVec3> = (0..n).map(|_| DVec3::new(rng.random_range(-0.2 * w..1.2 * w), rng.random_range(-0.2 * h..1.2 * h), rng.random_range(-1.0..df.top() + 3.0))).collect();
                if n > 5 {
                    ps[5].y = f64::NAN;
                }
                let mut d = vec![0.0; n];
                let mut dg = vec![0.0; n];
                let mut g = vec![DVec3::ZERO; n];
                df.distances(&ps, &mut d);
                df.distances_and_gradients(&ps, &mut dg, &mut g);
                for (i, p) in ps.iter().enumerate() {
                    let (sd, sg) = df.distance_and_gradient(*p);
                    assert_eq!(d[i].to_bits(), df.distance(*p).to_bits(), "value at {p:?}");
                    assert_eq!(dg[i].to_bits(), sd.to_bits(), "value with gradient at {p:?}");
                    assert_eq!([g[i].x.to_bits(), g[i].y.to_bits(), g[i].z.to_bits()], [sg.x.to_bits(), sg.y.to_bits(), sg.z.to_bits()], "gradient at {p:?}");
                }
            }
        }
    }

    #[test]
    fn gradient_points_away_from_obstacle() {
        let mut m = HeightMap::flat(40, 40, 1.0);
        m.fill_rect(10.0, 10.0, 20.0, 20.0, 10.0, ObjectClass::Building);
        let df = DistanceField::new(&m, 8.0);
        let (_, g) = df.distance_and_gradient(DVec3::new(23.3, 15.2, 4.1));
        assert!(g.x > 0.8 && g.y.abs() < 0.2, "{g}");
        let (_, g) = df.distance_and_gradient(DVec3::new(15.2, 23.7, 4.1));
        assert!(g.y > 0.8 && g.x.abs() < 0.2, "{g}");
    }

    /// The field against the exact box geometry on every built-in world: it may overstate
    /// the clearance by at most [`DF_OVERSTATEMENT`] cells (corners and roofs that are not on
    /// a voxel boundary), which is what the planner subtracts.
    #[test]
    fn field_agrees_with_the_exact_geometry_on_every_builtin_world() {
        use rand::{Rng, SeedableRng};
        for name in crate::generate::builtin_names() {
            let world = crate::generate::builtin(name).unwrap();
            let map = &world.map;
            let df = DistanceField::new(map, 10.0);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let (mut over, mut under) = (0.0f64, 0.0f64);
            let top = map.max_height() + 4.0;
            let mut n = 0;
            while n < 4000 {
                let p = DVec3::new(rng.random_range(0.0..map.width_m()), rng.random_range(0.0..map.depth_m()), rng.random_range(0.0..top));
                let exact = crate::collision::obstacle_distance(map, p, 6.0);
                // Near obstacles is where it matters (the planner's costs vanish beyond).
                if exact <= 0.0 || exact >= 5.0 {
                    continue;
                }
                n += 1;
                let d = df.distance(p);
                over = over.max(d - exact);
                under = under.max(exact - d);
            }
            eprintln!("{name}: field overstates by at most {over:.3} m, understates by at most {under:.3} m (cell {} m)", map.cell());
            assert!(over <= DF_OVERSTATEMENT * map.cell(), "{name}: the field overstates clearance by {over} m");
            // The simulator bounds its exact clearance search by the field plus two cells.
            assert!(under < 2.0 * map.cell(), "{name}: the field understates clearance by {under} m");
        }
    }
}
