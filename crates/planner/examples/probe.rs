use cinedrone_planner::chomp::{ChompConfig, ChompPlanner};
use cinedrone_planner::{Limits, PlanRequest, Planner, Scene};
use cinedrone_world::{DVec3, DistanceField, HeightMap, ObjectClass};
fn main() {
    let args: Vec<f64> = std::env::args().skip(1).map(|s| s.parse().unwrap()).collect();
    let mut map = HeightMap::flat(60, 60, 1.0);
    map.fill_rect(20.0, 10.0, 30.0, 50.0, 10.0, ObjectClass::Building);
    let df = DistanceField::new(&map, 8.0);
    let scene = Scene { map: &map, df: &df };
    let mut cfg = ChompConfig::default();
    cfg.w_acc = args.first().copied().unwrap_or(3.0);
    cfg.max_iterations = args.get(1).copied().unwrap_or(20.0) as u32;
    cfg.eta = args.get(2).copied().unwrap_or(1.0);
    let shot = vec![DVec3::new(24.0, 30.0, 4.0); 41];
    let actor = vec![DVec3::new(14.0, 30.0, 0.9); 41];
    let mut pos = DVec3::new(16.0, 30.0, 4.0);
    let mut vel = DVec3::ZERO;
    let mut ch = ChompPlanner::new(cfg);
    for it in 0..12 {
        let req = PlanRequest { t0: it as f64 * 0.5, dt: 0.2, pos, vel, shot: &shot, actor: &actor, limits: Limits { max_speed: 5.0, max_accel: 3.0, radius: 0.5 } };
        let plan = ch.plan(&scene, &req);
        let cl: Vec<String> = plan.points.iter().step_by(4).map(|p| format!("{:.2}", df.distance(*p) - 0.5)).collect();
        let st = ch.stats();
        println!("{it}: its {} J {:.1}->{:.1} clear {}", st.iterations, st.initial_cost, st.final_cost, cl.join(" "));
        // Move along the plan for 0.5 s.
        let (p, v, _) = plan.sample(req.t0 + 0.5);
        pos = p;
        vel = v;
    }
}
