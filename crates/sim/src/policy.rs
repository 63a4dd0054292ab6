//! Shot-selection policies that need no training: `random`, the fixed shots `back`, `front`,
//! `left`, `right`, and `oracle`, the exact best of all 4^steps action sequences found by
//! re-simulating the episode (the actor does not react to the drone, so the future is the
//! same whatever the drone does). The oracle shares prefixes by cloning the environment after
//! each step, cuts branches that cannot beat the best sequence found (branch and bound on
//! the reward's α bound, with the exhaustive search's answer bit for bit) and explores the
//! top level in parallel.
//!
//! The seam is the observation: every policy picks its shot from the [`Observation`] alone
//! (what a learned policy, a Python callable or a person sees). The oracle is the one policy
//! that is not a function of observations; it is a search over the simulator, run once per
//! episode in [`Policy::search`], and then plays back what it found. A director that searches
//! before each decision (the agent's lookahead) gets a [`Forecast`] as well: guesses of the
//! next seconds built from what was observed, never the episode's own future.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Mutex;

use cinedrone_reward::alpha;
use rayon::prelude::*;

use crate::actor::GuessKind;
use crate::env::{Env, Observation};
use crate::shot::Shot;

/// Anything that picks a shot mode from an observation.
pub trait Policy: Send {
    /// Name as it appears in evaluation records.
    fn name(&self) -> String;
    /// Called at the start of every episode with that episode's policy seed.
    fn reset(&mut self, _seed: u64) {}
    /// Called once the episode's environment has been reset, before the first decision: a
    /// policy that plans by searching the simulator (the oracle) does it here. Policies that
    /// act on observations ignore it.
    fn search(&mut self, _env: &Env) {}
    /// The shot for the next decision step, from the observation alone.
    fn act(&mut self, obs: &Observation) -> Shot;
    /// The shot for the next decision step when the director may also simulate guesses of
    /// the next seconds ([`Forecast`]). A policy that does not plan ignores the forecast;
    /// `run_episode` calls this, everything without a simulator (training, a flight) calls
    /// [`Policy::act`].
    fn act_with_forecast(&mut self, obs: &Observation, _forecast: &Forecast<'_>) -> Shot {
        self.act(obs)
    }
}

/// What a director may simulate at a decision: the environment as it stands, with the actor's
/// future replaced by a guess ([`Env::with_actor_guess`]). The map, the drone, its planner and
/// the shot so far are known in flight too; the actor's route and goals are not, and nothing
/// here reaches them. A guess is an environment of its own, to step and clone at will.
pub struct Forecast<'a> {
    env: &'a Env,
}

impl<'a> Forecast<'a> {
    /// The forecast of `env`'s next decision.
    pub fn of(env: &'a Env) -> Forecast<'a> {
        Forecast { env }
    }
    /// One guess of how the next seconds go, drawn from `seed`.
    pub fn guess(&self, seed: u64) -> Env {
        self.env.with_actor_guess(seed)
    }
    /// One guess of the given kind, drawn from `seed`.
    pub fn guess_as(&self, kind: GuessKind, seed: u64) -> Env {
        self.env.with_actor_guess_as(kind, seed)
    }
    /// The index of the decision about to be taken (0 for the first).
    pub fn step_index(&self) -> u32 {
        self.env.step_index()
    }
}

/// Uniformly random shots.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl Default for RandomPolicy {
    fn default() -> Self {
        RandomPolicy { rng: ChaCha8Rng::seed_from_u64(0) }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    fn act(&mut self, _obs: &Observation) -> Shot {
        Shot::ALL[self.rng.random_range(0..4)]
    }
}

/// Always the same shot.
pub struct FixedPolicy(pub Shot);

impl Policy for FixedPolicy {
    fn name(&self) -> String {
        self.0.name().into()
    }
    fn act(&mut self, _obs: &Observation) -> Shot {
        self.0
    }
}

/// A shot sequence found at the start of an episode and played back step by step: the
/// simulation is deterministic and the actor ignores the drone, so the sequence found from
/// the episode's start is the one to fly.
#[derive(Default)]
struct Plan {
    shots: Vec<Shot>,
    next: usize,
}

impl Plan {
    fn clear(&mut self) {
        self.shots.clear();
        self.next = 0;
    }
    /// The plan from `env`'s current step on (steps before it are played as `back`).
    fn set(&mut self, env: &Env, found: Vec<Shot>) {
        let k = env.step_index() as usize;
        self.shots = vec![Shot::Back; k];
        self.shots.extend(found);
        self.next = k;
    }
    fn next(&mut self) -> Shot {
        let shot = self.shots.get(self.next).copied().unwrap_or(Shot::Back);
        self.next += 1;
        shot
    }
}

/// The best action sequence by exhaustive search, planned when the episode starts.
#[derive(Default)]
pub struct OraclePolicy {
    plan: Plan,
}

impl Policy for OraclePolicy {
    fn name(&self) -> String {
        "oracle".into()
    }
    fn reset(&mut self, _seed: u64) {
        self.plan.clear();
    }
    fn search(&mut self, env: &Env) {
        self.plan.set(env, best_sequence(env).1);
    }
    fn act(&mut self, _obs: &Observation) -> Shot {
        self.plan.next()
    }
}

/// The highest-return action sequence from `env`'s current state to the end of the episode,
/// with its return. Ties go to the lowest action indices, so the answer is deterministic.
///
/// Branch and bound over the same tree as [`best_sequence_exhaustive`], with the same answer
/// bit for bit: no step can earn more than α_c (Eq. 4 with R_avg ≤ 1, a collision ≤ 0), so
/// the best the remaining steps can add from repetition count c is a small maximisation over
/// α alone, and a branch whose prefix plus that bound cannot reach the best complete
/// sequence found so far is cut, before its step is simulated or after. Children are
/// explored best bound first so a good sequence is found early. A cut branch holds only
/// sequences worse than the answer, so at every node the exhaustive choice survives (see
/// the tests, which compare both on every built-in block world).
pub fn best_sequence(env: &Env) -> (f64, Vec<Shot>) {
    let cfg = env.config();
    let steps = cfg.time.steps_per_episode as usize;
    let bound = RestBound::new(steps, cfg.reward.c_opt);
    let search = Bnb { bound, best: Mutex::new(f64::NEG_INFINITY), steps };
    search.node(env, 0.0, 0).unwrap_or((0.0, vec![]))
}

/// The plain exhaustive search over all 4^steps sequences (prefixes shared): the reference
/// the branch and bound is tested and timed against.
pub fn best_sequence_exhaustive(env: &Env) -> (f64, Vec<Shot>) {
    exhaustive(env, 0, &|info| info.reward.total)
}

/// The exhaustive search by the sum of `score` over the steps (the step's reward R for the
/// oracle; `StepOutcome::reward` is `info.reward.total`, so both are the same numbers).
fn exhaustive(env: &Env, depth: usize, score: &(dyn Fn(&crate::env::StepInfo) -> f64 + Sync)) -> (f64, Vec<Shot>) {
    if env.done() {
        return (0.0, vec![]);
    }
    let branch = |shot: Shot| {
        let mut child = env.clone();
        let out = child.step(shot);
        let (rest, mut seq) = if out.done() { (0.0, vec![]) } else { exhaustive(&child, depth + 1, score) };
        seq.insert(0, shot);
        (score(&out.info) + rest, seq)
    };
    // The top two levels fan out to 16 parallel subtrees; below that it is cheaper to stay
    // on one thread.
    let results: Vec<(f64, Vec<Shot>)> = if depth < 2 { Shot::ALL.par_iter().map(|s| branch(*s)).collect() } else { Shot::ALL.iter().map(|s| branch(*s)).collect() };
    let mut best = results[0].clone();
    for r in results.into_iter().skip(1) {
        if r.0 > best.0 {
            best = r;
        }
    }
    best
}

/// A step's score for [`ScoredOracle`]: any pure function of what the step flew.
pub type StepScore = std::sync::Arc<dyn Fn(&crate::env::StepInfo) -> f64 + Send + Sync>;

/// The oracle of another objective: the exact best of all 4^steps sequences by the sum of
/// `score` over the steps (exhaustive, prefixes shared, the top two levels in parallel), for
/// objectives the α bound of [`best_sequence`] does not hold for, such as a rater panel's
/// opinion. It answers what the best a policy that follows that objective can do, and what
/// such a policy gives up on the hand-crafted reward.
pub struct ScoredOracle {
    name: String,
    score: StepScore,
    plan: Plan,
}

impl ScoredOracle {
    /// An oracle of `score`, named `name` in records.
    pub fn new(name: &str, score: StepScore) -> ScoredOracle {
        ScoredOracle { name: name.into(), score, plan: Plan::default() }
    }
}

impl Policy for ScoredOracle {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn reset(&mut self, _seed: u64) {
        self.plan.clear();
    }
    fn search(&mut self, env: &Env) {
        self.plan.set(env, exhaustive(env, 0, &*self.score).1);
    }
    fn act(&mut self, _obs: &Observation) -> Shot {
        self.plan.next()
    }
}

/// U(k, c): the most that k more steps can earn when the shot flown has been repeated c
/// times: each step earns at most α of its count (Eq. 3–4 with R_avg ≤ 1; a crash earns
/// at most 0 and ends the episode), and the count either grows (same shot) or restarts.
struct RestBound {
    u: Vec<Vec<f64>>,
    c_opt: f64,
}

impl RestBound {
    fn new(steps: usize, c_opt: f64) -> RestBound {
        let cmax = steps + 2;
        let mut u = vec![vec![0.0; cmax + 1]; steps + 1];
        for k in 1..=steps {
            for c in 0..cmax {
                let repeat = alpha((c + 1) as u32, c_opt) + u[k - 1][c + 1];
                let switch = alpha(1, c_opt) + u[k - 1][1];
                u[k][c] = repeat.max(switch);
            }
        }
        RestBound { u, c_opt }
    }
    /// The bound on one step flown at count `c` plus the `k` after it.
    fn step_and_rest(&self, c: usize, k: usize) -> f64 {
        alpha(c as u32, self.c_opt) + self.u[k][c.min(self.u[k].len() - 1)]
    }
}

/// Slack (in reward) on every cut, far above the rounding of a few additions, so a cut
/// never depends on the order in which rewards were summed.
const CUT_SLACK: f64 = 1e-9;

struct Bnb {
    bound: RestBound,
    /// The best total return of a complete sequence found so far (shared by the threads).
    best: Mutex<f64>,
    steps: usize,
}

impl Bnb {
    fn cut(&self, optimistic: f64) -> bool {
        optimistic + CUT_SLACK < *self.best.lock().expect("incumbent lock")
    }

    fn found(&self, total: f64) {
        let mut b = self.best.lock().expect("incumbent lock");
        if total > *b {
            *b = total;
        }
    }

    /// The exhaustive search's (value, sequence) of this subtree, over the branches that
    /// survive the cuts; None when every branch was cut. `prefix` is the reward so far.
    fn node(&self, env: &Env, prefix: f64, depth: usize) -> Option<(f64, Vec<Shot>)> {
        if env.done() {
            return Some((0.0, vec![]));
        }
        let (shot, count) = env.shot_and_count();
        let left = self.steps.saturating_sub(env.step_index() as usize);
        if left == 0 {
            return Some((0.0, vec![]));
        }
        let count_after = |a: Shot| if a == shot { count as usize + 1 } else { 1 };
        // Simulate the children that the bound does not cut already.
        let simulate = |a: Shot| -> Option<(Shot, Env, f64, bool)> {
            let c = count_after(a);
            if self.cut(prefix + self.bound.step_and_rest(c, left - 1)) {
                return None;
            }
            let mut child = env.clone();
            let out = child.step(a);
            if out.done() {
                self.found(prefix + out.reward);
            }
            Some((a, child, out.reward, out.done()))
        };
        let mut kids: Vec<(Shot, Env, f64, bool)> = if depth == 0 { Shot::ALL.par_iter().filter_map(|&a| simulate(a)).collect() } else { Shot::ALL.iter().filter_map(|&a| simulate(a)).collect() };
        // Best bound first: the most promising branch sets the incumbent the others face.
        let rest_bound = |a: Shot, r: f64, done: bool| if done { r } else { r + self.bound.u[left - 1][count_after(a).min(self.bound.u[left - 1].len() - 1)] };
        kids.sort_by(|x, y| rest_bound(y.0, y.2, y.3).total_cmp(&rest_bound(x.0, x.2, x.3)));
        let explore = |(a, child, r, done): &(Shot, Env, f64, bool)| -> Option<(usize, f64, Vec<Shot>)> {
            if *done {
                // As the exhaustive search adds it: the step's reward plus a rest of 0.
                return Some((a.index(), *r + 0.0, vec![*a]));
            }
            if self.cut(prefix + rest_bound(*a, *r, false)) {
                return None;
            }
            let (rest, mut seq) = self.node(child, prefix + r, depth + 1)?;
            seq.insert(0, *a);
            Some((a.index(), r + rest, seq))
        };
        let mut results: Vec<(usize, f64, Vec<Shot>)> = if depth == 0 { kids.par_iter().filter_map(explore).collect() } else { kids.iter().filter_map(explore).collect() };
        // The exhaustive search's choice, made the same way: in action order, a later child
        // replaces the best only if its value is strictly greater.
        results.sort_by_key(|r| r.0);
        let mut best: Option<(usize, f64, Vec<Shot>)> = None;
        for r in results {
            if best.as_ref().is_none_or(|b| r.1 > b.1) {
                best = Some(r);
            }
        }
        best.map(|(_, v, seq)| (v, seq))
    }
}

/// A built-in policy by name.
pub fn builtin_policy(name: &str) -> Option<Box<dyn Policy>> {
    match name {
        "random" => Some(Box::new(RandomPolicy::default())),
        "oracle" => Some(Box::new(OraclePolicy::default())),
        other => Shot::parse(other).map(|s| Box::new(FixedPolicy(s)) as Box<dyn Policy>),
    }
}

/// Names of the built-in policies.
pub const BUILTIN_POLICIES: [&str; 6] = ["random", "back", "front", "left", "right", "oracle"];
