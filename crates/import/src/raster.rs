//! Elevation rasters: GeoTIFF (any sample type, through the world crate's TIFF reader) and
//! ESRI ASCII grids (parsed here: a few header lines and then numbers), resampled to the
//! world's cell size. A raster is an elevation model, so it yields terrain, not classes: the
//! ground filter of [`crate::grid`] decides what stands out as an obstacle.

use std::fs::File;
use std::io::BufReader;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use cinedrone_world::{DVec2, WorldError};
use tiff::decoder::Decoder;
use tiff::tags::Tag;

use crate::error::ImportError;
use crate::grid::{RASTER, Samples};
use crate::units::{StatedUnits, geokeys_geographic, geokeys_pixel_is_point, units_from_geokeys, units_from_wkt};

/// Most pixels a source raster may have (8 bytes each are held while resampling).
pub(crate) const MAX_SOURCE_VALUES: usize = 100_000_000;
/// Elevations beyond this many source units from zero are no data: some writers mark no data
/// with -3.4e38 or -1e10 without saying so, and no terrain on Earth is 100 km high or deep.
const ABSURD_ELEVATION: f64 = 1e5;

/// A raster as read, before resampling.
pub(crate) struct SourceRaster {
    pub rows: usize,
    pub cols: usize,
    /// Elevations in source units, row-major from the north edge; NaN where there is no data.
    pub values: Vec<f64>,
    /// South-west corner, source units.
    pub west: f64,
    pub south: f64,
    /// Pixel size (x, y), source units.
    pub px: f64,
    pub py: f64,
    /// Units the file (or its `.prj`) states, as for [`crate::lidar::Cloud::units`].
    pub units: Result<Option<StatedUnits>, String>,
    /// The coordinate system the file (or its `.prj`) states, if any.
    pub crs: Option<crate::georef::Crs>,
    /// `GeoTIFF, 200 × 100 pixels`.
    pub what: String,
    pub warnings: Vec<String>,
}

impl SourceRaster {
    /// Cells with data.
    fn valid(&self) -> usize {
        self.values.iter().filter(|v| !v.is_nan()).count()
    }
}

/// Marks no-data values (the stated one, NaN and absurd values) as NaN.
fn mark_nodata(values: &mut [f64], nodata: Option<f64>) {
    for v in values {
        // GeoTIFF float32 samples round the stated value; compare with a relative tolerance.
        let is_nodata = nodata.is_some_and(|nd| *v == nd || (*v - nd).abs() <= 1e-6 * nd.abs().max(1.0));
        if is_nodata || !v.is_finite() || v.abs() > ABSURD_ELEVATION {
            *v = f64::NAN;
        }
    }
}

/// GeoTIFF tags the world crate's reader does not return: the GeoKeys and the tie point.
struct GeoTags {
    keys: Vec<u16>,
    doubles: Vec<f64>,
    tiepoint: Option<Vec<f64>>,
}

fn geo_tags(path: &Path) -> Option<GeoTags> {
    let mut dec = Decoder::new(BufReader::new(File::open(path).ok()?)).ok()?;
    let mut get = |tag| dec.find_tag(tag).ok().flatten();
    let keys = get(Tag::GeoKeyDirectoryTag).and_then(|v| v.into_u16_vec().ok()).unwrap_or_default();
    let doubles = get(Tag::GeoDoubleParamsTag).and_then(|v| v.into_f64_vec().ok()).unwrap_or_default();
    let tiepoint = get(Tag::ModelTiepointTag).and_then(|v| v.into_f64_vec().ok()).filter(|t| t.len() >= 6);
    Some(GeoTags { keys, doubles, tiepoint })
}

/// Reads a GeoTIFF elevation raster.
pub(crate) fn read_geotiff(path: &Path) -> Result<SourceRaster, ImportError> {
    // The TIFF decoder is meant not to panic on bad input; the guard costs nothing and keeps
    // the promise of an error, not a crash, should it ever do so.
    let read = catch_unwind(AssertUnwindSafe(|| cinedrone_world::file::read_raster(path))).map_err(|_| ImportError::corrupt(path, "corrupt TIFF: the decoder failed on malformed data"))?;
    let r = read.map_err(|e| match e {
        WorldError::Io { reason, .. } => ImportError::Io { path: path.to_path_buf(), reason },
        WorldError::Invalid { reason, .. } => ImportError::corrupt(path, reason),
        other => ImportError::corrupt(path, other.to_string()),
    })?;
    if r.rows * r.cols > MAX_SOURCE_VALUES {
        return Err(ImportError::unsupported(path, format!("{} × {} pixels is more than the importer handles ({MAX_SOURCE_VALUES})", r.cols, r.rows)));
    }
    let tags = catch_unwind(|| geo_tags(path)).ok().flatten().unwrap_or(GeoTags { keys: vec![], doubles: vec![], tiepoint: None });
    let mut warnings = vec![];
    let (px, py) = match r.pixel_scale {
        Some((sx, sy)) => (sx, sy),
        None => {
            warnings.push("the TIFF has no ModelPixelScale; assuming pixels of 1 unit".to_string());
            (1.0, 1.0)
        }
    };
    if !(px.is_finite() && py.is_finite() && px > 0.0 && py > 0.0) {
        return Err(ImportError::unsupported(path, format!("ModelPixelScale ({px}, {py}) must be positive and finite (rotated or flipped rasters are not supported)")));
    }
    // Tie point (I, J, K, X, Y, Z): raster pixel (I, J) sits at model (X, Y). With
    // PixelIsPoint the model point is the pixel's centre rather than its corner.
    let (mut west, mut north) = match &tags.tiepoint {
        Some(t) => (t[3] - t[0] * px, t[4] + t[1] * py),
        None => (0.0, r.rows as f64 * py),
    };
    if geokeys_pixel_is_point(&tags.keys, &tags.doubles) {
        west -= 0.5 * px;
        north += 0.5 * py;
    }
    let units = if geokeys_geographic(&tags.keys, &tags.doubles) {
        Err("the coordinate system is geographic (latitude/longitude in degrees); reproject it to a projected CRS in metres or feet".to_string())
    } else {
        units_from_geokeys(&tags.keys, &tags.doubles)
    };
    let mut values = r.values;
    mark_nodata(&mut values, r.nodata);
    let crs = crate::units::crs_of(Some((&tags.keys, &tags.doubles)), None);
    let raster = SourceRaster { rows: r.rows, cols: r.cols, values, west, south: north - r.rows as f64 * py, px, py, units, crs, what: format!("GeoTIFF, {} × {} pixels", r.cols, r.rows), warnings };
    if raster.valid() == 0 {
        let nd = r.nodata.map(|v| format!(" (GDAL_NODATA {v})")).unwrap_or_default();
        return Err(ImportError::empty(path, format!("every one of the {} pixels is no data{nd}", r.rows * r.cols)));
    }
    Ok(raster)
}

/// Reads an ESRI ASCII grid: header lines `ncols`, `nrows`, `xllcorner` or `xllcenter`,
/// `yllcorner` or `yllcenter`, `cellsize` (or `dx` and `dy`), optional `NODATA_value`, then
/// `nrows` rows of `ncols` numbers from north to south. Units come from a `.prj` beside it.
pub(crate) fn read_ascii_grid(path: &Path) -> Result<SourceRaster, ImportError> {
    let bytes = std::fs::read(path).map_err(|e| ImportError::io(path, e))?;
    let text = std::str::from_utf8(&bytes).map_err(|e| ImportError::corrupt(path, format!("not an ESRI ASCII grid: the file is not text ({e})")))?;
    let bad = |reason: String| ImportError::corrupt(path, reason);
    let mut tokens = text.split_ascii_whitespace().peekable();
    let (mut ncols, mut nrows, mut x, mut y, mut size, mut dx, mut dy, mut nodata) = (None, None, None, None, None, None, None, None);
    let (mut x_center, mut y_center) = (false, false);
    // Header: `key value` pairs up to the first token that is a number ("nan" included).
    while let Some(key) = tokens.peek().copied() {
        if !key.starts_with(|c: char| c.is_ascii_alphabetic()) || key.parse::<f64>().is_ok() {
            break;
        }
        tokens.next();
        let value = tokens.next().ok_or_else(|| bad(format!("truncated header: '{key}' has no value")))?;
        let num = || value.parse::<f64>().map_err(|_| bad(format!("header '{key}': '{value}' is not a number")));
        let count = || match value.parse::<usize>() {
            Ok(n) if n > 0 => Ok(n),
            _ => Err(bad(format!("header '{key}': '{value}' is not a positive whole number"))),
        };
        match key.to_ascii_lowercase().as_str() {
            "ncols" => ncols = Some(count()?),
            "nrows" => nrows = Some(count()?),
            "xllcorner" => x = Some(num()?),
            "xllcenter" => (x, x_center) = (Some(num()?), true),
            "yllcorner" => y = Some(num()?),
            "yllcenter" => (y, y_center) = (Some(num()?), true),
            "cellsize" => size = Some(num()?),
            "dx" => dx = Some(num()?),
            "dy" => dy = Some(num()?),
            "nodata_value" | "nodata" => nodata = Some(num()?),
            other => return Err(bad(format!("not an ESRI ASCII grid: unknown header key '{other}'"))),
        }
    }
    let need = |v: Option<f64>, k: &str| v.ok_or_else(|| bad(format!("not an ESRI ASCII grid: the header has no '{k}'")));
    let ncols = ncols.ok_or_else(|| bad("not an ESRI ASCII grid: the header has no 'ncols'".into()))?;
    let nrows = nrows.ok_or_else(|| bad("not an ESRI ASCII grid: the header has no 'nrows'".into()))?;
    let (px, py) = match (size, dx, dy) {
        (Some(s), _, _) => (s, s),
        (None, Some(a), Some(b)) => (a, b),
        _ => return Err(bad("not an ESRI ASCII grid: the header has no 'cellsize' (or 'dx' and 'dy')".into())),
    };
    let (x, y) = (need(x, "xllcorner")?, need(y, "yllcorner")?);
    if !(px.is_finite() && py.is_finite() && px > 0.0 && py > 0.0) {
        return Err(bad(format!("header 'cellsize': {px} × {py} must be positive and finite")));
    }
    let n = ncols.checked_mul(nrows).filter(|&n| n <= MAX_SOURCE_VALUES).ok_or_else(|| ImportError::unsupported(path, format!("{ncols} × {nrows} cells is more than the importer handles ({MAX_SOURCE_VALUES})")))?;
    let mut values = Vec::with_capacity(n);
    for t in tokens {
        if values.len() == n {
            return Err(bad(format!("has more values than nrows × ncols = {nrows} × {ncols} = {n}")));
        }
        let v = t.parse::<f64>().map_err(|_| bad(format!("row {}, column {}: '{t}' is not a number", values.len() / ncols + 1, values.len() % ncols + 1)))?;
        values.push(v);
    }
    if values.len() < n {
        return Err(bad(format!("truncated: the header promises nrows × ncols = {nrows} × {ncols} = {n} values, the file has {}", values.len())));
    }
    mark_nodata(&mut values, nodata);
    let west = if x_center { x - 0.5 * px } else { x };
    let south = if y_center { y - 0.5 * py } else { y };
    let prj = path.with_extension("prj");
    let wkt = std::fs::read_to_string(&prj).ok();
    let units = match &wkt {
        Some(wkt) => units_from_wkt(wkt).map_err(|e| format!("{}: {e}", prj.display())),
        None => Ok(None),
    };
    let crs = crate::units::crs_of(None, wkt.as_deref());
    let raster = SourceRaster { rows: nrows, cols: ncols, values, west, south, px, py, units, crs, what: format!("ESRI ASCII grid, {ncols} × {nrows} cells"), warnings: vec![] };
    if raster.valid() == 0 {
        let nd = nodata.map(|v| format!(" (NODATA_value {v})")).unwrap_or_default();
        return Err(ImportError::empty(path, format!("every one of the {n} cells is no data{nd}")));
    }
    Ok(raster)
}

impl SourceRaster {
    /// Resamples to cells of `cell` metres, aligned on the raster's south-west corner (the
    /// world origin): max-pooling when the cells are at least as large as the pixels, so no
    /// obstacle gets lower, and bilinear interpolation when they are smaller, so slopes stay
    /// slopes instead of terraces (but not across walls, which would smear into ramps).
    /// `kh`, `kv`: metres per horizontal and vertical unit.
    pub fn resample(&self, path: &Path, cell: f64, kh: f64, kv: f64, max_cells: usize) -> Result<(Samples, DVec2), ImportError> {
        let (pxm, pym) = (self.px * kh, self.py * kh);
        let (w, d) = (self.cols as f64 * pxm, self.rows as f64 * pym);
        // The last cell may reach past the raster; its outer part simply has no data.
        let tcols = ((w / cell) - 1e-9).ceil().max(1.0);
        let trows = ((d / cell) - 1e-9).ceil().max(1.0);
        if tcols * trows > max_cells as f64 {
            return Err(ImportError::option(path, "cell", format!("{cell} m cells over the {w:.1} × {d:.1} m raster make {tcols} × {trows} = {} cells, more than the limit of {max_cells}; use a larger cell", tcols * trows)));
        }
        let (tc, tr) = (tcols as usize, trows as usize);
        let n = tr * tc;
        let mut top = vec![f64::NAN; n];
        let mut low = vec![f64::NAN; n];
        let src = |i: usize, j: usize| self.values[i * self.cols + j];
        if cell >= pxm.max(pym) * (1.0 - 1e-9) {
            // The ground filter sees the mean of the pooled pixels, not their minimum: on a
            // slope the minimum lies half a cell downhill, and the height above it of the
            // max-pooled surface would make steep-ish slopes unwalkable at coarse cells.
            let (mut sum, mut count) = (vec![0.0; n], vec![0u32; n]);
            for i in 0..self.rows {
                let ys = ((((self.rows - 1 - i) as f64 + 0.5) * pym / cell) as usize).min(tr - 1);
                for j in 0..self.cols {
                    let v = src(i, j);
                    if v.is_nan() {
                        continue;
                    }
                    let c = ((((j as f64) + 0.5) * pxm / cell) as usize).min(tc - 1);
                    let k = (tr - 1 - ys) * tc + c;
                    let z = v * kv;
                    if top[k].is_nan() || z > top[k] {
                        top[k] = z;
                    }
                    sum[k] += z;
                    count[k] += 1;
                }
            }
            for k in 0..n {
                if count[k] > 0 {
                    low[k] = sum[k] / f64::from(count[k]);
                }
            }
        } else {
            for r in 0..tr {
                // Distance of the cell centre from the raster's north edge, metres.
                let yn = d - ((tr - 1 - r) as f64 + 0.5) * cell;
                if yn < 0.0 {
                    continue; // beyond the north edge
                }
                let fi = yn / pym - 0.5;
                let i = ((yn / pym) as usize).min(self.rows - 1);
                let i0 = (fi.floor().max(0.0) as usize).min(self.rows - 1);
                let i1 = (i0 + 1).min(self.rows - 1);
                let ti = (fi - i0 as f64).clamp(0.0, 1.0);
                for c in 0..tc {
                    let x = (c as f64 + 0.5) * cell;
                    if x >= w {
                        continue;
                    }
                    let fj = x / pxm - 0.5;
                    let j = ((x / pxm) as usize).min(self.cols - 1);
                    let own = src(i, j);
                    if own.is_nan() {
                        continue;
                    }
                    let j0 = (fj.floor().max(0.0) as usize).min(self.cols - 1);
                    let j1 = (j0 + 1).min(self.cols - 1);
                    let tj = (fj - j0 as f64).clamp(0.0, 1.0);
                    let q = [src(i0, j0), src(i0, j1), src(i1, j0), src(i1, j1)];
                    let (lo, hi) = q.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
                    // Next to no data, or across a step steeper than about 27° (a wall, a
                    // cliff): the pixel the cell centre falls in, so edges stay sharp.
                    let v = if q.iter().any(|v| v.is_nan()) || (hi - lo) * kv > 0.5 * pxm.max(pym) { own } else { (q[0] * (1.0 - tj) + q[1] * tj) * (1.0 - ti) + (q[2] * (1.0 - tj) + q[3] * tj) * ti };
                    top[r * tc + c] = v * kv;
                    low[r * tc + c] = v * kv;
                }
            }
        }
        let samples = Samples { rows: tr, cols: tc, cell, top, low, class2: None, top_class: vec![RASTER; n], returns: vec![] };
        Ok((samples, DVec2::new(self.west, self.south)))
    }
}
