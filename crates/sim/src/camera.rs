//! Per-frame camera metrics (`SPEC.md` "Camera"): the gimbal keeps the actor's centre in the
//! image centre, so what matters is the tilt angle, how large the actor appears and how much
//! of it the terrain hides.
//!
//! The presence ratio is the projected silhouette of the actor's cylinder (an orthographic
//! projection perpendicular to the view ray, scaled by the pinhole focal length: accurate to
//! a few per cent beyond 3 m) clipped to the image, times the visible fraction of a grid of
//! sample points on the camera-facing half of the body.

use cinedrone_reward::FrameMetrics;
use cinedrone_world::raycast::{all_clear_box, lines_of_sight_up};
use cinedrone_world::{DVec2, DVec3, HeightMap};
use smallvec::SmallVec;

use crate::config::{ActorConfig, CameraConfig};

/// The actor's body: feet position and the height of the ground under it.
#[derive(Clone, Copy, Debug)]
pub struct Body {
    /// Feet position (x, y).
    pub feet: DVec2,
    /// Ground height under the feet (m).
    pub base: f64,
}

impl Body {
    /// The body centre, half its height above the feet.
    pub fn centre(&self, cfg: &ActorConfig) -> DVec3 {
        self.feet.extend(self.base + cfg.height * 0.5)
    }
}

/// Points on the camera-facing half of the actor's body used for visibility tests: a grid of
/// `samples_across × samples_up`, spread over the silhouette's width and the body's height,
/// as its two axes: the points across the silhouette (x, y) and the heights up the body.
/// Inline up to the default grid's size, since the shot-target search asks for it at every
/// candidate.
fn sample_grid(cam: DVec3, body: &Body, actor: &ActorConfig, camera: &CameraConfig) -> (SmallVec<[DVec2; 8]>, SmallVec<[f64; 16]>) {
    let to_cam = cam.truncate() - body.feet;
    let toward = if to_cam.length() > 1e-9 { to_cam.normalize() } else { DVec2::X };
    let side = DVec2::new(-toward.y, toward.x);
    let (na, nu) = (camera.samples_across, camera.samples_up);
    let across = (0..na)
        .map(|i| {
            // Across in (-1, 1); the surface point facing the camera at that offset.
            let u = (2.0 * (i as f64 + 0.5) / na as f64) - 1.0;
            body.feet + side * (u * actor.radius) + toward * (actor.radius * (1.0 - u * u).max(0.0).sqrt())
        })
        .collect();
    let up = (0..nu).map(|j| body.base + (j as f64 + 0.5) / nu as f64 * actor.height).collect();
    (across, up)
}

/// Projected silhouette area of the actor as a fraction of the image, before occlusion.
pub fn silhouette_fraction(cam: DVec3, centre: DVec3, actor: &ActorConfig, camera: &CameraConfig) -> f64 {
    let d = cam - centre;
    let dist = d.length().max(1e-3);
    let horiz = d.truncate().length();
    let (sin_t, cos_t) = ((d.z / dist).abs(), horiz / dist);
    let f = camera.focal_px();
    let r = actor.radius;
    // Cylinder seen at elevation t: a 2r × h·cos t rectangle plus the visible end cap.
    let area_m2 = 2.0 * r * actor.height * cos_t + std::f64::consts::PI * r * r * sin_t;
    let w_px = f * 2.0 * r / dist;
    let h_px = f * (actor.height * cos_t + 2.0 * r * sin_t) / dist;
    let clip = (camera.width as f64 / w_px).min(1.0) * (camera.height as f64 / h_px).min(1.0);
    (area_m2 * f * f / (dist * dist) * clip / (camera.width as f64 * camera.height as f64)).min(1.0)
}

/// The fraction of the actor's visibility samples hidden from a camera at `cam`.
pub fn occlusion(map: &HeightMap, cam: DVec3, body: &Body, actor: &ActorConfig, camera: &CameraConfig) -> f64 {
    occlusion_below(map, cam, body, actor, camera, f64::INFINITY)
}

/// [`occlusion`] for a caller that only needs the exact fraction when it is below `bound`:
/// once that many samples are hidden the count stops, and the fraction so far (at least
/// `bound`, and above 0) is returned. The shot-target search compares candidates this way.
pub fn occlusion_below(map: &HeightMap, cam: DVec3, body: &Body, actor: &ActorConfig, camera: &CameraConfig, bound: f64) -> f64 {
    let (across, up) = sample_grid(cam, body, actor, camera);
    if across.is_empty() || up.is_empty() {
        // No samples: nothing is hidden (as `all_clear` says of no targets).
        return 0.0;
    }
    // Most bundles clear everything, which one pass over the cells under them proves; the
    // answer is the same 0 the walks would give. The proof needs only the samples' bounding
    // box, the grid's (the same `min` and `max` as over the samples one by one).
    let (mut lo, mut hi) = (across[0], across[0]);
    for xy in &across[1..] {
        (lo, hi) = (lo.min(*xy), hi.max(*xy));
    }
    let (zlo, zhi) = up[1..].iter().fold((up[0], up[0]), |(l, h), z| (l.min(*z), h.max(*z)));
    if all_clear_box(map, cam, lo.extend(zlo), hi.extend(zhi)) {
        return 0.0;
    }
    let n = across.len() * up.len();
    // The fewest hidden samples whose fraction reaches `bound` (at least one, so a stopped
    // count never reads as nothing hidden); fractions k/n of distinct k never round equal.
    let cap = if bound.is_finite() { ((bound * n as f64).ceil().max(1.0) as usize).min(n) } else { usize::MAX };
    // The samples at one point across share their walk over the cells: one walk a column
    // answers for all its heights (`lines_of_sight_up`, each the sample's line_of_sight).
    let mut hidden = 0;
    let mut free: SmallVec<[bool; 16]> = smallvec::smallvec![true; up.len()];
    for xy in &across {
        lines_of_sight_up(map, cam, *xy, &up, &mut free);
        hidden += free.iter().filter(|f| !**f).count();
        if hidden >= cap {
            // The count a walk per sample stops at.
            hidden = cap;
            break;
        }
    }
    hidden as f64 / n as f64
}

/// All metrics of one frame for a camera at `cam` filming `body`.
pub fn frame_metrics(map: &HeightMap, cam: DVec3, body: &Body, actor: &ActorConfig, camera: &CameraConfig, collision: bool) -> FrameMetrics {
    let centre = body.centre(actor);
    let d = cam - centre;
    let tilt = d.z.atan2(d.truncate().length());
    let occlusion = occlusion(map, cam, body, actor, camera);
    let presence = silhouette_fraction(cam, centre, actor, camera) * (1.0 - occlusion);
    FrameMetrics { tilt, presence, occlusion, collision }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_reward::RewardConfig;
    use cinedrone_world::ObjectClass;

    #[test]
    fn ideal_shot_in_open_ground_is_in_bounds() {
        let map = HeightMap::flat(60, 60, 1.0);
        let (a, c, r) = (ActorConfig::default(), CameraConfig::default(), RewardConfig::default());
        let body = Body { feet: DVec2::new(30.0, 30.0), base: 0.0 };
        let centre = body.centre(&a);
        for az in [0.0f64, 1.0, 2.0, 4.0] {
            let cam = centre + DVec3::new(8.0 * az.cos(), 8.0 * az.sin(), 8.0 * r.theta_opt().tan());
            let m = frame_metrics(&map, cam, &body, &a, &c, false);
            assert!(r.presence_in_bounds(m.presence), "presence {}", m.presence);
            assert!((m.tilt - r.theta_opt()).abs() < 1e-9);
            assert_eq!(m.occlusion, 0.0);
        }
    }

    #[test]
    fn a_wall_between_camera_and_actor_hides_it() {
        let mut map = HeightMap::flat(60, 60, 1.0);
        map.fill_rect(34.0, 20.0, 35.0, 40.0, 10.0, ObjectClass::Building);
        let (a, c) = (ActorConfig::default(), CameraConfig::default());
        let body = Body { feet: DVec2::new(30.0, 30.0), base: 0.0 };
        let cam = DVec3::new(38.0, 30.0, 3.8);
        let m = frame_metrics(&map, cam, &body, &a, &c, false);
        assert_eq!(m.occlusion, 1.0);
        assert_eq!(m.presence, 0.0);
    }

    #[test]
    fn a_low_wall_hides_the_legs_only() {
        let mut map = HeightMap::flat(60, 60, 1.0);
        map.fill_rect(31.0, 20.0, 32.0, 40.0, 1.0, ObjectClass::Building);
        let (a, c) = (ActorConfig::default(), CameraConfig::default());
        let body = Body { feet: DVec2::new(30.0, 30.0), base: 0.0 };
        let m = frame_metrics(&map, DVec3::new(38.0, 30.0, 2.0), &body, &a, &c, false);
        assert!(m.occlusion > 0.2 && m.occlusion < 0.8, "{}", m.occlusion);
    }
}
