//! Colour arithmetic (sRGB tables, albedos, texture noise) and the per-scene light on every
//! cell's top face (slope normals, sun and sky).

use super::*;

/// `a + (b − a)·k`, per channel.
#[inline(always)]
pub(super) fn mix(a: [f32; 3], b: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * k, a[1] + (b[1] - a[1]) * k, a[2] + (b[2] - a[2]) * k]
}

/// `a·k`, per channel.
#[inline(always)]
pub(super) fn scale(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Entries of the linear-to-sRGB table.
pub(super) const SRGB_LUT: usize = 4096;

pub(super) fn srgb_to_linear(v: u8) -> f32 {
    let c = v as f64 / 255.0;
    (if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }) as f32
}

pub(super) fn linear_to_srgb(c: f64) -> u8 {
    let s = if c <= 0.0031308 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

pub(super) fn lin3(c: [u8; 3]) -> [f32; 3] {
    c.map(srgb_to_linear)
}

/// Colour of the vertical faces of a class: walls under roofs are plaster, the sides of
/// natural shapes a little darker than their tops.
pub(super) fn wall_color(class: ObjectClass) -> [u8; 3] {
    match class {
        ObjectClass::Roof => [214, 200, 176],
        ObjectClass::Building | ObjectClass::Pillar | ObjectClass::OffMap => class.color(),
        other => other.color().map(|v| (v as f64 * 0.85) as u8),
    }
}

/// Whether a class gets the cell-to-cell brightness texture.
pub(super) fn textured(class: ObjectClass) -> bool {
    matches!(class, ObjectClass::Ground | ObjectClass::Road | ObjectClass::Rock | ObjectClass::Tree | ObjectClass::Bush)
}

/// A deterministic value in [-1, 1] for a cell.
#[inline]
pub(super) fn cell_noise(r: usize, c: usize) -> f64 {
    let mut x = (r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (c as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Normal of a cell's top face from the height gradient of its neighbours, ignoring
/// neighbours across a step (a wall) so flat roofs stay flat up to their edges.
pub(super) fn top_normal(map: &HeightMap, r: usize, c: usize) -> DVec3 {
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
pub(super) fn top_light(map: &HeightMap, cfg: &RenderConfig, sun: DVec3) -> Vec<[f32; 2]> {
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
