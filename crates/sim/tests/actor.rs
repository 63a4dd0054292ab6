//! The actor keeps walking: on every built-in world and on fresh layouts (generator seeds of
//! the training range), on every named route and roaming, the actor is never still for more
//! than a few seconds. A roaming actor used to stop for good when a lookahead shortcut was
//! refused near an obstacle (48 % of the time on a fresh neighborhood); this test fails on
//! that rule.

use std::sync::Arc;

use cinedrone_planner::PlannerKind;
use cinedrone_sim::{Config, Env, Geometry, Shot};
use cinedrone_world::generate;

/// The longest time (s) an actor may stand still in an episode.
const MAX_STILL_S: f64 = 3.0;

#[test]
fn the_actor_is_never_still_for_more_than_a_few_seconds() {
    let mut cfg = Config::default();
    // The actor does not depend on the drone's planner; the direct one keeps the test fast.
    cfg.planner.kind = PlannerKind::Direct;
    let mut names: Vec<String> = generate::builtin_names().iter().map(|s| s.to_string()).collect();
    names.extend(["neighborhood@5", "neighborhood@77", "bigmap@5", "blockworld-train@5"].map(String::from));
    let (mut frames, mut moving) = (0usize, 0usize);
    for name in &names {
        let world = generate::builtin(name).unwrap();
        let mut routes: Vec<String> = world.routes.keys().cloned().collect();
        routes.push("roam".into());
        let geo = Arc::new(Geometry::new(world, &cfg));
        for route in &routes {
            let mut env = Env::new(geo.clone(), Arc::new(cfg.clone()), route).unwrap();
            let episodes = if route == "roam" { 12 } else { 2 };
            for seed in 0..episodes {
                env.reset(seed);
                let (mut still_s, mut longest, mut last) = (0.0f64, 0.0f64, None::<cinedrone_world::DVec3>);
                loop {
                    let out = env.step(Shot::Back);
                    for f in &out.info.frames {
                        if let Some(p) = last {
                            frames += 1;
                            if (f.actor - p).length() > 1e-6 {
                                moving += 1;
                                still_s = 0.0;
                            } else {
                                still_s += cfg.time.tick_s;
                                longest = longest.max(still_s);
                            }
                        }
                        last = Some(f.actor);
                    }
                    if out.done() {
                        break;
                    }
                }
                assert!(longest <= MAX_STILL_S, "{name}/{route} seed {seed}: the actor stood still for {longest:.1} s");
            }
        }
    }
    assert!(moving as f64 / frames as f64 > 0.99, "the actor moved in only {moving} of {frames} frames");
}
