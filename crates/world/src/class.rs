//! Object classes stored per height-map cell: what the generators and importers know the
//! surface to be. The renderer colours by class; walkability and the roof shading use it too.

use serde::{Deserialize, Serialize};

/// What occupies a cell. Stored as one byte per cell in world files (the class raster).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[repr(u8)]
pub enum ObjectClass {
    /// Open ground (grass, dirt), height 0.
    Ground = 0,
    /// Paved road or path, height 0.
    Road = 1,
    /// Walls and flat tops of buildings and blocks.
    Building = 2,
    /// Sloped roofs of houses.
    Roof = 3,
    /// Tree crowns and trunks.
    Tree = 4,
    /// Low vegetation.
    Bush = 5,
    /// Rock and hills (the mountain section).
    Rock = 6,
    /// Parked cars.
    Car = 7,
    /// Slim pillars (the pillar section).
    Pillar = 8,
    /// No data: outside the mapped area. Neither actor nor drone may go there.
    OffMap = 9,
}

impl ObjectClass {
    /// All classes, in code order.
    pub const ALL: [ObjectClass; 10] = [ObjectClass::Ground, ObjectClass::Road, ObjectClass::Building, ObjectClass::Roof, ObjectClass::Tree, ObjectClass::Bush, ObjectClass::Rock, ObjectClass::Car, ObjectClass::Pillar, ObjectClass::OffMap];

    /// The class of a stored byte, if it is a known code.
    pub fn from_code(code: u8) -> Option<ObjectClass> {
        Self::ALL.get(code as usize).copied()
    }

    /// Lower-case name used in files and legends.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Ground => "ground",
            ObjectClass::Road => "road",
            ObjectClass::Building => "building",
            ObjectClass::Roof => "roof",
            ObjectClass::Tree => "tree",
            ObjectClass::Bush => "bush",
            ObjectClass::Rock => "rock",
            ObjectClass::Car => "car",
            ObjectClass::Pillar => "pillar",
            ObjectClass::OffMap => "off-map",
        }
    }

    /// Base albedo colour (sRGB) used by maps and the camera renderer.
    pub fn color(self) -> [u8; 3] {
        match self {
            ObjectClass::Ground => [118, 150, 84],
            ObjectClass::Road => [120, 120, 124],
            ObjectClass::Building => [196, 184, 160],
            ObjectClass::Roof => [150, 70, 56],
            ObjectClass::Tree => [46, 104, 48],
            ObjectClass::Bush => [82, 132, 56],
            ObjectClass::Rock => [140, 122, 100],
            ObjectClass::Car => [60, 90, 170],
            ObjectClass::Pillar => [170, 170, 180],
            ObjectClass::OffMap => [30, 30, 34],
        }
    }
}
