//! The step's contract in Gymnasium's shape: an episode that runs its length is truncated,
//! one that ends in a collision is terminated, never both; a step after the end changes
//! nothing; and an action index names a shot only in 0–3.

use std::sync::Arc;

use cinedrone_planner::PlannerKind;
use cinedrone_sim::{Config, Env, Geometry, Shot};
use cinedrone_world::generate;

#[test]
fn an_episode_that_runs_its_length_is_truncated_not_terminated() {
    let cfg = Config::default();
    let geo = Arc::new(Geometry::new(generate::builtin("blockworld-train").unwrap(), &cfg));
    let mut env = Env::new(geo, Arc::new(cfg.clone()), "path").unwrap();
    assert!(env.done(), "an env that was never reset has no episode to step");
    env.reset(4);
    assert!(!env.done());
    for k in 1..=cfg.time.steps_per_episode {
        let out = env.step(Shot::Back);
        assert!(!out.terminated, "step {k}: the safety layer keeps back from colliding");
        assert_eq!(out.truncated, k == cfg.time.steps_per_episode, "step {k}");
        assert_eq!(out.done(), out.truncated);
    }
    assert!(env.done());
    let after = env.step(Shot::Left);
    assert!(after.truncated && !after.terminated && after.reward == 0.0 && after.info.frames.is_empty());
}

#[test]
fn a_collision_terminates_the_episode_and_is_not_a_truncation() {
    // Without the safety layer, the direct planner flies side shots into bigmap's city block.
    let mut cfg = Config::default();
    cfg.planner.safety = false;
    cfg.planner.kind = PlannerKind::Direct;
    let geo = Arc::new(Geometry::new(generate::builtin("bigmap").unwrap(), &cfg));
    let mut env = Env::new(geo, Arc::new(cfg.clone()), "block").unwrap();
    let mut collisions = 0;
    for seed in 0..40 {
        env.reset(seed);
        for shot in [Shot::Left, Shot::Right, Shot::Front, Shot::Left, Shot::Right] {
            let out = env.step(shot);
            assert!(!(out.terminated && out.truncated), "seed {seed}: both ends at once");
            assert_eq!(out.terminated, out.info.reward.collided, "seed {seed}");
            if out.terminated {
                collisions += 1;
                let after = env.step(Shot::Back);
                assert!(after.terminated && !after.truncated && after.info.frames.is_empty());
            }
            if out.done() {
                break;
            }
        }
    }
    assert!(collisions > 0, "no collision to test: the check above would be vacuous");
}

#[test]
fn only_0_to_3_are_shots() {
    for (i, shot) in Shot::ALL.into_iter().enumerate() {
        assert_eq!(Shot::try_from(i), Ok(shot));
        assert_eq!(shot.index(), i);
    }
    for i in [4, 5, 7, usize::MAX] {
        let e = Shot::try_from(i).unwrap_err();
        assert!(e.to_string().contains(&format!("action {i} is not a shot")), "{e}");
    }
}
