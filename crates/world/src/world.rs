//! A world: a named height map with its named actor routes. Every world also offers the
//! implicit route [`ROAM`], the roaming actor, which needs no waypoints.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::{DVec2, HeightMap, WorldError};

/// Name of the implicit roaming route every world has.
pub const ROAM: &str = "roam";

/// Cells lower than this (metres) are walkable by the actor (`SPEC.md` "Actor").
pub const WALKABLE_MAX_HEIGHT: f64 = 0.3;

/// A polyline of waypoints in world coordinates (metres), walked from first to last.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// Waypoints, at least two.
    pub points: Vec<DVec2>,
}

impl Route {
    /// Total length in metres.
    pub fn length(&self) -> f64 {
        self.points.windows(2).map(|w| (w[1] - w[0]).length()).sum()
    }

    /// Point at arc length `s` (clamped to the route).
    pub fn point_at(&self, s: f64) -> DVec2 {
        let mut left = s.max(0.0);
        for w in self.points.windows(2) {
            let l = (w[1] - w[0]).length();
            if left <= l && l > 0.0 {
                return w[0] + (w[1] - w[0]) * (left / l);
            }
            left -= l;
        }
        *self.points.last().expect("a route has points")
    }
}

/// A height map plus named routes.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// World name (`blockworld-train`, or the file stem of a world file).
    pub name: String,
    /// One line saying what the world is.
    pub description: String,
    /// The terrain, shared: the simulator's geometry, the renderer's scenes and a flight all
    /// read this one map (cloning a `World` does not copy it).
    pub map: Arc<HeightMap>,
    /// Named routes, without the implicit `roam`.
    pub routes: BTreeMap<String, Route>,
    /// Where the world lies on Earth, if known (a world file's `[geo]` table; `import` fills
    /// it from the source's georeferencing or `--origin`). Flights need it to map GPS
    /// positions to world metres.
    pub geo: Option<crate::GeoRef>,
}

impl World {
    /// Route names including the implicit `roam`, sorted, `roam` last.
    pub fn route_names(&self) -> Vec<String> {
        let mut v: Vec<String> = self.routes.keys().cloned().collect();
        v.push(ROAM.to_string());
        v
    }

    /// The route called `name`: `Ok(None)` for `roam`, an error listing the valid names for
    /// an unknown one.
    pub fn route(&self, name: &str) -> Result<Option<&Route>, WorldError> {
        if name == ROAM {
            return Ok(None);
        }
        self.routes.get(name).map(Some).ok_or_else(|| WorldError::UnknownRoute { world: self.name.clone(), route: name.to_string(), valid: self.route_names().join(", ") })
    }

    /// Checks every route: at least two points, all on the map, and every segment over
    /// walkable cells. Errors carry the field path (`routes.NAME[i]`) and the reason.
    pub fn check_routes(&self) -> Result<(), WorldError> {
        for (name, route) in &self.routes {
            check_route(&self.map, name, route)?;
        }
        Ok(())
    }
}

/// Checks one route against a map (see [`World::check_routes`]).
pub fn check_route(map: &HeightMap, name: &str, route: &Route) -> Result<(), WorldError> {
    if name == ROAM {
        return Err(WorldError::inconsistent(format!("routes.{name}"), "the name 'roam' is reserved for the roaming actor"));
    }
    if route.points.len() < 2 {
        return Err(WorldError::inconsistent(format!("routes.{name}"), format!("needs at least 2 points, has {}", route.points.len())));
    }
    // Finite points first: the length of a route with a NaN point is NaN.
    let finite = route.points.iter().all(|p| p.is_finite());
    if finite && route.length() < 1e-6 {
        return Err(WorldError::inconsistent(format!("routes.{name}"), "is 0 m long (all its points coincide); the actor would not walk"));
    }
    for (i, p) in route.points.iter().enumerate() {
        if !p.is_finite() || !map.contains(*p) {
            return Err(WorldError::inconsistent(format!("routes.{name}[{i}]"), format!("point ({:.2}, {:.2}) is off the map (x in [0, {:.1}), y in [0, {:.1}) m)", p.x, p.y, map.width_m(), map.depth_m())));
        }
    }
    let step = map.cell() * 0.25;
    for (i, w) in route.points.windows(2).enumerate() {
        let l = (w[1] - w[0]).length();
        let n = (l / step).ceil().max(1.0) as usize;
        for k in 0..=n {
            let p = w[0] + (w[1] - w[0]) * (k as f64 / n as f64);
            if !map.walkable_at(p, WALKABLE_MAX_HEIGHT) {
                return Err(WorldError::inconsistent(format!("routes.{name}[{i}..{}]", i + 1), format!("segment passes through an obstacle at ({:.2}, {:.2}): surface {:.2} m, walkable is below {WALKABLE_MAX_HEIGHT} m", p.x, p.y, map.height_at(p))));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_length_routes_are_refused() {
        let map = HeightMap::flat(20, 20, 1.0);
        let p = DVec2::new(5.0, 5.0);
        let e = check_route(&map, "stay", &Route { points: vec![p, p, p] }).unwrap_err().to_string();
        assert_eq!(e, "routes.stay: is 0 m long (all its points coincide); the actor would not walk");
        check_route(&map, "walk", &Route { points: vec![p, p, DVec2::new(6.0, 5.0)] }).unwrap();
    }
}
