//! Criterion bench of one plan: CHOMP (cold and warm-started) and the direct planner, for a
//! left shot beside the block world's blocks, the case where every CHOMP term is active; and
//! of building the distance field the planner reads, which a training across generated worlds
//! pays for every fresh layout.

use cinedrone_planner::chomp::{ChompConfig, ChompPlanner};
use cinedrone_planner::{DirectConfig, DirectPlanner, Limits, PlanRequest, Planner, Scene};
use cinedrone_world::{DVec3, DistanceField, generate};
use criterion::{Criterion, criterion_group, criterion_main};

fn plan(c: &mut Criterion) {
    let world = generate::builtin("blockworld-train").unwrap();
    let df = DistanceField::new(&world.map, 10.0);
    let scene = Scene { map: &world.map, df: &df };
    // The actor walks north along the path at x = 32; the left shot is 8 m west of it.
    let actor: Vec<DVec3> = (0..=40).map(|k| DVec3::new(32.0, 60.0 + 0.28 * k as f64, 0.9)).collect();
    let shot: Vec<DVec3> = actor.iter().map(|a| DVec3::new(a.x - 8.0, a.y, a.z + 2.91)).collect();
    let req = PlanRequest { t0: 0.0, dt: 0.2, pos: DVec3::new(30.0, 57.0, 3.8), vel: DVec3::new(0.0, 1.4, 0.0), shot: &shot, actor: &actor, limits: Limits { max_speed: 5.0, max_accel: 3.0, radius: 0.5 } };
    c.bench_function("plan/chomp_cold", |b| {
        b.iter(|| ChompPlanner::new(ChompConfig::default()).plan(&scene, &req));
    });
    let mut warm = ChompPlanner::new(ChompConfig::default());
    warm.plan(&scene, &req);
    c.bench_function("plan/chomp_warm", |b| b.iter(|| warm.clone().plan(&scene, &req)));
    let mut direct = DirectPlanner::new(DirectConfig::default());
    c.bench_function("plan/direct", |b| b.iter(|| direct.plan(&scene, &req)));
}

fn field(c: &mut Criterion) {
    for name in ["blockworld-train", "bigmap", "neighborhood"] {
        let world = generate::builtin(name).unwrap();
        c.bench_function(&format!("field/build_{name}"), |b| b.iter(|| DistanceField::new(&world.map, 10.0)));
    }
}

criterion_group!(benches, plan, field);
criterion_main!(benches);
