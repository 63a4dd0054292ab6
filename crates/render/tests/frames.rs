//! The camera's frames against reference frames kept in `tests/frames/`, rendered by the
//! renderer of `ceb16ad` (before the per-frame horizon bounds and the cheaper shading of
//! issue 26's seventh round): a change to the renderer must keep every frame visually the
//! same. Views cover the built-in worlds from the simulator's shots (actor in the frame,
//! sky at the top), a grazing view along the ground and a high view over a whole map.
//!
//! To write the references again (only when a change of the picture is meant):
//! `cargo test -p cinedrone-render --test frames -- --ignored write_reference_frames`.

use std::path::PathBuf;

use cinedrone_render::{Figure, Frame, RenderConfig, Scene, View};
use cinedrone_sim::config::{ActorConfig, CameraConfig};
use cinedrone_world::{DVec2, generate};

/// A named view of a built-in world, with the actor on its route.
struct Case {
    name: &'static str,
    world: &'static str,
    view: View,
    figure: Option<Figure>,
}

fn cases() -> Vec<Case> {
    let actor = ActorConfig::default();
    let cam = CameraConfig { width: 320, height: 180, ..CameraConfig::default() };
    // (name, world, route, arc length, shot angle from behind in degrees, distance, elevation in degrees)
    let shots = [
        ("blockworld-back", "blockworld-train", "path", 80.0, 0.0, 8.0, 20.0),
        ("neighborhood-back", "neighborhood", "train", 60.0, 0.0, 8.0, 20.0),
        ("neighborhood-left", "neighborhood", "train", 140.0, 90.0, 8.0, 20.0),
        ("bigmap-pillar-front", "bigmap", "pillar", 90.0, 180.0, 8.0, 20.0),
        ("bigmap-mountain-right", "bigmap", "mountain", 120.0, -90.0, 10.0, 15.0),
        ("blockworld-val-grazing", "blockworld-val", "path", 40.0, 0.0, 12.0, 3.0),
        ("bigmap-high", "bigmap", "long", 150.0, 30.0, 60.0, 35.0),
    ];
    shots
        .into_iter()
        .map(|(name, world, route, s, angle, dist, elev)| {
            let w = generate::builtin(world).expect("built-in world");
            let r = &w.routes[route];
            let (p, q) = (r.point_at(s), r.point_at(s + 1.0));
            let heading = (q - p).normalize();
            let a = f64::to_radians(angle);
            let back = -DVec2::new(heading.x * a.cos() - heading.y * a.sin(), heading.x * a.sin() + heading.y * a.cos());
            let ground = w.map.cell_of(p).map(|(r, c)| w.map.h(r, c)).unwrap_or(0.0);
            let feet = p.extend(ground);
            let drone = feet + (back * dist).extend(actor.height * 0.5 + dist * f64::to_radians(elev).tan());
            Case { name, world, view: View::gimbal(drone, feet, &actor, &cam), figure: Some(Figure::actor(feet, &actor)) }
        })
        .collect()
}

fn render(case: &Case) -> Frame {
    let w = generate::builtin(case.world).expect("built-in world");
    let scene = Scene::new(w.map.clone(), &RenderConfig::default()).expect("default render config");
    scene.render(&case.view, case.figure.as_ref())
}

fn reference_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/frames").join(format!("{name}.png"))
}

#[test]
#[ignore = "writes the reference frames; run only when a change of the picture is meant"]
fn write_reference_frames() {
    std::fs::create_dir_all(reference_path("x").parent().unwrap()).unwrap();
    for case in cases() {
        let f = render(&case);
        image::save_buffer(reference_path(case.name), &f.rgb, f.width, f.height, image::ExtendedColorType::Rgb8).unwrap();
    }
}

/// Every frame against its reference: at most 0.5 % of the pixels differ by more than 8
/// levels in a channel (edges a ray meets a rounding error earlier or later), and the mean
/// difference per channel stays under 0.25 levels.
#[test]
fn frames_match_the_reference_frames() {
    for case in cases() {
        let f = render(&case);
        let reference = image::open(reference_path(case.name)).unwrap_or_else(|e| panic!("{}: {e}", case.name)).to_rgb8();
        assert_eq!((reference.width(), reference.height()), (f.width, f.height), "{}", case.name);
        let (mut far, mut sum, mut same) = (0usize, 0u64, 0usize);
        for (a, b) in f.rgb.chunks(3).zip(reference.as_raw().chunks(3)) {
            let d: Vec<u32> = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y) as u32).collect();
            far += (d.iter().max() > Some(&8)) as usize;
            sum += d.iter().map(|v| *v as u64).sum::<u64>();
            same += (a == b) as usize;
        }
        let n = (f.width * f.height) as usize;
        let mean = sum as f64 / (3 * n) as f64;
        eprintln!("{}: {same} of {n} pixels identical, {far} differ by more than 8 levels, mean difference {mean:.4}", case.name);
        assert!(far * 200 <= n, "{}: {far} of {n} pixels differ by more than 8 levels", case.name);
        assert!(mean < 0.25, "{}: mean difference {mean}", case.name);
    }
}
