//! CHOMP's contract: exact gradients, clearance from walls, lines of sight kept where the
//! direct planner loses them, flyable accelerations, plans that stay on the map, and a line
//! search that backtracks to the minimum of its model.

use cinedrone_planner::chomp::{Backtrack, ChompConfig, ChompPlanner, Problem, clearance_cost};
use cinedrone_planner::{DirectConfig, DirectPlanner, Limits, PlanRequest, Planner, Scene};
use cinedrone_world::raycast::line_of_sight;
use cinedrone_world::{DVec3, DistanceField, HeightMap, ObjectClass};

const LIMITS: Limits = Limits { max_speed: 5.0, max_accel: 3.0, radius: 0.5 };

fn request<'a>(pos: DVec3, vel: DVec3, shot: &'a [DVec3], actor: &'a [DVec3]) -> PlanRequest<'a> {
    PlanRequest { t0: 0.0, dt: 0.2, pos, vel, shot, actor, limits: LIMITS }
}

/// Checks ∇J of one configuration against central differences of J.
fn check_gradient(cfg: &ChompConfig, map: &HeightMap) {
    let df = DistanceField::new(map, 8.0);
    let scene = Scene { map, df: &df };
    let n = 40;
    let shot: Vec<DVec3> = (0..=n).map(|k| DVec3::new(12.0 + 0.3 * k as f64, 20.0, 3.8)).collect();
    let actor: Vec<DVec3> = (0..=n).map(|k| DVec3::new(20.0 + 0.28 * k as f64, 20.0, 0.9)).collect();
    let req = request(DVec3::new(11.0, 19.3, 3.3), DVec3::new(1.0, 0.5, 0.0), &shot, &actor);
    let problem = Problem::new(&scene, &req, cfg);
    // A wavy trajectory through the obstacle's clearance zone, off the voxel grid points and
    // off the kinks of the clearance (where the nearest of obstacle and ground changes).
    let x: Vec<DVec3> = (1..=n).map(|k| DVec3::new(11.0 + 0.37 * k as f64, 19.3 + 0.9 * (k as f64 * 0.4).sin(), 3.3 + 0.0317 * k as f64)).collect();
    let mut grad = vec![DVec3::ZERO; n];
    problem.evaluate(&x, Some(&mut grad));
    let h = 1e-5;
    let mut worst: f64 = 0.0;
    for i in 0..n {
        for axis in 0..3 {
            let mut xp = x.clone();
            let mut xm = x.clone();
            xp[i][axis] += h;
            xm[i][axis] -= h;
            let fd = (problem.evaluate(&xp, None).total - problem.evaluate(&xm, None).total) / (2.0 * h);
            let err = (fd - grad[i][axis]).abs() / (1.0 + fd.abs());
            worst = worst.max(err);
        }
    }
    assert!(worst < 1e-4, "worst relative gradient error {worst} (obs {} occ {} shot {} braking {})", cfg.lambda_obs, cfg.lambda_occ, cfg.lambda_shot, cfg.braking_clearance);
}

fn pillar_map() -> HeightMap {
    let mut map = HeightMap::flat(40, 60, 1.0);
    map.fill_rect(15.0, 17.0, 18.0, 21.0, 6.0, ObjectClass::Pillar);
    map
}

#[test]
fn each_cost_gradient_matches_finite_differences() {
    let map = pillar_map();
    let base = ChompConfig::default();
    // Each term alone (the smoothness term is always there), then all together.
    let only = |obs: f64, occ: f64, shot: f64| ChompConfig { lambda_obs: obs, lambda_occ: occ, lambda_shot: shot, ..base.clone() };
    check_gradient(&only(0.0, 0.0, 1e-9), &map);
    check_gradient(&only(0.0, 0.0, 1.0), &map);
    check_gradient(&ChompConfig { braking_clearance: true, ..only(1.0, 0.0, 1e-9) }, &map);
    check_gradient(&ChompConfig { braking_clearance: true, ..base.clone() }, &map);
    check_gradient(&only(1.0, 0.0, 1e-9), &map);
    check_gradient(&only(0.0, 1.0, 1e-9), &map);
    check_gradient(&base, &map);
}

/// The obstacle cost of a straight line of waypoints at `speed` m/s from `from` along `dir`.
fn line_cost(map: &HeightMap, braking: bool, from: DVec3, dir: DVec3, speed: f64) -> f64 {
    let df = DistanceField::new(map, 8.0);
    let scene = Scene { map, df: &df };
    let n = 10;
    let pts: Vec<DVec3> = (0..=n).map(|k| from + dir * (speed * 0.2 * k as f64)).collect();
    let actor = vec![DVec3::new(1.0, 1.0, 0.9); n + 1];
    let req = request(from, dir * speed, &pts, &actor);
    let cfg = ChompConfig { braking_clearance: braking, lambda_occ: 0.0, ..ChompConfig::default() };
    Problem::new(&scene, &req, &cfg).evaluate(&pts[1..], None).obs
}

#[test]
fn braking_clearance_keeps_room_ahead_not_beside() {
    // A wall across x = 30..32 and a long wall along y = 24..26.
    let mut map = HeightMap::flat(40, 60, 1.0);
    map.fill_rect(30.0, 0.0, 32.0, 20.0, 10.0, ObjectClass::Building);
    map.fill_rect(0.0, 24.0, 28.0, 26.0, 10.0, ObjectClass::Building);
    // Flying at 4 m/s toward the wall, ending 3 m short of it: 2.5 m clear of the body,
    // beyond ε = 1.5 m, but the braking distance 16/6 = 2.7 m ahead reaches into ε.
    let toward = (DVec3::new(19.0, 10.0, 4.0), DVec3::X);
    assert_eq!(line_cost(&map, false, toward.0, toward.1, 4.0), 0.0);
    assert!(line_cost(&map, true, toward.0, toward.1, 4.0) > 0.0);
    // Flying as fast along the long wall, 3 m from it: the term adds nothing.
    let along = (DVec3::new(2.0, 21.0, 4.0), DVec3::X);
    assert_eq!(line_cost(&map, false, along.0, along.1, 4.0), 0.0);
    assert_eq!(line_cost(&map, true, along.0, along.1, 4.0), 0.0);
}

#[test]
fn clearance_cost_is_chomps() {
    let eps = 2.0;
    assert_eq!(clearance_cost(3.0, eps), (0.0, 0.0));
    assert_eq!(clearance_cost(1.0, eps), (0.25, -0.5));
    assert_eq!(clearance_cost(-1.0, eps), (2.0, -1.0));
    // Continuous at 0 and at ε.
    assert!((clearance_cost(1e-9, eps).0 - clearance_cost(-1e-9, eps).0).abs() < 1e-8);
}

/// Smallest body clearance along a plan, sampled finely between waypoints.
fn min_clearance(df: &DistanceField, points: &[DVec3]) -> f64 {
    let mut m = f64::INFINITY;
    for w in points.windows(2) {
        for j in 0..=10 {
            let p = w[0].lerp(w[1], j as f64 / 10.0);
            m = m.min(df.distance(p) - LIMITS.radius);
        }
    }
    m
}

#[test]
fn plan_clears_a_wall_between_drone_and_goal() {
    let mut map = HeightMap::flat(60, 60, 1.0);
    // A wall 4.5 m tall, 3 m thick, across the whole straight line.
    map.fill_rect(16.0, 10.0, 19.0, 50.0, 4.5, ObjectClass::Building);
    let df = DistanceField::new(&map, 8.0);
    let scene = Scene { map: &map, df: &df };
    let cfg = ChompConfig::default();
    let shot = vec![DVec3::new(26.0, 30.0, 4.0); 41];
    let actor = vec![DVec3::new(34.0, 30.0, 0.9); 41];
    let req = request(DVec3::new(9.0, 30.0, 4.0), DVec3::ZERO, &shot, &actor);
    let mut chomp = ChompPlanner::new(cfg.clone());
    // Replanning as the simulator does lets the warm start converge.
    let mut plan = chomp.plan(&scene, &req);
    for _ in 0..5 {
        plan = chomp.plan(&scene, &req);
    }
    let clear = min_clearance(&df, &plan.points);
    assert!(clear >= cfg.epsilon_obs_m / 2.0, "clearance {clear}");
    // And it gets past the wall.
    assert!(plan.points.last().unwrap().x > 20.0, "{:?}", plan.points.last());
}

#[test]
fn occlusion_term_keeps_the_line_of_sight_where_direct_loses_it() {
    // A tall pillar between the ideal shot and the actor.
    let mut map = HeightMap::flat(60, 60, 1.0);
    map.fill_rect(23.0, 29.0, 25.0, 31.0, 12.0, ObjectClass::Pillar);
    let df = DistanceField::new(&map, 8.0);
    let scene = Scene { map: &map, df: &df };
    let actor_c = DVec3::new(30.0, 30.0, 0.9);
    let shot = vec![DVec3::new(20.0, 30.0, 3.8); 41];
    let actor = vec![actor_c; 41];
    let start = DVec3::new(20.0, 26.0, 3.8);
    let req = request(start, DVec3::ZERO, &shot, &actor);
    let mut direct = DirectPlanner::new(DirectConfig::default());
    let d = direct.plan(&scene, &req);
    let mut chomp = ChompPlanner::new(ChompConfig::default());
    let mut c = chomp.plan(&scene, &req);
    for _ in 0..5 {
        c = chomp.plan(&scene, &req);
    }
    let end = |pts: &[DVec3]| *pts.last().unwrap();
    assert!(!line_of_sight(&map, end(&d.points), actor_c), "direct ends behind the pillar");
    assert!(line_of_sight(&map, end(&c.points), actor_c), "CHOMP keeps the actor in view: {:?}", end(&c.points));
    // Without the occlusion term CHOMP would sit behind the pillar too.
    let mut blind = ChompPlanner::new(ChompConfig { lambda_occ: 0.0, ..Default::default() });
    let mut b = blind.plan(&scene, &req);
    for _ in 0..5 {
        b = blind.plan(&scene, &req);
    }
    assert!(!line_of_sight(&map, end(&b.points), actor_c));
}

#[test]
fn accelerations_stay_within_the_limits_and_the_plan_stays_on_the_map() {
    let map = pillar_map();
    let df = DistanceField::new(&map, 8.0);
    let scene = Scene { map: &map, df: &df };
    // A goal far off the map's west edge and a fast start toward it, with room to brake.
    let shot = vec![DVec3::new(-30.0, 5.0, 3.8); 41];
    let actor = vec![DVec3::new(-20.0, 5.0, 0.9); 41];
    let req = request(DVec3::new(10.0, 30.0, 3.0), DVec3::new(-4.0, 2.0, 0.0), &shot, &actor);
    let mut chomp = ChompPlanner::new(ChompConfig::default());
    for _ in 0..3 {
        let plan = chomp.plan(&scene, &req);
        let mut v_prev = req.vel;
        for w in plan.points.windows(2) {
            let v = (w[1] - w[0]) / plan.dt;
            assert!(v.length() <= LIMITS.max_speed + 1e-6, "speed {}", v.length());
            let acc = ((v - v_prev) / plan.dt).length();
            assert!(acc <= LIMITS.max_accel + 1e-6, "acceleration {acc} at {:?}", w[1]);
            v_prev = v;
        }
        for p in &plan.points {
            assert!(map.contains(p.truncate()), "left the map at {p:?}");
            assert!(p.z >= 0.0);
        }
    }
}

/// The line search rejects a trial on J's field-free part alone when that part exceeds the
/// threshold, which is only the decision the full J makes if that part is a lower bound of J
/// with the bits of J's first two terms: checked on trajectories in and around the pillar's
/// clearance zone.
#[test]
fn the_field_free_cost_is_the_first_terms_of_j_and_a_lower_bound() {
    let map = pillar_map();
    let df = DistanceField::new(&map, 8.0);
    let scene = Scene { map: &map, df: &df };
    let n = 40;
    let shot: Vec<DVec3> = (0..=n).map(|k| DVec3::new(12.0 + 0.3 * k as f64, 20.0, 3.8)).collect();
    let actor: Vec<DVec3> = (0..=n).map(|k| DVec3::new(20.0 + 0.28 * k as f64, 20.0, 0.9)).collect();
    let req = request(DVec3::new(11.0, 19.3, 3.3), DVec3::new(1.0, 0.5, 0.0), &shot, &actor);
    let cfg = ChompConfig::default();
    let problem = Problem::new(&scene, &req, &cfg);
    for wave in 0..50 {
        let a = 0.1 * wave as f64;
        let x: Vec<DVec3> = (1..=n).map(|k| DVec3::new(11.0 + 0.37 * k as f64, 19.3 + a * (k as f64 * 0.4).sin(), 3.3 + 0.05 * a * k as f64)).collect();
        let costs = problem.evaluate(&x, None);
        let free = problem.field_free_cost(&x);
        assert_eq!(free.to_bits(), (costs.smooth + cfg.lambda_shot * costs.shot).to_bits());
        assert!(free <= costs.total, "{free} > {}", costs.total);
        assert!(costs.obs >= 0.0 && costs.occ >= 0.0);
    }
}

/// A rejected step is shortened to the minimum of the parabola through J, its slope and the
/// trial's J, within 10–50 % of the step; halving halves; what is not a descent halves.
#[test]
fn backtracking_goes_to_the_parabolas_minimum_within_its_safeguards() {
    // J(τ) = 10 − 4τ + aτ²: the minimum is at 2/a.
    let j = |a: f64, t: f64| 10.0 - 4.0 * t + a * t * t;
    let q = Backtrack::Quadratic;
    for (a, t, want) in [(5.0, 1.0, 0.4), (2.5, 2.0, 0.8), (100.0, 1.0, 0.1), (2.05, 1.0, 0.5)] {
        let got = q.shorten(t, 10.0, 4.0, j(a, t));
        assert!((got - want).abs() < 1e-12, "a {a} t {t}: {got}, want {want}");
    }
    // A lower bound of the trial's J (an evaluation that stopped early) gives a step no
    // shorter than the exact J would.
    assert!(q.shorten(1.0, 10.0, 4.0, j(5.0, 1.0) - 1.0) >= q.shorten(1.0, 10.0, 4.0, j(5.0, 1.0)));
    assert_eq!(Backtrack::Halve.shorten(0.8, 10.0, 4.0, 50.0), 0.4);
    for seen in [f64::NAN, f64::INFINITY] {
        let got = q.shorten(1.0, 10.0, 4.0, seen);
        assert!((0.1..=0.5).contains(&got), "{seen}: {got}");
    }
    assert_eq!(q.shorten(1.0, 10.0, 0.0, 20.0), 0.5, "no descent: halve");
    assert_eq!(q.shorten(1.0, 10.0, f64::NAN, 20.0), 0.5);
}

/// Over replanning sequences around the pillar and a wall, the quadratic backtracking reads
/// the field fewer times than halving did and ends no higher in J.
#[test]
fn quadratic_backtracking_reads_the_field_less_for_no_higher_cost() {
    let mut wall = HeightMap::flat(60, 60, 1.0);
    wall.fill_rect(16.0, 10.0, 19.0, 50.0, 4.5, ObjectClass::Building);
    let maps = [pillar_map(), wall];
    let (mut evals, mut cost) = ([0u32; 2], [0.0f64; 2]);
    for map in &maps {
        let df = DistanceField::new(map, 8.0);
        let scene = Scene { map, df: &df };
        for case in 0..12 {
            let c = case as f64;
            let shot: Vec<DVec3> = (0..=40).map(|k| DVec3::new(8.0 + 0.5 * k as f64, 12.0 + 2.0 * c, 3.8)).collect();
            let actor: Vec<DVec3> = (0..=40).map(|k| DVec3::new(14.0 + 0.5 * k as f64, 14.0 + 2.0 * c, 0.9)).collect();
            let req = request(DVec3::new(6.0 + c, 10.0 + 2.5 * c, 3.0 + 0.1 * c), DVec3::new(1.0, 0.3 * (c - 6.0), 0.0), &shot, &actor);
            for (i, backtrack) in [Backtrack::Halve, Backtrack::Quadratic].into_iter().enumerate() {
                let mut chomp = ChompPlanner::new(ChompConfig { backtrack, ..ChompConfig::default() });
                for _ in 0..4 {
                    chomp.plan(&scene, &req);
                    evals[i] += chomp.stats().evaluations;
                    cost[i] += chomp.stats().final_cost;
                }
            }
        }
    }
    assert!(evals[1] < evals[0], "evaluations: quadratic {} against halving {}", evals[1], evals[0]);
    assert!(cost[1] <= cost[0] * 1.001, "J: quadratic {} against halving {}", cost[1], cost[0]);
    eprintln!("evaluations {evals:?}, J {cost:?}");
}
