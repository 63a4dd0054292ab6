//! The action space: the four shot modes, and where each puts the camera around the actor
//! (`SPEC.md` "Shots": the shot distance horizontally, θ_opt above the actor's centre).

use cinedrone_world::{DVec2, DVec3, HeightMap};
use serde::Serialize;

use crate::config::Config;

/// The four shot modes (the action space), in action-index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Shot {
    /// Behind the actor (azimuth ψ + π).
    Back = 0,
    /// In front of the actor (azimuth ψ).
    Front = 1,
    /// On the actor's left (azimuth ψ + π/2).
    Left = 2,
    /// On the actor's right (azimuth ψ − π/2).
    Right = 3,
}

impl Shot {
    /// All shots, by action index.
    pub const ALL: [Shot; 4] = [Shot::Back, Shot::Front, Shot::Left, Shot::Right];

    /// Action index.
    pub fn index(self) -> usize {
        self as usize
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Shot::Back => "back",
            Shot::Front => "front",
            Shot::Left => "left",
            Shot::Right => "right",
        }
    }
    /// Parses a name.
    pub fn parse(s: &str) -> Option<Shot> {
        Shot::ALL.into_iter().find(|x| x.name() == s)
    }
    /// Azimuth of the camera around the actor relative to its heading (radians).
    pub fn azimuth_offset(self) -> f64 {
        use std::f64::consts::{FRAC_PI_2, PI};
        match self {
            Shot::Back => PI,
            Shot::Front => 0.0,
            Shot::Left => FRAC_PI_2,
            Shot::Right => -FRAC_PI_2,
        }
    }
    /// Whether switching between the two is a 180° switch.
    pub fn opposite(self, other: Shot) -> bool {
        matches!((self, other), (Shot::Back, Shot::Front) | (Shot::Front, Shot::Back) | (Shot::Left, Shot::Right) | (Shot::Right, Shot::Left))
    }
}

/// An action index that names no shot (the shots are 0–3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("action {0} is not a shot: must be 0-3 (0 back, 1 front, 2 left, 3 right)")]
pub struct NotAShot(pub usize);

impl TryFrom<usize> for Shot {
    type Error = NotAShot;

    /// The shot of an action index: 0 back, 1 front, 2 left, 3 right.
    fn try_from(i: usize) -> Result<Shot, NotAShot> {
        Shot::ALL.get(i).copied().ok_or(NotAShot(i))
    }
}

/// The camera position at azimuth `az` around an actor with feet at `feet`: at the shot
/// distance horizontally, at elevation θ_opt above the actor's centre.
pub fn shot_at(cfg: &Config, map: &HeightMap, feet: DVec2, az: f64) -> DVec3 {
    let d = cfg.shot.distance;
    let centre_z = ground_under(map, feet) + cfg.actor.height * 0.5;
    DVec3::new(feet.x + d * az.cos(), feet.y + d * az.sin(), centre_z + d * cfg.reward.theta_opt().tan())
}

/// The ideal camera position of `shot` for an actor with feet at `feet` and heading
/// `heading`: at the shot distance horizontally, at elevation θ_opt above the actor's centre
/// ([`shot_at`] at the shot's azimuth).
pub fn ideal_shot(cfg: &Config, map: &HeightMap, feet: DVec2, heading: f64, shot: Shot) -> DVec3 {
    shot_at(cfg, map, feet, heading + shot.azimuth_offset())
}

/// Height of the walkable surface under a point (0 off the map).
pub(crate) fn ground_under(map: &HeightMap, p: DVec2) -> f64 {
    let h = map.height_at(p);
    if h.is_finite() { h } else { 0.0 }
}
