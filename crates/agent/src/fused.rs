//! The DQN's minibatch update written out by hand for this small, fixed network
//! (`[agent] learner = "fused"`): forward pass, Huber loss, backward pass and Adam step in
//! plain Rust over flat `f32` buffers, compiled for AVX-512, AVX2 and the x86-64 baseline and
//! chosen at run time, like the acting pass ([`FastNet`]).
//!
//! Why: with burn, an update of 32 transitions spent most of its time in per-operation
//! overhead (every layer, activation, gather and Adam term is a tensor operation with its own
//! allocation) and in a matrix kernel that stops at AVX2. This network is 11 dense layers
//! of fixed shape, so the whole update fits in a few hundred lines.
//!
//! The arithmetic is burn's, term for term: `y = x·W + b` with `W` stored `[in, out]`, ReLU
//! after every layer but the last (its gradient passes where the output is above zero), the
//! mean Huber loss of `Q(s, a)` against the target (gradient `clamp(Q − y, −δ, δ) / n`), and
//! burn's Adam (`m̂ / (√v + ε·√(1 − β₂ᵗ))` scaled by `√(1 − β₂ᵗ) / (1 − β₁ᵗ)`). Only the
//! rounding of the sums differs from burn's matrix kernel, so a fused run follows a burn run
//! to float rounding and then drifts as any two seeds' rounding would; it is not bit for bit.
//!
//! The three products — `x·W`, `xᵀ·dy` for the weights' gradient and `dy·Wᵀ` for the
//! inputs' — are one kernel: a tile of outputs for a block of rows held in registers while
//! the inputs stream past, each product added by a fused multiply-add; Adam takes each weight
//! tile as soon as its gradient is summed. With AVX-512 the blocks are 8 rows by up to 48
//! outputs, with AVX2 4 rows by up to 24, both written with `std::arch` vectors (the
//! `vector_kernels` macro); the x86-64 baseline (and any other architecture) runs 4 rows by
//! up to 16 in plain arrays.
//!
//! **Invariant:** every kernel gives the same bits. Vectors run across outputs, never along a
//! sum, so each output is summed in input order whatever the vector width; and a fused
//! multiply-add is exactly rounded wherever it runs (in hardware on AVX2 and AVX-512, by
//! libm's `fmaf` on the baseline, which is correct but slow there).

use crate::net::{ACTIONS, Dense, FastNet, Kernel, State};
use crate::replay::Transition;
use cinedrone_world::crop::CROP_CELLS;

/// Adam's settings (see [`crate::AgentConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f32,
    /// First moment decay β₁.
    pub beta1: f32,
    /// Second moment decay β₂.
    pub beta2: f32,
    /// ε of the denominator.
    pub epsilon: f32,
}

/// The optimiser's state of one layer, its bias gradient, and room for its transpose. (The
/// weights' gradient is never stored: each tile of it is applied by Adam as it is summed.)
#[derive(Clone, Debug)]
struct Moments {
    gb: Vec<f32>,
    mw: Vec<f32>,
    vw: Vec<f32>,
    mb: Vec<f32>,
    vb: Vec<f32>,
    /// `Wᵀ` with a zero bias, rewritten by each backward pass (kept to reuse its memory).
    wt: Dense,
}

impl Moments {
    fn zeros(l: &Dense) -> Moments {
        let (w, b) = (l.w.len(), l.b.len());
        let wt = Dense { d_in: l.d_out, d_out: l.d_in, w: vec![0.0; w], b: vec![0.0; l.d_in] };
        Moments { gb: vec![0.0; b], mw: vec![0.0; w], vw: vec![0.0; w], mb: vec![0.0; b], vb: vec![0.0; b], wt }
    }
}

/// The online network θ and Adam's state, updated in place by [`Fused::update`].
#[derive(Clone, Debug)]
pub struct Fused {
    /// The weights.
    pub net: FastNet,
    moments: [Vec<Moments>; 4],
    /// Adam steps taken.
    pub time: u32,
    /// Buffers kept from one update to the next, for their memory only: every update
    /// rewrites what it reads of them. (Allocating and zeroing them anew was a tenth of an
    /// update of 256.)
    scratch: Scratch,
}

/// The update's buffers (see [`Fused`]).
#[derive(Clone, Debug, Default)]
struct Scratch {
    /// The target network's pass on the next states.
    next: Pass,
    /// θ's pass on the states.
    pass: Pass,
    /// The gradient through the joint lane: the Q-values', then the concatenation's.
    grad: Vec<f32>,
    /// The gradient through a map, shot or count lane.
    lane: Vec<f32>,
    /// The other half of either's ping-pong.
    spare: Vec<f32>,
}

/// Magic bytes of a fused optimiser state.
const MAGIC: &[u8; 8] = b"CDADAM01";

/// Samples per block of the portable kernels: they share each weight row among this many
/// samples.
const BLOCK: usize = 4;

/// Rows per block of the AVX-512 kernels.
const WIDE_ROWS: usize = 8;

/// The kernels an update runs (the const parameter `V`): the portable tiles alone, or the
/// AVX2 or AVX-512 vector kernels before them.
const BASE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Rows every buffer is padded to a multiple of (with rows whose gradient is zero).
const fn padding(wide: bool) -> usize {
    if wide { WIDE_ROWS } else { BLOCK }
}

/// A batch's activations of every layer of every lane, row-major `[rows, width]`.
#[derive(Clone, Debug, Default)]
struct Pass {
    /// `inputs[lane]`: the lane's input.
    inputs: [Vec<f32>; 4],
    /// `outputs[lane][layer]`: the layer's output, after its ReLU.
    outputs: [Vec<Vec<f32>>; 4],
}

impl Fused {
    /// A learner starting from `net`'s weights with Adam's moments at zero.
    pub fn new(net: FastNet) -> Fused {
        let moments = std::array::from_fn(|k| net.lanes[k].iter().map(Moments::zeros).collect());
        Fused { net, moments, time: 0, scratch: Scratch::default() }
    }

    /// Adam's state as bytes: the magic, the step count, then every layer's first and second
    /// moments (weights, then biases) as little-endian `f32`, in lane and layer order.
    pub fn optimizer_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&self.time.to_le_bytes());
        for m in self.moments.iter().flatten() {
            for v in [&m.mw, &m.vw, &m.mb, &m.vb] {
                out.extend(v.iter().flat_map(|x| x.to_le_bytes()));
            }
        }
        out
    }

    /// Whether `bytes` are a fused optimiser state (rather than burn's record).
    pub fn is_state(bytes: &[u8]) -> bool {
        bytes.starts_with(MAGIC)
    }

    /// A learner from `net`'s weights and an optimiser state written by
    /// [`Fused::optimizer_bytes`] for a network of the same shape.
    pub fn from_bytes(net: FastNet, bytes: &[u8]) -> Result<Fused, String> {
        let mut f = Fused::new(net);
        let body = bytes.strip_prefix(MAGIC.as_slice()).ok_or("not a fused optimiser state (learner = \"fused\"); was the run trained with learner = \"burn\"?")?;
        let want = 4 + 4 * 2 * f.moments.iter().flatten().map(|m| m.mw.len() + m.mb.len()).sum::<usize>();
        if body.len() != want {
            return Err(format!("optimiser state of {} bytes does not fit the network ({want} expected)", body.len()));
        }
        f.time = u32::from_le_bytes(body[..4].try_into().expect("4 bytes"));
        let mut at = 4;
        for m in f.moments.iter_mut().flatten() {
            for v in [&mut m.mw, &mut m.vw, &mut m.mb, &mut m.vb] {
                for x in v.iter_mut() {
                    *x = f32::from_le_bytes(body[at..at + 4].try_into().expect("4 bytes"));
                    at += 4;
                }
            }
        }
        Ok(f)
    }

    /// One Adam step on `batch` toward y = R + γ·max_a' Q(s', a'; `target`) (y = R where the
    /// episode ended), with the mean Huber loss of threshold `delta`. Returns that loss
    /// before the step. Runs the widest kernel this CPU has, under the thread's
    /// floating-point flags (a training run flushes denormals per `[agent] flush_denormals`).
    pub fn update(&mut self, batch: &[Transition], target: &FastNet, gamma: f32, delta: f32, adam: &Adam) -> f32 {
        self.update_with(batch, target, gamma, delta, adam, Kernel::best())
    }

    /// [`Fused::update`] by `kernel` (the baseline if the CPU lacks it).
    pub fn update_with(&mut self, batch: &[Transition], target: &FastNet, gamma: f32, delta: f32, adam: &Adam, kernel: Kernel) -> f32 {
        match kernel {
            // SAFETY: each arm runs only where the CPU reports the features it was compiled
            // for.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 if kernel.available() => unsafe { self.update_avx512(batch, target, gamma, delta, adam) },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 if kernel.available() && std::arch::is_x86_feature_detected!("fma") => unsafe { self.update_avx2(batch, target, gamma, delta, adam) },
            _ => self.update_portable::<BASE>(batch, target, gamma, delta, adam),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn update_avx512(&mut self, batch: &[Transition], target: &FastNet, gamma: f32, delta: f32, adam: &Adam) -> f32 {
        self.update_portable::<AVX512>(batch, target, gamma, delta, adam)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn update_avx2(&mut self, batch: &[Transition], target: &FastNet, gamma: f32, delta: f32, adam: &Adam) -> f32 {
        self.update_portable::<AVX2>(batch, target, gamma, delta, adam)
    }

    /// The update itself, inlined into each kernel so each is compiled for its features.
    /// `V`: which kernels ([`BASE`], [`AVX2`], [`AVX512`]; see `vector_kernels`). The tiles
    /// change the speed only: each output is summed in the same order whatever its tile.
    #[inline(always)]
    fn update_portable<const V: u8>(&mut self, batch: &[Transition], target: &FastNet, gamma: f32, delta: f32, adam: &Adam) -> f32 {
        let n = batch.len();
        if n == 0 {
            return 0.0;
        }
        // Targets: the round's weights on the next states of the steps that did not end their
        // episode (the others' target is R alone).
        let mut sc = std::mem::take(&mut self.scratch);
        forward::<V>(target, batch.iter().filter(|t| !t.done).map(|t| &t.s2), &mut sc.next);
        let q_next = sc.next.outputs[3].last().expect("a joint lane");
        let mut going_on = 0;
        let y: Vec<f32> = batch
            .iter()
            .map(|t| {
                if t.done {
                    return t.r;
                }
                let max = q_next[going_on * ACTIONS..(going_on + 1) * ACTIONS].iter().copied().fold(f32::NEG_INFINITY, f32::max);
                going_on += 1;
                t.r + gamma * max
            })
            .collect();

        // Forward pass of θ, keeping every activation.
        forward::<V>(&self.net, batch.iter().map(|t| &t.s), &mut sc.pass);
        let pass = &sc.pass;
        let rows = pass.inputs[0].len() / CROP_CELLS;
        let q = pass.outputs[3].last().expect("a joint lane");

        // The loss and its gradient with respect to the Q-values: only Q(s, a) has one.
        let dq = &mut sc.grad;
        dq.clear();
        dq.resize(rows * ACTIONS, 0.0);
        let mut loss = 0.0f32;
        for (k, t) in batch.iter().enumerate() {
            let i = k * ACTIONS + t.a as usize % ACTIONS;
            let r = y[k] - q[i];
            loss += if r.abs() > delta { delta * r.abs() - 0.5 * delta * delta } else { 0.5 * r * r };
            dq[i] = -r.clamp(-delta, delta) / n as f32;
        }
        let loss = loss / n as f32;

        // Adam's constants for this step: the backward pass applies it layer by layer, as
        // each gradient is summed.
        self.time += 1;
        let t = self.time as i32;
        let bc2 = (1.0 - adam.beta2.powi(t)).sqrt();
        let step = Step { lr: adam.lr, b1: adam.beta1, b2: adam.beta2, f1: 1.0 - adam.beta1, f2: 1.0 - adam.beta2, scale: bc2 / (1.0 - adam.beta1.powi(t)), eps: adam.epsilon * bc2 };

        // Backward through the joint lane, then the three lanes from their slice of the
        // concatenation's gradient.
        let cat_width = self.net.lanes[3][0].d_in;
        backward_lane::<V>(&mut self.net.lanes[3], &mut self.moments[3], &pass.inputs[3], &pass.outputs[3], &mut sc.grad, &mut sc.spare, rows, true, &step);
        let cat_grad = &sc.grad;
        let mut at = 0;
        for lane in 0..3 {
            let width = self.net.lanes[lane].last().map_or(0, |l| l.d_out);
            let out = pass.outputs[lane].last().expect("a lane with layers");
            let dy = &mut sc.lane;
            dy.resize(rows * width, 0.0);
            for s in 0..rows {
                for o in 0..width {
                    // The lane's last ReLU.
                    dy[s * width + o] = if out[s * width + o] > 0.0 { cat_grad[s * cat_width + at + o] } else { 0.0 };
                }
            }
            backward_lane::<V>(&mut self.net.lanes[lane], &mut self.moments[lane], &pass.inputs[lane], &pass.outputs[lane], &mut sc.lane, &mut sc.spare, rows, false, &step);
            at += width;
        }
        self.scratch = sc;
        loss
    }
}

/// The network's inputs for `states`, padded with zero rows to a multiple of `block`:
/// map (grey / 255), shot (one-hot), count (the count, then the motion) — as
/// [`crate::net::encode`].
#[inline(always)]
fn inputs<'a>(net: &FastNet, states: impl Iterator<Item = &'a State>, block: usize, [map, shot, count]: [&mut Vec<f32>; 3]) {
    let count_width = net.lanes[2].first().map_or(1, |l| l.d_in);
    map.clear();
    shot.clear();
    count.clear();
    let mut rows = 0usize;
    for s in states {
        // Into a slice of known length, which LLVM vectorises (an `extend` it did not).
        let at = map.len();
        map.resize(at + CROP_CELLS, 0.0);
        for (x, &g) in map[at..].iter_mut().zip(&s.crop) {
            *x = g as f32 / 255.0;
        }
        let mut one_hot = [0.0f32; ACTIONS];
        one_hot[s.shot as usize % ACTIONS] = 1.0;
        shot.extend(one_hot);
        count.extend(s.count_inputs(count_width));
        rows += 1;
    }
    let padded = rows.div_ceil(block) * block;
    map.resize(padded * CROP_CELLS, 0.0);
    shot.resize(padded * ACTIONS, 0.0);
    count.resize(padded * count_width, 0.0);
}

/// The forward pass of `net` on a batch into `pass`, every activation kept.
#[inline(always)]
fn forward<'a, const V: u8>(net: &FastNet, states: impl Iterator<Item = &'a State>, pass: &mut Pass) {
    let [map, shot, count, _] = &mut pass.inputs;
    inputs(net, states, padding(V == AVX512), [map, shot, count]);
    let rows = map.len() / CROP_CELLS;
    for lane in 0..3 {
        forward_lane::<V>(&net.lanes[lane], &pass.inputs[lane], rows, true, &mut pass.outputs[lane]);
    }
    // The concatenation of the three lanes' outputs, row by row.
    let widths: Vec<usize> = (0..3).map(|k| net.lanes[k].last().map_or(0, |l| l.d_out)).collect();
    let cat = &mut pass.inputs[3];
    cat.clear();
    for s in 0..rows {
        for (out, &w) in pass.outputs[..3].iter().zip(&widths) {
            cat.extend_from_slice(&out.last().expect("a lane with layers")[s * w..(s + 1) * w]);
        }
    }
    forward_lane::<V>(&net.lanes[3], &pass.inputs[3], rows, false, &mut pass.outputs[3]);
}

/// Every layer's output of a lane fed `x` (`rows` rows) into `outs`, ReLU after each but the
/// last unless `relu_last`.
#[inline(always)]
fn forward_lane<const V: u8>(layers: &[Dense], x: &[f32], rows: usize, relu_last: bool, outs: &mut Vec<Vec<f32>>) {
    outs.resize_with(layers.len(), Vec::new);
    for (k, l) in layers.iter().enumerate() {
        let (before, rest) = outs.split_at_mut(k);
        let out = &mut rest[0];
        // Every entry is written below: only a longer batch than the last zeroes memory.
        out.resize(rows * l.d_out, 0.0);
        let input = if k == 0 { x } else { &before[k - 1] };
        forward_layer::<V>(l, input, rows, out, relu_last || k + 1 < layers.len());
    }
}

/// `out = x·W + b` for `rows` rows of `x` (`[rows, d_in]`, `rows` a multiple of
/// `padding(V == AVX512)`), ReLU'd when `relu`. Each output is the bias plus the products in input
/// order. (Skipping the inputs that are zero in all of a block's rows made the update of
/// `cinedrone bench agent` a third slower: the branch is unpredictable.)
#[inline(always)]
fn forward_layer<const V: u8>(l: &Dense, x: &[f32], rows: usize, out: &mut [f32], relu: bool) {
    let n = l.d_out;
    // SAFETY: the vector kernels run only under `update_avx512` and `update_avx2`, where the
    // CPU has their features.
    #[cfg(target_arch = "x86_64")]
    if V == AVX512 {
        unsafe { avx512::layer(l, x, rows, out, relu) };
        return;
    } else if V == AVX2 {
        unsafe { avx2::layer(l, x, rows, out, relu) };
        return;
    }
    for s0 in (0..rows).step_by(BLOCK) {
        let mut o0 = 0;
        while o0 < n {
            let left = n - o0;
            o0 += if left >= 16 {
                forward_tile::<16>(l, x, s0, o0, out)
            } else if left >= 4 {
                forward_tile::<4>(l, x, s0, o0, out)
            } else {
                forward_tile::<1>(l, x, s0, o0, out)
            };
        }
    }
    if relu {
        for v in out[..rows * n].iter_mut() {
            *v = v.max(0.0);
        }
    }
}

/// Outputs `o0..o0 + T` of the block of rows from `s0`, summed in registers. Returns `T`.
#[inline(always)]
fn forward_tile<const T: usize>(l: &Dense, x: &[f32], s0: usize, o0: usize, out: &mut [f32]) -> usize {
    let (d, n) = (l.d_in, l.d_out);
    let bias: &[f32; T] = l.b[o0..o0 + T].try_into().expect("a tile");
    let (mut a0, mut a1, mut a2, mut a3) = (*bias, *bias, *bias, *bias);
    let (x0, x1, x2, x3) = (&x[s0 * d..][..d], &x[(s0 + 1) * d..][..d], &x[(s0 + 2) * d..][..d], &x[(s0 + 3) * d..][..d]);
    for k in 0..d {
        let (v0, v1, v2, v3) = (x0[k], x1[k], x2[k], x3[k]);
        let w: &[f32; T] = l.w[k * n + o0..][..T].try_into().expect("a tile");
        for j in 0..T {
            a0[j] = v0.mul_add(w[j], a0[j]);
            a1[j] = v1.mul_add(w[j], a1[j]);
            a2[j] = v2.mul_add(w[j], a2[j]);
            a3[j] = v3.mul_add(w[j], a3[j]);
        }
    }
    for (s, a) in [a0, a1, a2, a3].iter().enumerate() {
        out[(s0 + s) * n + o0..][..T].copy_from_slice(a);
    }
    T
}

/// Backward through a lane whose layers saw `input` and gave `outputs`, from `dy`, the loss's
/// gradient with respect to the last layer's output (already through its ReLU, if any).
/// Takes Adam's `step` on each layer's parameters once their gradient is summed, and leaves
/// in `dy` the gradient with respect to the lane's input when `want_input` (the map, shot and
/// count lanes start at the network's inputs: they leave `dy` as it is). `spare` is room for
/// the layers' gradients in turn. Every gradient is that of the weights before the step.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn backward_lane<const V: u8>(layers: &mut [Dense], moments: &mut [Moments], input: &[f32], outputs: &[Vec<f32>], dy: &mut Vec<f32>, spare: &mut Vec<f32>, rows: usize, want_input: bool, step: &Step) {
    for k in (0..layers.len()).rev() {
        let x = if k == 0 { input } else { &outputs[k - 1] };
        let want_dx = k > 0 || want_input;
        if want_dx {
            // Wᵀ before the step, for dx below.
            transpose(&layers[k], &mut moments[k].wt.w);
        }
        grad_step::<V>(&mut layers[k], x, dy, rows, &mut moments[k], step);
        if !want_dx {
            return;
        }
        // dx = dy·Wᵀ is the forward pass of the transposed layer without a bias: the same
        // kernel, vectors across the inputs. It writes every entry.
        let dx = &mut *spare;
        dx.resize(rows * layers[k].d_in, 0.0);
        forward_layer::<V>(&moments[k].wt, dy, rows, dx, false);
        if k > 0 {
            // The previous layer's ReLU.
            for (g, &a) in dx.iter_mut().zip(x) {
                if a <= 0.0 {
                    *g = 0.0;
                }
            }
        }
        std::mem::swap(dy, spare);
    }
}

/// The gradients `gb = Σ_s dy[s]` and `gw[k] = Σ_s x[s][k]·dy[s]` (the rows summed in order;
/// a row whose inputs are zero adds nothing and is skipped), each tile of `gw` taken by Adam's
/// `step` as soon as it is summed.
#[inline(always)]
fn grad_step<const V: u8>(l: &mut Dense, x: &[f32], dy: &[f32], rows: usize, m: &mut Moments, step: &Step) {
    let (d, n) = (l.d_in, l.d_out);
    m.gb.fill(0.0);
    for s in 0..rows {
        for (g, &v) in m.gb.iter_mut().zip(&dy[s * n..(s + 1) * n]) {
            *g += v;
        }
    }
    step.apply(&mut l.b, &m.gb, &mut m.mb, &mut m.vb);
    let mut tile = Tile { x, dy, rows, d, n, w: &mut l.w, m: &mut m.mw, v: &mut m.vw, step };
    let mut k = 0;
    // The vector kernels take the blocks of inputs they can; what is left (the narrow lanes,
    // the Q-values, a remainder of inputs) takes the portable tiles below.
    // SAFETY: as in `forward_layer`.
    #[cfg(target_arch = "x86_64")]
    if V == AVX512 {
        k = unsafe { avx512::grad_layer(&mut tile, step) };
    } else if V == AVX2 {
        k = unsafe { avx2::grad_layer(&mut tile, step) };
    }
    while k < d {
        let ks = if d - k >= 4 { 4 } else { 1 };
        let mut o0 = 0;
        while o0 < n {
            let left = n - o0;
            o0 += match (ks, left) {
                (4, 16..) => tile.run::<4, 16>(k, o0),
                (4, 4..) => tile.run::<4, 4>(k, o0),
                (4, _) => tile.run::<4, 1>(k, o0),
                (_, 16..) => tile.run::<1, 16>(k, o0),
                (_, 4..) => tile.run::<1, 4>(k, o0),
                _ => tile.run::<1, 1>(k, o0),
            };
        }
        k += ks;
    }
}

/// What one layer's weight-gradient tiles read and write.
struct Tile<'a> {
    x: &'a [f32],
    dy: &'a [f32],
    rows: usize,
    d: usize,
    n: usize,
    w: &'a mut [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
    step: &'a Step,
}

impl Tile<'_> {
    /// `gw[k..k + K][o0..o0 + T]`, summed in registers over the rows (a row whose `K` inputs
    /// are all zero is skipped), then Adam's step on those weights. Returns `T`.
    #[inline(always)]
    fn run<const K: usize, const T: usize>(&mut self, k: usize, o0: usize) -> usize {
        let (d, n) = (self.d, self.n);
        let mut acc = [[0.0f32; T]; K];
        for s in 0..self.rows {
            let v: &[f32; K] = self.x[s * d + k..][..K].try_into().expect("K inputs");
            if v.iter().all(|&v| v == 0.0) {
                continue;
            }
            let y: &[f32; T] = self.dy[s * n + o0..][..T].try_into().expect("a tile");
            for (a, &v) in acc.iter_mut().zip(v) {
                for j in 0..T {
                    a[j] = v.mul_add(y[j], a[j]);
                }
            }
        }
        for (i, g) in acc.iter().enumerate() {
            let at = (k + i) * n + o0;
            self.step.apply(&mut self.w[at..][..T], g, &mut self.m[at..][..T], &mut self.v[at..][..T]);
        }
        T
    }
}

/// Writes `Wᵀ` (`[d_out, d_in]`) into `wt`.
#[inline(always)]
fn transpose(l: &Dense, wt: &mut [f32]) {
    let (d, n) = (l.d_in, l.d_out);
    // Eight columns of W at a time, each written as a row of Wᵀ: every row of W read is
    // used eight times while it is in the cache, and the writes run in order.
    let mut o0 = 0;
    while o0 + 8 <= n {
        let rows: [&mut [f32]; 8] = {
            let (head, _) = wt[o0 * d..].split_at_mut(8 * d);
            let mut it = head.chunks_exact_mut(d);
            std::array::from_fn(|_| it.next().expect("8 rows"))
        };
        let [r0, r1, r2, r3, r4, r5, r6, r7] = rows;
        for k in 0..d {
            let w: &[f32; 8] = l.w[k * n + o0..][..8].try_into().expect("8 columns");
            r0[k] = w[0];
            r1[k] = w[1];
            r2[k] = w[2];
            r3[k] = w[3];
            r4[k] = w[4];
            r5[k] = w[5];
            r6[k] = w[6];
            r7[k] = w[7];
        }
        o0 += 8;
    }
    for o in o0..n {
        for k in 0..d {
            wt[o * d + k] = l.w[k * n + o];
        }
    }
}

/// The vector kernels, written with explicit `std::arch` vectors because LLVM did not
/// vectorise 8-row blocks of plain arrays. `avx512`: blocks of 8 rows (8 samples, or 8 inputs
/// for the weights' gradient) by 16, 32 or 48 outputs, for 32 registers of 16 floats;
/// `avx2`: blocks of 4 by 8, 16 or 24, for 16 registers of 8. Each output is still summed
/// in the portable kernels' order, by the same fused multiply-adds, so all give the same
/// bits; what they leave (narrow layers, remainders) they hand to the portable tiles.
#[cfg(target_arch = "x86_64")]
macro_rules! vector_kernels {
    ($module:ident, $feature:literal, $rows:expr, $lanes:expr, $fwd_z:expr, $grad_z:expr, $vec:ty, $load:ident, $store:ident, $set1:ident, $fmadd:ident, $max:ident, $zero:ident, $mul:ident, $add:ident, $sub:ident, $div:ident, $sqrt:ident) => {
        mod $module {
            use super::{BLOCK, Step, Tile};
            use crate::net::Dense;
            use std::arch::x86_64::*;

            /// Rows per block.
            pub const ROWS: usize = $rows;
            /// Floats per vector.
            const L: usize = $lanes;
            /// The widest tiles, in vectors, of the forward and the gradient kernels (2 or
            /// 3: the accumulators, a row of weights and a broadcast must fit the registers).
            const FWD_Z: usize = $fwd_z;
            const GRAD_Z: usize = $grad_z;

            /// `out = x·W + b` for `rows` rows (a multiple of `ROWS`), ReLU'd when `relu`.
            #[target_feature(enable = $feature)]
            pub fn layer(l: &Dense, x: &[f32], rows: usize, out: &mut [f32], relu: bool) {
                let n = l.d_out;
                // The outputs from `narrow` on take the portable tiles, and the ReLU after
                // them.
                let mut narrow = n;
                let mut live = Vec::with_capacity(l.d_in);
                for s0 in (0..rows).step_by(ROWS) {
                    live_inputs(x, s0, l.d_in, &mut live);
                    let mut o0 = 0;
                    while o0 < n {
                        let left = n - o0;
                        // SAFETY: `live_inputs` lists inputs below `d_in` only.
                        o0 += if FWD_Z >= 3 && left >= 3 * L {
                            unsafe { tile::<3>(l, x, s0, o0, out, relu, &live) }
                        } else if left >= 2 * L {
                            unsafe { tile::<2>(l, x, s0, o0, out, relu, &live) }
                        } else if left >= L {
                            unsafe { tile::<1>(l, x, s0, o0, out, relu, &live) }
                        } else {
                            // The narrow layers (the count and shot lanes, the Q-values).
                            narrow = narrow.min(o0);
                            let mut t = 0;
                            for s in (s0..s0 + ROWS).step_by(BLOCK) {
                                t = if left >= 4 { super::forward_tile::<4>(l, x, s, o0, out) } else { super::forward_tile::<1>(l, x, s, o0, out) };
                            }
                            t
                        };
                    }
                }
                if relu && narrow < n {
                    for row in out[..rows * n].chunks_exact_mut(n) {
                        for v in row[narrow..].iter_mut() {
                            *v = v.max(0.0);
                        }
                    }
                }
            }

            /// The inputs `k` at which some row of the block from `s0` is not zero, in order
            /// (without a branch). An input that is zero in every row of the block adds
            /// nothing to any of its sums, which is why skipping it is exact (as in the
            /// gradient's live rows and the acting pass): a fused multiply-add of a zero by a
            /// finite weight returns the sum unchanged, but for the sign of a zero sum, which
            /// the ReLU after every vector-tiled layer makes +0 either way. Crops are mostly
            /// empty ground and many ReLU outputs are zero, so many inputs are skipped.
            fn live_inputs(x: &[f32], s0: usize, d: usize, live: &mut Vec<usize>) {
                live.resize(d, 0);
                let rows = &x[s0 * d..(s0 + ROWS) * d];
                let mut count = 0;
                for k in 0..d {
                    let nonzero = (0..ROWS).fold(false, |a, r| a | (rows[r * d + k] != 0.0));
                    live[count] = k;
                    count += nonzero as usize;
                }
                live.truncate(count);
            }

            /// Outputs `o0..o0 + L·Z` of rows `s0..s0 + ROWS`, the products of the inputs
            /// `live` added in input order (the inputs left out must be zero in all those
            /// rows), ReLU'd when `relu`. Returns `L·Z`.
            ///
            /// # Safety
            /// Every input in `live` is below `l.d_in` (what `live_inputs` lists; checking
            /// it here would walk the list once per output tile).
            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn tile<const Z: usize>(l: &Dense, x: &[f32], s0: usize, o0: usize, out: &mut [f32], relu: bool, live: &[usize]) -> usize {
                let (d, n, t) = (l.d_in, l.d_out, L * Z);
                assert!(o0 + t <= n && (s0 + ROWS) * d <= x.len() && (s0 + ROWS - 1) * n + o0 + t <= out.len() && l.w.len() == d * n && l.b.len() == n);
                // SAFETY: the assertion and the contract on `live` bound every pointer below.
                unsafe {
                    let mut acc = [[$zero(); Z]; ROWS];
                    for z in 0..Z {
                        let b = $load(l.b.as_ptr().add(o0 + L * z));
                        for a in acc.iter_mut() {
                            a[z] = b;
                        }
                    }
                    let (xp, wp) = (x.as_ptr().add(s0 * d), l.w.as_ptr().add(o0));
                    for &k in live {
                        let w: [$vec; Z] = std::array::from_fn(|z| $load(wp.add(k * n + L * z)));
                        for (r, a) in acc.iter_mut().enumerate() {
                            let v = $set1(*xp.add(r * d + k));
                            for z in 0..Z {
                                a[z] = $fmadd(v, w[z], a[z]);
                            }
                        }
                    }
                    if relu {
                        // `max(a, 0)` is 0 where `a` is NaN, like `f32::max`; the sign of a
                        // zero output never reaches a later sum (a zero input adds nothing).
                        for a in acc.iter_mut() {
                            for v in a.iter_mut() {
                                *v = $max(*v, $zero());
                            }
                        }
                    }
                    for (r, a) in acc.iter().enumerate() {
                        for (z, &v) in a.iter().enumerate() {
                            $store(out.as_mut_ptr().add((s0 + r) * n + o0 + L * z), v);
                        }
                    }
                }
                t
            }

            /// The weights' gradient and Adam's step for the inputs `0..k` of `tile`'s
            /// layer, in blocks of `ROWS` inputs; returns `k`, where the portable tiles take
            /// over (0 for a layer narrower than a vector).
            #[target_feature(enable = $feature)]
            pub fn grad_layer(tile: &mut Tile, step: &Step) -> usize {
                let (rows, d, n) = (tile.rows, tile.d, tile.n);
                if n < L {
                    return 0;
                }
                let mut live = vec![0; rows];
                let mut k = 0;
                while d - k >= ROWS {
                    // The rows whose inputs `k..k + ROWS` are not all zero, listed once for
                    // all the output tiles: the others add nothing (crops are mostly empty
                    // space).
                    live_rows(tile.x, rows, d, k, &mut live);
                    let mut o0 = 0;
                    while n - o0 >= L {
                        // SAFETY: `live_rows` lists rows below `rows` only.
                        o0 += unsafe {
                            if GRAD_Z >= 3 && n - o0 >= 3 * L {
                                grad_tile::<3>(tile, &live, k, o0, step)
                            } else if n - o0 >= 2 * L {
                                grad_tile::<2>(tile, &live, k, o0, step)
                            } else {
                                grad_tile::<1>(tile, &live, k, o0, step)
                            }
                        };
                    }
                    while o0 < n {
                        let t = if n - o0 >= 4 { 4 } else { 1 };
                        for i in 0..ROWS {
                            if t == 4 {
                                tile.run::<1, 4>(k + i, o0);
                            } else {
                                tile.run::<1, 1>(k + i, o0);
                            }
                        }
                        o0 += t;
                    }
                    k += ROWS;
                }
                k
            }

            /// Into `live`, the rows `s < rows` whose inputs `x[s][k..k + ROWS]` are not all
            /// zero, in order (listed without a branch: which rows are zero is
            /// unpredictable).
            #[target_feature(enable = $feature)]
            #[inline]
            fn live_rows(x: &[f32], rows: usize, d: usize, k: usize, live: &mut Vec<usize>) {
                live.resize(rows, 0);
                let mut count = 0;
                for s in 0..rows {
                    let nonzero = x[s * d + k..][..ROWS].iter().fold(false, |a, &v| a | (v != 0.0));
                    live[count] = s;
                    count += nonzero as usize;
                }
                live.truncate(count);
            }

            /// The weights' gradient `Σ_s x[s][k + i]·dy[s][o0..o0 + L·Z]` for the `ROWS`
            /// inputs from `k`, summed over the rows `live` in order (the rows left out must
            /// have those inputs zero: they add nothing), then Adam's `step` on those weights
            /// from the registers: [`Step::apply`]'s operations one for one (a multiply and
            /// an add stay two roundings). Returns `L·Z`.
            ///
            /// # Safety
            /// Every row in `live` is below `tile.rows` (what `live_rows` lists; checking it
            /// here would walk the list once per output tile).
            #[target_feature(enable = $feature)]
            #[inline]
            unsafe fn grad_tile<const Z: usize>(tile: &mut Tile, live: &[usize], k: usize, o0: usize, step: &Step) -> usize {
                let (d, n, t, rows) = (tile.d, tile.n, L * Z, tile.rows);
                assert!(k + ROWS <= d && o0 + t <= n && rows * d <= tile.x.len() && rows * n <= tile.dy.len());
                assert!(tile.w.len() >= d * n && tile.m.len() >= d * n && tile.v.len() >= d * n);
                // SAFETY: the assertions and the contract on `live` bound every pointer below.
                unsafe {
                    let mut acc = [[$zero(); Z]; ROWS];
                    for &s in live {
                        let xp = tile.x.as_ptr().add(s * d + k);
                        let y: [$vec; Z] = std::array::from_fn(|z| $load(tile.dy.as_ptr().add(s * n + o0 + L * z)));
                        for (i, a) in acc.iter_mut().enumerate() {
                            let v = $set1(*xp.add(i));
                            for z in 0..Z {
                                a[z] = $fmadd(v, y[z], a[z]);
                            }
                        }
                    }
                    let (b1, b2, f1, f2) = ($set1(step.b1), $set1(step.b2), $set1(step.f1), $set1(step.f2));
                    let (scale, eps, lr) = ($set1(step.scale), $set1(step.eps), $set1(step.lr));
                    let (wp, mp, vp) = (tile.w.as_mut_ptr(), tile.m.as_mut_ptr(), tile.v.as_mut_ptr());
                    for (i, a) in acc.iter().enumerate() {
                        for (z, &g) in a.iter().enumerate() {
                            let at = (k + i) * n + o0 + L * z;
                            let m = $add($mul($load(mp.add(at)), b1), $mul(g, f1));
                            let v = $add($mul($load(vp.add(at)), b2), $mul($mul(g, g), f2));
                            let w = $sub($load(wp.add(at)), $mul($div($mul(m, scale), $add($sqrt(v), eps)), lr));
                            $store(mp.add(at), m);
                            $store(vp.add(at), v);
                            $store(wp.add(at), w);
                        }
                    }
                }
                t
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
vector_kernels!(avx512, "avx512f", super::WIDE_ROWS, 16, 3, 3, __m512, _mm512_loadu_ps, _mm512_storeu_ps, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_max_ps, _mm512_setzero_ps, _mm512_mul_ps, _mm512_add_ps, _mm512_sub_ps, _mm512_div_ps, _mm512_sqrt_ps);
#[cfg(target_arch = "x86_64")]
vector_kernels!(avx2, "avx2,fma", super::BLOCK, 8, 2, 3, __m256, _mm256_loadu_ps, _mm256_storeu_ps, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_max_ps, _mm256_setzero_ps, _mm256_mul_ps, _mm256_add_ps, _mm256_sub_ps, _mm256_div_ps, _mm256_sqrt_ps);

/// One Adam step's constants (burn's `AdaptiveMomentum`).
struct Step {
    lr: f32,
    b1: f32,
    b2: f32,
    f1: f32,
    f2: f32,
    /// √(1 − β₂ᵗ) / (1 − β₁ᵗ).
    scale: f32,
    /// ε·√(1 − β₂ᵗ).
    eps: f32,
}

impl Step {
    /// `w -= lr · (m·scale) / (√v + eps)` after the moments take in `g`.
    #[inline(always)]
    fn apply(&self, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        for (((w, &gi), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = *m * self.b1 + gi * self.f1;
            *v = *v * self.b2 + gi * gi * self.f2;
            *w -= *m * self.scale / (v.sqrt() + self.eps) * self.lr;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{AgentConfig, LearnerKind, TrainConfig};
    use crate::dqn::{Dqn, Target, infer_device};
    use crate::net::{NetShape, QNet};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_state(rng: &mut ChaCha8Rng) -> State {
        let crop = std::array::from_fn(|_| if rng.random_bool(0.4) { rng.random_range(0..=255) } else { 0 });
        State { crop, shot: rng.random_range(0..4), count_norm: rng.random_range(0.0..1.0), motion: std::array::from_fn(|_| rng.random_range(-2.0..2.0)) }
    }

    fn batch(rng: &mut ChaCha8Rng, n: usize) -> Vec<Transition> {
        (0..n).map(|_| Transition { s: random_state(rng), a: rng.random_range(0..4), r: rng.random_range(-1.0..2.0), s2: random_state(rng), done: rng.random_bool(0.2) }).collect()
    }

    fn adam_of(cfg: &AgentConfig) -> Adam {
        Adam { lr: cfg.learning_rate as f32, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, epsilon: cfg.adam_epsilon }
    }

    /// Ten Adam steps by each learner's `Dqn::update` (burn's autodiff and optimiser, and
    /// the fused update), from the same weights toward the same round weights on the same
    /// minibatches (6 and 32 transitions, with and without motion): the losses and the
    /// weights agree to float rounding.
    #[test]
    fn the_fused_update_follows_burns() {
        for motion_state in [false, true] {
            let mut cfg = TrainConfig::default();
            cfg.agent.motion_state = motion_state;
            // The same seed gives both learners the same initial weights.
            let mut learners = [LearnerKind::Burn, LearnerKind::Fused].map(|learner| {
                let mut c = cfg.clone();
                c.agent.learner = learner;
                Dqn::new(&c, 3)
            });
            let round = FastNet::of(&QNet::new(&NetShape::of(&cfg.agent), 4, &infer_device()));
            let targets = [Target::Burn(round.to_qnet(&infer_device())), Target::Fused(round)];
            let mut rng = ChaCha8Rng::seed_from_u64(8);
            for step in 0..10 {
                let b = batch(&mut rng, if step % 2 == 0 { 32 } else { 6 });
                let want = learners[0].update(&b, &targets[0]);
                let got = learners[1].update(&b, &targets[1]);
                assert!((got - want).abs() <= 1e-4 * (1.0 + want.abs()), "step {step}: loss {got} vs burn's {want}");
            }
            let (burn_net, fused_net) = (learners[0].actor(), learners[1].actor());
            for (a, b) in burn_net.lanes.iter().flatten().zip(fused_net.lanes.iter().flatten()) {
                for (x, y) in a.w.iter().chain(&a.b).zip(b.w.iter().chain(&b.b)) {
                    assert!((x - y).abs() <= 2e-5, "weight {x} (burn) vs {y} (fused), motion_state {motion_state}");
                }
            }
        }
    }

    /// On the default network and on one whose widths are not multiples of the tiles (the
    /// remainders take the narrower kernels).
    #[test]
    fn every_kernel_gives_the_same_bits() {
        let odd = AgentConfig { map_hidden: vec![100, 37], shot_hidden: vec![20], joint_hidden: vec![50, 19], ..AgentConfig::default() };
        for cfg in [AgentConfig { motion_state: true, ..AgentConfig::default() }, odd] {
            same_bits_on(&cfg);
        }
    }

    fn same_bits_on(cfg: &AgentConfig) {
        let shape = NetShape::of(cfg);
        let start = Fused::new(FastNet::of(&QNet::new(&shape, 5, &infer_device())));
        let target = FastNet::of(&QNet::new(&shape, 6, &infer_device()));
        let mut runs = vec![];
        for kernel in [Kernel::Baseline, Kernel::Avx2, Kernel::Avx512] {
            let mut f = start.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let mut losses = vec![];
            for n in [32, 5, 32] {
                losses.push(f.update_with(&batch(&mut rng, n), &target, cfg.gamma, cfg.huber_delta, &adam_of(cfg), kernel).to_bits());
            }
            runs.push((kernel, losses, f.optimizer_bytes(), f.net.lanes.iter().flatten().flat_map(|l| l.w.iter().chain(&l.b).map(|x| x.to_bits())).collect::<Vec<_>>()));
        }
        for r in &runs[1..] {
            assert_eq!(r.1, runs[0].1, "losses of {}", r.0.name());
            assert!(r.2 == runs[0].2 && r.3 == runs[0].3, "state of {}", r.0.name());
        }
    }

    #[test]
    fn the_optimizer_state_round_trips_and_refuses_a_foreign_one() {
        let cfg = AgentConfig::default();
        let shape = NetShape::of(&cfg);
        let mut f = Fused::new(FastNet::of(&QNet::new(&shape, 5, &infer_device())));
        let target = f.net.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        f.update(&batch(&mut rng, 8), &target, 0.3, 1.0, &adam_of(&cfg));
        let bytes = f.optimizer_bytes();
        let g = Fused::from_bytes(f.net.clone(), &bytes).unwrap();
        assert_eq!(g.time, 1);
        assert_eq!(g.optimizer_bytes(), bytes);
        let e = Fused::from_bytes(f.net.clone(), &bytes[..bytes.len() - 4]).unwrap_err();
        assert!(e.contains("does not fit"), "{e}");
        let e = Fused::from_bytes(f.net.clone(), b"burn record").unwrap_err();
        assert!(e.contains("learner = \"burn\""), "{e}");
    }
}
