//! World files: `NAME.world.toml` (name, cell size, raster size, routes and the paths of its
//! rasters) beside a float32 GeoTIFF height raster and an 8-bit GeoTIFF class raster.
//! Loading checks everything and reports the file, the field and the reason; saving writes
//! the three files as a unit (all to temporary files, then all renamed), so a failed save
//! never leaves a half-written world or a stray temporary file behind.
//!
//! ```toml
//! name = "blockworld-train"
//! description = "..."
//! cell_size = 1.0            # metres per cell
//! rows = 200                 # raster rows (north to south)
//! cols = 60                  # raster columns (west to east)
//! heights = "blockworld-train.height.tif"   # relative to this file
//! classes = "blockworld-train.class.tif"    # optional: all ground when absent
//! [routes]
//! path = [[30.0, 5.0], [30.0, 195.0]]      # metres from the south-west corner
//! [geo]                      # optional: where world (0, 0, 0) lies on Earth (WGS84)
//! lat = 44.0521              # degrees north
//! lon = -123.0868            # degrees east
//! alt = 130.0                # metres above mean sea level of height 0
//! ```

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::encoder::{TiffEncoder, colortype};
use tiff::tags::Tag;

use crate::limits;
use crate::world::check_route;
use crate::{DVec2, HeightMap, ObjectClass, Route, World, WorldError};

/// The TOML document of a world file.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldToml {
    name: String,
    #[serde(default)]
    description: String,
    cell_size: f64,
    rows: usize,
    cols: usize,
    heights: PathBuf,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    classes: Option<PathBuf>,
    /// Points as read: checked to be `[x, y]` pairs on load (a fixed-size array would take
    /// `[x, y, z]` silently, dropping the third number).
    #[serde(default)]
    routes: BTreeMap<String, Vec<Vec<f64>>>,
    /// Where world (0, 0, 0) lies on Earth (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    geo: Option<crate::GeoRef>,
}

/// A raster read from a TIFF file, with the GeoTIFF georeferencing where present.
#[derive(Clone, Debug)]
pub struct Raster {
    /// Columns.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Values, row-major from the top (north) row.
    pub values: Vec<f64>,
    /// ModelPixelScale (x, y) if the file has it.
    pub pixel_scale: Option<(f64, f64)>,
    /// ModelTiepoint: the world coordinates of the top-left corner, if the file has it.
    pub origin: Option<(f64, f64)>,
    /// GDAL no-data value, if the file names one.
    pub nodata: Option<f64>,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> WorldError {
    WorldError::Io { path: path.to_path_buf(), reason: e.to_string() }
}

/// Writes `path` atomically: `write` fills a temporary file beside it, which is then renamed
/// over `path`. On error the temporary file is removed and `path` is untouched.
pub fn atomic_write(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>) -> Result<(), WorldError> {
    let tmp = write_temp(path, write)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// The scratch file an atomic write of `path` fills: `.NAME.PID.tmp` beside it.
pub fn temp_path(path: &Path) -> Result<PathBuf, WorldError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let file_name = path.file_name().ok_or_else(|| io_err(path, "not a file path"))?;
    Ok(dir.join(format!(".{}.{}.tmp", file_name.to_string_lossy(), std::process::id())))
}

/// Fills the scratch file of `path` ([`temp_path`]) with `write` and syncs it, creating the
/// directory if need be. On error the scratch file is removed. The caller renames it.
pub fn write_temp(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>) -> Result<PathBuf, WorldError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let tmp = temp_path(path)?;
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        write(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(path, e));
    }
    Ok(tmp)
}

/// What writes one file's contents for [`write_all_or_none`].
pub type FileWriter<'a> = Box<dyn FnOnce(&mut BufWriter<File>) -> std::io::Result<()> + 'a>;

/// Writes several files as a unit: every file goes to its scratch file first, and only when
/// all are written are they renamed into place. A failure before the renames (a full disk, a
/// directory in the way) removes every scratch file and leaves no target touched. Targets
/// that exist as directories are refused before anything is written.
pub fn write_all_or_none(files: Vec<(PathBuf, FileWriter<'_>)>) -> Result<(), WorldError> {
    for (path, _) in &files {
        if path.is_dir() {
            return Err(io_err(path, "is a directory"));
        }
    }
    let mut temps: Vec<(PathBuf, PathBuf)> = Vec::with_capacity(files.len());
    let cleanup = |temps: &[(PathBuf, PathBuf)]| {
        for (tmp, _) in temps {
            let _ = std::fs::remove_file(tmp);
        }
    };
    for (path, write) in files {
        match write_temp(&path, write) {
            Ok(tmp) => temps.push((tmp, path)),
            Err(e) => {
                cleanup(&temps);
                return Err(e);
            }
        }
    }
    for (i, (tmp, path)) in temps.iter().enumerate() {
        if let Err(e) = std::fs::rename(tmp, path) {
            // Renames within one directory fail only for reasons checked above or a racing
            // writer; the ones not yet renamed are removed, those already renamed stay.
            cleanup(&temps[i..]);
            return Err(io_err(path, e));
        }
    }
    Ok(())
}

fn write_geotiff<W: Write + Seek>(w: W, map: &HeightMap, classes: bool) -> tiff::TiffResult<()> {
    let mut enc = TiffEncoder::new(w)?;
    let (cols, rows) = (map.cols() as u32, map.rows() as u32);
    let s = map.cell();
    let scale = [s, s, 0.0];
    let tie = [0.0, 0.0, 0.0, 0.0, map.depth_m(), 0.0];
    // GeoKeyDirectory: projected model, pixel-is-area, linear unit metre (EPSG 9001).
    let keys: [u16; 16] = [1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3076, 0, 1, 9001];
    if classes {
        let mut img = enc.new_image::<colortype::Gray8>(cols, rows)?;
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &scale[..])?;
        img.encoder().write_tag(Tag::ModelTiepointTag, &tie[..])?;
        img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..])?;
        let data: Vec<u8> = map.classes().iter().map(|c| *c as u8).collect();
        img.write_data(&data)
    } else {
        let mut img = enc.new_image::<colortype::Gray32Float>(cols, rows)?;
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &scale[..])?;
        img.encoder().write_tag(Tag::ModelTiepointTag, &tie[..])?;
        img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..])?;
        img.write_data(map.heights())
    }
}

/// Reads the first image of a TIFF (GeoTIFF) file as numbers, whatever its sample type.
pub fn read_raster(path: &Path) -> Result<Raster, WorldError> {
    let file = File::open(path).map_err(|e| io_err(path, e))?;
    let bad = |e: tiff::TiffError| WorldError::invalid(path, "raster", format!("not a readable TIFF: {e}"));
    let mut dec = Decoder::new(BufReader::new(file)).map_err(bad)?.with_limits(Limits::default());
    let (cols, rows) = dec.dimensions().map_err(bad)?;
    let get_f64s = |dec: &mut Decoder<BufReader<File>>, tag| -> Option<Vec<f64>> { dec.get_tag(tag).ok().and_then(|v| v.into_f64_vec().ok()) };
    let pixel_scale = get_f64s(&mut dec, Tag::ModelPixelScaleTag).filter(|v| v.len() >= 2).map(|v| (v[0], v[1]));
    // The tie point maps raster pixel (I, J) to model (X, Y); the top-left corner is
    // (X − I·sx, Y + J·sy).
    let origin = get_f64s(&mut dec, Tag::ModelTiepointTag).filter(|v| v.len() >= 6).map(|v| {
        let (sx, sy) = pixel_scale.unwrap_or((1.0, 1.0));
        (v[3] - v[0] * sx, v[4] + v[1] * sy)
    });
    let nodata = dec.get_tag_ascii_string(Tag::GdalNodata).ok().and_then(|s| s.trim_matches(char::from(0)).trim().parse::<f64>().ok());
    let img = dec.read_image().map_err(bad)?;
    let values: Vec<f64> = match img {
        DecodingResult::U8(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::U16(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::U32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I8(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I16(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::I32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::F32(v) => v.into_iter().map(f64::from).collect(),
        DecodingResult::F64(v) => v,
        // Every sample type the decoder knows is read: 16-bit floats exactly, 64-bit integers
        // rounded to the nearest f64 (elevations never need their last bits).
        DecodingResult::F16(v) => v.into_iter().map(|x| x.to_f64()).collect(),
        DecodingResult::U64(v) => v.into_iter().map(|x| x as f64).collect(),
        DecodingResult::I64(v) => v.into_iter().map(|x| x as f64).collect(),
    };
    let (cols, rows) = (cols as usize, rows as usize);
    if values.len() != cols * rows {
        return Err(WorldError::invalid(path, "raster", format!("has {} samples for {cols} × {rows} pixels (only single-band rasters are supported)", values.len())));
    }
    Ok(Raster { cols, rows, values, pixel_scale, origin, nodata })
}

/// Saves `world` as `path` (a `NAME.world.toml`) with its rasters `NAME.height.tif` and
/// `NAME.class.tif` beside it.
pub fn save(world: &World, path: &Path) -> Result<(), WorldError> {
    let stem = world_file_stem(path);
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let heights = PathBuf::from(format!("{stem}.height.tif"));
    let classes = PathBuf::from(format!("{stem}.class.tif"));
    let doc = WorldToml {
        name: world.name.clone(),
        description: world.description.clone(),
        cell_size: world.map.cell(),
        rows: world.map.rows(),
        cols: world.map.cols(),
        heights: heights.clone(),
        classes: Some(classes.clone()),
        routes: world.routes.iter().map(|(k, r)| (k.clone(), r.points.iter().map(|p| vec![p.x, p.y]).collect())).collect(),
        geo: world.geo,
    };
    let text = toml::to_string(&doc).map_err(|e| io_err(path, e))?;
    // The rasters are renamed before the world file, so a reader never finds a world file
    // whose rasters are missing.
    write_all_or_none(vec![
        (dir.join(&heights), Box::new(|w: &mut BufWriter<File>| write_geotiff(w, &world.map, false).map_err(std::io::Error::other))),
        (dir.join(&classes), Box::new(|w: &mut BufWriter<File>| write_geotiff(w, &world.map, true).map_err(std::io::Error::other))),
        (path.to_path_buf(), Box::new(|w: &mut BufWriter<File>| w.write_all(text.as_bytes()))),
    ])
}

/// The `NAME` of `NAME.world.toml` (or the file stem of any other name).
pub fn world_file_stem(path: &Path) -> String {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    name.strip_suffix(".world.toml").or_else(|| name.strip_suffix(".toml")).unwrap_or(&name).to_string()
}

/// Parses `text` as TOML into `T`. On error, the field it is about and its one-line reason:
/// the dotted path of the key (`planner.safety`, `routes.path.points[2]`, tracked by
/// `serde_path_to_error` as the document is read), the name of a missing or unknown field
/// inside its table, or `line N` for a syntax error. The one path every config and world
/// file's errors take.
pub fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, (String, String)> {
    let line_of = |e: &toml::de::Error| e.span().map(|s| text[..s.start.min(text.len())].lines().count().max(1));
    let de = toml::Deserializer::parse(text).map_err(|e| (line_of(&e).map_or_else(|| "toml".to_string(), |l| format!("line {l}")), e.message().replace('\n', " ")))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = inner.message().replace('\n', " ");
        let join = |name: &str| if path == "." { name.to_string() } else { format!("{path}.{name}") };
        // A missing or unknown field's error is raised by its table: name the field itself.
        for (prefix, says) in [("missing field `", "missing field (required)"), ("unknown field `", "")] {
            if let Some(name) = reason.strip_prefix(prefix).and_then(|r| r.split('`').next()) {
                let field = if path.ends_with(name) { path.clone() } else { join(name) };
                return (field, if says.is_empty() { reason.clone() } else { says.to_string() });
            }
        }
        if path == "." {
            return (line_of(&inner).map_or_else(|| "toml".to_string(), |l| format!("line {l}")), reason);
        }
        (path, reason)
    })
}

/// Loads and checks a world file and its rasters.
pub fn load(path: &Path) -> Result<World, WorldError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    let doc: WorldToml = from_toml(&text).map_err(|(field, reason)| WorldError::invalid(path, field, reason))?;
    if let Some(g) = &doc.geo {
        g.validate().map_err(|e| WorldError::invalid(path, e.path(), e.reason))?;
    }
    // The size limits are checked before the rasters are read, so a file claiming a huge or
    // tiny grid is refused without reading (or allocating for) its rasters.
    let (min_cell, max_cell) = (limits::MIN_CELL_M, limits::MAX_CELL_M);
    if !(doc.cell_size.is_finite() && (min_cell..=max_cell).contains(&doc.cell_size)) {
        return Err(WorldError::invalid(path, "cell_size", format!("must be in [{min_cell}, {max_cell}] metres, got {}", doc.cell_size)));
    }
    if doc.rows == 0 || doc.cols == 0 {
        return Err(WorldError::invalid(path, "rows/cols", format!("must be positive, got {} × {}", doc.rows, doc.cols)));
    }
    if doc.rows.saturating_mul(doc.cols) > limits::MAX_CELLS {
        return Err(WorldError::invalid(path, "rows", format!("{} × {} cells is more than the limit of {} cells", doc.rows, doc.cols, limits::MAX_CELLS)));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let hpath = dir.join(&doc.heights);
    let h = read_raster(&hpath).map_err(|e| match e {
        WorldError::Io { reason, .. } => WorldError::invalid(path, "heights", format!("{}: {reason}", hpath.display())),
        other => other,
    })?;
    if h.rows != doc.rows || h.cols != doc.cols {
        return Err(WorldError::invalid(path, "heights", format!("raster {} is {} rows × {} cols, the file says rows = {}, cols = {}", hpath.display(), h.rows, h.cols, doc.rows, doc.cols)));
    }
    let classes: Vec<ObjectClass> = match &doc.classes {
        None => vec![ObjectClass::Ground; doc.rows * doc.cols],
        Some(cp) => {
            let cpath = dir.join(cp);
            let c = read_raster(&cpath).map_err(|e| match e {
                WorldError::Io { reason, .. } => WorldError::invalid(path, "classes", format!("{}: {reason}", cpath.display())),
                other => other,
            })?;
            if c.rows != doc.rows || c.cols != doc.cols {
                return Err(WorldError::invalid(path, "classes", format!("raster {} is {} rows × {} cols, the file says rows = {}, cols = {}", cpath.display(), c.rows, c.cols, doc.rows, doc.cols)));
            }
            let mut out = Vec::with_capacity(c.values.len());
            for (i, v) in c.values.iter().enumerate() {
                let code = if *v >= 0.0 && *v <= 255.0 && v.fract() == 0.0 { ObjectClass::from_code(*v as u8) } else { None };
                match code {
                    Some(k) => out.push(k),
                    None => {
                        return Err(WorldError::invalid(path, "classes", format!("cell (row {}, col {}) of {} has unknown class code {v}", i / doc.cols, i % doc.cols, cpath.display())));
                    }
                }
            }
            out
        }
    };
    for (i, v) in h.values.iter().enumerate() {
        if !v.is_finite() || *v < 0.0 || *v > limits::MAX_HEIGHT_M {
            return Err(WorldError::invalid(path, "heights", format!("cell (row {}, col {}) of {} has height {v}; heights must be finite and in [0, {}] m", i / doc.cols, i % doc.cols, hpath.display(), limits::MAX_HEIGHT_M)));
        }
    }
    let heights: Vec<f32> = h.values.iter().map(|v| *v as f32).collect();
    let map = HeightMap::from_rasters(doc.rows, doc.cols, doc.cell_size, heights, classes).map_err(|e| WorldError::invalid(path, "heights", e.to_string()))?;
    limits::check(&map).map_err(|e| match e {
        WorldError::Inconsistent { field, reason } => WorldError::invalid(path, field, reason),
        other => other,
    })?;
    let mut routes = BTreeMap::new();
    for (name, pts) in doc.routes {
        if let Some(i) = pts.iter().position(|p| p.len() != 2) {
            return Err(WorldError::invalid(path, format!("routes.{name}[{i}]"), format!("a point is [x, y] in metres, this one has {} numbers", pts[i].len())));
        }
        let route = Route { points: pts.iter().map(|p| DVec2::new(p[0], p[1])).collect() };
        check_route(&map, &name, &route).map_err(|e| match e {
            WorldError::Inconsistent { field, reason } => WorldError::invalid(path, field, reason),
            other => other,
        })?;
        routes.insert(name, route);
    }
    Ok(World { name: doc.name, description: doc.description, map: Arc::new(map), routes, geo: doc.geo })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_world() -> World {
        let mut map = HeightMap::flat(30, 20, 1.0);
        map.fill_rect(12.0, 5.0, 16.0, 25.0, 6.5, ObjectClass::Building);
        map.fill_rect(2.0, 20.0, 4.0, 22.0, 2.0, ObjectClass::Tree);
        let mut routes = BTreeMap::new();
        routes.insert("walk".into(), Route { points: vec![DVec2::new(5.0, 2.0), DVec2::new(8.0, 28.0)] });
        World { name: "small".into(), description: "test".into(), map: Arc::new(map), routes, geo: None }
    }

    #[test]
    fn save_load_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let w = small_world();
        let p = dir.path().join("small.world.toml");
        save(&w, &p).unwrap();
        assert!(dir.path().join("small.height.tif").exists());
        let back = load(&p).unwrap();
        assert_eq!(back, w);
    }

    #[test]
    fn a_directory_in_the_way_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("small.world.toml");
        std::fs::create_dir(&p).unwrap();
        let e = save(&small_world(), &p).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("small.world.toml")]);
    }

    #[test]
    fn a_failed_write_removes_every_scratch_file() {
        // A write error injected into the last file (as a full disk would give) must remove
        // the scratch files of the ones already written and touch no target.
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.txt"), dir.path().join("b.txt"));
        let e = write_all_or_none(vec![(a.clone(), Box::new(|w: &mut BufWriter<File>| w.write_all(b"one"))), (b.clone(), Box::new(|_: &mut BufWriter<File>| Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "No space left on device"))))])
            .unwrap_err()
            .to_string();
        assert!(e.contains("b.txt: No space left on device"), "{e}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let e = atomic_write(&a, |_| Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "No space left on device"))).unwrap_err();
        assert!(e.to_string().contains("No space"));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn route_points_with_three_coordinates_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("small.world.toml");
        save(&small_world(), &p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap().replace("[5.0, 2.0]", "[5.0, 2.0, 7.0]");
        std::fs::write(&p, text).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("small.world.toml: routes.walk[0]: a point is [x, y] in metres, this one has 3 numbers"), "{e}");
    }

    #[test]
    fn tiny_and_too_high_world_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = small_world();
        w.routes.clear();
        w.map = Arc::new(HeightMap::flat(1, 1, 1.0));
        let p = dir.path().join("tiny.world.toml");
        save(&w, &p).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("tiny.world.toml: rows: the world is 1 cell south–north"), "{e}");
        // A height raster edited to hold a surface above the limit.
        let mut w = small_world();
        w.routes.clear();
        let p = dir.path().join("high.world.toml");
        save(&w, &p).unwrap();
        let mut h = w.map.heights().to_vec();
        h[0] = 3e38;
        let tif = dir.path().join("high.height.tif");
        let mut enc = TiffEncoder::new(File::create(&tif).unwrap()).unwrap();
        enc.write_image::<colortype::Gray32Float>(20, 30, &h).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("high.world.toml: heights: cell (row 0, col 0)") && e.contains("[0, 1000] m"), "{e}");
    }

    #[test]
    fn mismatched_raster_size_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("small.world.toml");
        save(&small_world(), &p).unwrap();
        let text = std::fs::read_to_string(&p).unwrap().replace("rows = 30", "rows = 31");
        std::fs::write(&p, text).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("small.world.toml: heights: raster") && e.contains("30 rows"), "{e}");
    }
}
