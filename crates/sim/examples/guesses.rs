//! How close the lookahead's guesses of the actor come to where it really walks: at each
//! decision of episodes flown with the back shot, the actor's true position 6 and 12 s on
//! against that of each of 4 guesses of each kind ([`Forecast::guess_as`]) and of a constant-velocity
//! forecast, over all decisions and split by whether the actor turned (its next 6 s leave the
//! way it was walking by more than 20°). The measurement behind the guess that walks straight
//! on (docs/results.md, "Fourth round"), the one that finishes a turn ("Fifth round") and
//! the one that walks to a goal the way the walker goes ("Sixth round").
//!
//! `cargo run --release -p cinedrone-sim --example guesses -- neighborhood@903 roam 30 9101`
//! (WORLD may list several worlds, separated by commas.)

use std::sync::Arc;

use cinedrone_sim::eval::{episode_seed, mix_seed};
use cinedrone_sim::{Config, Env, Forecast, Geometry, GuessKind, Shot};
use rayon::prelude::*;

/// One decision: the errors (m) of [constant velocity, the goal guesses' mean, the straight
/// guesses' mean] at [6 s, 12 s], and
/// whether the actor turned in the next 6 s.
struct Row {
    err: [[f64; 2]; 3],
    turned: bool,
}

/// The rows of every decision of the episode from `seed` that is followed by two more steps.
fn errors(env0: &Env, seed: u64) -> Vec<Row> {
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
            let ahead = t6 - now;
            let turned = v.length() >= 0.3 && ahead.length() > 0.5 && v.normalize().dot(ahead.normalize()) < 20f64.to_radians().cos();
            let mut err = [[(now + v * 6.0 - t6).length(), (now + v * 12.0 - t12).length()], [0.0; 2], [0.0; 2]];
            let forecast = Forecast::of(&env);
            for (k, kind) in [(1, GuessKind::Goal), (2, GuessKind::Straight)] {
                for j in 0..4 {
                    let mut g = forecast.guess_as(kind, mix_seed(seed ^ mix_seed(u64::from(env.step_index()) * 64 + j)));
                    g.step(Shot::Back);
                    err[k][0] += (g.actor().pos - t6).length() / 4.0;
                    g.step(Shot::Back);
                    err[k][1] += (g.actor().pos - t12).length() / 4.0;
                }
            }
            out.push(Row { err, turned });
        }
        if env.step(Shot::Back).done() {
            return out;
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [worlds, route, episodes, seed] = args.as_slice() else {
        eprintln!("usage: guesses WORLD[,WORLD...] ROUTE EPISODES SEED");
        std::process::exit(2);
    };
    let (episodes, seed): (u64, u64) = (episodes.parse().expect("EPISODES: a whole number"), seed.parse().expect("SEED: a whole number"));
    let mut rows = Vec::new();
    for world in worlds.split(',') {
        let cfg = Config::default();
        let geo = Arc::new(Geometry::new(cinedrone_world::generate::builtin(world).expect("a built-in world"), &cfg));
        let env0 = Env::new(geo, Arc::new(cfg), route).expect("a route of the world");
        rows.extend((0..episodes).into_par_iter().flat_map_iter(|i| errors(&env0, episode_seed(seed, i))).collect::<Vec<_>>());
    }
    println!("{worlds} / {route}, {episodes} episodes a world, seed {seed}, {} decisions: mean distance (m) from the actor's true position, 6 s / 12 s on", rows.len());
    let turned: Vec<&Row> = rows.iter().filter(|r| r.turned).collect();
    let straight: Vec<&Row> = rows.iter().filter(|r| !r.turned).collect();
    let mean = |set: &[&Row], k: usize, t: usize| set.iter().map(|r| r.err[k][t]).sum::<f64>() / set.len().max(1) as f64;
    println!("{:<24} {:>13} {:>19} {:>21}", "", "all", format!("turned ({})", turned.len()), format!("straight on ({})", straight.len()));
    let all: Vec<&Row> = rows.iter().collect();
    for (k, name) in ["constant velocity", "goal guess (mean of 4)", "straight (mean of 4)"].iter().enumerate() {
        let cell = |set: &[&Row]| format!("{:.2} / {:.2}", mean(set, k, 0), mean(set, k, 1));
        println!("{name:<24} {:>13} {:>19} {:>21}", cell(&all), cell(&turned), cell(&straight));
    }
}
