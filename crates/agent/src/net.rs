//! The Q-network (paper §III-D, Fig. 3): three fully connected lanes — map, shot, count —
//! concatenated into one lane that ends in the 4 Q-values, ReLU after every layer but the
//! last. Inputs (see [`State`]):
//!
//! - map: the 24×24 heading-aligned height crop, grey level / 255, so 0 = ground and 1 =
//!   51 m (255 levels of 0.2 m); row-major, row 0 farthest ahead;
//! - shot: the current shot as a one-hot vector in action order (back, front, left, right);
//! - count: the repetition count c over the episode length, in [0, 1]; a network built
//!   with `motion_state` (not the paper's) reads the observation's motion after it, in the
//!   same lane ([`cinedrone_sim::MOTION_LEN`] more inputs), and a saved network says which it
//!   is by that lane's width.
//!
//! Weights are initialised as PyTorch's `nn.Linear` does (weight and bias uniform in
//! ±1/√fan_in) from the run's own seeded generator, and parameters get fixed ids (their
//! order in the network), so the same seed gives the same network and a saved optimiser
//! state finds its parameters again after a reload.

use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use cinedrone_sim::{MOTION_LATERAL, MOTION_LEN, Observation, Shot};
use cinedrone_world::crop::{CROP_CELLS, CROP_SIZE};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::AgentConfig;

/// Number of actions (shot modes).
pub const ACTIONS: usize = 4;

/// The compact form of an [`Observation`] the agent stores and feeds to the network.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// Height crop, grey levels (0.2 m each).
    pub crop: [u8; CROP_CELLS],
    /// Current shot, as its action index.
    pub shot: u8,
    /// Repetition count over the episode length, in [0, 1].
    pub count_norm: f32,
    /// The observation's motion (`Observation::motion`); read only by networks built with
    /// `motion_state`.
    pub motion: [f32; MOTION_LEN],
}

impl State {
    /// The state of the world mirrored about the actor's path: crop columns reversed (the
    /// crop's left is the actor's left) and the left and right shots swapped.
    pub fn mirrored(&self) -> State {
        let mut crop = self.crop;
        for row in crop.chunks_mut(CROP_SIZE) {
            row.reverse();
        }
        let mut motion = self.motion;
        for k in MOTION_LATERAL {
            motion[k] = -motion[k];
        }
        State { crop, shot: mirror_action(self.shot), count_norm: self.count_norm, motion }
    }

    /// A state without motion (all zero), as the paper's network sees every state.
    pub fn new(crop: [u8; CROP_CELLS], shot: u8, count_norm: f32) -> State {
        State { crop, shot, count_norm, motion: [0.0; MOTION_LEN] }
    }

    /// The count lane's inputs, `width` of them: the count, then the motion.
    pub(crate) fn count_inputs(&self, width: usize) -> impl Iterator<Item = f32> + '_ {
        std::iter::once(self.count_norm).chain(self.motion.iter().copied()).chain(std::iter::repeat(0.0)).take(width)
    }
}

/// The action that mirrors `a` left–right: left ↔ right, back and front unchanged.
pub fn mirror_action(a: u8) -> u8 {
    match Shot::try_from(a as usize) {
        Ok(Shot::Left) => Shot::Right.index() as u8,
        Ok(Shot::Right) => Shot::Left.index() as u8,
        _ => a,
    }
}

impl From<&Observation> for State {
    fn from(o: &Observation) -> State {
        State { crop: o.crop, shot: o.shot.index() as u8, count_norm: o.count_norm, motion: o.motion }
    }
}

/// Layer sizes of a network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetShape {
    /// Widths of the map lane, input first (576, ...).
    pub map: Vec<usize>,
    /// Widths of the shot lane, input first (4, ...).
    pub shot: Vec<usize>,
    /// Widths of the count lane, input first (1, or 1 + MOTION_LEN with `motion_state`, ...).
    pub count: Vec<usize>,
    /// Widths of the joint lane, concatenation first, 4 last.
    pub joint: Vec<usize>,
}

impl NetShape {
    /// The shape `cfg` asks for.
    pub fn of(cfg: &AgentConfig) -> NetShape {
        let lane = |input: usize, hidden: &[usize]| std::iter::once(input).chain(hidden.iter().copied()).collect::<Vec<_>>();
        let map = lane(CROP_CELLS, &cfg.map_hidden);
        let shot = lane(ACTIONS, &cfg.shot_hidden);
        let count = lane(if cfg.motion_state { 1 + MOTION_LEN } else { 1 }, &cfg.count_hidden);
        let cat = map.last().unwrap() + shot.last().unwrap() + count.last().unwrap();
        let mut joint = lane(cat, &cfg.joint_hidden);
        joint.push(ACTIONS);
        NetShape { map, shot, count, joint }
    }

    /// Trainable parameters in all.
    pub fn num_params(&self) -> usize {
        [&self.map, &self.shot, &self.count, &self.joint].iter().flat_map(|l| l.windows(2).map(|w| w[0] * w[1] + w[1])).sum()
    }
}

/// The DQN. Tensor names on disk: `map.0.weight`, `map.0.bias`, ..., `joint.2.bias`.
#[derive(Module, Debug)]
pub struct QNet {
    /// Map lane.
    pub map: Vec<Linear>,
    /// Shot lane.
    pub shot: Vec<Linear>,
    /// Count lane.
    pub count: Vec<Linear>,
    /// Joint lane; its last layer gives the Q-values.
    pub joint: Vec<Linear>,
}

/// One linear layer with PyTorch's default initialisation, parameters numbered `id`, `id+1`.
fn linear(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, id: &mut u64, device: &Device) -> Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    let mut uniform = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect::<Vec<f32>>();
    // burn stores a linear weight as [d_in, d_out] (PyTorch: [d_out, d_in]); drawing in
    // PyTorch's order and transposing keeps the same numbers at the same PyTorch indices.
    let w_pt = uniform(d_in * d_out);
    let mut w = vec![0.0f32; d_in * d_out];
    for o in 0..d_out {
        for i in 0..d_in {
            w[i * d_out + o] = w_pt[o * d_in + i];
        }
    }
    let b = uniform(d_out);
    let mut weight = Param::from_data(TensorData::new(w, [d_in, d_out]), device);
    weight.id = ParamId::from(*id);
    let mut bias = Param::from_data(TensorData::new(b, [d_out]), device);
    bias.id = ParamId::from(*id + 1);
    *id += 2;
    Linear { weight, bias: Some(bias) }
}

impl QNet {
    /// The on-disk name of the first tensor holding a NaN or an infinity, if any.
    pub fn non_finite_tensor(&self) -> Option<String> {
        let finite = |d: TensorData| d.iter::<f32>().all(f32::is_finite);
        for (lane, layers) in [("map", &self.map), ("shot", &self.shot), ("count", &self.count), ("joint", &self.joint)] {
            for (k, l) in layers.iter().enumerate() {
                if !finite(l.weight.val().into_data()) {
                    return Some(format!("{lane}.{k}.weight"));
                }
                if let Some(b) = &l.bias
                    && !finite(b.val().into_data())
                {
                    return Some(format!("{lane}.{k}.bias"));
                }
            }
        }
        None
    }

    /// A freshly initialised network of `shape` on `device`, weights drawn from `seed`.
    pub fn new(shape: &NetShape, seed: u64, device: &Device) -> QNet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut id = 1u64;
        let mut lane = |w: &[usize]| w.windows(2).map(|p| linear(p[0], p[1], &mut rng, &mut id, device)).collect::<Vec<_>>();
        let map = lane(&shape.map);
        let shot = lane(&shape.shot);
        let count = lane(&shape.count);
        let joint = lane(&shape.joint);
        QNet { map, shot, count, joint }
    }

    /// The layer sizes of this network.
    pub fn shape(&self) -> NetShape {
        let lane = |l: &[Linear]| {
            let mut v = vec![];
            for (k, layer) in l.iter().enumerate() {
                let [i, o] = layer.weight.val().dims();
                if k == 0 {
                    v.push(i);
                }
                v.push(o);
            }
            v
        };
        NetShape { map: lane(&self.map), shot: lane(&self.shot), count: lane(&self.count), joint: lane(&self.joint) }
    }

    /// Q-values `[batch, 4]` for inputs `map [batch, 576]`, `shot [batch, 4]`, `count
    /// [batch, count lane width]`.
    pub fn forward(&self, map: Tensor<2>, shot: Tensor<2>, count: Tensor<2>) -> Tensor<2> {
        let lane = |layers: &[Linear], mut x: Tensor<2>| {
            for l in layers {
                x = relu(l.forward(x));
            }
            x
        };
        let mut x = Tensor::cat(vec![lane(&self.map, map), lane(&self.shot, shot), lane(&self.count, count)], 1);
        let n = self.joint.len();
        for (k, l) in self.joint.iter().enumerate() {
            x = l.forward(x);
            if k + 1 < n {
                x = relu(x);
            }
        }
        x
    }

    /// Q-values `[batch, 4]` of a batch of states.
    pub fn forward_states(&self, states: &[&State], device: &Device) -> Tensor<2> {
        let width = self.count.first().map_or(1, |l| l.weight.val().dims()[0]);
        let (map, shot, count) = encode(states, width, device);
        self.forward(map, shot, count)
    }

    /// The Q-values of one state.
    pub fn q_values(&self, s: &State, device: &Device) -> [f32; ACTIONS] {
        let v = self.forward_states(&[s], device).into_data().try_to_vec::<f32>().expect("f32 Q-values");
        [v[0], v[1], v[2], v[3]]
    }
}

/// A copy of a [`QNet`]'s weights for acting: the single-state forward pass in plain Rust,
/// without burn's per-operation overhead (see `cinedrone bench agent`). It agrees with
/// [`QNet::forward`] to float rounding (a test holds them to 1e-5).
///
/// The pass is compiled three times, for AVX-512, AVX2 and the x86-64 baseline, and the
/// widest the CPU has is chosen at run time, so one binary runs everywhere and uses the
/// vector units it finds. Every version does the same multiplies and adds in the same order
/// (Rust never fuses a multiply and an add on its own, and the vectors run across a layer's
/// outputs, not along a sum), so all three give the same bits (a test holds them equal). The
/// pass runs with denormals flushed, as training does.
#[derive(Clone, Debug)]
pub struct FastNet {
    pub(crate) lanes: [Vec<Dense>; 4],
    /// The widest layer, for the scratch buffers.
    pub(crate) width: usize,
}

/// Which compiled version of the forward pass to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// The x86-64 baseline (SSE2), or the portable code on other architectures.
    Baseline,
    /// AVX2 (x86-64).
    Avx2,
    /// AVX-512F (x86-64).
    Avx512,
}

impl Kernel {
    /// The widest kernel this CPU runs.
    pub fn best() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Kernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Kernel::Avx2;
            }
        }
        Kernel::Baseline
    }

    /// Whether this CPU runs the kernel.
    pub fn available(self) -> bool {
        match self {
            Kernel::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Its name, for benchmarks.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Baseline => "baseline",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }
}

#[derive(Clone, Debug)]
pub(crate) struct Dense {
    pub(crate) d_in: usize,
    pub(crate) d_out: usize,
    /// `[d_in, d_out]`, row-major (burn's layout).
    pub(crate) w: Vec<f32>,
    pub(crate) b: Vec<f32>,
}

impl Dense {
    /// `out = x·W + b`, accumulated row by row of W (an input at 0, frequent after a ReLU
    /// and on flat ground, costs nothing), ReLU'd when `relu`. `out` has `d_out` entries.
    /// Four rows are added per pass over `out`, each output still summed in row order, so
    /// the bits are those of one row at a time with a quarter of the loads and stores.
    #[inline(always)]
    fn forward(&self, x: &[f32], out: &mut [f32], relu: bool) {
        let n = self.d_out;
        let out = &mut out[..n];
        out.copy_from_slice(&self.b);
        let mut rows = [(0.0f32, &self.w[..0]); 4];
        let mut k = 0;
        for (row, &xi) in self.w.chunks_exact(n).zip(x.iter().take(self.d_in)) {
            if xi == 0.0 {
                continue;
            }
            rows[k] = (xi, row);
            k += 1;
            if k == 4 {
                let [(x0, w0), (x1, w1), (x2, w2), (x3, w3)] = rows;
                let (w0, w1, w2, w3) = (&w0[..n], &w1[..n], &w2[..n], &w3[..n]);
                for o in 0..n {
                    out[o] = out[o] + x0 * w0[o] + x1 * w1[o] + x2 * w2[o] + x3 * w3[o];
                }
                k = 0;
            }
        }
        for &(xi, row) in &rows[..k] {
            for (o, &w) in out.iter_mut().zip(row) {
                *o += xi * w;
            }
        }
        if relu {
            for o in out.iter_mut() {
                *o = o.max(0.0);
            }
        }
    }
}

/// The outputs of an explicit-vector layer, once its non-zero inputs are listed: tiles of
/// `Z` vectors of `$lanes` outputs held in registers while the listed inputs' rows stream
/// past (the widest tile that fits first, `$z` from widest to 1), the last outputs by
/// scalars. [`Dense::forward`]'s arithmetic: each output the bias plus `x[k]·W[k]` for the
/// listed inputs in order, a multiply then an add, so the same bits.
#[cfg(target_arch = "x86_64")]
macro_rules! output_tiles {
    ($feature:literal, $lanes:literal, [$($z:literal),+], $vec:ty, $load:ident, $store:ident, $set1:ident, $add:ident, $mul:ident, $max:ident, $zero:ident) => {
        /// `out[..d_out] = b + Σ x[k]·W[k]` over the `live` inputs, ReLU'd when `relu`.
        ///
        /// # Safety
        /// The CPU has the feature; every `live` index is below `d_in <= x.len()`,
        /// `out.len() >= d_out`, and the layer's weights are `d_in × d_out`.
        #[target_feature(enable = $feature)]
        #[inline]
        unsafe fn outputs(l: &Dense, x: &[f32], live: &[u32], out: &mut [f32], relu: bool) {
            let n = l.d_out;
            let mut o0 = 0;
            while n - o0 >= $lanes {
                let left = n - o0;
                // SAFETY: per the contract, and `o0 + lanes·Z <= n` for the tile chosen (the
                // last `$z` is 1, and `left >= lanes`).
                o0 += unsafe { $(if left >= $z * $lanes { tile::<$z>(l, x, live, o0, out, relu) } else)+ { unreachable!() } };
            }
            for (o, y) in out[..n].iter_mut().enumerate().skip(o0) {
                let mut v = l.b[o];
                for &k in live {
                    v += x[k as usize] * l.w[k as usize * n + o];
                }
                *y = if relu { v.max(0.0) } else { v };
            }
        }

        /// Outputs `o0..o0 + lanes·Z`. Returns `lanes·Z`.
        ///
        /// # Safety
        /// `o0 + lanes·Z <= d_out`, every `live` index below `d_in <= x.len()`,
        /// `out.len() >= d_out`.
        #[target_feature(enable = $feature)]
        #[inline]
        unsafe fn tile<const Z: usize>(l: &Dense, x: &[f32], live: &[u32], o0: usize, out: &mut [f32], relu: bool) -> usize {
            let n = l.d_out;
            // SAFETY: per the function's contract.
            unsafe {
                let mut acc: [$vec; Z] = std::array::from_fn(|z| $load(l.b.as_ptr().add(o0 + $lanes * z)));
                let wp = l.w.as_ptr().add(o0);
                for &k in live {
                    let k = k as usize;
                    let v = $set1(*x.get_unchecked(k));
                    let row = wp.add(k * n);
                    for (z, a) in acc.iter_mut().enumerate() {
                        *a = $add(*a, $mul(v, $load(row.add($lanes * z))));
                    }
                }
                for (z, a) in acc.iter().enumerate() {
                    let a = if relu { $max(*a, $zero()) } else { *a };
                    $store(out.as_mut_ptr().add(o0 + $lanes * z), a);
                }
            }
            $lanes * Z
        }
    };
}

/// The acting pass's layer for AVX-512, with explicit vectors: [`Dense::forward`]'s
/// arithmetic, so the same bits, but with the non-zero inputs listed first, 16 at a time by
/// a vector compress, and then up to 256 outputs held in registers while their rows stream
/// past ([`output_tiles`]). (LLVM kept `Dense::forward`'s outputs in memory, loading and
/// storing them once per four rows.)
#[cfg(target_arch = "x86_64")]
mod wide {
    use super::Dense;
    use std::arch::x86_64::*;

    /// Room [`forward`] needs in `live` beyond the layer's inputs.
    pub const LIVE_SLACK: usize = 16;

    /// `out[..d_out] = x·W + b` (ReLU'd when `relu`), `live` room for `d_in + LIVE_SLACK`
    /// indices.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub fn forward(l: &Dense, x: &[f32], out: &mut [f32], relu: bool, live: &mut [u32]) {
        let (d, n) = (l.d_in, l.d_out);
        assert!(x.len() >= d && out.len() >= n && live.len() >= d + LIVE_SLACK && l.w.len() == d * n && l.b.len() == n);
        // The non-zero inputs' indices, 16 inputs at a time: a compare, then the indices
        // where it holds packed to the front of a vector and stored at the list's end (the
        // lanes after them are overwritten by the next store, or lie in the slack). A
        // scalar loop was a fifth of the pass: each store waited on the last count.
        let mut count = 0;
        let mut k0 = 0;
        // SAFETY: the assertion bounds the loads (masked to the inputs) and the stores
        // (`count <= k0 < d`, so `count + 16 <= d + LIVE_SLACK`).
        unsafe {
            let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
            while k0 < d {
                let lanes: u16 = if d - k0 >= 16 { u16::MAX } else { (1u16 << (d - k0)) - 1 };
                let v = _mm512_maskz_loadu_ps(lanes, x.as_ptr().add(k0));
                // Not-equal is true for NaN, as `v != 0.0` is.
                let nonzero = _mm512_cmpneq_ps_mask(v, _mm512_setzero_ps()) & lanes;
                let idx = _mm512_add_epi32(iota, _mm512_set1_epi32(k0 as i32));
                _mm512_storeu_si512(live.as_mut_ptr().add(count).cast(), _mm512_maskz_compress_epi32(nonzero, idx));
                count += nonzero.count_ones() as usize;
                k0 += 16;
            }
        }
        // SAFETY: the assertion above; the listed indices are below `d`.
        unsafe { outputs(l, x, &live[..count], out, relu) }
    }

    output_tiles!("avx512f", 16, [16, 8, 4, 2, 1], __m512, _mm512_loadu_ps, _mm512_storeu_ps, _mm512_set1_ps, _mm512_add_ps, _mm512_mul_ps, _mm512_max_ps, _mm512_setzero_ps);
}

/// The acting pass's layer for AVX2, the plan of [`wide`] with 8-lane vectors: the non-zero
/// inputs listed first (a compare, then their indices packed by a permutation from a table,
/// AVX2 having no compress), then up to 64 outputs held in registers while the listed
/// inputs' rows stream past ([`output_tiles`]). The same bits as [`Dense::forward`]; the
/// gain is in the loads and stores of the outputs, which [`Dense::forward`] makes once per
/// four rows.
#[cfg(target_arch = "x86_64")]
mod narrow {
    use super::Dense;
    use std::arch::x86_64::*;

    /// Room [`forward`] needs in `live` beyond the layer's inputs.
    pub const LIVE_SLACK: usize = 8;

    /// For each 8-bit mask, the indices of its set bits, packed to the front.
    const PACK: [[u32; 8]; 256] = {
        let mut t = [[0u32; 8]; 256];
        let mut m = 0;
        while m < 256 {
            let (mut bit, mut n) = (0, 0);
            while bit < 8 {
                if m & (1 << bit) != 0 {
                    t[m][n] = bit as u32;
                    n += 1;
                }
                bit += 1;
            }
            m += 1;
        }
        t
    };

    /// `out[..d_out] = x·W + b` (ReLU'd when `relu`), `live` room for `d_in + LIVE_SLACK`
    /// indices.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub fn forward(l: &Dense, x: &[f32], out: &mut [f32], relu: bool, live: &mut [u32]) {
        let (d, n) = (l.d_in, l.d_out);
        assert!(x.len() >= d && out.len() >= n && live.len() >= d + LIVE_SLACK && l.w.len() == d * n && l.b.len() == n);
        let mut count = 0;
        let mut k0 = 0;
        // SAFETY: the assertion bounds the loads (full vectors only while 8 inputs are left)
        // and the stores (`count <= k0 < d`, so `count + 8 <= d + LIVE_SLACK`).
        unsafe {
            while d - k0 >= 8 {
                let v = _mm256_loadu_ps(x.as_ptr().add(k0));
                // Not-equal (unordered) is true for NaN, as `v != 0.0` is.
                let nonzero = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(v, _mm256_setzero_ps())) as usize;
                let pack = _mm256_loadu_si256(PACK[nonzero].as_ptr().cast());
                let idx = _mm256_add_epi32(pack, _mm256_set1_epi32(k0 as i32));
                _mm256_storeu_si256(live.as_mut_ptr().add(count).cast(), idx);
                count += nonzero.count_ones() as usize;
                k0 += 8;
            }
        }
        for (k, &v) in x.iter().enumerate().take(d).skip(k0) {
            if v != 0.0 {
                live[count] = k as u32;
                count += 1;
            }
        }
        // SAFETY: the assertion above; the listed indices are below `d`.
        unsafe { outputs(l, x, &live[..count], out, relu) }
    }

    output_tiles!("avx2", 8, [8, 4, 2, 1], __m256, _mm256_loadu_ps, _mm256_storeu_ps, _mm256_set1_ps, _mm256_add_ps, _mm256_mul_ps, _mm256_max_ps, _mm256_setzero_ps);
}

/// [`run_lane`]'s kernels: the portable [`Dense::forward`], [`narrow`] and [`wide`].
const PORTABLE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Runs a lane on the first `n` entries of `a`, leaving its output in `a`, and returns the
/// output's length. A function, not a closure, so that it is inlined into every kernel and
/// compiled with its features.
#[inline(always)]
fn run_lane<const V: u8>(layers: &[Dense], mut n: usize, relu_last: bool, a: &mut Vec<f32>, b: &mut Vec<f32>, live: &mut [u32]) -> usize {
    for (k, l) in layers.iter().enumerate() {
        let relu = relu_last || k + 1 < layers.len();
        match V {
            // SAFETY: `V` is `AVX512` only under `q_values_avx512`, where the CPU has
            // AVX-512F, and `AVX2` only under `q_values_avx2`, where it has AVX2.
            #[cfg(target_arch = "x86_64")]
            AVX512 => unsafe { wide::forward(l, &a[..n], b, relu, live) },
            #[cfg(target_arch = "x86_64")]
            AVX2 => unsafe { narrow::forward(l, &a[..n], b, relu, live) },
            _ => {
                let _ = &live;
                l.forward(&a[..n], b, relu)
            }
        }
        n = l.d_out;
        std::mem::swap(a, b);
    }
    n
}

impl FastNet {
    /// Copies the weights of `net`.
    pub fn of(net: &QNet) -> FastNet {
        let lane = |layers: &[Linear]| {
            layers
                .iter()
                .map(|l| {
                    let w = l.weight.val();
                    let [d_in, d_out] = w.dims();
                    let b = l.bias.as_ref().map(|b| b.val().into_data().try_to_vec::<f32>().expect("f32 bias")).unwrap_or_else(|| vec![0.0; d_out]);
                    Dense { d_in, d_out, w: w.into_data().try_to_vec::<f32>().expect("f32 weight"), b }
                })
                .collect::<Vec<_>>()
        };
        let lanes = [lane(&net.map), lane(&net.shot), lane(&net.count), lane(&net.joint)];
        let width = lanes.iter().flatten().map(|l| l.d_in.max(l.d_out)).max().unwrap_or(0).max(CROP_CELLS);
        FastNet { lanes, width }
    }

    /// The same weights as a burn [`QNet`] on `device`, parameters numbered as
    /// [`QNet::new`] numbers them (for saving, and for burn's forward pass).
    pub fn to_qnet(&self, device: &Device) -> QNet {
        let mut id = 1u64;
        let mut lane = |layers: &[Dense]| {
            layers
                .iter()
                .map(|l| {
                    let mut weight = Param::from_data(TensorData::new(l.w.clone(), [l.d_in, l.d_out]), device);
                    weight.id = ParamId::from(id);
                    let mut bias = Param::from_data(TensorData::new(l.b.clone(), [l.d_out]), device);
                    bias.id = ParamId::from(id + 1);
                    id += 2;
                    Linear { weight, bias: Some(bias) }
                })
                .collect::<Vec<_>>()
        };
        let map = lane(&self.lanes[0]);
        let shot = lane(&self.lanes[1]);
        let count = lane(&self.lanes[2]);
        let joint = lane(&self.lanes[3]);
        QNet { map, shot, count, joint }
    }

    /// The Q-values of one state, by the widest kernel this CPU runs.
    pub fn q_values(&self, s: &State) -> [f32; ACTIONS] {
        self.q_values_with(s, Kernel::best())
    }

    /// The Q-values of one state by `kernel` (the baseline if the CPU lacks it).
    pub fn q_values_with(&self, s: &State, kernel: Kernel) -> [f32; ACTIONS] {
        let _flush = crate::denormals::FlushDenormals::new(true);
        match kernel {
            // SAFETY: each arm runs only where the CPU reports the features it was compiled
            // for.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 if kernel.available() => unsafe { self.q_values_avx512(s) },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 if kernel.available() => unsafe { self.q_values_avx2(s) },
            _ => self.q_values_portable::<PORTABLE>(s),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn q_values_avx512(&self, s: &State) -> [f32; ACTIONS] {
        self.q_values_portable::<AVX512>(s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn q_values_avx2(&self, s: &State) -> [f32; ACTIONS] {
        self.q_values_portable::<AVX2>(s)
    }

    /// The pass itself, inlined into each kernel so each is compiled for its features.
    /// `V`: the layers run by [`wide::forward`] (AVX-512), [`narrow::forward`] (AVX2) or
    /// [`Dense::forward`].
    #[inline(always)]
    fn q_values_portable<const V: u8>(&self, s: &State) -> [f32; ACTIONS] {
        // Two scratch buffers the layers ping-pong between, the concatenation of the three
        // lanes' outputs, and room for the list of a layer's non-zero inputs.
        let mut a = vec![0.0f32; self.width];
        let mut b = vec![0.0f32; self.width];
        let mut cat = vec![0.0f32; self.width];
        #[cfg(target_arch = "x86_64")]
        let mut live = vec![0u32; if V == PORTABLE { 0 } else { self.width + wide::LIVE_SLACK.max(narrow::LIVE_SLACK) }];
        #[cfg(not(target_arch = "x86_64"))]
        let mut live: Vec<u32> = vec![];
        for (x, &g) in a.iter_mut().zip(&s.crop) {
            *x = g as f32 / 255.0;
        }
        let mut m = run_lane::<V>(&self.lanes[0], CROP_CELLS, true, &mut a, &mut b, &mut live);
        cat[..m].copy_from_slice(&a[..m]);
        a[..ACTIONS].fill(0.0);
        a[s.shot as usize % ACTIONS] = 1.0;
        let n = run_lane::<V>(&self.lanes[1], ACTIONS, true, &mut a, &mut b, &mut live);
        cat[m..m + n].copy_from_slice(&a[..n]);
        m += n;
        let width = self.lanes[2].first().map_or(1, |l| l.d_in);
        for (x, v) in a.iter_mut().zip(s.count_inputs(width)) {
            *x = v;
        }
        let n = run_lane::<V>(&self.lanes[2], width, true, &mut a, &mut b, &mut live);
        cat[m..m + n].copy_from_slice(&a[..n]);
        m += n;
        std::mem::swap(&mut a, &mut cat);
        run_lane::<V>(&self.lanes[3], m, false, &mut a, &mut b, &mut live);
        [a[0], a[1], a[2], a[3]]
    }
}

/// The network's input tensors for a batch of states: map `[b, 576]` (grey / 255), shot
/// `[b, 4]` (one-hot), count `[b, count_width]` (the count, then the motion if the lane is
/// that wide).
pub fn encode(states: &[&State], count_width: usize, device: &Device) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
    let b = states.len();
    let mut map = Vec::with_capacity(b * CROP_CELLS);
    let mut shot = vec![0.0f32; b * ACTIONS];
    let mut count = Vec::with_capacity(b * count_width);
    for (k, s) in states.iter().enumerate() {
        map.extend(s.crop.iter().map(|&g| g as f32 / 255.0));
        shot[k * ACTIONS + (s.shot as usize % ACTIONS)] = 1.0;
        count.extend(s.count_inputs(count_width));
    }
    (Tensor::from_data(TensorData::new(map, [b, CROP_CELLS]), device), Tensor::from_data(TensorData::new(shot, [b, ACTIONS]), device), Tensor::from_data(TensorData::new(count, [b, count_width]), device))
}

/// The greedy action of a row of Q-values: the highest, ties to the lowest index (a NaN
/// never wins).
pub fn greedy(q: &[f32]) -> Shot {
    let mut best = 0;
    for (k, &v) in q.iter().enumerate().skip(1) {
        if v > q[best] || q[best].is_nan() {
            best = k;
        }
    }
    Shot::ALL[best]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_matches_the_paper_and_init_is_reproducible() {
        let shape = NetShape::of(&AgentConfig::default());
        assert_eq!(shape.map, vec![576, 256, 128]);
        assert_eq!(shape.shot, vec![4, 16]);
        assert_eq!(shape.count, vec![1, 8]);
        assert_eq!(shape.joint, vec![152, 128, 64, 4]);
        let dev = Device::flex();
        let a = QNet::new(&shape, 3, &dev);
        let b = QNet::new(&shape, 3, &dev);
        assert_eq!(a.shape(), shape);
        assert_eq!(a.num_params(), shape.num_params());
        let s = State::new([40; CROP_CELLS], 2, 0.4);
        assert_eq!(a.q_values(&s, &dev), b.q_values(&s, &dev));
        let c = QNet::new(&shape, 4, &dev);
        assert_ne!(a.q_values(&s, &dev), c.q_values(&s, &dev));
    }

    /// A random state whose crop cells are non-zero with probability `p`.
    fn random_state(rng: &mut ChaCha8Rng, p: f64) -> State {
        let mut crop = [0u8; CROP_CELLS];
        for c in crop.iter_mut() {
            *c = if rng.random_bool(p) { rng.random_range(0..=255) } else { 0 };
        }
        State { crop, shot: rng.random_range(0..4), count_norm: rng.random_range(0.0..1.0), motion: std::array::from_fn(|_| rng.random_range(-2.0..2.0)) }
    }

    /// The paper's network and one built with `motion_state`.
    fn both_shapes() -> [NetShape; 2] {
        let motion = AgentConfig { motion_state: true, ..AgentConfig::default() };
        [NetShape::of(&AgentConfig::default()), NetShape::of(&motion)]
    }

    #[test]
    fn fast_forward_agrees_with_burn() {
        let dev = Device::flex();
        for shape in both_shapes() {
            let net = QNet::new(&shape, 9, &dev);
            let fast = FastNet::of(&net);
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            for _ in 0..20 {
                let s = random_state(&mut rng, 0.3);
                let (a, b) = (net.q_values(&s, &dev), fast.q_values(&s));
                for k in 0..ACTIONS {
                    assert!((a[k] - b[k]).abs() <= 1e-5 * (1.0 + a[k].abs()), "{a:?} vs {b:?}");
                }
            }
        }
    }

    #[test]
    fn every_kernel_gives_the_same_bits() {
        let dev = Device::flex();
        // And widths that are not multiples of the vector tiles.
        let odd = AgentConfig { map_hidden: vec![300, 37], shot_hidden: vec![20], joint_hidden: vec![50, 19], ..AgentConfig::default() };
        for shape in both_shapes().into_iter().chain([NetShape::of(&odd)]) {
            let net = QNet::new(&shape, 5, &dev);
            let fast = FastNet::of(&net);
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            for _ in 0..50 {
                let s = random_state(&mut rng, 0.4);
                let base = fast.q_values_with(&s, Kernel::Baseline).map(f32::to_bits);
                for k in [Kernel::Avx2, Kernel::Avx512] {
                    assert_eq!(fast.q_values_with(&s, k).map(f32::to_bits), base, "{}", k.name());
                }
            }
        }
    }

    #[test]
    fn greedy_breaks_ties_low() {
        assert_eq!(greedy(&[1.0, 2.0, 2.0, 0.0]), Shot::Front);
        assert_eq!(greedy(&[f32::NAN, 0.0, -1.0, 0.5]), Shot::Right);
        assert_eq!(greedy(&[0.0; 4]), Shot::Back);
    }

    #[test]
    fn mirroring_swaps_left_and_right() {
        // A wall along the actor's left (crop columns 0–2), the drone on the left shot.
        let crop = std::array::from_fn(|i| if i % CROP_SIZE < 3 { 40 } else { 0 });
        // The drone ahead-left of the actor, flying left, the actor walking straight on.
        let motion = [0.5, 1.0, 0.6, 0.1, 0.3, 1.0, 0.0, 0.8, 0.6];
        let s = State { crop, shot: Shot::Left.index() as u8, count_norm: 0.4, motion };
        let m = s.mirrored();
        assert_eq!(m.shot, Shot::Right.index() as u8);
        assert_eq!(m.count_norm, 0.4);
        assert_eq!(m.motion, [0.5, -1.0, 0.6, 0.1, -0.3, 1.0, -0.0, -0.8, 0.6]);
        for row in m.crop.chunks(CROP_SIZE) {
            assert_eq!(row[..CROP_SIZE - 3], [0; CROP_SIZE - 3]);
            assert_eq!(row[CROP_SIZE - 3..], [40; 3]);
        }
        assert_eq!(m.mirrored(), s);
        assert_eq!([0, 1, 2, 3].map(mirror_action), [0, 1, 3, 2]);
    }
}
