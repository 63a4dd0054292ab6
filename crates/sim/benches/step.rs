//! Criterion bench of one decision step (60 frames at 10 Hz: actor, planner, drone, camera
//! metrics, reward) for each planner, on the block world.

use std::sync::Arc;

use cinedrone_planner::PlannerKind;
use cinedrone_sim::{Config, Env, Geometry, Shot};
use criterion::{Criterion, criterion_group, criterion_main};

fn env_for(kind: PlannerKind) -> Env {
    let mut cfg = Config::default();
    cfg.planner.kind = kind;
    let world = cinedrone_world::generate::builtin("blockworld-train").unwrap();
    let geo = Arc::new(Geometry::new(world, &cfg));
    let mut env = Env::new(geo, Arc::new(cfg), "path").unwrap();
    env.reset(1);
    env
}

fn decision_step(c: &mut Criterion) {
    for name in cinedrone_planner::PlannerKind::NAMES {
        let env = env_for(PlannerKind::parse(name).unwrap());
        c.bench_function(&format!("decision_step/{name}"), |b| b.iter_batched(|| env.clone(), |mut e| e.step(Shot::Left), criterion::BatchSize::SmallInput));
    }
}

criterion_group!(benches, decision_step);
criterion_main!(benches);
