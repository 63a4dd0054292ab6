//! The Q-network (paper §III-D, Fig. 3): three fully connected lanes — map, shot, count —
//! concatenated into one lane that ends in the 4 Q-values, ReLU after every layer but the
//! last. Inputs (see [`State`]):
//!
//! - map: the 24×24 heading-aligned height crop, grey level / 255, so 0 = ground and 1 =
//!   51 m (255 levels of 0.2 m); row-major, row 0 farthest ahead;
//! - shot: the current shot as a one-hot vector in action order (back, front, left, right);
//! - count: the repetition count c over the episode length, in [0, 1].
//!
//! Weights are initialised as PyTorch's `nn.Linear` does (weight and bias uniform in
//! ±1/√fan_in) from the run's own seeded generator, and parameters get fixed ids (their
//! order in the network), so the same seed gives the same network and a saved optimiser
//! state finds its parameters again after a reload.

use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use cinedrone_sim::{Observation, Shot};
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
}

impl State {
    /// The state of the world mirrored about the actor's path: crop columns reversed (the
    /// crop's left is the actor's left) and the left and right shots swapped.
    pub fn mirrored(&self) -> State {
        let mut crop = self.crop;
        for row in crop.chunks_mut(CROP_SIZE) {
            row.reverse();
        }
        State { crop, shot: mirror_action(self.shot), count_norm: self.count_norm }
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
        State { crop: o.crop, shot: o.shot.index() as u8, count_norm: o.count_norm }
    }
}

/// Layer sizes of a network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NetShape {
    /// Widths of the map lane, input first (576, ...).
    pub map: Vec<usize>,
    /// Widths of the shot lane, input first (4, ...).
    pub shot: Vec<usize>,
    /// Widths of the count lane, input first (1, ...).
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
        let count = lane(1, &cfg.count_hidden);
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
    /// [batch, 1]`.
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
        let (map, shot, count) = encode(states, device);
        self.forward(map, shot, count)
    }

    /// The Q-values of one state.
    pub fn q_values(&self, s: &State, device: &Device) -> [f32; ACTIONS] {
        let v = self.forward_states(&[s], device).into_data().try_to_vec::<f32>().expect("f32 Q-values");
        [v[0], v[1], v[2], v[3]]
    }
}

/// A copy of a [`QNet`]'s weights for acting: the single-state forward pass in plain Rust,
/// without burn's per-operation overhead (about twice as fast for one state; see
/// `cinedrone bench agent`). Same layers and order of operations on every machine, so the
/// same Q-values for the same weights; it agrees with [`QNet::forward`] to float rounding
/// (a test holds them to 1e-5).
#[derive(Clone, Debug)]
pub struct FastNet {
    lanes: [Vec<Dense>; 4],
}

#[derive(Clone, Debug)]
struct Dense {
    d_in: usize,
    d_out: usize,
    /// `[d_in, d_out]`, row-major (burn's layout).
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Dense {
    /// `out = x·W + b`, accumulated row by row of W (an input at 0, frequent after a ReLU
    /// and on flat ground, costs nothing), ReLU'd when `relu`.
    fn forward(&self, x: &[f32], out: &mut Vec<f32>, relu: bool) {
        out.clear();
        out.extend_from_slice(&self.b);
        for (i, &xi) in x.iter().enumerate().take(self.d_in) {
            if xi != 0.0 {
                let row = &self.w[i * self.d_out..(i + 1) * self.d_out];
                for (o, &w) in out.iter_mut().zip(row) {
                    *o += xi * w;
                }
            }
        }
        if relu {
            for o in out.iter_mut() {
                *o = o.max(0.0);
            }
        }
    }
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
        FastNet { lanes: [lane(&net.map), lane(&net.shot), lane(&net.count), lane(&net.joint)] }
    }

    /// The Q-values of one state.
    pub fn q_values(&self, s: &State) -> [f32; ACTIONS] {
        let mut a = Vec::with_capacity(CROP_CELLS);
        let mut b = Vec::with_capacity(CROP_CELLS);
        let run = |layers: &[Dense], input: &[f32], relu_last: bool, a: &mut Vec<f32>, b: &mut Vec<f32>| {
            a.clear();
            a.extend_from_slice(input);
            for (k, l) in layers.iter().enumerate() {
                l.forward(a, b, relu_last || k + 1 < layers.len());
                std::mem::swap(a, b);
            }
            a.clone()
        };
        let map: Vec<f32> = s.crop.iter().map(|&g| g as f32 / 255.0).collect();
        let mut shot = [0.0f32; ACTIONS];
        shot[s.shot as usize % ACTIONS] = 1.0;
        let mut cat = run(&self.lanes[0], &map, true, &mut a, &mut b);
        cat.extend(run(&self.lanes[1], &shot, true, &mut a, &mut b));
        cat.extend(run(&self.lanes[2], &[s.count_norm], true, &mut a, &mut b));
        let q = run(&self.lanes[3], &cat, false, &mut a, &mut b);
        [q[0], q[1], q[2], q[3]]
    }
}

/// The network's input tensors for a batch of states: map `[b, 576]` (grey / 255), shot
/// `[b, 4]` (one-hot), count `[b, 1]`.
pub fn encode(states: &[&State], device: &Device) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
    let b = states.len();
    let mut map = Vec::with_capacity(b * CROP_CELLS);
    let mut shot = vec![0.0f32; b * ACTIONS];
    let mut count = Vec::with_capacity(b);
    for (k, s) in states.iter().enumerate() {
        map.extend(s.crop.iter().map(|&g| g as f32 / 255.0));
        shot[k * ACTIONS + (s.shot as usize % ACTIONS)] = 1.0;
        count.push(s.count_norm);
    }
    (Tensor::from_data(TensorData::new(map, [b, CROP_CELLS]), device), Tensor::from_data(TensorData::new(shot, [b, ACTIONS]), device), Tensor::from_data(TensorData::new(count, [b, 1]), device))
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
        let s = State { crop: [40; CROP_CELLS], shot: 2, count_norm: 0.4 };
        assert_eq!(a.q_values(&s, &dev), b.q_values(&s, &dev));
        let c = QNet::new(&shape, 4, &dev);
        assert_ne!(a.q_values(&s, &dev), c.q_values(&s, &dev));
    }

    #[test]
    fn fast_forward_agrees_with_burn() {
        let dev = Device::flex();
        let net = QNet::new(&NetShape::of(&AgentConfig::default()), 9, &dev);
        let fast = FastNet::of(&net);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let mut crop = [0u8; CROP_CELLS];
            for c in crop.iter_mut() {
                *c = if rng.random_bool(0.3) { rng.random_range(0..=255) } else { 0 };
            }
            let s = State { crop, shot: rng.random_range(0..4), count_norm: rng.random_range(0.0..1.0) };
            let (a, b) = (net.q_values(&s, &dev), fast.q_values(&s));
            for k in 0..ACTIONS {
                assert!((a[k] - b[k]).abs() <= 1e-5 * (1.0 + a[k].abs()), "{a:?} vs {b:?}");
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
        let s = State { crop, shot: Shot::Left.index() as u8, count_norm: 0.4 };
        let m = s.mirrored();
        assert_eq!(m.shot, Shot::Right.index() as u8);
        assert_eq!(m.count_norm, 0.4);
        for row in m.crop.chunks(CROP_SIZE) {
            assert_eq!(row[..CROP_SIZE - 3], [0; CROP_SIZE - 3]);
            assert_eq!(row[CROP_SIZE - 3..], [40; 3]);
        }
        assert_eq!(m.mirrored(), s);
        assert_eq!([0, 1, 2, 3].map(mirror_action), [0, 1, 3, 2]);
    }
}
