//! The world layer: a 2.5D height map with per-cell object classes, the distance field the
//! planner uses for clearance, grid ray casts for lines of sight, the heading-aligned state
//! crop the agent sees, the built-in world generators and the world file format.
//!
//! Coordinates follow `SPEC.md` "Units and frames": x east, y north, z up, metres. Cell
//! (row r, col c) covers x in [c·s, (c+1)·s) and y in [(R−1−r)·s, (R−r)·s): rows count from
//! the north edge as rasters do.

pub mod class;
pub mod collision;
pub mod crop;
pub mod distance;
pub mod error;
pub mod file;
pub mod generate;
pub mod geo;
pub mod heightmap;
pub mod limits;
pub mod raycast;
pub mod world;

pub use class::ObjectClass;
pub use collision::{body_clearance, collides, obstacle_distance};
pub use crop::{CROP_CELLS, CROP_SIZE, StateCrop, state_crop};
pub use distance::DistanceField;
pub use error::{FieldError, Range, WorldError};
pub use geo::GeoRef;
pub use heightmap::HeightMap;
pub use world::{ROAM, Route, World};

/// 2D and 3D vectors (f64) used throughout cinedrone.
pub use glam::{DVec2, DVec3};
