//! Tests of the camera renderer.

use super::*;
use cinedrone_sim::camera::{Body, frame_metrics};

fn small_camera() -> CameraConfig {
    CameraConfig { width: 320, height: 180, ..CameraConfig::default() }
}

#[test]
fn sky_above_the_horizon_when_looking_level() {
    let map = HeightMap::flat(100, 100, 1.0);
    let scene = Scene::new(Arc::new(map.clone()), &RenderConfig::default()).unwrap();
    let cam = small_camera();
    let eye = DVec3::new(50.0, 20.0, 3.0);
    let view = View::look_at(eye, eye + DVec3::Y, &cam);
    let f = scene.render(&view, None);
    for y in 0..cam.height / 2 - 1 {
        for x in (0..cam.width).step_by(7) {
            let d = view.ray(x as f64 + 0.5, y as f64 + 0.5);
            assert_eq!(f.pixel(x, y), scene.sky_rgb(d), "pixel ({x}, {y})");
        }
    }
    // Below the horizon: ground, greener than it is blue.
    let [r, g, b] = f.pixel(cam.width / 2, cam.height - 1);
    assert!(g > b && g > r, "{r} {g} {b}");
    assert_eq!(f.actor_pixels(), 0);
}

#[test]
fn unoccluded_actor_fills_the_image_centre() {
    let map = HeightMap::flat(100, 100, 1.0);
    let scene = Scene::new(Arc::new(map.clone()), &RenderConfig::default()).unwrap();
    let (actor, cam) = (ActorConfig::default(), small_camera());
    let feet = DVec3::new(50.0, 50.0, 0.0);
    let drone = DVec3::new(50.0, 42.0, 0.9 + 8.0 * 20f64.to_radians().tan());
    let view = View::gimbal(drone, feet, &actor, &cam);
    let f = scene.render(&view, Some(&Figure::actor(feet, &actor)));
    let (cx, cy) = (cam.width / 2, cam.height / 2);
    for (x, y) in [(cx, cy), (cx - 1, cy - 1), (cx - 1, cy), (cx, cy - 1)] {
        assert!(f.actor_at(x, y), "({x}, {y})");
    }
    // Far from the centre, no actor.
    assert!(!f.actor_at(0, 0) && !f.actor_at(cx + 40, cy));
    let [r, g, b] = f.pixel(cx, cy);
    assert!(r > 150 && r > g && g > b, "bright orange body, got {r} {g} {b}");
}

#[test]
fn a_wall_between_actor_and_camera_removes_it_from_the_mask() {
    let mut map = HeightMap::flat(60, 60, 1.0);
    map.fill_rect(34.0, 20.0, 35.0, 40.0, 10.0, ObjectClass::Building);
    let scene = Scene::new(Arc::new(map.clone()), &RenderConfig::default()).unwrap();
    let (actor, cam) = (ActorConfig::default(), small_camera());
    let feet = DVec3::new(30.0, 30.0, 0.0);
    let view = View::gimbal(DVec3::new(38.0, 30.0, 3.8), feet, &actor, &cam);
    let f = scene.render(&view, Some(&Figure::actor(feet, &actor)));
    assert_eq!(f.actor_pixels(), 0);
    // The wall is what fills the centre: building colour, lit or not.
    let [r, g, b] = f.pixel(cam.width / 2, cam.height / 2);
    assert!(r >= g && g >= b && r > 60, "{r} {g} {b}");
}

#[test]
fn output_is_deterministic_and_independent_of_threads() {
    let world = cinedrone_world::generate::builtin("blockworld-train").unwrap();
    let scene = Scene::new(world.map.clone(), &RenderConfig::default()).unwrap();
    let (actor, cam) = (ActorConfig::default(), small_camera());
    let route = &world.routes["path"];
    let feet = route.point_at(60.0).extend(0.0);
    let view = View::gimbal(feet + DVec3::new(0.0, -8.0, 4.8), feet, &actor, &cam);
    let fig = Figure::actor(feet, &actor);
    let a = scene.render(&view, Some(&fig));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let b = pool.install(|| scene.render(&view, Some(&fig)));
    assert_eq!(a, b);
    assert!(a.actor_pixels() > 0);
}

#[test]
fn the_ray_walk_agrees_with_the_worlds_grid_ray_cast() {
    // The pyramid walk must find exactly what `raycast::first_hit` finds on the plain grid.
    let world = cinedrone_world::generate::builtin("neighborhood").unwrap();
    let map = &world.map;
    let scene = Scene::new(world.map.clone(), &RenderConfig::default()).unwrap();
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut rnd = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut hits, mut n) = (0, 0);
    for _ in 0..2000 {
        let o = DVec3::new(rnd() * map.width_m(), rnd() * map.depth_m(), 0.5 + rnd() * 20.0);
        if map.height_at(o.truncate()) >= o.z {
            continue; // inside an obstacle
        }
        n += 1;
        let az = rnd() * std::f64::consts::TAU;
        let el = (rnd() - 0.7) * 1.2;
        let d = DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
        let ours = scene.trace(o, d);
        let theirs = cinedrone_world::raycast::first_hit(map, o, d, 1e4);
        match (ours, theirs) {
            (Some(a), Some((t, r, c, side))) => {
                hits += 1;
                assert!((a.t - t).abs() < 1e-6, "t {} vs {t} from {o} along {d}", a.t);
                assert_eq!((a.r, a.c), (r, c), "cell from {o} along {d}");
                assert_eq!(a.wall.is_some(), side.is_some());
                if let (Some(w), Some(s)) = (a.wall, side) {
                    assert_eq!(w, s, "wall normal from {o} along {d}");
                }
            }
            (None, None) => {}
            (a, b) => panic!("from {o} along {d}: ours {a:?}, first_hit {b:?}"),
        }
    }
    assert!(hits > n / 2, "{hits} of {n}");
}

#[test]
fn shadows_fall_away_from_the_sun() {
    // A tall block: the ground on its far side from the sun is darker than on the sunny side.
    let mut map = HeightMap::flat(80, 80, 1.0);
    map.fill_rect(38.0, 38.0, 42.0, 42.0, 12.0, ObjectClass::Building);
    let cfg = RenderConfig::default();
    let scene = Scene::new(Arc::new(map.clone()), &cfg).unwrap();
    let sun = cfg.sun_dir();
    let away = DVec2::new(-sun.x, -sun.y).normalize();
    let shade_at = |p: DVec2| {
        let eye = p.extend(30.0);
        let view = View::look_at(eye, p.extend(0.0), &small_camera());
        scene.render(&view, None).pixel(160, 90)
    };
    let lit = shade_at(DVec2::new(40.0, 40.0) - away * 6.0);
    let dark = shade_at(DVec2::new(40.0, 40.0) + away * 6.0);
    assert!(lit[1] as i32 > dark[1] as i32 + 40, "lit {lit:?} dark {dark:?}");
}

/// The rendered presence ratio against the simulator's metric, over poses with and without
/// partial occlusion. Returns (label, rendered, simulated) per pose.
pub(crate) fn presence_cases() -> Vec<(String, f64, f64)> {
    let (actor, camera) = (ActorConfig::default(), CameraConfig::default());
    let mut out = vec![];
    let feet2 = DVec2::new(30.0, 30.0);
    let open = HeightMap::flat(60, 60, 1.0);
    let mut low_wall = HeightMap::flat(60, 60, 1.0);
    low_wall.fill_rect(31.0, 20.0, 32.0, 40.0, 1.0, ObjectClass::Building);
    let mut half_wall = HeightMap::flat(60, 60, 1.0);
    half_wall.fill_rect(32.0, 20.0, 33.0, 40.0, 1.3, ObjectClass::Building);
    let mut side_wall = HeightMap::flat(60, 60, 1.0);
    side_wall.fill_rect(33.0, 30.05, 34.0, 40.0, 6.0, ObjectClass::Building);
    let theta = 20f64.to_radians();
    let mut poses: Vec<(&str, &HeightMap, DVec3)> = vec![];
    for az in [0.0f64, 0.7, 2.0, 3.5, 5.0] {
        for dist in [5.0, 8.0, 12.0] {
            let cam = feet2.extend(0.9) + DVec3::new(dist * az.cos(), dist * az.sin(), dist * theta.tan());
            poses.push(("open", &open, cam));
        }
    }
    poses.push(("open, level", &open, DVec3::new(38.0, 30.0, 0.9)));
    poses.push(("open, steep 60 deg", &open, DVec3::new(34.0, 30.0, 0.9 + 4.0 * 3f64.sqrt())));
    poses.push(("low wall hides the legs", &low_wall, DVec3::new(38.0, 30.0, 2.0)));
    poses.push(("low wall, camera lower", &low_wall, DVec3::new(38.0, 30.0, 1.2)));
    poses.push(("wall to the chest", &half_wall, DVec3::new(40.0, 30.0, 1.6)));
    poses.push(("wall hides the right half", &side_wall, DVec3::new(40.0, 30.0, 2.0)));
    for (label, map, cam) in poses {
        let scene = Scene::new(Arc::new(map.clone()), &RenderConfig::default()).unwrap();
        let feet = feet2.extend(0.0);
        let view = View::gimbal(cam, feet, &actor, &camera);
        let rendered = scene.render(&view, Some(&Figure::actor(feet, &actor))).presence();
        let body = Body { feet: feet2, base: 0.0 };
        let sim = frame_metrics(map, cam, &body, &actor, &camera, false).presence;
        out.push((format!("{label} at {:.1} m", (cam - feet).truncate().length()), rendered, sim));
    }
    out
}

#[test]
fn rendered_presence_agrees_with_the_simulator() {
    for (label, rendered, sim) in presence_cases() {
        let rel = (rendered - sim).abs() / sim.max(1e-12);
        eprintln!("{label:<40} rendered {:.4} %  sim {:.4} %  rel {:+.1} %", rendered * 100.0, sim * 100.0, (rendered - sim) / sim * 100.0);
        assert!(rel <= 0.20, "{label}: rendered {rendered} vs simulated {sim} ({:.0} %)", rel * 100.0);
    }
}

/// Rendered against simulated presence over real episodes (random policy, four seeds on
/// three worlds, every 7th frame at 640×360). Slow, so not run by default:
/// `cargo test -p cinedrone-render --release -- --ignored --nocapture`. Measured: for
/// unoccluded frames the median difference is 0.2–0.5 % and the 95th percentile 1–2.3 %;
/// the largest (12–25 %) are close, steep views (camera 3 m away, tilt 58–76°), where the
/// simulator's orthographic silhouette misses the perspective view of the body's top; a
/// partly hidden actor differs by up to 1/32 of the body per visibility sample (25 % at
/// 75 % hidden). Such frames are far outside the reward's presence bounds either way.
#[test]
#[ignore]
fn episode_presence_agreement() {
    use cinedrone_sim::eval::run_episode;
    use std::sync::Arc;
    let cfg = cinedrone_sim::Config::default();
    for (world, route) in [("blockworld-train", "path"), ("neighborhood", "train"), ("bigmap", "long")] {
        let w = cinedrone_world::generate::builtin(world).unwrap();
        let geo = Arc::new(cinedrone_sim::Geometry::new(w, &cfg));
        let mut env = cinedrone_sim::Env::new(geo.clone(), Arc::new(cfg.clone()), route).unwrap();
        let scene = Scene::new(geo.world.map.clone(), &RenderConfig::default()).unwrap();
        let (mut open, mut part, mut far_open) = (vec![], vec![], vec![]);
        for seed in 0..4u64 {
            let mut policy = cinedrone_sim::policy::RandomPolicy::default();
            let steps = run_episode(&mut env, &mut policy, seed, seed);
            for f in steps.iter().flat_map(|s| s.frames.iter()).step_by(7) {
                let view = View::gimbal(f.drone, f.actor, &cfg.actor, &cfg.camera);
                let rendered = scene.render(&view, Some(&Figure::actor(f.actor, &cfg.actor))).presence();
                let (sim, occ) = (f.metrics.presence, f.metrics.occlusion);
                if occ == 1.0 {
                    assert_eq!(rendered, 0.0, "{world} t {}: hidden by every sample but rendered", f.t);
                    continue;
                }
                let rel = (rendered - sim).abs() / sim;
                let dist = (f.drone - (f.actor + DVec3::Z * cfg.actor.height * 0.5)).length();
                if occ > 0.0 {
                    part.push(rel);
                } else {
                    open.push(rel);
                    if dist >= 4.0 {
                        far_open.push(rel);
                    }
                }
            }
        }
        for v in [&mut open, &mut part, &mut far_open] {
            v.sort_by(f64::total_cmp);
        }
        let q = |v: &[f64], p: f64| v.get(((v.len().max(1) - 1) as f64 * p) as usize).map(|x| x * 100.0).unwrap_or(f64::NAN);
        eprintln!("{world:<18} unoccluded n={:<4} median {:.1} % p95 {:.1} % max {:.1} %   partly hidden n={:<3} max {:.1} %", open.len(), q(&open, 0.5), q(&open, 0.95), q(&open, 1.0), part.len(), q(&part, 1.0));
        // Beyond 4 m the silhouette model holds: within the 20 % the test of poses allows.
        assert!(q(&far_open, 1.0) <= 20.0, "{world}: {far_open:?}");
    }
}

/// A seeded stream of uniform numbers in [0, 1) (a linear congruential generator).
fn uniform(mut state: u64) -> impl FnMut() -> f64 {
    move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn horizon_bounds_change_no_byte() {
    // Random cameras over the built-in worlds (some above the tallest building, some low
    // among the blocks, looking every way, a few at a block's wall), rendered with the
    // per-frame bounds and with every ray walked from the eye: the same bytes.
    let mut rnd = uniform(0x0ddb_a115_eed0_u64);
    let cam = CameraConfig { width: 160, height: 90, ..CameraConfig::default() };
    let (mut bounded, mut frames) = (0, 0);
    for world in ["blockworld-train", "neighborhood", "bigmap"] {
        let w = cinedrone_world::generate::builtin(world).unwrap();
        let scene = Scene::new(w.map.clone(), &RenderConfig::default()).unwrap();
        let map = &w.map;
        for _ in 0..40 {
            let p = DVec2::new(rnd() * map.width_m(), rnd() * map.depth_m());
            let eye = p.extend(map.height_at(p) + 0.3 + rnd() * rnd() * 60.0);
            let az = rnd() * std::f64::consts::TAU;
            let el = (rnd() - 0.75) * 2.4;
            let target = eye + DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
            let view = View::look_at(eye, target, &cam);
            let feet = (p + DVec2::new(az.cos(), az.sin()) * 8.0).extend(0.0);
            let fig = Figure::actor(feet, &ActorConfig::default());
            let (mut a, mut b) = (Frame::default(), Frame::default());
            scene.render_with(&view, Some(&fig), &mut a, true);
            scene.render_with(&view, Some(&fig), &mut b, false);
            assert!(a == b, "{world}: eye {eye}, looking at {target}");
            frames += 1;
            bounded += Horizon::new(&view, map.cell()).is_some() as usize;
        }
    }
    // Most views have bounds (the rest look too steeply up or down).
    assert!(bounded * 3 > frames * 2, "{bounded} of {frames}");
}

#[test]
fn a_horizon_bound_never_passes_the_hit() {
    // Every ray's bound against its hit walked from the eye: the walk may start at the bound
    // (the hit is not before it), a ray the bounds call a miss hits nothing, and most rays of
    // a view get a bound that skips part of the way.
    let mut rnd = uniform(0x5eed_0fb0_u64);
    let cam = CameraConfig { width: 320, height: 180, ..CameraConfig::default() };
    let (mut rays, mut skipped) = (0usize, 0usize);
    for world in ["blockworld-train", "neighborhood", "bigmap"] {
        let w = cinedrone_world::generate::builtin(world).unwrap();
        let scene = Scene::new(w.map.clone(), &RenderConfig::default()).unwrap();
        let map = &w.map;
        for _ in 0..12 {
            let p = DVec2::new(rnd() * map.width_m(), rnd() * map.depth_m());
            let eye = p.extend(map.height_at(p) + 0.5 + rnd() * 25.0);
            let az = rnd() * std::f64::consts::TAU;
            let el = -0.1 - rnd() * 0.6;
            let view = View::look_at(eye, eye + DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin()), &cam);
            let Some(hz) = Horizon::new(&view, map.cell()) else { continue };
            let mut bands = Bands::new(&hz, &scene.grid, map.cell(), hz.boundaries(&view, 0, cam.width as usize));
            for y in (0..cam.height).rev().step_by(3) {
                for x in (0..cam.width).step_by(3) {
                    let d = view.ray(x as f64 + 0.5, y as f64 + 0.5);
                    let hit = scene.trace(eye, d);
                    rays += 1;
                    match bands.start(d) {
                        Start::Miss => {
                            assert!(hit.is_none(), "{world}: eye {eye}, pixel ({x}, {y}): a miss that hits at {:?}", hit.map(|h| h.t));
                            skipped += 1;
                        }
                        Start::At(t) => {
                            if let Some(h) = hit {
                                assert!(h.t >= t, "{world}: eye {eye}, pixel ({x}, {y}): hit at {} before the bound {t}", h.t);
                            }
                            skipped += (t > 0.0) as usize;
                        }
                    }
                }
            }
        }
    }
    assert!(skipped * 10 > rays * 9, "{skipped} of {rays} rays skip part of the way");
}
