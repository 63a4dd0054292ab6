//! Real terrain for cinedrone: imports LiDAR point clouds (LAS, LAZ) and elevation rasters
//! (GeoTIFF, ESRI ASCII grid) as [`World`]s, in the frame of `SPEC.md` "Units and frames"
//! (metres, x east, y north, origin at the south-west corner of the grid).
//!
//! The pipeline is the same for every source: bin the data into cells of the requested size
//! (highest return, or max-pooled elevation), estimate the ground under every cell (from the
//! LAS ground class where the cloud has one, else by a ground filter), take the height above
//! the ground as the obstacle height, guess an object class, fill small holes and mark the
//! cells nobody measured off-map, so that neither the actor nor the drone goes there.
//!
//! ```no_run
//! use cinedrone_import::{ImportOptions, import};
//! let imported = import("autzen_trim.las".as_ref(), &ImportOptions::default()).unwrap();
//! eprintln!("{}", imported.summary());
//! cinedrone_world::file::save(&imported.world, "autzen.world.toml".as_ref()).unwrap();
//! ```

mod error;
pub mod georef;
mod grid;
mod lidar;
mod raster;
mod routes;
mod units;

#[cfg(test)]
mod tests;

use std::path::Path;

pub use error::ImportError;
pub use grid::GroundMethod;
pub use routes::{RouteSpec, parse_route_arg};
pub use units::Units;

use cinedrone_world::{DVec2, ObjectClass, World, WorldError};

use crate::grid::{FinishError, FinishParams, Samples, finish};
use crate::units::StatedUnits;

/// Largest cell size accepted, metres (a coarser grid has nothing left to fly around).
pub const MAX_CELL_M: f64 = cinedrone_world::limits::MAX_CELL_M;
/// Smallest cell size accepted, metres.
pub const MIN_CELL_M: f64 = cinedrone_world::limits::MIN_CELL_M;

/// How to import. Every field has a default ([`ImportOptions::default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ImportOptions {
    /// Cell size of the world grid, metres. Default 1.0; must be in [[`MIN_CELL_M`], [`MAX_CELL_M`]].
    pub cell: f64,
    /// Units of the source coordinates, horizontal and vertical alike. Default `None`: the
    /// units the file states (GeoTIFF GeoKeys or a WKT record in a LAS file, GeoKeys in a
    /// GeoTIFF, the `.prj` beside an ASCII grid), metres when it states none (with a warning
    /// in the report).
    pub units: Option<Units>,
    /// Named routes to add besides the implicit `roam`, checked against the imported map.
    /// Default none.
    pub routes: Vec<(String, RouteSpec)>,
    /// Half-width of the square window of the ground filter used for clouds without ground
    /// classes and for rasters, metres: whatever is narrower than about twice this stands out
    /// as an obstacle, broader terrain counts as ground. Default 15 (a 31 m window); the
    /// filter never uses less than 3 cells.
    pub ground_window_m: f64,
    /// Enclosed empty cells within this many cells of data are filled from their neighbours.
    /// Empty regions that are larger, or open to the grid edge, become off-map. Default 3.
    pub max_fill_cells: usize,
    /// Most cells the world grid may have; a finer cell over a larger area is an error, not an
    /// out-of-memory crash. Default and most [`cinedrone_world::limits::MAX_CELLS`] (16 000 000);
    /// a larger value is capped to it, since no such world could be loaded.
    pub max_cells: usize,
    /// World name. Default `None`: the input file's stem.
    pub name: Option<String>,
    /// Where the world's (0, 0, 0), the grid's south-west corner at the ground datum, lies on
    /// Earth (`--origin LAT,LON,ALT`), written as the world file's `[geo]` table so a flight
    /// can map GPS to world metres. Default `None`: the world has no geodetic reference.
    pub origin: Option<cinedrone_world::GeoRef>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions { cell: 1.0, units: None, routes: vec![], ground_window_m: 15.0, max_fill_cells: 3, max_cells: cinedrone_world::limits::MAX_CELLS, name: None, origin: None }
    }
}

/// The kinds of file the importer reads, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SourceFormat {
    /// LAS or LAZ point cloud (`.las`, `.laz`).
    Las,
    /// GeoTIFF elevation raster (`.tif`, `.tiff`).
    GeoTiff,
    /// ESRI ASCII grid elevation raster (`.asc`).
    AsciiGrid,
}

impl SourceFormat {
    /// The format of a path, by its extension (case-insensitive).
    pub fn from_path(path: &Path) -> Result<SourceFormat, ImportError> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        match ext.as_str() {
            "las" | "laz" => Ok(SourceFormat::Las),
            "tif" | "tiff" => Ok(SourceFormat::GeoTiff),
            "asc" => Ok(SourceFormat::AsciiGrid),
            _ => Err(ImportError::unsupported(path, format!("unknown file type '.{ext}' (importable: .las, .laz, .tif, .tiff, .asc)"))),
        }
    }
}

/// What an import found and did, besides the world itself.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    /// The kind of source.
    pub format: SourceFormat,
    /// What the file is: `LAS 1.2, point format 3`, `GeoTIFF, 200 × 100 pixels`.
    pub source: String,
    /// Horizontal units of the source coordinates.
    pub units: Units,
    /// Vertical units of the source elevations.
    pub vertical_units: Units,
    /// Where the units came from: `--units`, the file record that states them, or `assumed`.
    pub units_from: String,
    /// The world origin (south-west corner of the grid) in source coordinates and units.
    pub origin: DVec2,
    /// Points used (LAS), after dropping noise and withheld points.
    pub points: Option<u64>,
    /// How the ground was found.
    pub ground: GroundMethod,
    /// Empty cells filled from their neighbours.
    pub filled_cells: usize,
    /// Cells marked off-map.
    pub off_map_cells: usize,
    /// Things the user should know (assumed units, dropped points).
    pub warnings: Vec<String>,
}

/// An imported world and its report.
#[derive(Clone, Debug)]
pub struct Imported {
    /// The world: height map, classes and the extra routes (`roam` is implicit).
    pub world: World,
    /// What the import found and did.
    pub report: ImportReport,
}

impl Imported {
    /// Share of off-map cells, 0–1.
    pub fn off_map_share(&self) -> f64 {
        let m = &self.world.map;
        self.report.off_map_cells as f64 / (m.rows() * m.cols()) as f64
    }

    /// One line: size, cells, off-map share, max height, units and what was read.
    pub fn summary(&self) -> String {
        let m = &self.world.map;
        let r = &self.report;
        let units = if r.units == r.vertical_units { r.units.to_string() } else { format!("{} (vertical {})", r.units, r.vertical_units) };
        let points = r.points.map(|p| format!(", {p} points")).unwrap_or_default();
        format!(
            "{}: {:.1} × {:.1} m, {} × {} = {} cells of {} m, {:.1} % off-map, {} filled, max height {:.1} m, units {} ({}), {}{}",
            self.world.name,
            m.width_m(),
            m.depth_m(),
            m.cols(),
            m.rows(),
            m.cols() * m.rows(),
            m.cell(),
            100.0 * self.off_map_share(),
            r.filled_cells,
            m.max_height(),
            units,
            r.units_from,
            r.ground,
            points
        )
    }
}

/// Imports a LAS or LAZ point cloud.
pub fn import_las(path: &Path, opts: &ImportOptions) -> Result<World, ImportError> {
    import_as(path, SourceFormat::Las, opts, &mut |_, _| {}).map(|i| i.world)
}

/// Imports a GeoTIFF elevation raster.
pub fn import_geotiff(path: &Path, opts: &ImportOptions) -> Result<World, ImportError> {
    import_as(path, SourceFormat::GeoTiff, opts, &mut |_, _| {}).map(|i| i.world)
}

/// Imports an ESRI ASCII grid elevation raster.
pub fn import_ascii_grid(path: &Path, opts: &ImportOptions) -> Result<World, ImportError> {
    import_as(path, SourceFormat::AsciiGrid, opts, &mut |_, _| {}).map(|i| i.world)
}

/// Imports any supported file, chosen by its extension ([`SourceFormat::from_path`]).
pub fn import(path: &Path, opts: &ImportOptions) -> Result<Imported, ImportError> {
    import_with_progress(path, opts, &mut |_, _| {})
}

/// As [`import`], calling `progress(done, total)` while reading (points of a cloud; a raster
/// reports 0 of 1 and then 1 of 1).
pub fn import_with_progress(path: &Path, opts: &ImportOptions, progress: &mut dyn FnMut(u64, u64)) -> Result<Imported, ImportError> {
    import_as(path, SourceFormat::from_path(path)?, opts, progress)
}

/// Checks the options that do not depend on the data.
fn check_options(path: &Path, o: &ImportOptions) -> Result<(), ImportError> {
    if !(o.cell.is_finite() && (MIN_CELL_M..=MAX_CELL_M).contains(&o.cell)) {
        return Err(ImportError::option(path, "cell", format!("must be in [{MIN_CELL_M}, {MAX_CELL_M}] metres, got {}", o.cell)));
    }
    if !(o.ground_window_m.is_finite() && o.ground_window_m > 0.0 && o.ground_window_m <= 10_000.0) {
        return Err(ImportError::option(path, "ground_window_m", format!("must be in (0, 10000] metres, got {}", o.ground_window_m)));
    }
    if o.max_cells == 0 {
        return Err(ImportError::option(path, "max_cells", "must be positive"));
    }
    Ok(())
}

/// The units to use: `--units` when given, else what the file states, else metres.
fn resolve_units(path: &Path, forced: Option<Units>, stated: Result<Option<StatedUnits>, String>, warnings: &mut Vec<String>) -> Result<(Units, Units, String), ImportError> {
    if let Some(u) = forced {
        return Ok((u, u, "--units".into()));
    }
    match stated {
        Ok(Some(s)) => Ok((s.horizontal, s.vertical, s.source)),
        Ok(None) => {
            warnings.push("the file states no coordinate units; assuming metres (pass --units ft if they are feet)".into());
            Ok((Units::Metre, Units::Metre, "assumed: the file states none".into()))
        }
        Err(reason) => Err(ImportError::unsupported(path, format!("{reason}; pass --units m or --units ft to override"))),
    }
}

/// What a source gives the grid: samples, the south-west corner in source units, metres per
/// horizontal unit, the units and where they were stated, a description, the point count,
/// the CRS, and the elevation (m) the samples' elevations are relative to.
type Loaded = (Samples, DVec2, f64, (Units, Units, String), String, Option<u64>, Option<georef::Crs>, f64);

fn import_as(path: &Path, format: SourceFormat, opts: &ImportOptions, progress: &mut dyn FnMut(u64, u64)) -> Result<Imported, ImportError> {
    check_options(path, opts)?;
    let mut warnings = vec![];
    let (samples, origin, kh, units, source, points, epsg, z_ref): Loaded = match format {
        SourceFormat::Las => {
            let cloud = lidar::read_cloud(path, progress)?;
            if cloud.dropped > 0 {
                warnings.push(format!("dropped {} of {} points as noise (class 7, 18) or withheld", cloud.dropped, cloud.total));
            }
            let units = resolve_units(path, opts.units, cloud.units.clone(), &mut warnings)?;
            let (kh, kv) = (units.0.metres(), units.1.metres());
            let (samples, origin) = cloud.grid(path, opts.cell, kh, kv, opts.max_cells.min(cinedrone_world::limits::MAX_CELLS))?;
            (samples, origin, kh, units, cloud.what.clone(), Some(cloud.len() as u64), cloud.crs.clone(), cloud.reference_z() * kv)
        }
        SourceFormat::GeoTiff | SourceFormat::AsciiGrid => {
            progress(0, 1);
            let mut r = if format == SourceFormat::GeoTiff { raster::read_geotiff(path)? } else { raster::read_ascii_grid(path)? };
            warnings.append(&mut r.warnings);
            let units = resolve_units(path, opts.units, r.units.clone(), &mut warnings)?;
            let (kh, kv) = (units.0.metres(), units.1.metres());
            let (samples, origin) = r.resample(path, opts.cell, kh, kv, opts.max_cells.min(cinedrone_world::limits::MAX_CELLS))?;
            progress(1, 1);
            (samples, origin, kh, units, r.what.clone(), None, r.crs.clone(), 0.0)
        }
    };
    let params = FinishParams { ground_radius_m: opts.ground_window_m, max_fill_cells: opts.max_fill_cells };
    // The median ground elevation (m), taken before the grid is turned into heights above it.
    let median_low = {
        let mut low: Vec<f64> = samples.low.iter().copied().filter(|v| v.is_finite()).collect();
        low.sort_by(f64::total_cmp);
        low.get(low.len() / 2).copied().unwrap_or(0.0) + z_ref
    };
    let done = finish(samples, &params).map_err(|e| match e {
        FinishError::TooHigh { row, col, height } => ImportError::OutOfLimits {
            path: path.to_path_buf(),
            field: "heights".into(),
            reason: format!("cell (row {row}, col {col}) is {height:.1} m above the ground, the limit is {} m (a spike or an unmarked no-data value?)", cinedrone_world::limits::MAX_HEIGHT_M),
        },
        FinishError::Inconsistent(e) => ImportError::corrupt(path, format!("the imported grid is inconsistent: {e}")),
    })?;
    let map = done.map;
    if map.classes().iter().all(|c| *c == ObjectClass::OffMap) {
        return Err(ImportError::empty(path, "no cell of the grid has data"));
    }
    // The same limits the world loader checks: a world that could not be loaded (or
    // simulated) is refused here rather than written.
    cinedrone_world::limits::check(&map).map_err(|e| match e {
        WorldError::Inconsistent { field, reason } => ImportError::OutOfLimits { path: path.to_path_buf(), field, reason },
        other => ImportError::corrupt(path, other.to_string()),
    })?;
    let routes = routes::build_routes(path, &map, origin, kh, &opts.routes)?;
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let name = opts.name.clone().unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into()));
    let (hu, vu, units_from) = units;
    let description =
        format!("imported from {file_name} ({source}{}), {hu} ({units_from}), {}; south-west corner at ({:.3}, {:.3}) in the source coordinates", points.map(|p| format!(", {p} points")).unwrap_or_default(), done.ground, origin.x, origin.y);
    // Where the world lies on Earth: `--origin`, else the source's projected CRS with height 0
    // at the median ground elevation (the map's heights are above the local ground).
    let geo = match (opts.origin, &epsg) {
        (Some(g), _) => Some(g),
        (None, Some(crs)) => match georef::georef(crs, origin.x, origin.y, median_low) {
            Ok(g) => Some(g),
            Err(e) => {
                warnings.push(format!("no geodetic reference ([geo]) written: {e}; pass --origin LAT,LON,ALT"));
                None
            }
        },
        (None, None) => None,
    };
    let world = World { name, description, map: std::sync::Arc::new(map), routes, geo };
    let report = ImportReport { format, source, units: hu, vertical_units: vu, units_from, origin, points, ground: done.ground, filled_cells: done.filled_cells, off_map_cells: done.off_map_cells, warnings };
    Ok(Imported { world, report })
}
