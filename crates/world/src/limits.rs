//! The documented limits every world loaded from a file or imported must meet (`README.md`
//! "Limits"). They exist because the simulator cannot work outside them: a world narrower
//! than the drone's clearance margins leaves no place to put the drone (the simulator's
//! clamps panic), and the distance field holds one voxel per cell and height step, so heights
//! and raster sizes without a bound turn into gigabytes or an allocation overflow.
//! Built-in worlds are inside them by construction; the loaders and the importer check.

use crate::{HeightMap, WorldError};

/// Smallest world extent east–west and south–north, metres.
pub const MIN_EXTENT_M: f64 = 5.0;
/// Fewest cells along either side.
pub const MIN_SIDE_CELLS: usize = 4;
/// Smallest cell size, metres.
pub const MIN_CELL_M: f64 = 0.01;
/// Largest cell size, metres (a coarser grid has nothing left to fly around).
pub const MAX_CELL_M: f64 = 1000.0;
/// Tallest surface above the ground, metres (higher than any building; terrain relief
/// beyond it is mountains, which the ground filter of the importer takes as ground).
pub const MAX_HEIGHT_M: f64 = 1000.0;
/// Most cells a world may have (rows × cols), e.g. 4000 × 4000.
pub const MAX_CELLS: usize = 16_000_000;
/// Headroom above the tallest obstacle that the voxel budget allows for, metres (the
/// simulator's distance field stores 10 m).
pub const VOXEL_HEADROOM_M: f64 = 10.0;
/// Most voxels of the distance field: rows × cols × ⌈(max height + headroom) / cell⌉. At
/// about 13 bytes per voxel while it is built this caps it near 2.6 GB.
pub const MAX_VOXELS: u64 = 200_000_000;

/// Voxels the distance field of `map` needs under the budget of [`MAX_VOXELS`].
pub fn voxels(map: &HeightMap) -> u64 {
    let levels = ((map.max_height() + VOXEL_HEADROOM_M.max(map.cell())) / map.cell()).ceil().max(2.0);
    (map.rows() as u64 * map.cols() as u64).saturating_mul(levels as u64)
}

/// Checks `map` against the limits. The error's field is the one a world file names
/// (`cell_size`, `rows`, `cols`, `heights`).
pub fn check(map: &HeightMap) -> Result<(), WorldError> {
    let cell = map.cell();
    if !(cell.is_finite() && (MIN_CELL_M..=MAX_CELL_M).contains(&cell)) {
        return Err(WorldError::inconsistent("cell_size", format!("must be in [{MIN_CELL_M}, {MAX_CELL_M}] metres, got {cell}")));
    }
    for (field, n, extent) in [("rows", map.rows(), map.depth_m()), ("cols", map.cols(), map.width_m())] {
        let side = if field == "rows" { "south–north" } else { "east–west" };
        if n < MIN_SIDE_CELLS {
            let cells = if n == 1 { "cell" } else { "cells" };
            return Err(WorldError::inconsistent(field, format!("the world is {n} {cells} {side}, at least {MIN_SIDE_CELLS} are needed")));
        }
        if extent < MIN_EXTENT_M {
            return Err(WorldError::inconsistent(field, format!("the world is {extent} m {side} ({n} cells of {cell} m), at least {MIN_EXTENT_M} m are needed")));
        }
    }
    let cells = map.rows() as u64 * map.cols() as u64;
    if cells > MAX_CELLS as u64 {
        return Err(WorldError::inconsistent("rows", format!("{} × {} = {cells} cells is more than the limit of {MAX_CELLS}; use a larger cell", map.rows(), map.cols())));
    }
    if let Some(i) = map.heights().iter().position(|h| f64::from(*h) > MAX_HEIGHT_M) {
        let cols = map.cols();
        return Err(WorldError::inconsistent("heights", format!("cell (row {}, col {}) is {} m high, the limit is {MAX_HEIGHT_M} m", i / cols, i % cols, map.heights()[i])));
    }
    let v = voxels(map);
    if v > MAX_VOXELS {
        return Err(WorldError::inconsistent(
            "heights",
            format!("{} × {} cells of {cell} m up to {:.1} m high make a distance field of {v} voxels, more than the limit of {MAX_VOXELS}; use a larger cell or a smaller area", map.rows(), map.cols(), map.max_height()),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ObjectClass;
    use crate::generate::BUILTINS;

    #[test]
    fn builtin_worlds_are_within_the_limits() {
        for b in BUILTINS {
            let w = crate::generate::builtin(b.name).unwrap();
            check(&w.map).unwrap_or_else(|e| panic!("{}: {e}", b.name));
        }
    }

    #[test]
    fn tiny_worlds_are_refused() {
        for (rows, cols, cell) in [(1, 1, 1.0), (1, 5000, 1.0), (5000, 1, 1.0), (3, 100, 4.0), (100, 4, 1.0), (100, 100, 1e-9), (9, 9, 0.5)] {
            let e = check(&HeightMap::flat(rows, cols, cell)).unwrap_err().to_string();
            assert!(e.contains("rows") || e.contains("cols") || e.contains("cell_size"), "{rows}x{cols}@{cell}: {e}");
        }
        check(&HeightMap::flat(4, 4, 2.0)).unwrap();
        check(&HeightMap::flat(5, 5, 1.0)).unwrap();
        check(&HeightMap::flat(10, 10, 0.5)).unwrap();
    }

    #[test]
    fn heights_above_the_limit_are_refused() {
        let mut m = HeightMap::flat(20, 20, 1.0);
        m.set(3, 4, MAX_HEIGHT_M, ObjectClass::Building);
        check(&m).unwrap();
        let mut h = m.heights().to_vec();
        h[3 * 20 + 4] = 1000.5;
        let m = HeightMap::from_rasters(20, 20, 1.0, h, m.classes().to_vec());
        assert!(m.unwrap_err().to_string().contains("row 3, col 4"));
    }

    #[test]
    fn rasters_too_large_for_the_distance_field_are_refused() {
        let e = check(&HeightMap::flat(5000, 4000, 1.0)).unwrap_err().to_string();
        assert!(e.contains("limit of 16000000"), "{e}");
        let mut m = HeightMap::flat(2000, 2000, 1.0);
        m.set(0, 0, 500.0, ObjectClass::Building);
        let e = check(&m).unwrap_err().to_string();
        assert!(e.contains("voxels"), "{e}");
    }
}
