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
use cinedrone_sim::{Env, Forecast, Observation, Policy, Shot};
use rayon::prelude::*;

use crate::policy::DqnPolicy;

/// How a lookahead director searches: the `lookahead[-K][-qP]` head of a policy name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Search {
    /// Guesses of the next step per decision, 1–64 (default 4).
    pub guesses: usize,
    /// Weight in [0, 1] of the network's own Q(s, a) in a shot's score, the rest on the
    /// guessed backup (default 0: the backup alone).
    pub q_weight: f64,
}

impl Default for Search {
    fn default() -> Self {
        Search { guesses: 4, q_weight: 0.0 }
    }
}

/// Splits a policy name `lookahead[-K][-qP]:MODEL` into its search and its model (`greedy`
/// for none): `None` when the name is no lookahead, an error naming the part when it is one
/// with a bad number.
pub fn parse_name(name: &str) -> Option<Result<(Search, &str), String>> {
    let (head, model) = name.split_once(':')?;
    let rest = head.strip_prefix("lookahead")?;
    if !(rest.is_empty() || rest.starts_with('-')) {
        return None;
    }
    let mut search = Search::default();
    for part in rest.split('-').skip(1) {
        if let Some(p) = part.strip_prefix('q') {
            match p.parse::<u32>() {
                Ok(p) if p <= 100 => search.q_weight = f64::from(p) / 100.0,
                _ => return Some(Err(format!("policy '{name}': the network's weight 'q{p}' must be a whole percentage from q0 to q100"))),
            }
        } else {
            match part.parse::<usize>() {
                Ok(k) if (1..=64).contains(&k) => search.guesses = k,
                _ => return Some(Err(format!("policy '{name}': the number of guesses '{part}' must be a whole number from 1 to 64"))),
            }
        }
    }
    Some(Ok((search, model)))
}

/// A Q-network (or none) with a one-step search over guessed futures.
#[derive(Clone, Debug)]
pub struct LookaheadPolicy {
    net: Option<DqnPolicy>,
    search: Search,
    seed: u64,
    name: String,
}

impl LookaheadPolicy {
    /// The director over `net` (none: greedy on the guessed rewards alone) searching as
    /// `search` says, named `name` in records.
    pub fn new(net: Option<DqnPolicy>, search: Search, name: &str) -> LookaheadPolicy {
        let search = Search { guesses: search.guesses.max(1), q_weight: search.q_weight.clamp(0.0, 1.0) };
        LookaheadPolicy { net, search, seed: 0, name: name.to_string() }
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
    fn act_with_forecast(&mut self, obs: &Observation, forecast: &Forecast<'_>) -> Shot {
        let decision = mix_seed(self.seed ^ mix_seed(u64::from(forecast.step_index()) + 1));
        let guesses: Vec<_> = (0..self.search.guesses as u64).map(|j| forecast.guess(mix_seed(decision ^ j))).collect();
        let q_now = self.net.as_ref().filter(|_| self.search.q_weight > 0.0).map(|net| net.q_values(obs));
        // Every (shot, guess) pair is flown on its own thread where there is one (a flight's
        // decision waits for the search); the backups are summed in a fixed order, so the
        // choice does not depend on the thread count.
        let pairs: Vec<(Shot, &Env)> = Shot::ALL.iter().flat_map(|&shot| guesses.iter().map(move |g| (shot, g))).collect();
        let backups: Vec<f64> = pairs
            .par_iter()
            .map(|&(shot, g)| {
                let mut env = g.clone();
                let out = env.step(shot);
                // Only a collision ends the future; a step cut off by the episode's length
                // is valued as any other (Gymnasium's truncation, and a flight has no end).
                out.reward + self.value_after(&out.obs, out.terminated)
            })
            .collect();
        let mut best = (f64::NEG_INFINITY, Shot::Back);
        // In action order, a later shot wins only when strictly better: ties go to the lowest
        // action index, as the greedy network's do.
        for (shot, per_guess) in Shot::ALL.iter().copied().zip(backups.chunks(guesses.len())) {
            let total: f64 = per_guess.iter().sum();
            let mut score = total / guesses.len() as f64;
            if let Some(q) = q_now {
                // The network's estimate was learnt on the real actors' futures; the backup's
                // on guessed ones. A blend trusts each where the other is off.
                score = (1.0 - self.search.q_weight) * score + self.search.q_weight * f64::from(q[shot.index()]);
            }
            if score > best.0 {
                best = (score, shot);
            }
        }
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_into_a_search_and_a_model() {
        fn ok(n: &str) -> (Search, &str) {
            parse_name(n).unwrap().unwrap()
        }
        assert_eq!(ok("lookahead:runs/g"), (Search::default(), "runs/g"));
        assert_eq!(ok("lookahead-8:runs/g"), (Search { guesses: 8, q_weight: 0.0 }, "runs/g"));
        assert_eq!(ok("lookahead-2-q50:greedy"), (Search { guesses: 2, q_weight: 0.5 }, "greedy"));
        assert_eq!(ok("lookahead-q25:a:b"), (Search { guesses: 4, q_weight: 0.25 }, "a:b"));
        for bad in ["lookahead-0:x", "lookahead-65:x", "lookahead-x:x", "lookahead-q101:x", "lookahead--:x"] {
            assert!(parse_name(bad).unwrap().is_err(), "{bad}");
        }
        for not in ["runs/g", "lookaheadx:runs", "oracle:panel-a", "back"] {
            assert!(parse_name(not).is_none(), "{not}");
        }
    }
}
