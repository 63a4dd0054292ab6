//! Named actor routes of imported worlds: parsing `--route NAME=x1,y1;x2,y2;...` and
//! `--route NAME=FILE.geojson`, reading GeoJSON LineStrings, converting source coordinates
//! into the world frame and checking every route against the imported map.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cinedrone_world::world::check_route;
use cinedrone_world::{DVec2, HeightMap, Route, WorldError};
use serde_json::Value;

use crate::error::ImportError;

/// Where the waypoints of an extra route come from.
#[derive(Clone, Debug, PartialEq)]
pub enum RouteSpec {
    /// Waypoints in world coordinates: metres east and north of the south-west corner of the
    /// imported grid (the corner of the point cloud's bounding box, or of the raster).
    World(Vec<DVec2>),
    /// A GeoJSON file with a LineString (a Feature, the first LineString of a
    /// FeatureCollection, or a bare geometry) in the source file's coordinates and units.
    GeoJson(PathBuf),
}

/// Parses a `--route` argument: `NAME=x1,y1;x2,y2;...` (world metres) or `NAME=FILE` for a
/// GeoJSON file (a value ending in `.geojson` or `.json`, or any value that is not a list of
/// numbers).
pub fn parse_route_arg(arg: &str) -> Result<(String, RouteSpec), ImportError> {
    let bad = |reason: String| ImportError::RouteArg { arg: arg.to_string(), reason };
    let (name, value) = arg.split_once('=').ok_or_else(|| bad("expected NAME=x1,y1;x2,y2;... or NAME=FILE.geojson".into()))?;
    let name = name.trim();
    if name.is_empty() || name.chars().any(char::is_whitespace) {
        return Err(bad(format!("route name '{name}' must be non-empty and without spaces")));
    }
    let value = value.trim();
    let lower = value.to_ascii_lowercase();
    // A file is named by its extension, or is a value without the list separators; anything
    // else is a point list, so a typo in one ('x,y;1,1') is reported as a bad point rather
    // than as a GeoJSON file that cannot be read.
    let is_list = value.contains(',') || value.contains(';');
    if lower.ends_with(".geojson") || lower.ends_with(".json") || !is_list {
        return Ok((name.to_string(), RouteSpec::GeoJson(PathBuf::from(value))));
    }
    let mut points = vec![];
    for (i, pair) in value.split(';').map(str::trim).filter(|p| !p.is_empty()).enumerate() {
        let xy: Vec<&str> = pair.split(',').map(str::trim).collect();
        let parsed = match xy.as_slice() {
            [x, y] => x.parse::<f64>().ok().zip(y.parse::<f64>().ok()),
            _ => None,
        };
        match parsed {
            Some((x, y)) if x.is_finite() && y.is_finite() => points.push(DVec2::new(x, y)),
            _ => return Err(bad(format!("point {} ('{pair}') is not x,y in metres", i + 1))),
        }
    }
    if points.len() < 2 {
        return Err(bad(format!("needs at least 2 points x,y separated by ';', has {}", points.len())));
    }
    Ok((name.to_string(), RouteSpec::World(points)))
}

/// The coordinates of the LineString a GeoJSON value holds, if any.
fn find_line(v: &Value) -> Option<&Vec<Value>> {
    match v.get("type")?.as_str()? {
        "LineString" => v.get("coordinates")?.as_array(),
        "MultiLineString" => v.get("coordinates")?.as_array()?.first()?.as_array(),
        "Feature" => find_line(v.get("geometry")?),
        "FeatureCollection" => v.get("features")?.as_array()?.iter().find_map(find_line),
        "GeometryCollection" => v.get("geometries")?.as_array()?.iter().find_map(find_line),
        _ => None,
    }
}

/// Reads the LineString of a GeoJSON file, in its own coordinates.
fn read_geojson(file: &Path, name: &str) -> Result<Vec<DVec2>, ImportError> {
    let err = |reason: String| ImportError::Route { path: file.to_path_buf(), field: format!("routes.{name}"), reason };
    let text = std::fs::read_to_string(file).map_err(|e| err(format!("cannot read the GeoJSON file: {e}")))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| err(format!("not valid JSON: {e}")))?;
    let coords = find_line(&v).ok_or_else(|| err("no LineString geometry (expected a Feature, a FeatureCollection or a bare LineString)".into()))?;
    coords
        .iter()
        .enumerate()
        .map(|(i, c)| {
            // RFC 7946 positions are [x, y] or [x, y, elevation]; the elevation is ignored
            // (the actor walks on the map's ground). More numbers are not a position.
            let xy = c.as_array().filter(|a| a.len() == 2 || a.len() == 3).and_then(|a| a[0].as_f64().zip(a[1].as_f64()));
            xy.map(|(x, y)| DVec2::new(x, y)).ok_or_else(|| err(format!("coordinate {i} is not an [x, y] or [x, y, elevation] position of numbers")))
        })
        .collect()
}

/// Builds and checks the extra routes of an imported world. `origin` is the grid's
/// south-west corner in source coordinates and `kh` metres per source unit, used for GeoJSON
/// routes; `source` is the imported file, named in errors about routes given on the command
/// line.
pub(crate) fn build_routes(source: &Path, map: &HeightMap, origin: DVec2, kh: f64, specs: &[(String, RouteSpec)]) -> Result<BTreeMap<String, Route>, ImportError> {
    let mut routes = BTreeMap::new();
    for (name, spec) in specs {
        let (points, file) = match spec {
            RouteSpec::World(p) => (p.clone(), source.to_path_buf()),
            RouteSpec::GeoJson(f) => (read_geojson(f, name)?.into_iter().map(|p| (p - origin) * kh).collect(), f.clone()),
        };
        if routes.contains_key(name) {
            return Err(ImportError::Route { path: file, field: format!("routes.{name}"), reason: "is given twice".into() });
        }
        let route = Route { points };
        check_route(map, name, &route).map_err(|e| match e {
            WorldError::Inconsistent { field, reason } => ImportError::Route { path: file.clone(), field, reason },
            other => ImportError::Route { path: file.clone(), field: format!("routes.{name}"), reason: other.to_string() },
        })?;
        routes.insert(name.clone(), route);
    }
    Ok(routes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_point_lists_and_files() {
        let (n, s) = parse_route_arg("walk=1,2; 30.5,4").unwrap();
        assert_eq!(n, "walk");
        assert_eq!(s, RouteSpec::World(vec![DVec2::new(1.0, 2.0), DVec2::new(30.5, 4.0)]));
        assert_eq!(parse_route_arg("a=paths/x.geojson").unwrap().1, RouteSpec::GeoJson("paths/x.geojson".into()));
        assert!(parse_route_arg("walk").unwrap_err().to_string().contains("NAME="));
        assert!(parse_route_arg("walk=1,2").unwrap_err().to_string().contains("at least 2"));
        assert!(parse_route_arg("walk=1,2;3").unwrap_err().to_string().contains("point 2"));
        assert!(parse_route_arg("=1,2;3,4").is_err());
        // A typo in a point list is a bad point, not an unreadable GeoJSON file.
        let e = parse_route_arg("a=x,y;1,1").unwrap_err().to_string();
        assert!(e.contains("--route 'a=x,y;1,1': point 1 ('x,y') is not x,y in metres"), "{e}");
        assert!(parse_route_arg("a=1,2,3;4,5,6").unwrap_err().to_string().contains("point 1 ('1,2,3')"));
        assert_eq!(parse_route_arg("a=routes/walk").unwrap().1, RouteSpec::GeoJson("routes/walk".into()));
    }

    #[test]
    fn geojson_line_strings_in_all_wrappings() {
        let dir = tempfile::tempdir().unwrap();
        let bare = r#"{"type":"LineString","coordinates":[[1,2],[3,4,5]]}"#;
        let feature = format!(r#"{{"type":"Feature","properties":{{}},"geometry":{bare}}}"#);
        let coll = format!(r#"{{"type":"FeatureCollection","features":[{{"type":"Feature","geometry":{{"type":"Point","coordinates":[0,0]}}}},{feature}]}}"#);
        for (i, text) in [bare.to_string(), feature, coll].iter().enumerate() {
            let p = dir.path().join(format!("r{i}.geojson"));
            std::fs::write(&p, text).unwrap();
            assert_eq!(read_geojson(&p, "r").unwrap(), vec![DVec2::new(1.0, 2.0), DVec2::new(3.0, 4.0)]);
        }
        let p = dir.path().join("bad.geojson");
        std::fs::write(&p, r#"{"type":"Point","coordinates":[0,0]}"#).unwrap();
        let e = read_geojson(&p, "r").unwrap_err().to_string();
        assert!(e.contains("bad.geojson") && e.contains("routes.r") && e.contains("LineString"), "{e}");
        std::fs::write(&p, r#"{"type":"LineString","coordinates":[[1,2],[3,4,5,6]]}"#).unwrap();
        let e = read_geojson(&p, "r").unwrap_err().to_string();
        assert!(e.contains("coordinate 1 is not an [x, y] or [x, y, elevation] position"), "{e}");
    }
}
