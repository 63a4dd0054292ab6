//! The actor as drawn ([`Figure`]): an upright cylinder with head and legs, intersected
//! analytically, and the pixel rectangle its image occupies.

use super::*;

/// The actor as drawn: an upright cylinder standing on `feet`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Figure {
    /// Feet position: the centre of the cylinder's base (z = the ground under the actor).
    pub feet: DVec3,
    /// Radius in m.
    pub radius: f64,
    /// Height in m.
    pub height: f64,
}

/// Part of the body above this fraction of the height is drawn as the head.
pub(super) const HEAD_FROM: f64 = 0.86;
/// Part of the body below this fraction of the height is drawn as the legs.
pub(super) const LEGS_TO: f64 = 0.46;

impl Figure {
    /// The figure of the simulator's actor (its radius and height) with feet at `feet`.
    pub fn actor(feet: DVec3, cfg: &ActorConfig) -> Figure {
        Figure { feet, radius: cfg.radius, height: cfg.height }
    }

    /// The nearest intersection of the ray `o + t·d` (t > 0) with the cylinder, as `(t,
    /// normal)`. The camera inside the cylinder sees nothing of it.
    #[inline]
    pub(super) fn intersect(&self, o: DVec3, d: DVec3) -> Option<(f64, DVec3)> {
        let (ox, oy) = (o.x - self.feet.x, o.y - self.feet.y);
        let (z0, z1) = (self.feet.z, self.feet.z + self.height);
        let r2 = self.radius * self.radius;
        let a = d.x * d.x + d.y * d.y;
        let c = ox * ox + oy * oy - r2;
        if c <= 0.0 {
            return None;
        }
        let mut best: Option<(f64, DVec3)> = None;
        if a > 1e-18 {
            let b = ox * d.x + oy * d.y;
            let disc = b * b - a * c;
            if disc < 0.0 {
                return None; // the infinite cylinder is missed, so are its caps
            }
            let t = (-b - disc.sqrt()) / a;
            if t > 0.0 {
                let z = o.z + d.z * t;
                if z >= z0 && z <= z1 {
                    let n = DVec3::new(ox + d.x * t, oy + d.y * t, 0.0) / self.radius;
                    best = Some((t, n));
                }
            }
        }
        if best.is_none() && d.z != 0.0 {
            // A cap: the top one seen from above, the bottom one from below.
            let (zc, n) = if d.z < 0.0 { (z1, DVec3::Z) } else { (z0, DVec3::NEG_Z) };
            let t = (zc - o.z) / d.z;
            if t > 0.0 {
                let (px, py) = (ox + d.x * t, oy + d.y * t);
                if px * px + py * py <= r2 {
                    best = Some((t, n));
                }
            }
        }
        best
    }

    /// Whether the figure blocks the sun from point `p`.
    #[inline]
    /// `cot_el` is 1 / the tangent of the sun's elevation: the reach test below only spares
    /// the exact test, so it multiplies (a hair generously) rather than divides.
    pub(super) fn shades(&self, p: DVec3, sun: DVec3, cot_el: f64) -> bool {
        let top = self.feet.z + self.height;
        if p.z >= top {
            return false;
        }
        let reach = self.radius + (top - p.z) * cot_el * (1.0 + 1e-12);
        let (dx, dy) = (p.x - self.feet.x, p.y - self.feet.y);
        if dx * dx + dy * dy > reach * reach {
            return false;
        }
        self.intersect(p, sun).is_some()
    }
}

/// Pixel rectangle `[x0, x1) × [y0, y1)` that holds the figure's image, with a pixel to spare;
/// the whole image if part of the figure is behind the camera.
pub(super) fn figure_bbox(view: &View, f: &Figure) -> (usize, usize, usize, usize) {
    let (w, h) = (view.width as usize, view.height as usize);
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for k in 0..8 {
        let p = f.feet + DVec3::new(if k & 1 == 0 { -f.radius } else { f.radius }, if k & 2 == 0 { -f.radius } else { f.radius }, if k & 4 == 0 { 0.0 } else { f.height });
        match view.project(p) {
            Some((x, y, _)) => {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
            None => return (0, 0, w, h),
        }
    }
    let clamp = |v: f64, hi: usize| v.clamp(0.0, hi as f64) as usize;
    (clamp(x0 - 1.0, w), clamp(y0 - 1.0, h), clamp(x1 + 2.0, w), clamp(y1 + 2.0, h))
}
