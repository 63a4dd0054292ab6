//! The oracle's branch and bound gives exactly what the plain exhaustive search gives (the
//! same return, bit for bit, and the same sequence, ties included) on the block worlds,
//! bigmap's pillars and the neighborhood, from episode starts and from the middle of an
//! episode.

use std::sync::Arc;

use cinedrone_sim::eval::episode_seed;
use cinedrone_sim::policy::{best_sequence, best_sequence_exhaustive};
use cinedrone_sim::{Config, Env, Geometry, Shot};
use cinedrone_world::generate;

fn env(world: &str, route: &str, steps: u32) -> Env {
    let mut cfg = Config::default();
    cfg.time.steps_per_episode = steps;
    let geo = Arc::new(Geometry::new(generate::builtin(world).unwrap(), &cfg));
    Env::new(geo, Arc::new(cfg), route).unwrap()
}

fn same(env: &Env, what: &str) {
    let ex = best_sequence_exhaustive(env);
    let bb = best_sequence(env);
    assert_eq!(ex.0.to_bits(), bb.0.to_bits(), "{what}: return {} vs {}", ex.0, bb.0);
    assert_eq!(ex.1, bb.1, "{what}: sequence");
}

#[test]
fn branch_and_bound_equals_exhaustive_search() {
    for (world, route, steps, seeds) in [("blockworld-train", "path", 4, 0..3u64), ("blockworld-test2", "path", 3, 0..3), ("bigmap", "pillar", 3, 0..2), ("neighborhood", "roam", 3, 0..2)] {
        let mut e = env(world, route, steps);
        for s in seeds {
            e.reset(episode_seed(11, s));
            same(&e, &format!("{world}/{route} seed {s}, from the start"));
        }
    }
    // From the middle of an episode, with the shot already repeated (the bound depends on c).
    let mut e = env("blockworld-test1", "path", 5);
    e.reset(episode_seed(3, 0));
    e.step(Shot::Left);
    e.step(Shot::Left);
    same(&e, "blockworld-test1 after two left steps");
}

#[test]
fn one_step_episodes_agree() {
    // The smallest tree: the bound cuts nothing that matters, and both must still pick the
    // same shot (the first of the highest, in action order) on every seed.
    let mut e = env("blockworld-train", "path", 1);
    for s in 0..6 {
        e.reset(episode_seed(5, s));
        same(&e, &format!("one step, seed {s}"));
    }
}
