//! Running episodes and scoring a policy: the evaluation record of `SPEC.md` "Evaluation
//! record". Episodes run in parallel, each from its own seed derived from the evaluation
//! seed and its index, and are summed in index order, so the record is the same bit for bit
//! whatever the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::{Env, StepInfo};
use crate::policy::Policy;
use crate::shot::Shot;

/// SplitMix64: decorrelates seeds derived from one another.
pub fn mix_seed(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seed of episode `i` of an evaluation (or training run) seeded with `seed`.
pub fn episode_seed(seed: u64, i: u64) -> u64 {
    mix_seed(seed ^ mix_seed(i.wrapping_add(1)))
}

/// Seed of the policy's own randomness in episode `i`.
pub fn policy_seed(seed: u64, i: u64) -> u64 {
    mix_seed(episode_seed(seed, i) ^ 0x5EED_F00D)
}

/// Runs one episode from `seed` with `policy` and returns every step.
pub fn run_episode(env: &mut Env, policy: &mut dyn Policy, seed: u64, policy_seed: u64) -> Vec<StepInfo> {
    let mut obs = env.reset(seed);
    policy.reset(policy_seed);
    policy.search(env);
    let mut steps = vec![];
    loop {
        let a = policy.act_with_forecast(&obs, &crate::policy::Forecast::of(env));
        let out = env.step(a);
        let done = out.done();
        obs = out.obs;
        steps.push(out.info);
        if done {
            return steps;
        }
    }
}

/// The evaluation record printed by `cinedrone eval --json` (and read back, typed, by
/// `reproduce`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalRecord {
    /// World name.
    pub world: String,
    /// Route name.
    pub route: String,
    /// Policy name.
    pub policy: String,
    /// Planner name.
    pub planner: String,
    /// Episodes run.
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Total reward over all decisions taken, over their number.
    pub mean_reward_per_step: f64,
    /// Standard deviation of the per-decision rewards.
    pub std_reward_per_step: f64,
    /// Standard deviation over episodes of each episode's mean reward per step.
    pub std_episode_reward_per_step: f64,
    /// Mean of the episodes' summed rewards.
    pub mean_episode_return: f64,
    /// Episodes with a collision, over episodes.
    pub collision_rate: f64,
    /// Frames with at least `camera.occluded_threshold` of the actor hidden, over frames.
    pub occluded_frame_rate: f64,
    /// Frames with the tilt within θ_opt ± θ_tol, over frames.
    pub tilt_in_bounds_rate: f64,
    /// Frames with the presence ratio within [pr_min, pr_max], over frames.
    pub presence_in_bounds_rate: f64,
    /// Shot switches over decisions (the first decision counts when it leaves `back`).
    pub switch_rate: f64,
    /// 180° switches over switches, `null` if there were none.
    pub switch_180_rate: Option<f64>,
    /// Mean length in steps of a run of one shot.
    pub mean_shot_length_steps: f64,
    /// Decisions taken in all.
    pub decisions: usize,
    /// Frames simulated in all.
    pub frames: usize,
    /// How often each shot was chosen, in [back, front, left, right] order, over decisions.
    pub shot_shares: [f64; 4],
    /// Minimum over all frames of the drone body's exact clearance from obstacles (ground
    /// and map border excluded), in m; negative if the body touched one.
    pub min_clearance_m: f64,
    /// Plans the safety layer rejected, over episodes (0 with `planner.safety` off).
    pub safety_interventions_per_episode: f64,
    /// Frames by the body's clearance from obstacles, in the bins of
    /// [`CLEARANCE_BIN_EDGES_M`]: below 0 m, 0–0.25, 0.25–0.5, 0.5–1, 1–2, 2–4, 4–8, 8 m and more.
    pub clearance_histogram: [usize; 8],
    /// Frames with the drone above an obstacle (a cell of a class other than ground, road and
    /// off-map, more than 0.5 m high), over frames: the time spent over obstacles.
    pub over_obstacle_frame_rate: f64,
    /// Frames in which the actor moved since the frame before, over the frames that have one
    /// before them in their episode.
    pub actor_moving_rate: f64,
}

/// Upper edges (m) of the clearance histogram's bins but the last (which is open).
pub const CLEARANCE_BIN_EDGES_M: [f64; 7] = [0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

fn clearance_bin(c: f64) -> usize {
    CLEARANCE_BIN_EDGES_M.iter().position(|&e| c < e).unwrap_or(CLEARANCE_BIN_EDGES_M.len())
}

/// Evaluates the policies `make_policy` builds (one per episode, so episodes can run in
/// parallel) over `episodes` episodes. `on_episode` is called as each one finishes.
pub fn evaluate(template: &Env, world: &str, policy_name: &str, make_policy: &(dyn Fn() -> Box<dyn Policy> + Sync), episodes: usize, seed: u64, on_episode: &(dyn Fn() + Sync)) -> EvalRecord {
    evaluate_runs(template, world, policy_name, make_policy, episodes, seed, on_episode).0
}

/// [`evaluate`], also returning every episode's steps (to score them another way: a rater
/// panel's opinion, say).
pub fn evaluate_runs(template: &Env, world: &str, policy_name: &str, make_policy: &(dyn Fn() -> Box<dyn Policy> + Sync), episodes: usize, seed: u64, on_episode: &(dyn Fn() + Sync)) -> (EvalRecord, Vec<Vec<StepInfo>>) {
    let runs: Vec<Vec<StepInfo>> = (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let mut env = template.clone();
            let mut policy = make_policy();
            let steps = run_episode(&mut env, policy.as_mut(), episode_seed(seed, i), policy_seed(seed, i));
            on_episode();
            steps
        })
        .collect();
    (summarize(template, world, policy_name, &runs, seed), runs)
}

/// Mean and population standard deviation of `v`; (0, 0) for none.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Builds the record from finished episodes.
pub fn summarize(template: &Env, world: &str, policy_name: &str, runs: &[Vec<StepInfo>], seed: u64) -> EvalRecord {
    let cfg = template.config();
    let mut rewards = vec![];
    let mut episode_means = vec![];
    let mut returns = vec![];
    let (mut collisions, mut frames, mut occluded, mut tilt_ok, mut pr_ok) = (0, 0, 0, 0, 0);
    let (mut switches, mut switches_180) = (0, 0);
    let mut run_lengths = vec![];
    let mut shares = [0usize; 4];
    let mut min_clearance = f64::INFINITY;
    let mut interventions = 0u64;
    let mut histogram = [0usize; 8];
    let mut over_obstacle = 0usize;
    let (mut actor_pairs, mut actor_moved) = (0usize, 0usize);
    let map = &template.geometry().world.map;
    for steps in runs {
        let r: Vec<f64> = steps.iter().map(|s| s.reward.total).collect();
        returns.push(r.iter().sum::<f64>());
        episode_means.push(mean_std(&r).0);
        rewards.extend(r);
        if steps.iter().any(|s| s.reward.collided) {
            collisions += 1;
        }
        let mut run: Option<(Shot, usize)> = None;
        let mut last_actor: Option<cinedrone_world::DVec3> = None;
        for s in steps {
            shares[s.shot.index()] += 1;
            interventions += s.safety_interventions as u64;
            switches += s.switched as usize;
            switches_180 += s.switch_180 as usize;
            run = match run {
                Some((shot, n)) if shot == s.shot => Some((shot, n + 1)),
                Some((_, n)) => {
                    run_lengths.push(n as f64);
                    Some((s.shot, 1))
                }
                None => Some((s.shot, 1)),
            };
            for f in &s.frames {
                frames += 1;
                occluded += (f.metrics.occlusion >= cfg.camera.occluded_threshold) as usize;
                tilt_ok += cfg.reward.tilt_in_bounds(f.metrics.tilt) as usize;
                pr_ok += cfg.reward.presence_in_bounds(f.metrics.presence) as usize;
                min_clearance = min_clearance.min(f.clearance_m);
                histogram[clearance_bin(f.clearance_m)] += 1;
                over_obstacle += over_an_obstacle(map, f.drone) as usize;
                if let Some(p) = last_actor {
                    actor_pairs += 1;
                    actor_moved += ((f.actor - p).length() > 1e-6) as usize;
                }
                last_actor = Some(f.actor);
            }
        }
        if let Some((_, n)) = run {
            run_lengths.push(n as f64);
        }
    }
    let decisions = rewards.len();
    let (mean, std) = mean_std(&rewards);
    EvalRecord {
        world: world.to_string(),
        route: template.route_name().to_string(),
        policy: policy_name.to_string(),
        planner: cfg.planner.kind.name().to_string(),
        episodes: runs.len(),
        seed,
        mean_reward_per_step: mean,
        std_reward_per_step: std,
        std_episode_reward_per_step: mean_std(&episode_means).1,
        mean_episode_return: mean_std(&returns).0,
        collision_rate: ratio(collisions, runs.len()),
        occluded_frame_rate: ratio(occluded, frames),
        tilt_in_bounds_rate: ratio(tilt_ok, frames),
        presence_in_bounds_rate: ratio(pr_ok, frames),
        switch_rate: ratio(switches, decisions),
        switch_180_rate: (switches > 0).then(|| ratio(switches_180, switches)),
        mean_shot_length_steps: mean_std(&run_lengths).0,
        decisions,
        frames,
        shot_shares: shares.map(|n| ratio(n, decisions)),
        min_clearance_m: if min_clearance.is_finite() { min_clearance } else { 0.0 },
        safety_interventions_per_episode: if runs.is_empty() { 0.0 } else { interventions as f64 / runs.len() as f64 },
        clearance_histogram: histogram,
        over_obstacle_frame_rate: ratio(over_obstacle, frames),
        actor_moving_rate: ratio(actor_moved, actor_pairs),
    }
}

/// Whether the drone at `p` is above an obstacle cell (see `over_obstacle_frame_rate`).
fn over_an_obstacle(map: &cinedrone_world::HeightMap, p: cinedrone_world::DVec3) -> bool {
    use cinedrone_world::ObjectClass;
    match map.cell_of(p.truncate()) {
        Some((r, c)) => !matches!(map.class(r, c), ObjectClass::Ground | ObjectClass::Road | ObjectClass::OffMap) && map.h(r, c) > 0.5,
        None => false,
    }
}
