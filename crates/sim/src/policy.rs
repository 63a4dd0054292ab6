//! Shot-selection policies that need no training: `random`, the fixed shots `back`, `front`,
//! `left`, `right`, and `oracle`, the exact best of all 4^steps action sequences found by
//! re-simulating the episode (the actor does not react to the drone, so the future is the
//! same whatever the drone does). The oracle shares prefixes by cloning the environment after
//! each step and explores branches in parallel.
//!
//! The seam is the observation: every policy picks its shot from the [`Observation`] alone
//! (what a learned policy, a Python callable or a person sees). The oracle is the one policy
//! that is not a function of observations; it is a search over the simulator, run once per
//! episode in [`Policy::search`], and then plays back what it found.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::env::{Env, Observation, Shot};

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
        Shot::from_index(self.rng.random_range(0..4))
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

/// The best action sequence by exhaustive search, planned when the episode starts.
#[derive(Default)]
pub struct OraclePolicy {
    plan: Vec<Shot>,
    next: usize,
}

impl Policy for OraclePolicy {
    fn name(&self) -> String {
        "oracle".into()
    }
    fn reset(&mut self, _seed: u64) {
        self.plan.clear();
        self.next = 0;
    }
    fn search(&mut self, env: &Env) {
        // The simulation is deterministic and the actor ignores the drone, so the sequence
        // found from the episode's start is the one to fly, step by step.
        let k = env.step_index() as usize;
        self.plan = vec![Shot::Back; k];
        self.plan.extend(best_sequence(env).1);
        self.next = k;
    }
    fn act(&mut self, _obs: &Observation) -> Shot {
        let shot = self.plan.get(self.next).copied().unwrap_or(Shot::Back);
        self.next += 1;
        shot
    }
}

/// The highest-return action sequence from `env`'s current state to the end of the episode,
/// with its return. Ties go to the lowest action indices, so the answer is deterministic.
pub fn best_sequence(env: &Env) -> (f64, Vec<Shot>) {
    search(env, 0)
}

fn search(env: &Env, depth: usize) -> (f64, Vec<Shot>) {
    if env.done() {
        return (0.0, vec![]);
    }
    let branch = |shot: Shot| {
        let mut child = env.clone();
        let out = child.step(shot);
        let (rest, mut seq) = if out.done { (0.0, vec![]) } else { search(&child, depth + 1) };
        seq.insert(0, shot);
        (out.reward + rest, seq)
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
