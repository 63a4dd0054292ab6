//! The lookahead director: a trained Q-network that, before each decision, flies every
//! sequence of the next two shots through a guess of the next 12 s in the simulator and picks
//! the first shot of the best two-step backup, r₁ + γ·(r₂ + γ·max Q(state after both)).
//!
//! Why: on roaming routes most of what the oracle gains over the DQN comes from knowing the
//! next few seconds (a one-step greedy search with the true future reaches 89 % of the oracle
//! on `neighborhood@903` roam, a two-step one 98 %, where the DQN reaches 77 %). The director
//! cannot know the future, but it knows the map and has watched the actor:
//! [`Forecast::guess_as`] replaces the actor's route and goals by a walker that goes the way
//! the actor goes: on a shortest path to a goal that lies that way, as a roaming actor does,
//! or straight on while the ground allows (about the next two decisions), as a route follower
//! does, and then on along shortest paths. Every guess is flown with the real planner and scored with the
//! real reward, so the simulated frames say what each shot would film if the actor went that
//! way; the network's value of the state after the search says what the shots set up for
//! later (the repetition count, where the drone ends up).
//!
//! `lookahead-K-dD` sets the number of guesses (default 2, the two kinds in turn) and the
//! depth. The guesses of a decision are
//! drawn from the episode's policy seed and the decision's index, and are shared by all shot
//! sequences (common random numbers, so the shots are compared on the same futures); their
//! backups are averaged. Without a network the director is the plain greedy search over the
//! guesses' rewards.

use cinedrone_sim::eval::mix_seed;
use cinedrone_sim::{Env, Forecast, GuessKind, Observation, Policy, Shot};
use rayon::prelude::*;

use crate::policy::DqnPolicy;

/// How a lookahead director searches: the `lookahead[-K][-dD][-qP]` head of a policy name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Search {
    /// Guesses of the actor per decision, 1–64 (default 2: one of each kind, [`guess_kind`];
    /// the first is the goal guess alone).
    pub guesses: usize,
    /// Weight in [0, 1] of the network's own Q(s, a) in a shot's score, the rest on the
    /// guessed backup (default 0: the backup alone).
    pub q_weight: f64,
    /// Steps searched ahead, 1–3 (default 2): every sequence of that many shots is flown
    /// on each guess, the network's value after the last.
    pub depth: usize,
}

impl Default for Search {
    fn default() -> Self {
        Search { guesses: 2, q_weight: 0.0, depth: 2 }
    }
}

/// Splits a policy name `lookahead[-K][-dD][-qP]:MODEL` into its search and its model (`greedy`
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
        if let Some(d) = part.strip_prefix('d') {
            match d.parse::<usize>() {
                Ok(d) if (1..=3).contains(&d) => search.depth = d,
                _ => return Some(Err(format!("policy '{name}': the depth 'd{d}' must be d1, d2 or d3"))),
            }
        } else if let Some(p) = part.strip_prefix('q') {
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

/// A Q-network (or none) with a short search over guessed futures.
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
        let search = Search { guesses: search.guesses.max(1), q_weight: search.q_weight.clamp(0.0, 1.0), depth: search.depth.clamp(1, 3) };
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

    /// The value of flying `shot` from `env`: its reward, and γ times the best value of the
    /// `depth − 1` steps after it, or the network's γ·max Q after the last. Only a collision
    /// ends the future; after a step cut off by the episode's length the search stops there
    /// and takes the network's value (a flight has no end, and an episode's reward ends there).
    fn backup(&self, env: &Env, shot: Shot, depth: usize) -> f64 {
        let mut env = env.clone();
        let out = env.step(shot);
        if depth <= 1 || out.done() {
            return out.reward + self.value_after(&out.obs, out.terminated);
        }
        let gamma = self.net.as_ref().map_or(1.0, |n| f64::from(n.gamma()));
        let rest = Shot::ALL.iter().map(|&next| self.backup(&env, next, depth - 1)).fold(f64::NEG_INFINITY, f64::max);
        out.reward + gamma * rest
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
        let guesses: Vec<_> = (0..self.search.guesses as u64).map(|j| forecast.guess_as(guess_kind(j), mix_seed(decision ^ j))).collect();
        let q_now = self.net.as_ref().filter(|_| self.search.q_weight > 0.0).map(|net| net.q_values(obs));
        // Every (shot, guess) pair is flown on its own thread where there is one (a flight's
        // decision waits for the search); the backups are summed in a fixed order, so the
        // choice does not depend on the thread count.
        let pairs: Vec<(Shot, &Env)> = Shot::ALL.iter().flat_map(|&shot| guesses.iter().map(move |g| (shot, g))).collect();
        let backups: Vec<f64> = pairs.par_iter().map(|&(shot, g)| self.backup(g, shot, self.search.depth)).collect();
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

/// The kind of a decision's guess number `j`: they alternate, a walk to a goal the way the
/// actor goes (what a roaming actor does), then a walk straight on (what a route follower
/// does on a straight stretch). An observer cannot tell the two apart for sure, and the
/// average over one of each did better on the roaming validation layouts than two of
/// either (docs/results.md, "Sixth round").
pub fn guess_kind(j: u64) -> GuessKind {
    if j.is_multiple_of(2) { GuessKind::Goal } else { GuessKind::Straight }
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
        assert_eq!(ok("lookahead-8:runs/g"), (Search { guesses: 8, ..Search::default() }, "runs/g"));
        assert_eq!(ok("lookahead-2-q50:greedy"), (Search { guesses: 2, q_weight: 0.5, ..Search::default() }, "greedy"));
        assert_eq!(ok("lookahead-q25:a:b"), (Search { q_weight: 0.25, ..Search::default() }, "a:b"));
        assert_eq!(ok("lookahead-4-d1:runs/g"), (Search { guesses: 4, depth: 1, ..Search::default() }, "runs/g"));
        for bad in ["lookahead-d0:x", "lookahead-d4:x", "lookahead-0:x", "lookahead-65:x", "lookahead-x:x", "lookahead-q101:x", "lookahead--:x"] {
            assert!(parse_name(bad).unwrap().is_err(), "{bad}");
        }
        for not in ["runs/g", "lookaheadx:runs", "oracle:panel-a", "back"] {
            assert!(parse_name(not).is_none(), "{not}");
        }
    }
}
