//! How much of the oracle a short search reaches when it knows the episode's true future, and
//! when it only has guesses of it: the diagnosis behind the lookahead director
//! (docs/results.md, "Third round"). For each episode it flies the exact oracle, a greedy
//! search over the next 1, 2 or 3 steps of the true episode (a clone of the environment), and
//! the same one-step search over 4 guesses of the actor ([`Forecast::guess`]), no network.
//!
//! `cargo run --release -p cinedrone-sim --example foresight -- neighborhood@903 roam 20 9101`

use std::sync::Arc;

use cinedrone_sim::eval::{episode_seed, mix_seed};
use cinedrone_sim::policy::best_sequence;
use cinedrone_sim::{Config, Env, Forecast, Geometry, Shot};
use rayon::prelude::*;

/// The best return of the next `depth` steps from `env` and the first shot of it.
fn search(env: &Env, depth: usize) -> (f64, Shot) {
    let mut best = (f64::NEG_INFINITY, Shot::Back);
    for shot in Shot::ALL {
        let mut child = env.clone();
        let out = child.step(shot);
        let rest = if depth > 1 && !out.done() { search(&child, depth - 1).0 } else { 0.0 };
        if out.reward + rest > best.0 {
            best = (out.reward + rest, shot);
        }
    }
    best
}

/// The shot with the best mean reward over `k` guesses of the next step.
fn guessed(env: &Env, k: u64, seed: u64) -> Shot {
    let forecast = Forecast::of(env);
    let guesses: Vec<Env> = (0..k).map(|j| forecast.guess(mix_seed(seed ^ mix_seed(u64::from(env.step_index()) * 64 + j)))).collect();
    let score = |shot: Shot| guesses.iter().map(|g| g.clone().step(shot).reward).sum::<f64>();
    let mut best = (f64::NEG_INFINITY, Shot::Back);
    for shot in Shot::ALL {
        let s = score(shot);
        if s > best.0 {
            best = (s, shot);
        }
    }
    best.1
}

/// (return, steps) of an episode from `seed` flown by `pick`.
fn fly(env0: &Env, seed: u64, pick: impl Fn(&Env) -> Shot) -> (f64, f64) {
    let mut env = env0.clone();
    env.reset(seed);
    let (mut total, mut steps) = (0.0, 0.0);
    loop {
        let out = env.step(pick(&env));
        (total, steps) = (total + out.reward, steps + 1.0);
        if out.done() {
            return (total, steps);
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [world, route, episodes, seed] = args.as_slice() else {
        eprintln!("usage: foresight WORLD ROUTE EPISODES SEED");
        std::process::exit(2);
    };
    let (episodes, seed): (u64, u64) = (episodes.parse().expect("EPISODES: a whole number"), seed.parse().expect("SEED: a whole number"));
    let cfg = Config::default();
    let geo = Arc::new(Geometry::new(cinedrone_world::generate::builtin(world).expect("a built-in world"), &cfg));
    let env0 = Env::new(geo, Arc::new(cfg), route).expect("a route of the world");
    let rows: Vec<[(f64, f64); 5]> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let s = episode_seed(seed, i);
            let mut e = env0.clone();
            e.reset(s);
            let (ret, seq) = best_sequence(&e);
            [(ret, seq.len() as f64), fly(&env0, s, |e| search(e, 1).1), fly(&env0, s, |e| search(e, 2).1), fly(&env0, s, |e| search(e, 3).1), fly(&env0, s, |e| guessed(e, 4, s))]
        })
        .collect();
    let per_step = |j: usize| rows.iter().map(|r| r[j].0).sum::<f64>() / rows.iter().map(|r| r[j].1).sum::<f64>();
    let oracle = per_step(0);
    println!("{world} / {route}, {episodes} episodes, seed {seed}: reward per step (share of the oracle)");
    println!("oracle                          {oracle:.3}");
    for (j, name) in [(1, "true future, 1 step"), (2, "true future, 2 steps"), (3, "true future, 3 steps"), (4, "4 guesses, 1 step")] {
        println!("{name:<31} {:.3} ({:.1} %)", per_step(j), 100.0 * per_step(j) / oracle);
    }
}
