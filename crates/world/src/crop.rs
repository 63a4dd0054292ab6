//! The agent's view of the terrain (`SPEC.md` "State"): a 24×24 crop of the height map around
//! the actor, 1 m per crop cell, rotated into the actor's heading frame so that forward is up
//! and the actor's left is the crop's left, max-pooled from the world grid and quantised at
//! 0.2 m per grey level.

use crate::{DVec2, HeightMap};

/// Crop cells per side.
pub const CROP_SIZE: usize = 24;
/// Crop cells in all.
pub const CROP_CELLS: usize = CROP_SIZE * CROP_SIZE;
/// Metres per crop cell.
pub const CROP_CELL_M: f64 = 1.0;
/// Metres of height per grey level.
pub const METRES_PER_LEVEL: f64 = 0.2;

/// A state crop: row-major grey levels, row 0 farthest ahead, column 0 farthest left.
pub type StateCrop = [u8; CROP_CELLS];

/// The heading-aligned crop around `centre` for heading `heading` (radians, counter-clockwise
/// from east). Each crop cell takes the highest surface among a grid of sample points spread
/// over its (rotated) square, which covers every world cell it overlaps at the map's
/// resolution. Off-map ground reads 255, as a wall: the drone may not go there either.
pub fn state_crop(map: &HeightMap, centre: DVec2, heading: f64) -> StateCrop {
    let fwd = DVec2::new(heading.cos(), heading.sin());
    let right = DVec2::new(heading.sin(), -heading.cos());
    // Enough sub-samples that no world cell inside the crop cell is skipped.
    let k = ((CROP_CELL_M / map.cell()).ceil() as usize + 1).max(2);
    let half = CROP_SIZE as f64 / 2.0;
    let mut out = [0u8; CROP_CELLS];
    for i in 0..CROP_SIZE {
        for j in 0..CROP_SIZE {
            let mut hmax = 0.0f64;
            for a in 0..k {
                for b in 0..k {
                    // Offsets of the sample in the actor frame: forward decreases with the row.
                    let f = (half - i as f64 - (a as f64 + 0.5) / k as f64) * CROP_CELL_M;
                    let r = (j as f64 + (b as f64 + 0.5) / k as f64 - half) * CROP_CELL_M;
                    let p = centre + fwd * f + right * r;
                    hmax = hmax.max(map.height_at(p));
                }
            }
            out[i * CROP_SIZE + j] = (hmax / METRES_PER_LEVEL).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ObjectClass;

    /// Mean column of the non-zero crop cells.
    fn mean_col(crop: &StateCrop) -> f64 {
        let (mut s, mut n) = (0.0, 0.0);
        for i in 0..CROP_SIZE {
            for j in 0..CROP_SIZE {
                if crop[i * CROP_SIZE + j] > 0 {
                    s += j as f64;
                    n += 1.0;
                }
            }
        }
        s / n
    }

    #[test]
    fn obstacle_on_the_left_shows_on_the_left_for_any_heading() {
        for step in 0..16 {
            let heading = step as f64 * std::f64::consts::TAU / 16.0 + 0.1;
            let mut m = HeightMap::flat(160, 160, 0.5);
            let centre = DVec2::new(40.0, 40.0);
            let fwd = DVec2::new(heading.cos(), heading.sin());
            let left = DVec2::new(-heading.sin(), heading.cos());
            // A 2 m post 6 m to the actor's left and 3 m ahead.
            let post = centre + left * 6.0 + fwd * 3.0;
            m.fill_rect(post.x - 1.0, post.y - 1.0, post.x + 1.0, post.y + 1.0, 4.0, ObjectClass::Building);
            let crop = state_crop(&m, centre, heading);
            let col = mean_col(&crop);
            assert!(col < 8.0, "heading {heading}: post at mean column {col}");
            // Ahead shows in the upper half.
            let rows: Vec<usize> = (0..CROP_CELLS).filter(|i| crop[*i] > 0).map(|i| i / CROP_SIZE).collect();
            let mean_row = rows.iter().sum::<usize>() as f64 / rows.len() as f64;
            assert!(mean_row < 12.0, "heading {heading}: mean row {mean_row}");
            assert_eq!(*crop.iter().max().unwrap(), 20);
        }
    }

    #[test]
    fn off_map_reads_as_wall() {
        let m = HeightMap::flat(20, 20, 1.0);
        let crop = state_crop(&m, DVec2::new(1.0, 10.0), 0.0);
        // Heading east: the map's west edge is behind, i.e. the bottom rows.
        assert_eq!(crop[(CROP_SIZE - 1) * CROP_SIZE + 12], 255);
        assert_eq!(crop[12], 0);
    }
}
