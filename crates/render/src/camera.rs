//! The camera renderer: what the drone films. One ray per pixel is marched through the 2.5D
//! height field from the drone's position toward the actor's centre (the gimbal keeps the
//! actor centred, `SPEC.md` "Camera"), terrain and obstacles are lit by a sun and the sky,
//! and the actor is drawn as a cylinder of its body size, intersected analytically and
//! depth-tested against the terrain. The same pass yields the actor mask: the pixels where
//! the actor is visible, whose share of the image is the rendered presence ratio.
//!
//! Speed comes from three choices, each exact for the 2.5D grid:
//! - rays walk a pyramid of maximum heights (groups of 16 × 16 and 4 × 4 cells) and
//!   descend a level only where the ray dips below a group's maximum;
//! - shadows are looked up, not traced: a per-cell *shadow height* (the height below which a
//!   point of that cell's column lies in the terrain's shadow) is computed once per scene for
//!   the sun direction, so the per-pixel shadow test is one load;
//! - the light on every cell's top face (slope normal, texture) is computed once per scene;
//! - the actor is tested only inside its projected bounding box.
//!
//! What the renderer draws, beyond the simulator's geometry: cells of class `off-map` as dark
//! ground at their stored height (the simulator treats them as walls; no drone flies there);
//! beyond the map's edge a flat, muted ground plane, so the horizon stays where a viewer
//! expects it; top faces of gentle slopes (hills, roofs: steps up to 1.5 cells high) shaded
//! by the slope's normal, and their risers too, so hills look smooth rather than terraced.
//!
//! **Invariant:** a frame is a pure function of the scene, the view and the figure; rows are
//! rendered in parallel but each pixel is computed alone, so the bytes are the same whatever
//! the thread count.

use std::ops::ControlFlow;

use cinedrone_sim::config::{ActorConfig, CameraConfig};
use cinedrone_world::raycast::traverse;
use cinedrone_world::{DVec2, DVec3, HeightMap, ObjectClass};
use rayon::prelude::*;

/// Light, colours and haze of the camera renderer. Angles in degrees as in config files.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderConfig {
    /// Compass bearing of the sun, degrees clockwise from north (default 225: south-west,
    /// an afternoon sun in the northern hemisphere).
    pub sun_azimuth_deg: f64,
    /// Elevation of the sun above the horizon in degrees, in (0, 90] (default 50).
    pub sun_elevation_deg: f64,
    /// Whether terrain and actor cast shadows (default true).
    pub shadows: bool,
    /// Strength of direct sunlight on a surface facing the sun, as a factor of the albedo
    /// (default 0.85).
    pub sun_light: f64,
    /// Strength of the sky's ambient light on an upward-facing surface (default 0.42); walls
    /// see half the sky and get less.
    pub sky_light: f64,
    /// Haze distance in m: terrain this far away has half its colour replaced by the
    /// horizon's (default 800; 0 turns haze off).
    pub haze_m: f64,
    /// Brightness variation from cell to cell on natural surfaces, as a fraction (default
    /// 0.05). It gives open ground a texture, so the camera's motion can be seen.
    pub texture: f64,
    /// Colour of the actor's body (sRGB, default a safety orange).
    pub actor_color: [u8; 3],
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            sun_azimuth_deg: 225.0,
            sun_elevation_deg: 50.0,
            shadows: true,
            sun_light: 0.85,
            sky_light: 0.42,
            haze_m: 800.0,
            texture: 0.05,
            actor_color: [255, 110, 20],
        }
    }
}

/// A render setting that is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("render.{field}: {reason}")]
pub struct RenderConfigError {
    /// The field.
    pub field: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl RenderConfig {
    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), RenderConfigError> {
        let bad = |field, reason: String| Err(RenderConfigError { field, reason });
        if !self.sun_azimuth_deg.is_finite() {
            return bad("sun_azimuth_deg", format!("must be a number, got {}", self.sun_azimuth_deg));
        }
        if !(self.sun_elevation_deg > 0.0 && self.sun_elevation_deg <= 90.0) {
            return bad("sun_elevation_deg", format!("must be in (0, 90] degrees, got {}", self.sun_elevation_deg));
        }
        for (field, v) in [("sun_light", self.sun_light), ("sky_light", self.sky_light), ("haze_m", self.haze_m), ("texture", self.texture)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("must be a number >= 0, got {v}"));
            }
        }
        if self.texture > 0.5 {
            return bad("texture", format!("must be at most 0.5, got {}", self.texture));
        }
        Ok(())
    }

    /// Unit vector toward the sun (x east, y north, z up).
    pub fn sun_dir(&self) -> DVec3 {
        let (az, el) = (self.sun_azimuth_deg.to_radians(), self.sun_elevation_deg.to_radians());
        DVec3::new(az.sin() * el.cos(), az.cos() * el.cos(), el.sin())
    }
}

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
const HEAD_FROM: f64 = 0.86;
/// Part of the body below this fraction of the height is drawn as the legs.
const LEGS_TO: f64 = 0.46;

impl Figure {
    /// The figure of the simulator's actor (its radius and height) with feet at `feet`.
    pub fn actor(feet: DVec3, cfg: &ActorConfig) -> Figure {
        Figure { feet, radius: cfg.radius, height: cfg.height }
    }

    /// The nearest intersection of the ray `o + t·d` (t > 0) with the cylinder, as `(t,
    /// normal)`. The camera inside the cylinder sees nothing of it.
    #[inline]
    fn intersect(&self, o: DVec3, d: DVec3) -> Option<(f64, DVec3)> {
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
    fn shades(&self, p: DVec3, sun: DVec3, tan_el: f64) -> bool {
        let top = self.feet.z + self.height;
        if p.z >= top {
            return false;
        }
        let reach = self.radius + (top - p.z) / tan_el;
        let (dx, dy) = (p.x - self.feet.x, p.y - self.feet.y);
        if dx * dx + dy * dy > reach * reach {
            return false;
        }
        self.intersect(p, sun).is_some()
    }
}

/// A rendered frame: sRGB pixels and the actor mask.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes from the top-left corner, `width × height × 3`.
    pub rgb: Vec<u8>,
    /// Row-major actor mask: `true` where the actor is visible.
    pub mask: Vec<bool>,
}

impl Frame {
    /// An empty (black) frame of the given size.
    pub fn new(width: u32, height: u32) -> Frame {
        let n = width as usize * height as usize;
        Frame { width, height, rgb: vec![0; n * 3], mask: vec![false; n] }
    }

    /// Pixels where the actor is visible.
    pub fn actor_pixels(&self) -> usize {
        self.mask.iter().filter(|m| **m).count()
    }

    /// The rendered presence ratio: actor pixels over image pixels (0.01 = 1 %).
    pub fn presence(&self) -> f64 {
        self.actor_pixels() as f64 / self.mask.len().max(1) as f64
    }

    /// The pixel at column `x`, row `y`.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Whether the actor is visible at column `x`, row `y`.
    pub fn actor_at(&self, x: u32, y: u32) -> bool {
        self.mask[y as usize * self.width as usize + x as usize]
    }
}

/// Where a ray met the terrain.
#[derive(Clone, Copy, Debug)]
struct Hit {
    t: f64,
    p: DVec3,
    r: usize,
    c: usize,
    /// Wall normal (horizontal) for a hit on a cell's side; `None` for a top face.
    wall: Option<DVec2>,
}

/// A height map prepared for rendering: the pyramid of maximum heights, the shadow heights,
/// the light on every top face and the colour tables. Build it once per world and light; it renders any number of frames.
pub struct Scene<'a> {
    map: &'a HeightMap,
    cfg: RenderConfig,
    sun: DVec3,
    tan_el: f64,
    hmax: f64,
    /// Heights and the pyramid of their maxima, laid out for the ray walk.
    grid: Grid,
    /// Per cell: points of the cell's column lower than this are in the terrain's shadow.
    shadow: Vec<f32>,
    /// Per cell: direct sunlight (unshadowed) and sky light on the top face, as factors of
    /// the albedo, with the cell's texture variation folded in.
    top_light: Vec<[f32; 2]>,
    top_albedo: [[f32; 3]; 10],
    wall_albedo: [[f32; 3]; 10],
    outside_albedo: [f32; 3],
    zenith: [f32; 3],
    horizon: [f32; 3],
    to_srgb: Vec<u8>,
}

/// `a + (b − a)·k`, per channel.
#[inline(always)]
fn mix(a: [f32; 3], b: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * k, a[1] + (b[1] - a[1]) * k, a[2] + (b[2] - a[2]) * k]
}

/// `a·k`, per channel.
#[inline(always)]
fn scale(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Entries of the linear-to-sRGB table.
const SRGB_LUT: usize = 4096;

fn srgb_to_linear(v: u8) -> f32 {
    let c = v as f64 / 255.0;
    (if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }) as f32
}

fn linear_to_srgb(c: f64) -> u8 {
    let s = if c <= 0.0031308 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

fn lin3(c: [u8; 3]) -> [f32; 3] {
    c.map(srgb_to_linear)
}

/// Colour of the vertical faces of a class: walls under roofs are plaster, the sides of
/// natural shapes a little darker than their tops.
fn wall_color(class: ObjectClass) -> [u8; 3] {
    match class {
        ObjectClass::Roof => [214, 200, 176],
        ObjectClass::Building | ObjectClass::Pillar | ObjectClass::OffMap => class.color(),
        other => other.color().map(|v| (v as f64 * 0.85) as u8),
    }
}

/// Whether a class gets the cell-to-cell brightness texture.
fn textured(class: ObjectClass) -> bool {
    matches!(class, ObjectClass::Ground | ObjectClass::Road | ObjectClass::Rock | ObjectClass::Tree | ObjectClass::Bush)
}

/// A deterministic value in [-1, 1] for a cell.
#[inline]
fn cell_noise(r: usize, c: usize) -> f64 {
    let mut x = (r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (c as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

impl<'a> Scene<'a> {
    /// Prepares `map` for rendering with `cfg`'s light. Computing the shadow heights costs
    /// one short grid walk per cell toward the sun (tens of milliseconds for the largest
    /// built-in world, in parallel).
    pub fn new(map: &'a HeightMap, cfg: &RenderConfig) -> Result<Scene<'a>, RenderConfigError> {
        cfg.validate()?;
        let sun = cfg.sun_dir();
        let horiz = (sun.x * sun.x + sun.y * sun.y).sqrt();
        let tan_el = if horiz > 1e-9 { sun.z / horiz } else { f64::INFINITY };
        let hmax = map.max_height();
        let grid = Grid::new(map);
        let shadow = if cfg.shadows { shadow_heights(map, sun, tan_el, hmax) } else { vec![0.0; map.rows() * map.cols()] };
        let top_light = top_light(map, cfg, sun);
        let mut top_albedo = [[0.0; 3]; 10];
        let mut wall_albedo = [[0.0; 3]; 10];
        for class in ObjectClass::ALL {
            top_albedo[class as usize] = lin3(class.color());
            wall_albedo[class as usize] = lin3(wall_color(class));
        }
        // The world beyond the map's edge: flat ground in a muted green, so the horizon stays
        // where a viewer expects it and the edge of the data is still visible.
        let outside_albedo = lin3([128, 138, 112]);
        let to_srgb = (0..SRGB_LUT).map(|i| linear_to_srgb(i as f64 / (SRGB_LUT - 1) as f64)).collect();
        Ok(Scene {
            map,
            cfg: cfg.clone(),
            sun,
            tan_el,
            hmax,
            grid,
            shadow,
            top_light,
            top_albedo,
            wall_albedo,
            outside_albedo,
            zenith: lin3([78, 132, 204]),
            horizon: lin3([196, 216, 234]),
            to_srgb,
        })
    }

    /// The height map.
    pub fn map(&self) -> &HeightMap {
        self.map
    }

    /// The render settings.
    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    /// Renders one frame of `view`, with the actor `figure` if given.
    pub fn render(&self, view: &View, figure: Option<&Figure>) -> Frame {
        let mut frame = Frame::new(view.width, view.height);
        self.render_into(view, figure, &mut frame);
        frame
    }

    /// Renders into `frame`, reusing its buffers (resized to the view).
    pub fn render_into(&self, view: &View, figure: Option<&Figure>, frame: &mut Frame) {
        let (w, h) = (view.width as usize, view.height as usize);
        frame.width = view.width;
        frame.height = view.height;
        frame.rgb.resize(w * h * 3, 0);
        frame.mask.resize(w * h, false);
        let bbox = figure.map(|f| figure_bbox(view, f));
        frame.rgb.par_chunks_mut(w * 3).zip(frame.mask.par_chunks_mut(w)).enumerate().for_each(|(y, (row, mrow))| {
            for x in 0..w {
                let d = view.ray(x as f64 + 0.5, y as f64 + 0.5);
                let fig = match (figure, bbox) {
                    (Some(f), Some((x0, y0, x1, y1))) if x >= x0 && x < x1 && y >= y0 && y < y1 => Some(f),
                    _ => None,
                };
                let (rgb, actor) = self.shade_pixel(view.eye, d, fig, figure);
                row[x * 3..x * 3 + 3].copy_from_slice(&rgb);
                mrow[x] = actor;
            }
        });
    }

    /// The sky's colour in direction `d` (a gradient from the horizon to the zenith).
    pub fn sky_rgb(&self, d: DVec3) -> [u8; 3] {
        self.encode(self.sky(d))
    }

    #[inline]
    fn sky(&self, d: DVec3) -> [f32; 3] {
        let s = (1.0 - d.z.clamp(0.0, 1.0)) as f32;
        let k = s * s * s;
        mix(self.zenith, self.horizon, k)
    }

    #[inline]
    fn encode(&self, c: [f32; 3]) -> [u8; 3] {
        // `v > 0` is false for NaN, so nothing out of range reaches the table. Written out
        // per channel: this runs for every pixel.
        let one = |v: f32| {
            let v = if v > 0.0 { if v < 1.0 { v } else { 1.0 } } else { 0.0 };
            self.to_srgb[(v * (SRGB_LUT - 1) as f32 + 0.5) as usize]
        };
        [one(c[0]), one(c[1]), one(c[2])]
    }

    /// Colour and actor flag of one ray. `fig` is the figure if this pixel may show it;
    /// `caster` the figure for shadows wherever the pixel is.
    #[inline]
    fn shade_pixel(&self, o: DVec3, d: DVec3, fig: Option<&Figure>, caster: Option<&Figure>) -> ([u8; 3], bool) {
        let hit = self.trace(o, d);
        let t_terrain = hit.map(|h| h.t).unwrap_or(f64::INFINITY);
        if let Some(f) = fig
            && let Some((t, n)) = f.intersect(o, d)
            && t < t_terrain
        {
            return (self.encode(self.shade_actor(f, o + d * t, n)), true);
        }
        let c = match hit {
            Some(h) => self.haze(self.shade_terrain(&h, caster), h.t),
            None if d.z < 0.0 && o.z > 0.0 => {
                // Beyond the map's edge: the ground plane z = 0.
                let t = -o.z / d.z;
                let light = self.cfg.sun_light * self.sun.z + self.cfg.sky_light;
                let c = self.outside_albedo.map(|a| a * light as f32);
                self.haze(c, t)
            }
            None => self.sky(d),
        };
        (self.encode(c), false)
    }

    /// Aerial perspective: colour at distance `t` blended toward the horizon's, by
    /// `t / (t + haze_m)` (half at the haze distance; cheaper than an exponential and as
    /// plausible).
    #[inline]
    fn haze(&self, c: [f32; 3], t: f64) -> [f32; 3] {
        if self.cfg.haze_m <= 0.0 {
            return c;
        }
        let f = (t / (t + self.cfg.haze_m)) as f32;
        mix(c, self.horizon, f)
    }

    fn shade_actor(&self, f: &Figure, p: DVec3, n: DVec3) -> [f32; 3] {
        let rel = (p.z - f.feet.z) / f.height;
        let body = self.cfg.actor_color;
        let rgb = if rel >= HEAD_FROM {
            [250, 206, 170]
        } else if rel < LEGS_TO {
            body.map(|v| (v as f64 * 0.72) as u8)
        } else {
            body
        };
        let albedo = lin3(rgb);
        let lit = !self.cfg.shadows || !self.in_terrain_shadow(p, None);
        let ndotl = n.dot(self.sun).max(0.0);
        let sky = 0.6 + 0.4 * n.z;
        let light = (self.cfg.sun_light * ndotl * if lit { 1.0 } else { 0.0 } + self.cfg.sky_light * sky) as f32;
        // A little self-light so the figure stays bright even in shadow.
        albedo.map(|a| a * (light + 0.12))
    }

    /// Whether `p` lies in the terrain's shadow. For a point on a wall the column in front of
    /// the wall (the free cell) is the one to look up.
    #[inline]
    fn in_terrain_shadow(&self, p: DVec3, cell: Option<(usize, usize)>) -> bool {
        let cell = cell.or_else(|| self.map.cell_of(p.truncate()));
        match cell {
            Some((r, c)) => p.z < self.shadow[r * self.map.cols() + c] as f64 - 1e-6,
            None => false,
        }
    }

    fn shade_terrain(&self, h: &Hit, caster: Option<&Figure>) -> [f32; 3] {
        let map = self.map;
        let (r, c) = (h.r, h.c);
        let i = r * map.cols() + c;
        let class = map.class(r, c);
        let top = map.h(r, c);
        // A top face, or a riser of a sloped surface (hill, roof) in the stepped grid, which
        // is shaded as the slope so hills look smooth instead of striped.
        let (wall, front) = match h.wall {
            None => (None, Some((r, c))),
            Some(wn) => {
                // The cell in front of the wall, where the ray came from.
                let fr = r as i64 - wn.y as i64;
                let fc = c as i64 + wn.x as i64;
                let front = (fr >= 0 && fc >= 0 && (fr as usize) < map.rows() && (fc as usize) < map.cols()).then_some((fr as usize, fc as usize));
                let floor = front.map(|(a, b)| map.h(a, b)).unwrap_or(0.0);
                if top - floor <= 1.5 * map.cell() { (None, front) } else { (Some((wn, floor)), front) }
            }
        };
        let lit_by_sun = |p: DVec3, cell: Option<(usize, usize)>| {
            !self.cfg.shadows || !(cell.is_some_and(|cell| self.in_terrain_shadow(p, Some(cell))) || caster.is_some_and(|f| f.shades(p, self.sun, self.tan_el)))
        };
        match wall {
            None => {
                let [sun, sky] = self.top_light[i];
                let sun = if sun > 0.0 && lit_by_sun(DVec3::new(h.p.x, h.p.y, top + 1e-4), front) { sun } else { 0.0 };
                scale(self.top_albedo[class as usize], sun + sky)
            }
            Some((wn, floor)) => {
                let n = wn.extend(0.0);
                let mut albedo = self.wall_albedo[class as usize];
                if textured(class) && self.cfg.texture > 0.0 {
                    let k = (1.0 + self.cfg.texture * cell_noise(r, c)) as f32;
                    albedo = scale(albedo, k);
                }
                let ndotl = n.dot(self.sun);
                let sun = if ndotl > 0.0 && lit_by_sun(h.p + n * 1e-4, front) { self.cfg.sun_light * ndotl } else { 0.0 };
                // Walls see about half the sky, less near the floor.
                let above = (h.p.z - floor).max(0.0);
                let ao = 1.0 - 0.35 / (1.0 + above * above);
                let light = (sun + self.cfg.sky_light * 0.45 * ao) as f32;
                scale(albedo, light)
            }
        }
    }

    /// The first terrain hit of the ray `o + t·d` (d a unit vector): an Amanatides–Woo walk
    /// over the coarsest grid of maximum heights that descends a level wherever the ray dips
    /// below a coarse cell's maximum, down to the cells themselves. Written out here rather
    /// than on `raycast::traverse` because it is the renderer's inner loop: no clipping per
    /// level, and the wall a ray enters through is known from the axis it last stepped along.
    fn trace(&self, o: DVec3, d: DVec3) -> Option<Hit> {
        let g = &self.grid;
        // Where the ray can first and last meet the surface: between the top of the tallest
        // obstacle and the ground plane z = 0 (heights are never negative).
        let mut t0 = 0.0f64;
        let mut t1 = 1e5f64;
        if d.z > 0.0 {
            if o.z >= self.hmax {
                return None;
            }
            t1 = fmin(t1, (self.hmax - o.z) / d.z);
        } else if d.z < 0.0 {
            if o.z > self.hmax {
                t0 = (o.z - self.hmax) / -d.z;
            }
            // Slightly past the ground so a ray ending exactly on it still finds it.
            t1 = fmin(t1, (o.z / -d.z).max(t0) + 1e-6);
        }
        // Grid units: x and y in cells, y counted from the south edge.
        let (ox, oy) = (o.x * g.inv_cell, o.y * g.inv_cell);
        let (dx, dy) = (d.x * g.inv_cell, d.y * g.inv_cell);
        // Clip to the map rectangle; remember the side a ray from outside enters through.
        let mut axis = Axis::None;
        for (oa, da, max, ax) in [(ox, dx, g.cols as f64, Axis::X), (oy, dy, g.rows as f64, Axis::Y)] {
            if da == 0.0 {
                if oa < 0.0 || oa >= max {
                    return None;
                }
            } else {
                let (ta, tb) = ((0.0 - oa) / da, (max - oa) / da);
                let (tn, tf) = if ta < tb { (ta, tb) } else { (tb, ta) };
                if tn > t0 {
                    t0 = tn;
                    axis = ax;
                }
                t1 = fmin(t1, tf);
            }
        }
        if t0 >= t1 {
            return None;
        }
        let ray = Ray {
            oz: o.z,
            dz: d.z,
            ox,
            oy,
            dx,
            dy,
            sx: if dx > 0.0 { 1 } else { -1 },
            sy: if dy > 0.0 { 1 } else { -1 },
            idx: if dx != 0.0 { 1.0 / dx } else { f64::INFINITY },
            idy: if dy != 0.0 { 1.0 / dy } else { f64::INFINITY },
        };
        let top = g.levels.len() - 1;
        let (w, h) = (g.levels[top].cols as i64, g.levels[top].rows as i64);
        let (t, cx, cy, wall) = g.walk(&ray, top, t0, t1, axis, (0, w - 1, 0, h - 1))?;
        let n = wall.map(|ax| match ax {
            Axis::X => DVec2::new(-ray.sx as f64, 0.0),
            Axis::Y => DVec2::new(0.0, -ray.sy as f64),
            Axis::None if d.x.abs() >= d.y.abs() => DVec2::new(-d.x.signum(), 0.0),
            Axis::None => DVec2::new(0.0, -d.y.signum()),
        });
        let mut p = o + d * t;
        if n.is_none() {
            p.z = g.levels[0].max[(cy * g.cols as i64 + cx) as usize] as f64;
        }
        Some(Hit { t, p, r: g.rows - 1 - cy as usize, c: cx as usize, wall: n })
    }
}

/// `a.min(b)` without the NaN handling, which costs in the ray walk (no NaN reaches it).
#[inline(always)]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// A ray in grid units (x, y in cells from the south-west corner, z in metres), with what
/// the walk needs at every level.
struct Ray {
    oz: f64,
    dz: f64,
    ox: f64,
    oy: f64,
    dx: f64,
    dy: f64,
    sx: i64,
    sy: i64,
    idx: f64,
    idy: f64,
}

/// The grid axis a ray last crossed a cell boundary along.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Axis {
    /// Not known: the ray started inside this cell.
    None,
    /// A boundary x = const.
    X,
    /// A boundary y = const.
    Y,
}

/// Sides of the cells of each level of the maximum pyramid, in fine cells: every level's
/// cell holds LEVEL_FACTOR × LEVEL_FACTOR cells of the level below.
const LEVEL_FACTOR: usize = 4;
/// Levels of the pyramid above the cells: 4 and 16 cells a side. (A third, 64 cells a side,
/// measured no faster on the built-in worlds.)
const LEVELS_ABOVE: usize = 2;
const _: () = assert!(LEVELS_ABOVE >= 1, "the walk starts on a level of groups");

/// One level of the pyramid: the maximum height of each group of cells, row-major from the
/// south-west corner (groups at the north and east edges may be partial).
struct Level {
    rows: usize,
    cols: usize,
    /// Cell side in fine cells.
    size: f64,
    max: Vec<f32>,
}

/// The heights in the layout the ray walk wants: rows counted from the south (so y grows with
/// the row index), and above them the pyramid of maxima.
struct Grid {
    rows: usize,
    cols: usize,
    inv_cell: f64,
    /// Level 0 holds the heights themselves.
    levels: Vec<Level>,
}

impl Grid {
    fn new(map: &HeightMap) -> Grid {
        let (rows, cols) = (map.rows(), map.cols());
        let mut heights = vec![0.0f32; rows * cols];
        for ys in 0..rows {
            for c in 0..cols {
                heights[ys * cols + c] = map.h(rows - 1 - ys, c) as f32;
            }
        }
        let mut levels = vec![Level { rows, cols, size: 1.0, max: heights }];
        for _ in 0..LEVELS_ABOVE {
            let below = levels.last().expect("level 0 exists");
            let (r, c) = (below.rows.div_ceil(LEVEL_FACTOR), below.cols.div_ceil(LEVEL_FACTOR));
            let mut max = vec![0.0f32; r * c];
            for y in 0..below.rows {
                for x in 0..below.cols {
                    let i = (y / LEVEL_FACTOR) * c + x / LEVEL_FACTOR;
                    max[i] = max[i].max(below.max[y * below.cols + x]);
                }
            }
            levels.push(Level { rows: r, cols: c, size: below.size * LEVEL_FACTOR as f64, max });
        }
        Grid { rows, cols, inv_cell: 1.0 / map.cell(), levels }
    }

    /// Walks the groups of level `lvl` ≥ 1 inside the index range `(x_lo, x_hi, y_lo, y_hi)`
    /// that the ray crosses for t in [t_a, t_b], descending into a group wherever the ray
    /// dips below its maximum. Returns the hit as `(t, col, row from the south, wall axis
    /// or None for a top face)`.
    fn walk(&self, ray: &Ray, lvl: usize, t_a: f64, t_b: f64, axis: Axis, range: (i64, i64, i64, i64)) -> Option<(f64, i64, i64, Option<Axis>)> {
        let level = &self.levels[lvl];
        let (x_lo, x_hi, y_lo, y_hi) = range;
        let size = level.size;
        let mut s = DdaState::new(ray, size, t_a, axis, range);
        let cols = level.cols as i64;
        let f = LEVEL_FACTOR as i64;
        let below = &self.levels[lvl - 1];
        let (bcols, brows) = (below.cols as i64, below.rows as i64);
        let mut z0 = ray.oz + ray.dz * t_a;
        loop {
            let tc1 = fmin(fmin(s.tmx, s.tmy), t_b);
            let top = level.max[(s.cy * cols + s.cx) as usize] as f64;
            let z1 = ray.oz + ray.dz * tc1;
            if fmin(z0, z1) < top {
                let sub = (s.cx * f, ((s.cx + 1) * f).min(bcols) - 1, s.cy * f, ((s.cy + 1) * f).min(brows) - 1);
                let hit = if lvl == 1 { self.walk_cells(ray, s.t, tc1, s.axis, sub) } else { self.walk(ray, lvl - 1, s.t, tc1, s.axis, sub) };
                if hit.is_some() {
                    return hit;
                }
            }
            if tc1 >= t_b || !s.step(ray, x_lo, x_hi, y_lo, y_hi) {
                return None;
            }
            z0 = z1;
        }
    }

    /// The cells (level 0) of one group the ray crosses for t in [t_a, t_b]: the first whose
    /// wall it enters below the top or whose top face it descends onto.
    #[inline(always)]
    fn walk_cells(&self, ray: &Ray, t_a: f64, t_b: f64, axis: Axis, range: (i64, i64, i64, i64)) -> Option<(f64, i64, i64, Option<Axis>)> {
        let level = &self.levels[0];
        let (x_lo, x_hi, y_lo, y_hi) = range;
        let mut s = DdaState::new(ray, 1.0, t_a, axis, range);
        let cols = level.cols as i64;
        loop {
            let tc1 = fmin(fmin(s.tmx, s.tmy), t_b);
            let top = level.max[(s.cy * cols + s.cx) as usize] as f64;
            if ray.oz + ray.dz * s.t < top {
                // Entered through this cell's wall (or the camera is inside it).
                return Some((s.t, s.cx, s.cy, Some(s.axis)));
            }
            if ray.oz + ray.dz * tc1 < top {
                // Descends onto the top face inside this cell.
                return Some((fmax(s.t, (top - ray.oz) / ray.dz), s.cx, s.cy, None));
            }
            if tc1 >= t_b || !s.step(ray, x_lo, x_hi, y_lo, y_hi) {
                return None;
            }
        }
    }
}

/// Where an Amanatides–Woo walk over one level stands: the current cell, the parameter at
/// which the ray entered it and through which side, and the parameters of the next
/// boundaries along x and y.
struct DdaState {
    cx: i64,
    cy: i64,
    t: f64,
    axis: Axis,
    tmx: f64,
    tmy: f64,
    tdx: f64,
    tdy: f64,
}

impl DdaState {
    /// Starts at parameter `t`, in the cell of side `size` (fine cells) holding the ray's point
    /// there, clamped into `range` (the point may lie a rounding error outside it).
    #[inline(always)]
    fn new(ray: &Ray, size: f64, t: f64, axis: Axis, (x_lo, x_hi, y_lo, y_hi): (i64, i64, i64, i64)) -> DdaState {
        let inv = 1.0 / size;
        let cx = (((ray.ox + ray.dx * t) * inv) as i64).clamp(x_lo, x_hi);
        let cy = (((ray.oy + ray.dy * t) * inv) as i64).clamp(y_lo, y_hi);
        let next = |c: i64, s: i64, o: f64, id: f64| if id.is_finite() { ((c + (s > 0) as i64) as f64 * size - o) * id } else { f64::INFINITY };
        DdaState {
            cx,
            cy,
            t,
            axis,
            tmx: next(cx, ray.sx, ray.ox, ray.idx),
            tmy: next(cy, ray.sy, ray.oy, ray.idy),
            tdx: size * ray.idx.abs(),
            tdy: size * ray.idy.abs(),
        }
    }

    /// Steps into the next cell; `false` when that leaves the range.
    #[inline(always)]
    fn step(&mut self, ray: &Ray, x_lo: i64, x_hi: i64, y_lo: i64, y_hi: i64) -> bool {
        if self.tmx < self.tmy {
            self.cx += ray.sx;
            self.t = self.tmx;
            self.tmx += self.tdx;
            self.axis = Axis::X;
            self.cx >= x_lo && self.cx <= x_hi
        } else {
            self.cy += ray.sy;
            self.t = self.tmy;
            self.tmy += self.tdy;
            self.axis = Axis::Y;
            self.cy >= y_lo && self.cy <= y_hi
        }
    }
}

/// `a.max(b)` without the NaN handling.
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// Normal of a cell's top face from the height gradient of its neighbours, ignoring
/// neighbours across a step (a wall) so flat roofs stay flat up to their edges.
fn top_normal(map: &HeightMap, r: usize, c: usize) -> DVec3 {
    let s = map.cell();
    let hc = map.h(r, c);
    let thr = 1.5 * s;
    let nb = |rr: i64, cc: i64| -> f64 {
        if rr < 0 || cc < 0 || rr as usize >= map.rows() || cc as usize >= map.cols() {
            return hc;
        }
        let v = map.h(rr as usize, cc as usize);
        if (v - hc).abs() <= thr { v } else { hc }
    };
    let (ri, ci) = (r as i64, c as i64);
    let dzdx = (nb(ri, ci + 1) - nb(ri, ci - 1)) / (2.0 * s);
    let dzdy = (nb(ri - 1, ci) - nb(ri + 1, ci)) / (2.0 * s);
    if dzdx == 0.0 && dzdy == 0.0 {
        return DVec3::Z;
    }
    DVec3::new(-dzdx, -dzdy, 1.0).normalize()
}

/// Light on every cell's top face: `[direct sun before shadowing, sky]`, as factors of the
/// albedo, with the cell-to-cell texture variation folded in. Computed once per scene so a
/// pixel on a top face costs two loads.
fn top_light(map: &HeightMap, cfg: &RenderConfig, sun: DVec3) -> Vec<[f32; 2]> {
    (0..map.rows())
        .into_par_iter()
        .flat_map_iter(|r| {
            (0..map.cols()).map(move |c| {
                let n = top_normal(map, r, c);
                let k = if textured(map.class(r, c)) { 1.0 + cfg.texture * cell_noise(r, c) } else { 1.0 };
                let direct = cfg.sun_light * n.dot(sun).max(0.0) * k;
                let sky = cfg.sky_light * (0.75 + 0.25 * n.z) * k;
                [direct as f32, sky as f32]
            })
        })
        .collect()
}

/// Shadow height of every cell: the lowest height at which the cell's centre column sees the
/// sun, i.e. the maximum over the cells the sun ray crosses of `h − distance · tan(elevation)`
/// (the distance to where the ray enters that cell). Points of the column below it are in
/// shadow. The walk stops where the ray has risen above the tallest obstacle.
fn shadow_heights(map: &HeightMap, sun: DVec3, tan_el: f64, hmax: f64) -> Vec<f32> {
    let (rows, cols) = (map.rows(), map.cols());
    let horiz = DVec2::new(sun.x, sun.y);
    if !tan_el.is_finite() || horiz.length() < 1e-9 {
        return vec![0.0; rows * cols]; // a sun at the zenith casts no shadow on any wall or floor
    }
    let u = horiz.normalize();
    (0..rows)
        .into_par_iter()
        .flat_map_iter(|r| {
            (0..cols).map(move |c| {
                let h0 = map.h(r, c);
                let reach = (hmax - h0) / tan_el;
                if reach <= 0.0 {
                    return 0.0f32;
                }
                let a = map.cell_center(r, c);
                let mut zs = 0.0f64;
                traverse(map, a, a + u * reach, |rr, cc, t0, _| {
                    if (rr, cc) != (r, c) {
                        zs = zs.max(map.h(rr, cc) - t0 * reach * tan_el);
                    }
                    ControlFlow::Continue(())
                });
                zs as f32
            })
        })
        .collect()
}

/// Pixel rectangle `[x0, x1) × [y0, y1)` that holds the figure's image, with a pixel to spare;
/// the whole image if part of the figure is behind the camera.
fn figure_bbox(view: &View, f: &Figure) -> (usize, usize, usize, usize) {
    let (w, h) = (view.width as usize, view.height as usize);
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for k in 0..8 {
        let p = f.feet
            + DVec3::new(
                if k & 1 == 0 { -f.radius } else { f.radius },
                if k & 2 == 0 { -f.radius } else { f.radius },
                if k & 4 == 0 { 0.0 } else { f.height },
            );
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

#[cfg(test)]
mod tests {
    use super::*;
    use cinedrone_sim::camera::{Body, frame_metrics};

    fn small_camera() -> CameraConfig {
        CameraConfig { width: 320, height: 180, ..CameraConfig::default() }
    }

    #[test]
    fn sky_above_the_horizon_when_looking_level() {
        let map = HeightMap::flat(100, 100, 1.0);
        let scene = Scene::new(&map, &RenderConfig::default()).unwrap();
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
        let scene = Scene::new(&map, &RenderConfig::default()).unwrap();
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
        let scene = Scene::new(&map, &RenderConfig::default()).unwrap();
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
        let scene = Scene::new(&world.map, &RenderConfig::default()).unwrap();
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
        let scene = Scene::new(map, &RenderConfig::default()).unwrap();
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
        let scene = Scene::new(&map, &cfg).unwrap();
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
            let scene = Scene::new(map, &RenderConfig::default()).unwrap();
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
            let scene = Scene::new(&geo.world.map, &RenderConfig::default()).unwrap();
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
            eprintln!(
                "{world:<18} unoccluded n={:<4} median {:.1} % p95 {:.1} % max {:.1} %   partly hidden n={:<3} max {:.1} %",
                open.len(), q(&open, 0.5), q(&open, 0.95), q(&open, 1.0), part.len(), q(&part, 1.0)
            );
            // Beyond 4 m the silhouette model holds: within the 20 % the test of poses allows.
            assert!(q(&far_open, 1.0) <= 20.0, "{world}: {far_open:?}");
        }
    }
}
