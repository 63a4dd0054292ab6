//! The safety layer's contract, on every built-in world and route: with `[planner] safety`
//! on, the plan in flight at every decision boundary passes the exact collision rule (with
//! the tracking margin) over its whole horizon, flown by the drone's own tracker from the
//! drone's actual state, until the drone rests; no frame collides; and no shot target the
//! planner is given lies inside an obstacle. Episodes start from seeded random places and
//! fly seeded random shots, so the states are varied; the test can fail.

use std::sync::Arc;

use cinedrone_sim::safety::plan_is_clear;
use cinedrone_sim::{Config, Env, Geometry, Shot};
use cinedrone_world::{collides, generate};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn every_flown_plan_passes_the_collision_rule_and_targets_are_free() {
    let cfg = Config::default();
    assert!(cfg.planner.safety, "safety is on by default");
    let (dt, margin, r) = (cfg.time.tick_s, cfg.planner.safety_margin_m, cfg.drone.radius);
    let mut rng = ChaCha8Rng::seed_from_u64(1212);
    let (mut plans, mut targets) = (0usize, 0usize);
    for name in generate::builtin_names() {
        let world = generate::builtin(name).unwrap();
        let mut routes: Vec<String> = world.routes.keys().cloned().collect();
        routes.push("roam".into());
        let geo = Arc::new(Geometry::new(world, &cfg));
        let map = &geo.world.map;
        for route in &routes {
            let mut env = Env::new(geo.clone(), Arc::new(cfg.clone()), route).unwrap();
            for _ in 0..4 {
                let seed = rng.random::<u64>();
                env.reset(seed);
                loop {
                    // Targets of the next plan: clear of obstacles.
                    for t in env.plan_request().shot {
                        assert!(!collides(map, t, r), "{name}/{route} seed {seed}: target inside an obstacle at {t:?}");
                        targets += 1;
                    }
                    let out = env.step(Shot::ALL[rng.random_range(0..4)]);
                    assert!(!out.info.reward.collided, "{name}/{route} seed {seed}: collided in step {}", out.info.step);
                    // The plan in flight, flown on from here, stays clear until the drone rests.
                    assert!(plan_is_clear(map, env.drone(), env.plan(), env.time(), dt, &cfg.drone, margin), "{name}/{route} seed {seed}: the plan in flight after step {} fails the check", out.info.step);
                    plans += 1;
                    if out.done() {
                        break;
                    }
                }
            }
        }
    }
    assert!(plans > 200 && targets > 8000, "{plans} plans, {targets} targets checked");
}

#[test]
fn without_the_safety_layer_the_same_check_can_fail() {
    // The check above is not vacuous: with safety off, side shots in bigmap's city block
    // leave plans in flight that fail it (or crash).
    let mut cfg = Config::default();
    cfg.planner.safety = false;
    let geo = Arc::new(Geometry::new(generate::builtin("bigmap").unwrap(), &cfg));
    let map = &geo.world.map;
    let mut env = Env::new(geo.clone(), Arc::new(cfg.clone()), "block").unwrap();
    let mut failures = 0;
    for seed in 0..30 {
        env.reset(seed);
        for shot in [Shot::Left, Shot::Right, Shot::Front, Shot::Left, Shot::Right] {
            let out = env.step(shot);
            if out.info.reward.collided || !plan_is_clear(map, env.drone(), env.plan(), env.time(), cfg.time.tick_s, &cfg.drone, cfg.planner.safety_margin_m) {
                failures += 1;
            }
            if out.done() {
                break;
            }
        }
    }
    assert!(failures > 0, "no unsafe plan without the safety layer");
}
