//! `cinedrone._cinedrone`: the Rust core of the Python package. It wraps the very simulator,
//! evaluation and command-line code the `cinedrone` binary runs (no second implementation):
//! `Sim` is one environment, `VecSim` n of them stepped on threads with the GIL released,
//! `run_cli` runs any CLI command in-process, `evaluate_callable` scores a Python function of
//! the observation. The Gymnasium classes in `cinedrone/*.py` are thin layers over these.
//! Every error is raised as `CinedroneError` with the CLI's own message.

use std::path::PathBuf;
use std::sync::Arc;

use cinedrone_cli::common::{load_config, load_world, make_env};
use cinedrone_render::{Frame, Pose, RenderConfig, Scene, render_pose};
use cinedrone_sim::eval::{episode_seed, policy_seed, summarize};
use cinedrone_sim::{Config, Env, Geometry, Observation, Policy, Shot, StepInfo};
use cinedrone_world::{DVec3, World};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use rayon::prelude::*;

create_exception!(_cinedrone, CinedroneError, PyValueError, "Bad input or a failed job; the message is the CLI's (file, field, reason).");

fn err(e: anyhow::Error) -> PyErr {
    CinedroneError::new_err(cinedrone_cli::error_message(&e))
}

/// The `config` argument: a TOML file path, or a dict of TOML tables (`{"planner": {"kind":
/// "direct"}}`), checked exactly as a config file is.
fn resolve_config(config: Option<&Bound<'_, PyAny>>) -> anyhow::Result<Config> {
    let Some(c) = config else { return load_config(None, None) };
    if c.is_none() {
        return load_config(None, None);
    }
    if let Ok(d) = c.cast::<PyDict>() {
        return cinedrone_agent_config(&dict_toml(d)?);
    }
    let path: PathBuf = c.extract().map_err(|_| anyhow::anyhow!("config: must be a path to a TOML file or a dict, got {}", c.get_type().name().map(|n| n.to_string()).unwrap_or_default()))?;
    load_config(Some(&path), None)
}

/// A dict of TOML tables as TOML text.
fn dict_toml(d: &Bound<'_, PyDict>) -> anyhow::Result<String> {
    let value = py_to_toml(d.as_any()).map_err(|e| anyhow::anyhow!("config: {e}"))?;
    toml::to_string(&value).map_err(|e| anyhow::anyhow!("config: {e}"))
}

/// A config dict as the TOML text of a `--config` file (what `train` and `evaluate` hand the
/// CLI); the values are checked when the CLI reads the file.
#[pyfunction]
fn config_to_toml(config: &Bound<'_, PyDict>) -> PyResult<String> {
    dict_toml(config).map_err(err)
}

/// A config from TOML text, read as a training config (its `[agent]` table is checked and
/// ignored), as the CLI reads `--config`.
fn cinedrone_agent_config(text: &str) -> anyhow::Result<Config> {
    Ok(cinedrone_agent::TrainConfig::from_toml(text, None)?.sim)
}

fn py_to_toml(v: &Bound<'_, PyAny>) -> Result<toml::Value, String> {
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::map::Map::new();
        for (k, val) in d.iter() {
            let key: String = k.extract().map_err(|_| "keys must be strings".to_string())?;
            t.insert(key.clone(), py_to_toml(&val).map_err(|e| format!("{key}: {e}"))?);
        }
        return Ok(toml::Value::Table(t));
    }
    if let Ok(b) = v.extract::<bool>() {
        return Ok(toml::Value::Boolean(b));
    }
    if let Ok(i) = v.extract::<i64>() {
        return Ok(toml::Value::Integer(i));
    }
    if let Ok(f) = v.extract::<f64>() {
        return Ok(toml::Value::Float(f));
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(toml::Value::String(s));
    }
    if let Ok(l) = v.cast::<PyList>() {
        return l.iter().map(|x| py_to_toml(&x)).collect::<Result<Vec<_>, _>>().map(toml::Value::Array);
    }
    Err(format!("unsupported value of type {}", v.get_type().name().map(|n| n.to_string()).unwrap_or_default()))
}

/// The map lane exactly as the DQN is fed it: grey level / 255 as f32, little-endian bytes.
fn map_bytes(obs: &Observation) -> Vec<u8> {
    obs.crop.iter().flat_map(|&g| (g as f32 / 255.0).to_le_bytes()).collect()
}

fn shot_of(action: i64) -> anyhow::Result<Shot> {
    anyhow::ensure!((0..4).contains(&action), "action: must be 0-3 (0 back, 1 front, 2 left, 3 right), got {action}");
    Ok(Shot::from_index(action as usize))
}

/// What one step returns, before it is handed to Python.
struct Stepped {
    obs: Observation,
    reward: f64,
    terminated: bool,
    truncated: bool,
    info: StepInfo,
}

/// One environment and what `render` needs.
struct Core {
    env: Env,
    world: String,
    /// The episode's steps so far (for the pose of the last frame).
    last: Option<StepInfo>,
    started: bool,
}

impl Core {
    fn new(world: &str, route: Option<&str>, config: Option<&Bound<'_, PyAny>>) -> anyhow::Result<Core> {
        let w: World = load_world(world)?;
        let name = w.name.clone();
        let cfg = resolve_config(config)?;
        Ok(Core { env: make_env(w, cfg, route)?, world: name, last: None, started: false })
    }

    /// Episode 0 of `cinedrone eval --seed seed`: the same start, bit for bit.
    fn reset(&mut self, seed: u64) -> Observation {
        self.last = None;
        self.started = true;
        self.env.reset(episode_seed(seed, 0))
    }

    fn step(&mut self, action: i64) -> anyhow::Result<Stepped> {
        anyhow::ensure!(self.started, "step: call reset() before the first step");
        anyhow::ensure!(!self.env.done(), "step: the episode has ended; call reset()");
        let out = self.env.step(shot_of(action)?);
        let collided = out.info.reward.collided;
        self.last = Some(out.info.clone());
        Ok(Stepped { obs: out.obs, reward: out.reward, terminated: out.done && collided, truncated: out.done && !collided, info: out.info })
    }
}

fn obs_tuple<'py>(py: Python<'py>, obs: &Observation) -> PyResult<Bound<'py, PyAny>> {
    (PyBytes::new(py, &map_bytes(obs)), obs.shot.index(), obs.count_norm).into_pyobject(py).map(|t| t.into_any())
}

/// A step's info as JSON text: Python's C JSON parser builds the dict several times faster
/// than one PyO3 call per frame field would (measured: the binding's overhead per step fell
/// from about a millisecond).
fn info_json(info: &StepInfo) -> PyResult<String> {
    serde_json::to_string(info).map_err(|e| CinedroneError::new_err(e.to_string()))
}

fn stepped_tuple<'py>(py: Python<'py>, s: &Stepped) -> PyResult<Bound<'py, PyAny>> {
    (obs_tuple(py, &s.obs)?, s.reward, s.terminated, s.truncated, info_json(&s.info)?).into_pyobject(py).map(|t| t.into_any())
}

/// One cinedrone environment: `Sim(world, route=None, config=None)`.
#[pyclass(module = "cinedrone._cinedrone")]
struct Sim {
    // Field order matters: the scene borrows the geometry, so it is dropped first.
    scene: Option<Scene<'static>>,
    geometry: Arc<Geometry>,
    core: Core,
}

#[pymethods]
impl Sim {
    #[new]
    #[pyo3(signature = (world, route=None, config=None))]
    fn new(world: &str, route: Option<&str>, config: Option<&Bound<'_, PyAny>>) -> PyResult<Sim> {
        let core = Core::new(world, route, config).map_err(err)?;
        Ok(Sim { scene: None, geometry: core.env.geometry().clone(), core })
    }

    /// World name.
    #[getter]
    fn world(&self) -> String {
        self.core.world.clone()
    }
    /// Route name.
    #[getter]
    fn route(&self) -> String {
        self.core.env.route_name().to_string()
    }
    /// Decision steps per episode.
    #[getter]
    fn steps_per_episode(&self) -> u32 {
        self.core.env.config().time.steps_per_episode
    }
    /// Camera frame size (width, height).
    #[getter]
    fn frame_size(&self) -> (u32, u32) {
        let c = &self.core.env.config().camera;
        (c.width, c.height)
    }
    /// The resolved config as TOML.
    fn config_toml(&self) -> String {
        self.core.env.config().to_toml()
    }

    /// Starts the episode `cinedrone eval --episodes 1 --seed SEED` starts; returns the
    /// observation as (map bytes, shot index, count).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyAny>> {
        let obs = py.detach(|| self.core.reset(seed));
        obs_tuple(py, &obs)
    }

    /// Flies one 6 s decision step: (observation, reward, terminated, truncated, info JSON).
    fn step<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<Bound<'py, PyAny>> {
        let s = py.detach(|| self.core.step(action)).map_err(err)?;
        stepped_tuple(py, &s)
    }

    /// The drone camera's current frame, RGB bytes (height × width × 3).
    fn render<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        if self.scene.is_none() {
            // SAFETY: the map lives inside `self.geometry`'s Arc allocation, which never moves
            // and outlives the scene: the scene is dropped first (field order) and
            // `geometry` is never replaced.
            let map: &'static cinedrone_world::HeightMap = unsafe { &*(&self.geometry.world.map as *const _) };
            self.scene = Some(Scene::new(map, &RenderConfig::default()).map_err(|e| CinedroneError::new_err(e.to_string()))?);
        }
        let env = &self.core.env;
        let cfg = env.config();
        let pose = match self.core.last.as_ref().and_then(|s| s.frames.last()) {
            Some(f) => Pose { t: f.t, feet: f.actor, heading: f.heading, drone: f.drone, step: 0 },
            None => {
                let (feet, heading) = env.actor_pose();
                let z = self.geometry.world.map.height_at(feet);
                Pose { t: env.time(), feet: DVec3::new(feet.x, feet.y, z), heading, drone: env.drone_pos(), step: 0 }
            }
        };
        let scene = self.scene.as_ref().expect("built above");
        let mut frame = Frame::new(cfg.camera.width, cfg.camera.height);
        py.detach(|| render_pose(scene, &pose, &cfg.actor, &cfg.camera, &mut frame));
        Ok(PyBytes::new(py, &frame.rgb))
    }
}

/// n environments on one world and route, stepped in parallel with the GIL released.
#[pyclass(module = "cinedrone._cinedrone")]
struct VecSim {
    cores: Vec<Core>,
}

#[pymethods]
impl VecSim {
    #[new]
    #[pyo3(signature = (n, world, route=None, config=None))]
    fn new(n: usize, world: &str, route: Option<&str>, config: Option<&Bound<'_, PyAny>>) -> PyResult<VecSim> {
        if n == 0 {
            return Err(CinedroneError::new_err("n: must be at least 1"));
        }
        let first = Core::new(world, route, config).map_err(err)?;
        // One geometry (distance field, walk graph) shared by all: the clones share the Arc.
        let cores = (1..n).map(|_| Core { env: first.env.clone(), world: first.world.clone(), last: None, started: false }).collect::<Vec<_>>();
        Ok(VecSim { cores: std::iter::once(first).chain(cores).collect() })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.cores.len()
    }

    /// Resets every environment, env i from `seeds[i]`: the observations as (map bytes of
    /// n × 576 f32, shot indices, counts).
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyAny>> {
        if seeds.len() != self.cores.len() {
            return Err(CinedroneError::new_err(format!("seeds: expected {} seeds, got {}", self.cores.len(), seeds.len())));
        }
        let obs: Vec<Observation> = py.detach(|| self.cores.par_iter_mut().zip(seeds).map(|(c, s)| c.reset(s)).collect());
        batch_obs(py, &obs)
    }

    /// Steps env i with `actions[i]`, or resets it from `resets[i]` where that is a seed
    /// (Gymnasium's next-step autoreset). Returns (observations, rewards, terminated,
    /// truncated, info JSON texts); a reset env reports reward 0, not done, and info None.
    fn step<'py>(&mut self, py: Python<'py>, actions: Vec<i64>, resets: Vec<Option<u64>>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.cores.len();
        if actions.len() != n || resets.len() != n {
            return Err(CinedroneError::new_err(format!("actions: expected {n} actions and {n} resets, got {} and {}", actions.len(), resets.len())));
        }
        let results: Vec<anyhow::Result<Result<Stepped, Observation>>> = py.detach(|| {
            self.cores
                .par_iter_mut()
                .zip(actions.par_iter())
                .zip(resets.par_iter())
                .map(|((c, &a), r)| match r {
                    Some(seed) => Ok(Err(c.reset(*seed))),
                    None => c.step(a).map(Ok),
                })
                .collect()
        });
        let mut obs = Vec::with_capacity(n);
        let (mut rewards, mut terms, mut truncs) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        let infos = PyList::empty(py);
        for (i, r) in results.into_iter().enumerate() {
            match r.map_err(|e| err(e.context(format!("env {i}"))))? {
                Ok(s) => {
                    rewards.push(s.reward);
                    terms.push(s.terminated);
                    truncs.push(s.truncated);
                    infos.append(info_json(&s.info)?)?;
                    obs.push(s.obs);
                }
                Err(o) => {
                    rewards.push(0.0);
                    terms.push(false);
                    truncs.push(false);
                    infos.append(py.None())?;
                    obs.push(o);
                }
            }
        }
        (batch_obs(py, &obs)?, rewards, terms, truncs, infos).into_pyobject(py).map(|t| t.into_any())
    }
}

fn batch_obs<'py>(py: Python<'py>, obs: &[Observation]) -> PyResult<Bound<'py, PyAny>> {
    let maps: Vec<u8> = obs.iter().flat_map(map_bytes).collect();
    let shots: Vec<usize> = obs.iter().map(|o| o.shot.index()).collect();
    let counts: Vec<f32> = obs.iter().map(|o| o.count_norm).collect();
    (PyBytes::new(py, &maps), shots, counts).into_pyobject(py).map(|t| t.into_any())
}

/// Runs a `cinedrone` command line in this process (`["train", "--world", ...]`), exactly as
/// the binary would, with the GIL released.
#[pyfunction]
fn run_cli(py: Python<'_>, args: Vec<String>) -> PyResult<()> {
    py.detach(|| cinedrone_cli::run_args(args)).map_err(err)
}

/// A Python callable of the observation, `f(map_bytes, shot, count) -> action`, as a policy.
struct PyPolicy {
    f: Py<PyAny>,
    name: String,
    error: Option<PyErr>,
}

impl Policy for PyPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn act(&mut self, obs: &Observation) -> Shot {
        if self.error.is_some() {
            return Shot::Back;
        }
        let r: PyResult<Shot> = Python::attach(|py| {
            let a: i64 = self.f.call1(py, (PyBytes::new(py, &map_bytes(obs)), obs.shot.index(), obs.count_norm))?.extract(py)?;
            shot_of(a).map_err(err)
        });
        r.unwrap_or_else(|e| {
            self.error = Some(e);
            Shot::Back
        })
    }
}

/// Scores `policy` (a callable of the observation) as `cinedrone eval` scores a built-in:
/// the same episode seeds, the same record (JSON text). Episodes run one after another in
/// this thread, since the policy is Python.
#[pyfunction]
#[pyo3(signature = (world, route, policy, name, episodes, seed, config=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate_callable(world: &str, route: Option<&str>, policy: Py<PyAny>, name: &str, episodes: usize, seed: u64, config: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
    if episodes == 0 {
        return Err(CinedroneError::new_err("episodes: must be at least 1"));
    }
    let mut core = Core::new(world, route, config).map_err(err)?;
    let mut p = PyPolicy { f: policy, name: name.to_string(), error: None };
    let mut runs = Vec::with_capacity(episodes);
    for i in 0..episodes as u64 {
        let steps = cinedrone_sim::run_episode(&mut core.env, &mut p, episode_seed(seed, i), policy_seed(seed, i));
        if let Some(e) = p.error.take() {
            return Err(e);
        }
        runs.push(steps);
    }
    let rec = summarize(&core.env, &core.world, name, &runs, seed);
    serde_json::to_string(&rec).map_err(|e| CinedroneError::new_err(e.to_string()))
}

/// The built-in worlds and their routes: [(world, [routes])].
#[pyfunction]
fn builtin_worlds() -> PyResult<Vec<(String, Vec<String>)>> {
    cinedrone_world::generate::builtin_names().into_iter().map(|n| load_world(n).map(|w| (n.to_string(), w.route_names())).map_err(err)).collect()
}

#[pymodule]
fn _cinedrone(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("CinedroneError", m.py().get_type::<CinedroneError>())?;
    m.add_class::<Sim>()?;
    m.add_class::<VecSim>()?;
    m.add_function(wrap_pyfunction!(run_cli, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_callable, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_worlds, m)?)?;
    m.add_function(wrap_pyfunction!(config_to_toml, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
