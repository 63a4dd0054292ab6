//! The lookahead director: a trained Q-network that, before each decision, flies every shot
//! through a few guesses of the next 6 s in the simulator and picks the shot with the best
//! one-step backup, r + γ·max Q(next state), averaged over the guesses.
//!
//! Why: on roaming routes most of what the oracle gains over the DQN comes from knowing the
//! next few seconds (a one-step greedy search with the true future reaches 89 % of the oracle
//! on `neighborhood@903` roam, where the DQN reaches 79 %). The director cannot know the
//! future, but it knows the map and has watched the actor: [`Forecast::guess`] replaces the
//! actor's route and goals by a walker that leaves in the direction the actor walks and goes
//! on along shortest paths. Every guess is flown with the real planner and scored with the
//! real reward, so the simulated frames say what each shot would film if the actor went that
//! way; the network's value of the state after the step says what the shot sets up for
//! later (the repetition count, where the drone ends up).
//!
//! The guesses of a decision are drawn from the episode's policy seed and the decision's
//! index, and are shared by the four shots (common random numbers, so the shots are compared
//! on the same futures). Without a network the director is the plain one-step greedy search
//! over the guesses' rewards.

use cinedrone_sim::eval::mix_seed;
use cinedrone_sim::{Forecast, Observation, Policy, Shot};

use crate::policy::DqnPolicy;

/// Guesses per decision when the policy name does not say (`lookahead:DIR`).
pub const DEFAULT_GUESSES: usize = 4;

/// A Q-network (or none) with a one-step search over guessed futures.
#[derive(Clone, Debug)]
pub struct LookaheadPolicy {
    net: Option<DqnPolicy>,
    guesses: usize,
    seed: u64,
    name: String,
}

impl LookaheadPolicy {
    /// The director over `net` (none: greedy on the guessed rewards alone) with `guesses`
    /// guesses per decision (at least 1), named `name` in records.
    pub fn new(net: Option<DqnPolicy>, guesses: usize, name: &str) -> LookaheadPolicy {
        LookaheadPolicy { net, guesses: guesses.max(1), seed: 0, name: name.to_string() }
    }

    /// The value of the state after a step: γ·max Q, or 0 without a network or after a
    /// collision.
    fn value_after(&self, obs: &Observation, terminated: bool) -> f64 {
        match (&self.net, terminated) {
            (Some(net), false) => {
                let q = net.q_values(obs);
                f64::from(net.gamma()) * f64::from(q.iter().copied().fold(f32::NEG_INFINITY, f32::max))
            }
            _ => 0.0,
        }
    }
}

impl Policy for LookaheadPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn reset(&mut self, seed: u64) {
        self.seed = seed;
    }
    /// Without a simulator (a flight): the network's greedy shot, or back without one.
    fn act(&mut self, obs: &Observation) -> Shot {
        match &mut self.net {
            Some(net) => net.act(obs),
            None => Shot::Back,
        }
    }
    fn act_with_forecast(&mut self, _obs: &Observation, forecast: &Forecast<'_>) -> Shot {
        let decision = mix_seed(self.seed ^ mix_seed(u64::from(forecast.step_index()) + 1));
        let guesses: Vec<_> = (0..self.guesses as u64).map(|j| forecast.guess(mix_seed(decision ^ j))).collect();
        let mut best = (f64::NEG_INFINITY, Shot::Back);
        // In action order, a later shot wins only when strictly better: ties go to the lowest
        // action index, as the greedy network's do.
        for shot in Shot::ALL {
            let mut total = 0.0;
            for g in &guesses {
                let mut env = g.clone();
                let out = env.step(shot);
                // Only a collision ends the future; a step cut off by the episode's length
                // is valued as any other (Gymnasium's truncation, and a flight has no end).
                total += out.reward + self.value_after(&out.obs, out.terminated);
            }
            if total > best.0 {
                best = (total, shot);
            }
        }
        best.1
    }
}
