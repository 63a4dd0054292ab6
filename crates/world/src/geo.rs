//! Where a world lies on Earth: the geodetic position of the world's (0, 0, 0) and the
//! conversion between latitude/longitude/altitude and world metres (x east, y north, z up).
//!
//! A world spans at most a few kilometres, so a local tangent plane at the origin is exact
//! to centimetres: north and east metres per degree come from the WGS84 ellipsoid's
//! meridional and prime-vertical radii of curvature at the origin's latitude.

use serde::{Deserialize, Serialize};

use crate::{DVec3, FieldError};

/// WGS84 semi-major axis in m.
const A: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
const E2: f64 = 6.694_379_990_14e-3;

/// The geodetic reference of a world: the WGS84 position of world (0, 0, 0), the south-west
/// corner of the map at height 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoRef {
    /// Latitude of world (0, 0) in degrees north (valid [−85, 85]).
    pub lat: f64,
    /// Longitude of world (0, 0) in degrees east (valid [−180, 180]).
    pub lon: f64,
    /// Altitude of world height 0 in m above mean sea level (valid [−500, 9000]).
    pub alt: f64,
}

/// PX4 SITL's default home (Zürich), where a world without its own reference is placed
/// when a flight needs one.
pub const DEFAULT_ORIGIN: GeoRef = GeoRef { lat: 47.397_742, lon: 8.545_594, alt: 488.0 };

impl GeoRef {
    /// Checks the ranges; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (field, v, lo, hi) in [("lat", self.lat, -85.0, 85.0), ("lon", self.lon, -180.0, 180.0), ("alt", self.alt, -500.0, 9000.0)] {
            crate::Range::closed(lo, hi).check(v).map_err(|why| FieldError::new("geo", field, why))?;
        }
        Ok(())
    }

    /// Parses `LAT,LON,ALT` (degrees, degrees, m), as `--origin` takes it.
    pub fn parse(s: &str) -> Result<GeoRef, FieldError> {
        let v: Vec<&str> = s.split(',').map(str::trim).collect();
        let bad = || FieldError::new("geo", "origin", format!("expected LAT,LON,ALT in degrees, degrees and metres, got {s:?}"));
        if v.len() != 3 {
            return Err(bad());
        }
        let n: Vec<f64> = v.iter().map(|x| x.parse::<f64>().map_err(|_| bad())).collect::<Result<_, _>>()?;
        let g = GeoRef { lat: n[0], lon: n[1], alt: n[2] };
        g.validate()?;
        Ok(g)
    }

    /// Metres per degree of latitude and of longitude at the origin.
    fn scale(&self) -> (f64, f64) {
        let phi = self.lat.to_radians();
        let w = (1.0 - E2 * phi.sin().powi(2)).sqrt();
        let m = A * (1.0 - E2) / (w * w * w);
        let n = A / w;
        (m.to_radians(), (n * phi.cos()).to_radians())
    }

    /// World metres of a WGS84 position (degrees, degrees, m above mean sea level).
    pub fn to_world(&self, lat: f64, lon: f64, alt: f64) -> DVec3 {
        let (m_lat, m_lon) = self.scale();
        let dlon = (lon - self.lon + 540.0).rem_euclid(360.0) - 180.0;
        DVec3::new(dlon * m_lon, (lat - self.lat) * m_lat, alt - self.alt)
    }

    /// The WGS84 position (degrees, degrees, m above mean sea level) of world metres `p`.
    pub fn to_geodetic(&self, p: DVec3) -> (f64, f64, f64) {
        let (m_lat, m_lon) = self.scale();
        (self.lat + p.y / m_lat, self.lon + p.x / m_lon, self.alt + p.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_trip_is_exact_and_a_degree_has_the_wgs84_length() {
        let g = GeoRef { lat: 44.05, lon: -123.09, alt: 130.0 };
        for p in [DVec3::new(0.0, 0.0, 0.0), DVec3::new(812.5, -40.0, 12.0), DVec3::new(-3000.0, 2500.0, -7.5)] {
            let (lat, lon, alt) = g.to_geodetic(p);
            assert!((g.to_world(lat, lon, alt) - p).length() < 1e-6, "{p:?}");
        }
        // At 45° a degree of latitude is 111,132 m and of longitude 78,847 m (WGS84).
        let g45 = GeoRef { lat: 45.0, lon: 0.0, alt: 0.0 };
        let p = g45.to_world(46.0, 1.0, 0.0);
        assert!((p.y - 111_132.0).abs() < 60.0 && (p.x - 78_847.0).abs() < 20.0, "{p:?}");
    }

    #[test]
    fn bad_origins_are_refused_with_the_field() {
        assert_eq!(GeoRef::parse("47.4, 8.5, 488").unwrap(), GeoRef { lat: 47.4, lon: 8.5, alt: 488.0 });
        assert!(GeoRef::parse("47.4,8.5").unwrap_err().to_string().contains("LAT,LON,ALT"));
        assert!(GeoRef::parse("95,8.5,0").unwrap_err().to_string().contains("geo.lat"));
        assert!(GeoRef::parse("4,x,0").is_err());
    }
}
