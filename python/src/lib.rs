//! `cinedrone._cinedrone`: the Rust core of the Python package. It wraps the very simulator,
//! evaluation and command-line code the `cinedrone` binary runs (no second implementation):
//! `Sim` is one environment, `VecSim` n of them stepped on threads with the GIL released,
//! `run_cli` runs a CLI command in-process, `evaluate_policies` and `evaluate_callable` score
//! built-in, trained or Python policies. The Gymnasium classes in `cinedrone/*.py` are thin
//! layers over these. Every error is raised as `CinedroneError` with the CLI's own message.
//!
//! Both classes keep their state behind a mutex taken with the GIL released, so two Python
//! threads sharing one env take turns instead of failing; and both pickle as the recipe of
//! the env (world, route, resolved config) plus what happened since its last reset (the seed
//! and the actions), which a fresh env replays: the simulator is deterministic, so the copy
//! is the same env, bit for bit, in this process or a spawned one.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use cinedrone_cli::common::{load_config, load_world, make_env};
use cinedrone_render::{Frame, Pose, RenderConfig, Scene, render_pose};
use cinedrone_sim::eval::{episode_seed, policy_seed, summarize};
use cinedrone_sim::{Config, Env, Geometry, Observation, Policy, Shot, StepInfo};
use cinedrone_world::{DVec3, World};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyInt, PyList};
use rayon::prelude::*;

create_exception!(_cinedrone, CinedroneError, PyValueError, "Bad input or a failed job; the message is the CLI's (file, field, reason).");

fn err(e: anyhow::Error) -> PyErr {
    CinedroneError::new_err(cinedrone_cli::error_message(&e))
}

/// Where a config comes from: nothing (the defaults), a TOML file, a dict of TOML tables, or
/// the resolved TOML text of a pickled env.
enum ConfigSource {
    Default,
    File(PathBuf),
    Dict(toml::Table),
    Text(String),
}

/// The `config` argument: a TOML file path, or a dict of TOML tables (`{"planner": {"kind":
/// "direct"}}`), checked exactly as a config file is.
fn config_source(config: Option<&Bound<'_, PyAny>>) -> anyhow::Result<ConfigSource> {
    let Some(c) = config else { return Ok(ConfigSource::Default) };
    if c.is_none() {
        return Ok(ConfigSource::Default);
    }
    if let Ok(d) = c.cast::<PyDict>() {
        return Ok(ConfigSource::Dict(dict_table(d)?));
    }
    let path: PathBuf = c.extract().map_err(|_| anyhow::anyhow!("config: must be a path to a TOML file or a dict, got {}", c.get_type().name().map(|n| n.to_string()).unwrap_or_default()))?;
    Ok(ConfigSource::File(path))
}

fn resolve_config(src: &ConfigSource) -> anyhow::Result<Config> {
    match src {
        ConfigSource::Default => load_config(None, None),
        ConfigSource::File(p) => load_config(Some(p), None),
        ConfigSource::Dict(t) => {
            let text = toml::to_string(t).map_err(|e| anyhow::anyhow!("config: {e}"))?;
            cinedrone_agent::TrainConfig::from_toml(&text, None).map(|c| c.sim).map_err(|e| anyhow::anyhow!("{}", dict_error(&e, t)))
        }
        ConfigSource::Text(text) => Ok(cinedrone_agent::TrainConfig::from_toml(text, None)?.sim),
    }
}

/// A config error of a dict: named by the dict's key path (`config['drone']['max_speed']`),
/// since the TOML text it was checked as is the package's, not the user's.
fn dict_error(e: &cinedrone_sim::ConfigError, table: &toml::Table) -> String {
    // A position in the generated text ("line 1") names nothing the user wrote; an unknown
    // key is found in the dict instead.
    let mut path: Vec<String> = if e.field.starts_with("line ") || e.field == "toml" { vec![] } else { e.field.split('.').filter(|k| !k.is_empty()).map(str::to_string).collect() };
    if path.is_empty()
        && let Some(key) = e.reason.strip_prefix("unknown field `").and_then(|r| r.split('`').next())
    {
        path = find_key(table, key).unwrap_or_default();
    }
    let keys: String = path.iter().map(|k| format!("['{k}']")).collect();
    format!("config{keys}: {}", strip_toml_position(&e.reason))
}

/// The key path of the first `key` in `table` (breadth first).
fn find_key(table: &toml::Table, key: &str) -> Option<Vec<String>> {
    if table.contains_key(key) {
        return Some(vec![key.to_string()]);
    }
    table.iter().find_map(|(k, v)| {
        let sub = v.as_table()?;
        let mut p = find_key(sub, key)?;
        p.insert(0, k.clone());
        Some(p)
    })
}

fn strip_toml_position(reason: &str) -> String {
    // toml's messages can carry "at line L, column C" and a source excerpt.
    let r = reason.split(" --> ").next().unwrap_or(reason);
    let r = match r.find(" at line ") {
        Some(i) => &r[..i],
        None => r,
    };
    r.trim().to_string()
}

/// A dict of TOML tables as a TOML table, every value checked with its key path.
fn dict_table(d: &Bound<'_, PyDict>) -> anyhow::Result<toml::Table> {
    match py_to_toml(d.as_any(), "config").map_err(anyhow::Error::msg)? {
        toml::Value::Table(t) => Ok(t),
        _ => unreachable!("a dict converts to a table"),
    }
}

/// A config dict as the TOML text of a `--config` file (what `train` and `evaluate` hand the
/// CLI); the values are checked when the CLI reads the file.
#[pyfunction]
fn config_to_toml(config: &Bound<'_, PyDict>) -> PyResult<String> {
    let t = dict_table(config).map_err(err)?;
    // Check it here, where the dict's key paths can still be named.
    let text = toml::to_string(&t).map_err(|e| CinedroneError::new_err(format!("config: {e}")))?;
    cinedrone_agent::TrainConfig::from_toml(&text, None).map_err(|e| CinedroneError::new_err(dict_error(&e, &t)))?;
    Ok(text)
}

fn py_to_toml(v: &Bound<'_, PyAny>, at: &str) -> Result<toml::Value, String> {
    let type_name = || v.get_type().name().map(|n| n.to_string()).unwrap_or_default();
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::map::Map::new();
        for (k, val) in d.iter() {
            let key: String = k.extract().map_err(|_| format!("{at}: keys must be strings, got {}", k.repr().map(|r| r.to_string()).unwrap_or_default()))?;
            let path = format!("{at}['{key}']");
            t.insert(key, py_to_toml(&val, &path)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if let Ok(b) = v.extract::<bool>() {
        return Ok(toml::Value::Boolean(b));
    }
    if v.cast::<PyInt>().is_ok() {
        // An int Python holds but TOML cannot (beyond 64 bits) is an error here, not a float.
        return v.extract::<i64>().map(toml::Value::Integer).map_err(|_| format!("{at}: {} is out of range (integers are 64-bit)", v.str().map(|s| s.to_string()).unwrap_or_default()));
    }
    if let Ok(f) = v.extract::<f64>() {
        return Ok(toml::Value::Float(f));
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(toml::Value::String(s));
    }
    if let Ok(l) = v.cast::<PyList>() {
        return l.iter().enumerate().map(|(i, x)| py_to_toml(&x, &format!("{at}[{i}]"))).collect::<Result<Vec<_>, _>>().map(toml::Value::Array);
    }
    Err(format!("{at}: unsupported value of type {}", type_name()))
}

/// The map lane exactly as the DQN is fed it: grey level / 255 as f32, little-endian bytes.
fn map_bytes(obs: &Observation) -> Vec<u8> {
    obs.crop.iter().flat_map(|&g| (g as f32 / 255.0).to_le_bytes()).collect()
}

fn shot_of(action: i64) -> anyhow::Result<Shot> {
    let bad = || anyhow::anyhow!("action: must be 0-3 (0 back, 1 front, 2 left, 3 right), got {action}");
    usize::try_from(action).ok().and_then(|i| Shot::try_from(i).ok()).ok_or_else(bad)
}

/// What one step returns, before it is handed to Python.
struct Stepped {
    obs: Observation,
    reward: f64,
    terminated: bool,
    truncated: bool,
    info: StepInfo,
}

/// How to build an env again: the world as given (absolute when a file, so a worker in
/// another directory finds it), the route, the resolved config as TOML.
#[derive(Clone)]
struct Recipe {
    world: String,
    route: String,
    config: String,
}

/// What an env says about itself without taking its lock.
#[derive(Clone)]
struct Meta {
    world: String,
    route: String,
    steps_per_episode: u32,
    frame_size: (u32, u32),
    /// Simulated ticks (camera frames) per decision step.
    frames_per_step: u32,
    /// Simulated seconds per decision step.
    step_s: f64,
}

/// One environment and its history since the last reset.
struct Core {
    env: Env,
    /// The last step's record (the poses `render` draws).
    last: Option<StepInfo>,
    /// The current observation (what a masked reset reports for an env it leaves alone).
    obs: Option<Observation>,
    /// The seed of the last reset (`None` before the first) and the actions since.
    seed: Option<u64>,
    actions: Vec<u8>,
}

impl Core {
    fn new(env: Env) -> Core {
        Core { env, last: None, obs: None, seed: None, actions: vec![] }
    }

    /// Episode 0 of `cinedrone eval --seed seed`: the same start, bit for bit.
    fn reset(&mut self, seed: u64) -> Observation {
        self.last = None;
        self.seed = Some(seed);
        self.actions.clear();
        let obs = self.env.reset(episode_seed(seed, 0));
        self.obs = Some(obs.clone());
        obs
    }

    /// Whether `action` may be stepped now; checked for a whole batch before any env moves.
    fn check(&self, action: i64) -> anyhow::Result<Shot> {
        anyhow::ensure!(self.seed.is_some(), "step: call reset() before the first step");
        anyhow::ensure!(!self.env.done(), "step: the episode has ended; call reset()");
        shot_of(action)
    }

    fn step(&mut self, shot: Shot) -> Stepped {
        let out = self.env.step(shot);
        self.actions.push(shot.index() as u8);
        self.last = Some(out.info.clone());
        self.obs = Some(out.obs.clone());
        Stepped { obs: out.obs, reward: out.reward, terminated: out.terminated, truncated: out.truncated, info: out.info }
    }

    /// Plays a pickled history on this fresh env.
    fn replay(&mut self, seed: Option<u64>, actions: &[u8]) -> anyhow::Result<()> {
        let Some(seed) = seed else {
            anyhow::ensure!(actions.is_empty(), "pickled state: actions without a reset");
            return Ok(());
        };
        self.reset(seed);
        for &a in actions {
            let shot = self.check(a as i64).map_err(|e| e.context("pickled state"))?;
            self.step(shot);
        }
        Ok(())
    }

    /// The pose of the camera now: the last frame of the last step, or the start.
    fn pose_now(&self) -> Pose {
        match self.last.as_ref().and_then(|s| s.frames.last()) {
            Some(f) => Pose { t: f.t, feet: f.actor, heading: f.heading, drone: f.drone, step: 0 },
            None => {
                let (feet, heading) = self.env.actor_pose();
                let z = self.env.geometry().world.map.height_at(feet);
                Pose { t: self.env.time(), feet: DVec3::new(feet.x, feet.y, z), heading, drone: self.env.drone_pos(), step: 0 }
            }
        }
    }

    /// The poses of the last step's frames, every `stride`-th ending with its last; just the
    /// pose now before the first step.
    fn step_poses(&self, stride: usize) -> Vec<Pose> {
        match &self.last {
            Some(s) if !s.frames.is_empty() => s.frames.iter().skip(stride - 1).step_by(stride).map(|f| Pose { t: f.t, feet: f.actor, heading: f.heading, drone: f.drone, step: 0 }).collect(),
            _ => vec![self.pose_now()],
        }
    }
}

/// Builds an env: the world, route and config; returns it with its recipe and meta.
fn build(world: &str, route: Option<&str>, config: &ConfigSource) -> anyhow::Result<(Env, Recipe, Meta)> {
    let w: World = load_world(world)?;
    let name = w.name.clone();
    let cfg = resolve_config(config)?;
    let env = make_env(w, cfg, route)?;
    let world_arg = if Path::new(world).exists() { std::path::absolute(world).map(|p| p.to_string_lossy().into_owned()).unwrap_or_else(|_| world.to_string()) } else { world.to_string() };
    let c = env.config();
    let recipe = Recipe { world: world_arg, route: env.route_name().to_string(), config: c.to_toml() };
    let meta =
        Meta { world: name, route: env.route_name().to_string(), steps_per_episode: c.time.steps_per_episode, frame_size: (c.camera.width, c.camera.height), frames_per_step: (c.time.step_s / c.time.tick_s).round() as u32, step_s: c.time.step_s };
    Ok((env, recipe, meta))
}

/// The renderer's scene of one world, built on first use; it shares the world's map.
struct Renderer {
    scene: Scene,
}

impl Renderer {
    fn new(geometry: &Geometry) -> anyhow::Result<Renderer> {
        let scene = Scene::new(geometry.world.map.clone(), &RenderConfig::default()).map_err(|e| anyhow::anyhow!("render: {e}"))?;
        Ok(Renderer { scene })
    }

    fn frame(&self, pose: &Pose, cfg: &Config) -> Vec<u8> {
        let mut frame = Frame::new(cfg.camera.width, cfg.camera.height);
        render_pose(&self.scene, pose, &cfg.actor, &cfg.camera, &mut frame);
        frame.rgb
    }
}

/// The state behind an env's lock; `None` once closed.
struct State {
    cores: Vec<Core>,
    renderer: Option<Renderer>,
}

impl State {
    fn renderer(&mut self) -> anyhow::Result<&Renderer> {
        if self.renderer.is_none() {
            self.renderer = Some(Renderer::new(self.cores[0].env.geometry())?);
        }
        Ok(self.renderer.as_ref().expect("built above"))
    }
}

/// An env's lock; a panic in another thread (a bug) leaves the state usable.
fn lock(m: &Mutex<Option<State>>) -> MutexGuard<'_, Option<State>> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs `f` on the open state with the GIL released (so a thread waiting for the lock never
/// holds the GIL another needs).
fn with_state<R: Send>(py: Python<'_>, m: &Mutex<Option<State>>, f: impl FnOnce(&mut State) -> anyhow::Result<R> + Send) -> PyResult<R> {
    py.detach(|| match lock(m).as_mut() {
        Some(s) => f(s),
        None => Err(anyhow::anyhow!("the environment is closed")),
    })
    .map_err(err)
}

fn obs_tuple<'py>(py: Python<'py>, obs: &Observation) -> PyResult<Bound<'py, PyAny>> {
    (PyBytes::new(py, &map_bytes(obs)), obs.shot.index(), obs.count_norm, obs.motion.to_vec()).into_pyobject(py).map(|t| t.into_any())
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

/// What one env of a vector step did: stepped (with its info as JSON), or reset.
enum Outcome {
    Stepped(Box<Stepped>, String),
    Reset(Box<Observation>),
}

/// The pickled history of each env: (seed or None, actions as bytes).
type History = Vec<(Option<u64>, Vec<u8>)>;

/// Each env's history, for `__reduce__`; a closed env has none to give.
fn pickled_history(py: Python<'_>, m: &Mutex<Option<State>>) -> PyResult<History> {
    with_state(py, m, |s| Ok(s.cores.iter().map(|c| (c.seed, c.actions.clone())).collect())).map_err(|_| CinedroneError::new_err("a closed environment cannot be pickled"))
}

/// Renders the poses `pick` chooses from the state, in parallel: RGB bytes each.
fn render_poses<'py>(py: Python<'py>, m: &Mutex<Option<State>>, pick: impl FnOnce(&State) -> Vec<Pose> + Send) -> PyResult<Vec<Bound<'py, PyBytes>>> {
    let frames = with_state(py, m, |s| {
        let poses = pick(s);
        let cfg = s.cores[0].env.config().clone();
        let r = s.renderer()?;
        Ok(poses.par_iter().map(|p| r.frame(p, &cfg)).collect::<Vec<_>>())
    })?;
    Ok(frames.iter().map(|f| PyBytes::new(py, f)).collect())
}

/// One cinedrone environment: `Sim(world, route=None, config=None)`.
#[pyclass(module = "cinedrone._cinedrone")]
struct Sim {
    recipe: Recipe,
    meta: Meta,
    state: Mutex<Option<State>>,
}

impl Sim {
    fn build(world: &str, route: Option<&str>, config: &ConfigSource) -> anyhow::Result<Sim> {
        let (env, recipe, meta) = build(world, route, config)?;
        Ok(Sim { recipe, meta, state: Mutex::new(Some(State { cores: vec![Core::new(env)], renderer: None })) })
    }
}

#[pymethods]
impl Sim {
    #[new]
    #[pyo3(signature = (world, route=None, config=None))]
    fn new(py: Python<'_>, world: &str, route: Option<&str>, config: Option<&Bound<'_, PyAny>>) -> PyResult<Sim> {
        let src = config_source(config).map_err(err)?;
        py.detach(|| Sim::build(world, route, &src)).map_err(err)
    }

    /// World name.
    #[getter]
    fn world(&self) -> String {
        self.meta.world.clone()
    }
    /// Route name.
    #[getter]
    fn route(&self) -> String {
        self.meta.route.clone()
    }
    /// Decision steps per episode.
    #[getter]
    fn steps_per_episode(&self) -> u32 {
        self.meta.steps_per_episode
    }
    /// Camera frame size (width, height).
    #[getter]
    fn frame_size(&self) -> (u32, u32) {
        self.meta.frame_size
    }
    /// Simulated frames per decision step (the camera's rate times the step's length).
    #[getter]
    fn frames_per_step(&self) -> u32 {
        self.meta.frames_per_step
    }
    /// Simulated seconds per decision step.
    #[getter]
    fn step_seconds(&self) -> f64 {
        self.meta.step_s
    }
    /// The resolved config as TOML.
    fn config_toml(&self) -> String {
        self.recipe.config.clone()
    }
    /// Whether `close()` was called.
    #[getter]
    fn closed(&self) -> bool {
        lock(&self.state).is_none()
    }

    /// Starts the episode `cinedrone eval --episodes 1 --seed SEED` starts; returns the
    /// observation as (map bytes, shot index, count).
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyAny>> {
        let obs = with_state(py, &self.state, |s| Ok(s.cores[0].reset(seed)))?;
        obs_tuple(py, &obs)
    }

    /// Flies one 6 s decision step: (observation, reward, terminated, truncated, info JSON).
    fn step<'py>(&self, py: Python<'py>, action: i64) -> PyResult<Bound<'py, PyAny>> {
        let s = with_state(py, &self.state, |s| {
            let core = &mut s.cores[0];
            let shot = core.check(action)?;
            Ok(core.step(shot))
        })?;
        stepped_tuple(py, &s)
    }

    /// The drone camera's current frame, RGB bytes (height × width × 3).
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let rgb = with_state(py, &self.state, |s| {
            let pose = s.cores[0].pose_now();
            let cfg = s.cores[0].env.config().clone();
            Ok(s.renderer()?.frame(&pose, &cfg))
        })?;
        Ok(PyBytes::new(py, &rgb))
    }

    /// The frames of the last step, every `stride`-th of them (ending with the last), as RGB
    /// bytes each; the current frame alone before the first step.
    fn render_step<'py>(&self, py: Python<'py>, stride: usize) -> PyResult<Vec<Bound<'py, PyBytes>>> {
        if stride == 0 {
            return Err(CinedroneError::new_err("stride: must be at least 1"));
        }
        render_poses(py, &self.state, |s| s.cores[0].step_poses(stride))
    }

    /// Frees the simulator; every later call but pickling's refusal raises.
    fn close(&self) {
        *lock(&self.state) = None;
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let py = slf.py();
        let me = slf.borrow();
        let h = pickled_history(py, &me.state)?;
        let restore = py.import("cinedrone._cinedrone")?.getattr("_restore_sim")?;
        let (seed, actions) = h.into_iter().next().expect("one core");
        let r = &me.recipe;
        (restore, (r.world.clone(), r.route.clone(), r.config.clone(), seed, PyBytes::new(py, &actions))).into_pyobject(py).map(|t| t.into_any())
    }
}

/// Rebuilds a pickled `Sim`: the recipe, then the history replayed.
#[pyfunction]
fn _restore_sim(py: Python<'_>, world: &str, route: &str, config: String, seed: Option<u64>, actions: Vec<u8>) -> PyResult<Sim> {
    py.detach(|| {
        let sim = Sim::build(world, Some(route), &ConfigSource::Text(config))?;
        lock(&sim.state).as_mut().expect("open").cores[0].replay(seed, &actions)?;
        Ok(sim)
    })
    .map_err(err)
}

/// n environments on one world and route, stepped in parallel with the GIL released.
#[pyclass(module = "cinedrone._cinedrone")]
struct VecSim {
    recipe: Recipe,
    meta: Meta,
    n: usize,
    state: Mutex<Option<State>>,
}

impl VecSim {
    fn build(n: usize, world: &str, route: Option<&str>, config: &ConfigSource) -> anyhow::Result<VecSim> {
        anyhow::ensure!(n >= 1, "num_envs: must be at least 1, got {n}");
        let (env, recipe, meta) = build(world, route, config)?;
        // One geometry (distance field, walk graph) shared by all: the clones share the Arc.
        let cores = (0..n).map(|_| Core::new(env.clone())).collect();
        Ok(VecSim { recipe, meta, n, state: Mutex::new(Some(State { cores, renderer: None })) })
    }
}

#[pymethods]
impl VecSim {
    #[new]
    #[pyo3(signature = (n, world, route=None, config=None))]
    fn new(py: Python<'_>, n: usize, world: &str, route: Option<&str>, config: Option<&Bound<'_, PyAny>>) -> PyResult<VecSim> {
        let src = config_source(config).map_err(err)?;
        py.detach(|| VecSim::build(n, world, route, &src)).map_err(err)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }
    /// Route name.
    #[getter]
    fn route(&self) -> String {
        self.meta.route.clone()
    }
    /// Camera frame size (width, height).
    #[getter]
    fn frame_size(&self) -> (u32, u32) {
        self.meta.frame_size
    }
    /// The resolved config as TOML.
    fn config_toml(&self) -> String {
        self.recipe.config.clone()
    }

    /// Resets env i from `seeds[i]` where that is a seed and leaves it alone where it is None
    /// (Gymnasium's `reset_mask`); returns every env's observation as (map bytes of n × 576
    /// f32, shot indices, counts).
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<Option<u64>>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.n;
        if seeds.len() != n {
            return Err(CinedroneError::new_err(format!("seeds: expected {n} seeds, got {}", seeds.len())));
        }
        let obs = with_state(py, &self.state, |s| {
            for (i, (c, seed)) in s.cores.iter().zip(&seeds).enumerate() {
                anyhow::ensure!(seed.is_some() || c.obs.is_some(), "reset_mask: env {i} was never reset; the first reset must reset every env");
            }
            s.cores.par_iter_mut().zip(seeds).for_each(|(c, seed)| {
                if let Some(seed) = seed {
                    c.reset(seed);
                }
            });
            Ok(s.cores.iter().map(|c| c.obs.clone().expect("checked above")).collect::<Vec<_>>())
        })?;
        batch_obs(py, &obs)
    }

    /// Steps env i with `actions[i]`, or resets it from `resets[i]` where that is a seed
    /// (Gymnasium's next-step autoreset). The whole batch is checked before any env moves,
    /// so a bad action leaves every env as it was. Returns (observations, rewards,
    /// terminated, truncated, info JSON texts); a reset env reports reward 0, not done, and
    /// info None.
    fn step<'py>(&self, py: Python<'py>, actions: Vec<i64>, resets: Vec<Option<u64>>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.n;
        if actions.len() != n || resets.len() != n {
            return Err(CinedroneError::new_err(format!("actions: expected {n} actions and {n} resets, got {} and {}", actions.len(), resets.len())));
        }
        // The info's JSON is written on the worker threads too: it is the step's largest
        // serial cost after the simulation.
        let results: Vec<Outcome> = with_state(py, &self.state, |s| {
            let shots = s.cores.iter().zip(&actions).zip(&resets).enumerate().map(|(i, ((c, &a), r))| if r.is_some() { Ok(None) } else { c.check(a).map(Some).map_err(|e| e.context(format!("env {i}"))) }).collect::<anyhow::Result<Vec<_>>>()?;
            Ok(s.cores
                .par_iter_mut()
                .zip(shots)
                .zip(resets.par_iter())
                .map(|((c, shot), r)| match (r, shot) {
                    (Some(seed), _) => Outcome::Reset(Box::new(c.reset(*seed))),
                    (None, Some(shot)) => {
                        let st = c.step(shot);
                        let text = serde_json::to_string(&st.info).expect("a step record serialises");
                        Outcome::Stepped(Box::new(st), text)
                    }
                    (None, None) => unreachable!("checked above"),
                })
                .collect())
        })?;
        let mut obs = Vec::with_capacity(n);
        let (mut rewards, mut terms, mut truncs) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        let infos = PyList::empty(py);
        for r in results {
            match r {
                Outcome::Stepped(s, text) => {
                    rewards.push(s.reward);
                    terms.push(s.terminated);
                    truncs.push(s.truncated);
                    infos.append(text)?;
                    obs.push(s.obs);
                }
                Outcome::Reset(o) => {
                    rewards.push(0.0);
                    terms.push(false);
                    truncs.push(false);
                    infos.append(py.None())?;
                    obs.push(*o);
                }
            }
        }
        (batch_obs(py, &obs)?, rewards, terms, truncs, infos).into_pyobject(py).map(|t| t.into_any())
    }

    /// Every env's current camera frame, RGB bytes each (height × width × 3), rendered in
    /// parallel.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyBytes>>> {
        render_poses(py, &self.state, |s| s.cores.iter().map(Core::pose_now).collect())
    }

    /// Frees the simulators; every later call raises.
    fn close(&self) {
        *lock(&self.state) = None;
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let py = slf.py();
        let me = slf.borrow();
        let h = pickled_history(py, &me.state)?;
        let restore = py.import("cinedrone._cinedrone")?.getattr("_restore_vec_sim")?;
        let h: Vec<(Option<u64>, Bound<'py, PyBytes>)> = h.into_iter().map(|(s, a)| (s, PyBytes::new(py, &a))).collect();
        let r = &me.recipe;
        (restore, (me.n, r.world.clone(), r.route.clone(), r.config.clone(), h)).into_pyobject(py).map(|t| t.into_any())
    }
}

/// Rebuilds a pickled `VecSim`: the recipe, then each env's history replayed.
#[pyfunction]
fn _restore_vec_sim(py: Python<'_>, n: usize, world: &str, route: &str, config: String, history: History) -> PyResult<VecSim> {
    py.detach(|| {
        anyhow::ensure!(history.len() == n, "pickled state: {} histories for {n} envs", history.len());
        let v = VecSim::build(n, world, Some(route), &ConfigSource::Text(config))?;
        {
            let mut g = lock(&v.state);
            let s = g.as_mut().expect("open");
            s.cores.par_iter_mut().zip(&history).try_for_each(|(c, (seed, actions))| c.replay(*seed, actions))?;
        }
        Ok(v)
    })
    .map_err(err)
}

fn batch_obs<'py>(py: Python<'py>, obs: &[Observation]) -> PyResult<Bound<'py, PyAny>> {
    let maps: Vec<u8> = obs.iter().flat_map(map_bytes).collect();
    let shots: Vec<usize> = obs.iter().map(|o| o.shot.index()).collect();
    let counts: Vec<f32> = obs.iter().map(|o| o.count_norm).collect();
    let motions: Vec<f32> = obs.iter().flat_map(|o| o.motion).collect();
    (PyBytes::new(py, &maps), shots, counts, motions).into_pyobject(py).map(|t| t.into_any())
}

/// Runs a `cinedrone` command line in this process (`["train", "--world", ...]`), exactly as
/// the binary would, with the GIL released. `--help` and `--version` print to Python's
/// `sys.stdout` and return. A training run checks Python's signals after every episode: on
/// Ctrl-C it saves its checkpoint (so `resume=True` continues it) and raises
/// KeyboardInterrupt.
#[pyfunction]
fn run_cli(py: Python<'_>, args: Vec<String>) -> PyResult<()> {
    let cli = match cinedrone_cli::parse_args(args) {
        Ok(c) => c,
        Err(e) if matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) => {
            py.import("sys")?.getattr("stdout")?.call_method1("write", (e.render().to_string(),))?;
            return Ok(());
        }
        Err(e) => return Err(err(e.into())),
    };
    let pending: Mutex<Option<PyErr>> = Mutex::new(None);
    let stop = || {
        Python::attach(|py| match py.check_signals() {
            Ok(()) => false,
            Err(e) => {
                *pending.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                true
            }
        })
    };
    let result = py.detach(|| cinedrone_cli::run_with(cli, &stop));
    if let Some(e) = pending.into_inner().unwrap_or_else(|p| p.into_inner()) {
        if let Err(stopped) = &result {
            // Say where the saved run is, as the interrupt's note.
            let _ = e.value(py).call_method1("add_note", (cinedrone_cli::error_message(stopped),));
        }
        return Err(e);
    }
    result.map_err(err)
}

/// A Python callable of the observation, `f(map_bytes, shot, count, motion) -> action`, as a
/// policy.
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
            let a: i64 = self.f.call1(py, (PyBytes::new(py, &map_bytes(obs)), obs.shot.index(), obs.count_norm, obs.motion.to_vec()))?.extract(py)?;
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
fn evaluate_callable(py: Python<'_>, world: &str, route: Option<&str>, policy: Py<PyAny>, name: &str, episodes: usize, seed: u64, config: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
    if episodes == 0 {
        return Err(CinedroneError::new_err("episodes: must be at least 1"));
    }
    let src = config_source(config).map_err(err)?;
    let (mut env, _, meta) = py.detach(|| build(world, route, &src)).map_err(err)?;
    let mut p = PyPolicy { f: policy, name: name.to_string(), error: None };
    let mut runs = Vec::with_capacity(episodes);
    for i in 0..episodes as u64 {
        let steps = cinedrone_sim::run_episode(&mut env, &mut p, episode_seed(seed, i), policy_seed(seed, i));
        if let Some(e) = p.error.take() {
            return Err(e);
        }
        runs.push(steps);
    }
    let rec = summarize(&env, &meta.world, name, &runs, seed);
    serde_json::to_string(&rec).map_err(|e| CinedroneError::new_err(e.to_string()))
}

/// Scores built-in or trained policies (`"back"`, `"oracle"`, a run directory, or several
/// separated by commas) exactly as `cinedrone eval` does, without printing: the records as
/// JSON text (one object, or `{"records": [...]}` for several).
#[pyfunction]
#[pyo3(signature = (world, route, policies, episodes, seed, config=None))]
fn evaluate_policies(py: Python<'_>, world: &str, route: Option<&str>, policies: &str, episodes: usize, seed: u64, config: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
    let src = config_source(config).map_err(err)?;
    py.detach(|| {
        let w = load_world(world)?;
        let cfg = resolve_config(&src)?;
        let names = cinedrone_cli::eval::policy_list(policies)?;
        let (records, _) = cinedrone_cli::eval::evaluate_policies(w, cfg, route, &names, episodes, seed, false)?;
        Ok(if records.len() == 1 { serde_json::to_string(&records[0])? } else { serde_json::to_string(&serde_json::json!({ "records": records }))? })
    })
    .map_err(err)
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
    m.add_function(wrap_pyfunction!(evaluate_policies, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_worlds, m)?)?;
    m.add_function(wrap_pyfunction!(config_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_sim, m)?)?;
    m.add_function(wrap_pyfunction!(_restore_vec_sim, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
