//! The camera renderer: what the drone films. One ray per pixel is marched through the 2.5D
//! height field from the drone's position toward the actor's centre (the gimbal keeps the
//! actor centred, `SPEC.md` "Camera"), terrain and obstacles are lit by a sun and the sky,
//! and the actor is drawn as a cylinder of its body size, intersected analytically and
//! depth-tested against the terrain. The same pass yields the actor mask: the pixels where
//! the actor is visible, whose share of the image is the rendered presence ratio.
//!
//! Speed comes from these choices, each exact for the 2.5D grid:
//! - a ray's walk starts at a per-frame lower bound on where it can first meet the terrain
//!   (`horizon`: narrow wedges of directions, each bounded by two rays walked once per frame
//!   band), a cell or two before its hit, and walks the cells from there;
//! - rays walk a pyramid of maximum heights (groups of 16 × 16 and 4 × 4 cells) and
//!   descend a level only where the ray dips below a group's maximum;
//! - a row's directions and set-up are computed in loops of independent arithmetic (which
//!   the compiler vectorises) before any of its rays is walked;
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
//! **Invariant:** a frame is a pure function of the scene, the view and the figure; bands of
//! columns are rendered in parallel but each pixel's bytes depend on nothing a band shares
//! (the bounds are the same whichever band walks them), so the bytes are the same whatever
//! the thread count.

mod config;
mod figure;
mod horizon;
mod pyramid;
mod shading;
mod shadows;
#[cfg(test)]
mod tests;
mod view;

use std::ops::ControlFlow;
use std::sync::Arc;

use cinedrone_sim::config::{ActorConfig, CameraConfig};
use cinedrone_world::raycast::traverse;
use cinedrone_world::{DVec2, DVec3, HeightMap, ObjectClass};
use rayon::prelude::*;

pub use config::{RenderConfig, RenderConfigError};
pub use figure::Figure;
pub use view::View;

use figure::*;
use horizon::*;
use pyramid::*;
use shading::*;
use shadows::*;

/// Cells a ray with a horizon bound walks one by one before it takes to the pyramid.
const NEAR_CELLS: usize = 8;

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

/// The rays of one row of a band, as components (so loops over them vectorise), and their
/// walks' set-up.
#[derive(Default)]
struct RowRays {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    prep: Vec<Option<Prepared>>,
}

impl RowRays {
    /// The unit directions of pixels `x0..x1` of row `y`: [`View::ray`]'s arithmetic, in the
    /// same order, so the same bits.
    fn directions(&mut self, view: &View, y: usize, x0: usize, x1: usize) {
        let n = x1 - x0;
        self.x.resize(n, 0.0);
        self.y.resize(n, 0.0);
        self.z.resize(n, 0.0);
        let v = view.height as f64 * 0.5 - (y as f64 + 0.5);
        let (f, r, up) = (view.forward * view.focal_px, view.right, view.up * v);
        let half = view.width as f64 * 0.5;
        for i in 0..n {
            let u = ((x0 + i) as f64 + 0.5) - half;
            let (dx, dy, dz) = (f.x + r.x * u + up.x, f.y + r.y * u + up.y, f.z + r.z * u + up.z);
            let inv = 1.0 / (dx * dx + dy * dy + dz * dz).sqrt();
            self.x[i] = dx * inv;
            self.y[i] = dy * inv;
            self.z[i] = dz * inv;
        }
    }
}

/// A ray ready for its walk ([`Scene::prepare`]).
#[derive(Clone, Copy)]
struct Prepared {
    ray: Ray,
    t0: f64,
    t1: f64,
    axis: Axis,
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
/// the light on every top face and the colour tables. Build it once per world and light; it
/// renders any number of frames. It shares the world's map (an `Arc`, as parry's
/// `SharedShape` shares a shape), so it can be kept beside the simulator for as long as
/// frames are wanted, with no borrow to outlive.
pub struct Scene {
    map: Arc<HeightMap>,
    cfg: RenderConfig,
    sun: DVec3,
    /// 1 / the tangent of the sun's elevation.
    cot_el: f64,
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

impl Scene {
    /// Prepares `map` for rendering with `cfg`'s light. Computing the shadow heights costs
    /// one short grid walk per cell toward the sun (tens of milliseconds for the largest
    /// built-in world, in parallel).
    pub fn new(map: Arc<HeightMap>, cfg: &RenderConfig) -> Result<Scene, RenderConfigError> {
        cfg.validate()?;
        let map_arc = map;
        let map = &*map_arc;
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
        Ok(Scene { map: map_arc.clone(), cfg: cfg.clone(), sun, cot_el: 1.0 / tan_el, hmax, grid, shadow, top_light, top_albedo, wall_albedo, outside_albedo, zenith: lin3([78, 132, 204]), horizon: lin3([196, 216, 234]), to_srgb })
    }

    /// The height map.
    pub fn map(&self) -> &HeightMap {
        &self.map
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
        self.render_with(view, figure, frame, true);
    }

    /// Renders with or without the per-frame horizon bounds (`horizon`), which give the same
    /// bytes: without them is the reference the tests hold them to.
    fn render_with(&self, view: &View, figure: Option<&Figure>, frame: &mut Frame, bounds: bool) {
        let (w, h) = (view.width as usize, view.height as usize);
        frame.width = view.width;
        frame.height = view.height;
        frame.rgb.resize(w * h * 3, 0);
        frame.mask.resize(w * h, false);
        let bbox = figure.map(|f| figure_bbox(view, f));
        let fig_at = |x: usize, y: usize| match (figure, bbox) {
            (Some(f), Some((x0, y0, x1, y1))) if x >= x0 && x < x1 && y >= y0 && y < y1 => Some(f),
            _ => None,
        };
        let horizon = if bounds { Horizon::new(view, self.map.cell()) } else { None };
        let Some(hz) = horizon else {
            frame.rgb.par_chunks_mut(w * 3).zip(frame.mask.par_chunks_mut(w)).enumerate().for_each(|(y, (row, mrow))| {
                for x in 0..w {
                    let d = view.ray(x as f64 + 0.5, y as f64 + 0.5);
                    let hit = self.trace_from(view.eye, d, 0.0);
                    let (rgb, actor) = self.shade_pixel(view.eye, d, hit, fig_at(x, y), figure);
                    row[x * 3..x * 3 + 3].copy_from_slice(&rgb);
                    mrow[x] = actor;
                }
            });
            return;
        };
        // Bands of columns, each walking the boundary rays its pixels need once for all its
        // rows. Four per thread: fewer leave a thread idle while another finishes a costly
        // band (measured: 4 per thread renders 7 % faster on two threads than 2, and one
        // thread is as fast with 4 as with 1), more walk boundary rays twice for nothing.
        // How many changes no byte.
        let n = (rayon::current_num_threads() * 4).min(w.div_ceil(32)).max(1);
        let edges: Vec<usize> = (0..=n).map(|i| i * w / n).collect();
        let o = view.eye;
        let parts: Vec<(Vec<u8>, Vec<bool>)> = edges
            .par_windows(2)
            .map(|e| {
                let (x0, x1) = (e[0], e[1]);
                let mut bands = Bands::new(&hz, &self.grid, self.map.cell(), hz.boundaries(view, x0, x1));
                let bw = x1 - x0;
                let (mut rgb, mut mask) = (vec![0u8; bw * h * 3], vec![false; bw * h]);
                let mut rows = RowRays::default();
                let mut keys = Keys::default();
                let mut starts = vec![Start::Miss; bw];
                let mut hits: Vec<Option<Hit>> = Vec::with_capacity(bw);
                // From the bottom row up: each boundary ray is then asked for rising slopes.
                // A row goes in loops: the directions and the bounds' keys (independent
                // arithmetic, vectorised), the walks' set-up, the bounds, then the walks and
                // the shading.
                for y in (0..h).rev() {
                    rows.directions(view, y, x0, x1);
                    hz.keys(&rows.x, &rows.y, &rows.z, &mut keys);
                    rows.prep.clear();
                    rows.prep.extend((0..bw).map(|i| self.prepare(o, DVec3::new(rows.x[i], rows.y[i], rows.z[i]))));
                    for (i, s) in starts.iter_mut().enumerate() {
                        *s = if rows.prep[i].is_some() { bands.start_at(keys.q[i], keys.m[i], keys.inv_dh[i]) } else { Start::Miss };
                    }
                    // The walks, then the shading apart: a walk's mispredicted branches then
                    // do not stall the shading's arithmetic.
                    hits.clear();
                    hits.extend(starts.iter().enumerate().map(|(i, start)| match (&rows.prep[i], start) {
                        (Some(p), Start::At(t)) => self.walk_prepared(p, o, DVec3::new(rows.x[i], rows.y[i], rows.z[i]), *t),
                        _ => None,
                    }));
                    for (i, hit) in hits.iter().enumerate() {
                        let d = DVec3::new(rows.x[i], rows.y[i], rows.z[i]);
                        let (c, actor) = self.shade_pixel(o, d, *hit, fig_at(x0 + i, y), figure);
                        let j = y * bw + i;
                        rgb[j * 3..j * 3 + 3].copy_from_slice(&c);
                        mask[j] = actor;
                    }
                }
                (rgb, mask)
            })
            .collect();
        for (e, (rgb, mask)) in edges.windows(2).zip(&parts) {
            let (x0, bw) = (e[0], e[1] - e[0]);
            for y in 0..h {
                frame.rgb[(y * w + x0) * 3..(y * w + x0 + bw) * 3].copy_from_slice(&rgb[y * bw * 3..(y + 1) * bw * 3]);
                frame.mask[y * w + x0..y * w + x0 + bw].copy_from_slice(&mask[y * bw..(y + 1) * bw]);
            }
        }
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
            // Through i32: the value lies in [0.5, 4095.5], where both casts truncate alike,
            // and a float-to-usize cast costs a saturating sequence per channel.
            self.to_srgb[(v * (SRGB_LUT - 1) as f32 + 0.5) as i32 as usize]
        };
        [one(c[0]), one(c[1]), one(c[2])]
    }

    /// Colour and actor flag of one ray. `fig` is the figure if this pixel may show it;
    /// `caster` the figure for shadows wherever the pixel is.
    #[inline]
    fn shade_pixel(&self, o: DVec3, d: DVec3, hit: Option<Hit>, fig: Option<&Figure>, caster: Option<&Figure>) -> ([u8; 3], bool) {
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
        let map = &*self.map;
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
        let lit_by_sun = |p: DVec3, cell: Option<(usize, usize)>| !self.cfg.shadows || !(cell.is_some_and(|cell| self.in_terrain_shadow(p, Some(cell))) || caster.is_some_and(|f| f.shades(p, self.sun, self.cot_el)));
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
    #[cfg(test)]
    fn trace(&self, o: DVec3, d: DVec3) -> Option<Hit> {
        self.trace_from(o, d, 0.0)
    }

    /// [`Scene::trace`] for a ray known to be clear of the terrain before parameter `start`.
    fn trace_from(&self, o: DVec3, d: DVec3, start: f64) -> Option<Hit> {
        self.walk_prepared(&self.prepare(o, d)?, o, d, start)
    }

    /// The part of a ray's trace before its walk (its span over the map and its steps in
    /// grid units), or `None` if the ray misses the map's box. Kept apart so a row's rays are
    /// prepared in one loop of independent arithmetic before any of them is walked.
    #[inline]
    fn prepare(&self, o: DVec3, d: DVec3) -> Option<Prepared> {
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
        let idx = if dx != 0.0 { 1.0 / dx } else { f64::INFINITY };
        let idy = if dy != 0.0 { 1.0 / dy } else { f64::INFINITY };
        // Clip to the map rectangle; remember the side a ray from outside enters through.
        // (Products with the reciprocals rather than quotients: two divisions instead of
        // six, and the span is only ever a rounding error wider or narrower.)
        let mut axis = Axis::None;
        for (oa, da, ida, max, ax) in [(ox, dx, idx, g.cols as f64, Axis::X), (oy, dy, idy, g.rows as f64, Axis::Y)] {
            if da == 0.0 {
                if oa < 0.0 || oa >= max {
                    return None;
                }
            } else {
                let (ta, tb) = ((0.0 - oa) * ida, (max - oa) * ida);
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
        let ray = Ray { oz: o.z, dz: d.z, ox, oy, dx, dy, sx: if dx > 0.0 { 1 } else { -1 }, sy: if dy > 0.0 { 1 } else { -1 }, idx, idy, offx: (dx > 0.0) as i64, offy: (dy > 0.0) as i64 };
        Some(Prepared { ray, t0, t1, axis })
    }

    /// The walk of a prepared ray, clear of the terrain before parameter `start`.
    #[inline]
    fn walk_prepared(&self, prep: &Prepared, o: DVec3, d: DVec3, start: f64) -> Option<Hit> {
        let g = &self.grid;
        let Prepared { ray, mut t0, t1, mut axis } = *prep;
        if start > t0 {
            // The ray is clear before `start`, so its hit (if any) lies in a later cell, which
            // the walk enters through a side it knows.
            t0 = start;
            axis = Axis::None;
            if t0 >= t1 {
                return None;
            }
        }
        let top = &g.levels[LEVELS_ABOVE];
        let (w, h) = (top.cols as i64, top.rows as i64);
        let (t, cx, cy, wall) = if start > 0.0 {
            // A bound close before the hit: a few cells usually reach it, the pyramid the rest.
            match g.walk_near(&ray, t0, t1, axis, NEAR_CELLS) {
                Near::Hit(hit) => hit,
                Near::Clear => return None,
                Near::Resume(t, axis) => g.walk::<LEVELS_ABOVE>(&ray, t, t1, axis, (0, w - 1, 0, h - 1))?,
            }
        } else {
            g.walk::<LEVELS_ABOVE>(&ray, t0, t1, axis, (0, w - 1, 0, h - 1))?
        };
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
