//! The vehicle's local NED frame tied to the world's metres (x east, y north, z up): the
//! local origin's world position, found from HOME_POSITION (or GPS_GLOBAL_ORIGIN) through the
//! world's geodetic reference.

use cinedrone_world::{DVec3, GeoRef};

/// A vehicle's local NED frame placed in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalFrame {
    /// World position of the local frame's origin.
    pub origin: DVec3,
}

impl LocalFrame {
    /// The frame whose point `local` (NED, m) is at WGS84 `lat`, `lon`, `alt` (degrees,
    /// degrees, m above mean sea level), the world lying at `geo`.
    pub fn from_home(geo: &GeoRef, lat: f64, lon: f64, alt: f64, local: DVec3) -> LocalFrame {
        let home = geo.to_world(lat, lon, alt);
        LocalFrame { origin: home - ned_to_enu(local) }
    }

    /// World position of a local NED position.
    pub fn to_world(&self, ned: DVec3) -> DVec3 {
        self.origin + ned_to_enu(ned)
    }

    /// Local NED position of a world position.
    pub fn to_local(&self, world: DVec3) -> DVec3 {
        enu_to_ned(world - self.origin)
    }
}

/// NED (north, east, down) to ENU (east, north, up), for positions and velocities.
pub fn ned_to_enu(v: DVec3) -> DVec3 {
    DVec3::new(v.y, v.x, -v.z)
}

/// ENU to NED.
pub fn enu_to_ned(v: DVec3) -> DVec3 {
    DVec3::new(v.y, v.x, -v.z)
}

/// NED yaw (radians clockwise from north) of an ENU heading (radians counter-clockwise
/// from east).
pub fn yaw_of_heading(heading: f64) -> f64 {
    let y = std::f64::consts::FRAC_PI_2 - heading;
    (y + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_positions_map_to_the_world_and_back() {
        let geo = GeoRef { lat: 47.0, lon: 8.0, alt: 400.0 };
        let home_world = DVec3::new(30.0, 40.0, 2.0);
        let (lat, lon, alt) = geo.to_geodetic(home_world);
        let f = LocalFrame::from_home(&geo, lat, lon, alt, DVec3::ZERO);
        // 10 m north, 5 m east, 3 m up of home.
        let w = f.to_world(DVec3::new(10.0, 5.0, -3.0));
        assert!((w - DVec3::new(35.0, 50.0, 5.0)).length() < 1e-6, "{w:?}");
        assert!((f.to_local(w) - DVec3::new(10.0, 5.0, -3.0)).length() < 1e-9);
        assert!((yaw_of_heading(0.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-12, "east is yaw 90°");
        assert!(yaw_of_heading(std::f64::consts::FRAC_PI_2).abs() < 1e-12, "north is yaw 0");
    }
}
