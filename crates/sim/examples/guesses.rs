//! How close the lookahead's guesses of the actor come to where it really walks: at each
//! decision of episodes flown with the back shot, the actor's true position 6 and 12 s on
//! against that of each of 4 guesses ([`Forecast::guess`]) and of a constant-velocity
//! forecast. The measurement behind the guess that walks straight on (docs/results.md,
//! "Fourth round").
//!
//! `cargo run --release -p cinedrone-sim --example guesses -- neighborhood@903 roam 30 9101`

use std::sync::Arc;

use cinedrone_sim::eval::{episode_seed, mix_seed};
use cinedrone_sim::{Config, Env, Forecast, Geometry, Shot};
use rayon::prelude::*;

/// [[constant velocity at 6 s, at 12 s], [the guesses' mean at 6 s, at 12 s]] in metres, for
/// every decision of the episode from `seed` that is followed by two more steps.
fn errors(env0: &Env, seed: u64) -> Vec<[[f64; 2]; 2]> {
    let mut env = env0.clone();
    env.reset(seed);
    let mut out = Vec::new();
    loop {
        let mut truth = env.clone();
        let first = truth.step(Shot::Back);
        let t6 = truth.actor().pos;
        if !first.done() {
            truth.step(Shot::Back);
            let t12 = truth.actor().pos;
            let (now, v) = (env.actor().pos, env.actor().forecast_velocity());
            let mut row = [[(now + v * 6.0 - t6).length(), (now + v * 12.0 - t12).length()], [0.0; 2]];
            let forecast = Forecast::of(&env);
            for j in 0..4 {
                let mut g = forecast.guess(mix_seed(seed ^ mix_seed(u64::from(env.step_index()) * 64 + j)));
                g.step(Shot::Back);
                row[1][0] += (g.actor().pos - t6).length() / 4.0;
                g.step(Shot::Back);
                row[1][1] += (g.actor().pos - t12).length() / 4.0;
            }
            out.push(row);
        }
        if env.step(Shot::Back).done() {
            return out;
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [world, route, episodes, seed] = args.as_slice() else {
        eprintln!("usage: guesses WORLD ROUTE EPISODES SEED");
        std::process::exit(2);
    };
    let (episodes, seed): (u64, u64) = (episodes.parse().expect("EPISODES: a whole number"), seed.parse().expect("SEED: a whole number"));
    let cfg = Config::default();
    let geo = Arc::new(Geometry::new(cinedrone_world::generate::builtin(world).expect("a built-in world"), &cfg));
    let env0 = Env::new(geo, Arc::new(cfg), route).expect("a route of the world");
    let rows: Vec<[[f64; 2]; 2]> = (0..episodes).into_par_iter().flat_map_iter(|i| errors(&env0, episode_seed(seed, i))).collect();
    let n = rows.len() as f64;
    println!("{world} / {route}, {episodes} episodes, seed {seed}, {} decisions: mean distance (m) from the actor's true position", rows.len());
    for (k, name) in ["constant velocity", "a guess (mean of 4)"].iter().enumerate() {
        let m = |t: usize| rows.iter().map(|r| r[k][t]).sum::<f64>() / n;
        println!("{name:<20} 6 s: {:5.2}   12 s: {:5.2}", m(0), m(1));
    }
}
