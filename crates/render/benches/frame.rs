//! Criterion benchmark of the camera renderer: one 640×360 frame of the default camera, the
//! gimbal on the actor from the ideal back shot, on the training block world and the
//! suburban neighbourhood, single-threaded and on all threads; and preparing the scene.

use cinedrone_render::{Figure, RenderConfig, Scene, View};
use cinedrone_sim::config::{ActorConfig, CameraConfig};
use cinedrone_world::generate;
use criterion::{Criterion, criterion_group, criterion_main};

fn frame(c: &mut Criterion) {
    let (actor, camera) = (ActorConfig::default(), CameraConfig::default());
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a thread pool");
    for (world, route, s) in [("blockworld-train", "path", 80.0), ("neighborhood", "train", 60.0)] {
        let w = generate::builtin(world).expect("built-in world");
        let r = &w.routes[route];
        let (p, q) = (r.point_at(s), r.point_at(s + 1.0));
        let heading = (q - p).normalize();
        let feet = p.extend(0.0);
        // The ideal back shot: 8 m behind, 20° above the actor's centre.
        let drone = feet + (-heading * 8.0).extend(0.9 + 8.0 * 20f64.to_radians().tan());
        let scene = Scene::new(w.map.clone(), &RenderConfig::default()).expect("default render config");
        // Preparing the scene (pyramid, shadow heights, top-face light) happens once a clip.
        c.bench_function(&format!("scene {world}"), |b| b.iter(|| Scene::new(w.map.clone(), &RenderConfig::default()).expect("valid")));
        let view = View::gimbal(drone, feet, &actor, &camera);
        let fig = Figure::actor(feet, &actor);
        let mut out = scene.render(&view, Some(&fig));
        c.bench_function(&format!("frame 640x360 {world} one thread"), |b| b.iter(|| one.install(|| scene.render_into(&view, Some(&fig), &mut out))));
        c.bench_function(&format!("frame 640x360 {world} all threads"), |b| b.iter(|| scene.render_into(&view, Some(&fig), &mut out)));
    }
}

criterion_group!(benches, frame);
criterion_main!(benches);
