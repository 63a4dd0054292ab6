//! The trained greedy policy: the shot with the highest Q-value, ties to the lowest action
//! index. Loaded from a training directory (`DIR/model.safetensors`, layer sizes from
//! `DIR/config.toml`) or from a weight file (layer sizes from a `config.toml` beside it, or
//! read off the file's tensor shapes when there is none).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::module::Module;
use burn::tensor::Device;
use cinedrone_sim::{Observation, Policy, Shot};

use crate::config::{TrainConfig, files};
use crate::dqn::infer_device;
use crate::error::AgentError;
use crate::net::{ACTIONS, FastNet, NetShape, QNet, State, greedy};
use crate::weights;

/// A trained Q-network acting greedily. Cloning is cheap (the weights are shared).
#[derive(Clone, Debug)]
pub struct DqnPolicy {
    net: QNet,
    fast: Arc<FastNet>,
    device: Device,
    name: String,
    /// The discount γ the network was trained with (its Q-values are returns at that γ).
    gamma: f32,
}

/// The weight file a `--policy` argument means: `DIR/model.safetensors` for a directory,
/// the path itself for a file.
pub fn model_path(arg: &Path) -> PathBuf {
    if arg.is_dir() { arg.join(files::MODEL) } else { arg.to_path_buf() }
}

/// Whether `arg` names a trained model rather than a built-in policy: an existing directory
/// or file, or a `.safetensors` path (loading it says what is wrong with it).
pub fn looks_like_model(arg: &str) -> bool {
    let p = Path::new(arg);
    p.exists() || arg.ends_with(".safetensors")
}

/// Reads layer sizes off a SafeTensors header: lanes `map`, `shot`, `count`, `joint`, each
/// `LANE.K.weight` of PyTorch shape `[out, in]`.
pub fn shape_from_file(bytes: &[u8], path: &Path) -> Result<NetShape, AgentError> {
    let tensors = weights::tensor_shapes(bytes, path)?;
    let lane = |name: &str| -> Result<Vec<usize>, AgentError> {
        let mut layers: Vec<(usize, usize, usize)> = vec![];
        for (t, shape) in &tensors {
            let Some(rest) = t.strip_prefix(name).and_then(|r| r.strip_prefix('.')) else { continue };
            let Some(k) = rest.strip_suffix(".weight").and_then(|k| k.parse::<usize>().ok()) else { continue };
            if shape.len() != 2 {
                return Err(AgentError::weights(path, format!("tensor '{t}' has shape {shape:?}, expected [out, in]")));
            }
            layers.push((k, shape[1], shape[0]));
        }
        layers.sort();
        if layers.is_empty() || layers.iter().enumerate().any(|(i, l)| l.0 != i) {
            return Err(AgentError::weights(path, format!("does not fit the network: no layers {name}.0, {name}.1, ... in the file")));
        }
        let mut widths = vec![layers[0].1];
        for w in layers.windows(2) {
            if w[0].2 != w[1].1 {
                return Err(AgentError::weights(path, format!("does not fit the network: {name}.{} gives {} values, {name}.{} takes {}", w[0].0, w[0].2, w[1].0, w[1].1)));
            }
        }
        widths.extend(layers.iter().map(|l| l.2));
        Ok(widths)
    };
    Ok(NetShape { map: lane("map")?, shot: lane("shot")?, count: lane("count")?, joint: lane("joint")? })
}

impl DqnPolicy {
    /// Wraps a network (moved to the inference device).
    pub fn from_net(net: &QNet, name: &str) -> DqnPolicy {
        DqnPolicy { net: net.valid(), fast: Arc::new(FastNet::of(net)), device: infer_device(), name: name.to_string(), gamma: crate::AgentConfig::default().gamma }
    }

    /// Loads a trained policy from a training directory or a weight file.
    pub fn load(arg: &Path) -> Result<DqnPolicy, AgentError> {
        let path = model_path(arg);
        let bytes = std::fs::read(&path).map_err(|e| AgentError::io(&path, e))?;
        let config = path.parent().unwrap_or(Path::new(".")).join(files::CONFIG);
        let found = shape_from_file(&bytes, &path)?;
        // A config.toml beside the weights gives the sizes when it is a training run's (it
        // has an `[agent]` table); any other file of that name, say a simulator config in the
        // working directory, is no statement about this network.
        let trained = if is_training_config(&config) { Some(TrainConfig::from_file(&config)?.agent) } else { None };
        let expected = trained.as_ref().map_or_else(|| found.clone(), NetShape::of);
        let gamma = trained.map_or(crate::AgentConfig::default().gamma, |a| a.gamma);
        if found != expected {
            return Err(AgentError::weights(&path, format!("does not fit the network of {}: layer sizes {found:?}, expected {expected:?}", config.display())));
        }
        // The count lane takes the count alone (the paper's state) or the count and the motion.
        let count_ok = expected.count[0] == 1 || expected.count[0] == 1 + cinedrone_sim::MOTION_LEN;
        if expected.map[0] != cinedrone_world::CROP_CELLS || expected.shot[0] != ACTIONS || !count_ok || expected.joint.last() != Some(&ACTIONS) {
            return Err(AgentError::weights(&path, format!("does not fit the network: inputs must be 576 / 4 / 1 (or {} with motion) and outputs 4, got {found:?}", 1 + cinedrone_sim::MOTION_LEN)));
        }
        let device = infer_device();
        let mut net = QNet::new(&expected, 0, &device);
        weights::load_bytes(&mut net, bytes, &path)?;
        Ok(DqnPolicy { fast: Arc::new(FastNet::of(&net)), net, device, name: arg.display().to_string(), gamma })
    }

    /// The discount γ of its training run (the default's when the weights came without one).
    pub fn gamma(&self) -> f32 {
        self.gamma
    }

    /// The network.
    pub fn net(&self) -> &QNet {
        &self.net
    }

    /// The Q-values of an observation, in action order (the plain-Rust forward pass).
    pub fn q_values(&self, obs: &Observation) -> [f32; ACTIONS] {
        self.fast.q_values(&State::from(obs))
    }

    /// The Q-values of an observation by burn's forward pass (the reference).
    pub fn q_values_burn(&self, obs: &Observation) -> [f32; ACTIONS] {
        self.net.q_values(&State::from(obs), &self.device)
    }
}

impl Policy for DqnPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn act(&mut self, obs: &Observation) -> Shot {
        greedy(&self.q_values(obs))
    }
}

/// Whether `path` is a file whose TOML has an `[agent]` table (a training run's config).
fn is_training_config(path: &Path) -> bool {
    std::fs::read_to_string(path).ok().and_then(|t| t.parse::<toml::Table>().ok()).is_some_and(|t| t.contains_key("agent"))
}
