//! The renderer's light, colour and haze settings ([`RenderConfig`]) and their checks.

use super::*;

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
        RenderConfig { sun_azimuth_deg: 225.0, sun_elevation_deg: 50.0, shadows: true, sun_light: 0.85, sky_light: 0.42, haze_m: 800.0, texture: 0.05, actor_color: [255, 110, 20] }
    }
}

/// A render setting that is out of range: the workspace's one config error shape, section
/// `render`.
pub type RenderConfigError = cinedrone_world::FieldError;

impl RenderConfig {
    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<(), RenderConfigError> {
        let bad = |field: &str, reason: String| Err(RenderConfigError::new("render", field, reason));
        if !self.sun_azimuth_deg.is_finite() {
            return bad("sun_azimuth_deg", format!("must be a number, got {}", self.sun_azimuth_deg));
        }
        cinedrone_world::Range::above(0.0, 90.0).unit("degrees").check(self.sun_elevation_deg).or_else(|why| bad("sun_elevation_deg", why))?;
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
