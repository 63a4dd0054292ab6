//! Shadows looked up, not traced: the per-cell shadow height for the sun direction.

use super::*;

/// Shadow height of every cell: the lowest height at which the cell's centre column sees the
/// sun, i.e. the maximum over the cells the sun ray crosses of `h − distance · tan(elevation)`
/// (the distance to where the ray enters that cell). Points of the column below it are in
/// shadow. The walk stops where the ray has risen above the tallest obstacle.
pub(super) fn shadow_heights(map: &HeightMap, sun: DVec3, tan_el: f64, hmax: f64) -> Vec<f32> {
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
