//! The pinhole camera a frame is rendered through ([`View`]): the gimbal's view of the actor.

use super::*;

/// A pinhole camera with no roll: the image's horizontal axis stays level, as a gimbal
/// holding the horizon does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Camera centre (m).
    pub eye: DVec3,
    /// Unit viewing direction.
    pub forward: DVec3,
    /// Unit vector to the image's right (horizontal).
    pub right: DVec3,
    /// Unit vector to the image's top.
    pub up: DVec3,
    /// Focal length in pixels.
    pub focal_px: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl View {
    /// A camera at `eye` looking at `target`, with the image size and field of view of
    /// `camera`. Looking straight up or down, the image's right is east.
    pub fn look_at(eye: DVec3, target: DVec3, camera: &CameraConfig) -> View {
        let forward = (target - eye).try_normalize().unwrap_or(DVec3::Y);
        let right = forward.cross(DVec3::Z).try_normalize().unwrap_or(DVec3::X);
        let up = right.cross(forward);
        View { eye, forward, right, up, focal_px: camera.focal_px(), width: camera.width, height: camera.height }
    }

    /// The gimbal's view from the drone at `drone` of an actor with feet at `feet` (z = the
    /// ground under them): looking at the actor's centre, half its height above the feet.
    pub fn gimbal(drone: DVec3, feet: DVec3, actor: &ActorConfig, camera: &CameraConfig) -> View {
        View::look_at(drone, feet + DVec3::Z * (actor.height * 0.5), camera)
    }

    /// Unit direction of the ray through image point (x, y) in pixels from the top-left
    /// corner (pixel centres at half-integers).
    #[inline]
    pub fn ray(&self, x: f64, y: f64) -> DVec3 {
        let u = x - self.width as f64 * 0.5;
        let v = self.height as f64 * 0.5 - y;
        (self.forward * self.focal_px + self.right * u + self.up * v).normalize()
    }

    /// Image position (x, y) in pixels of a world point and its depth along the view axis,
    /// or `None` if it is not in front of the camera.
    pub fn project(&self, p: DVec3) -> Option<(f64, f64, f64)> {
        let q = p - self.eye;
        let depth = q.dot(self.forward);
        if depth <= 1e-3 {
            return None;
        }
        let x = self.width as f64 * 0.5 + self.focal_px * q.dot(self.right) / depth;
        let y = self.height as f64 * 0.5 - self.focal_px * q.dot(self.up) / depth;
        Some((x, y, depth))
    }
}
