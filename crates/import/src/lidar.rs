//! LAS and LAZ point clouds: checking the header before trusting it, reading the points (in
//! chunks, reporting progress), finding the coordinate units in the CRS records, and binning
//! the points into the cells of the world grid.
//!
//! The `las` crate allocates what the header asks for and may panic on malformed compressed
//! data, so the header is checked here first against the file's real size, and the reading
//! runs under `catch_unwind` as a last resort (see [`read_cloud`]).

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use cinedrone_world::DVec2;

use crate::error::ImportError;
use crate::grid::Samples;
use crate::units::{StatedUnits, geokeys_geographic, units_from_geokeys, units_from_wkt};

/// Bytes of point records read per chunk: bounds the reader's buffer (whatever record length
/// a header claims) and sets the progress granularity.
const CHUNK_BYTES: u64 = 1 << 24;
/// Most points a cloud may have (16 bytes each are kept in memory while gridding).
pub(crate) const MAX_POINTS: u64 = 500_000_000;
/// Largest horizontal extent of a cloud, metres (a tenth of it vertically).
const MAX_EXTENT_M: f64 = 1e6;
/// Bytes of one point record of LAS point formats 0–10, without extra bytes.
const RECORD_LEN: [u16; 11] = [20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67];
/// LAS classes dropped before gridding: low noise (7) and high noise (18).
const NOISE: [u8; 2] = [7, 18];

/// A point, relative to the cloud's reference point, in source units.
#[derive(Clone, Copy)]
struct Pt {
    x: f32,
    y: f32,
    z: f32,
    class: u8,
    /// From a pulse with more than one return.
    multi: bool,
}

/// The points of a cloud and what its header said.
pub(crate) struct Cloud {
    /// A point of the cloud in source coordinates; the points are stored relative to it so
    /// that f32 keeps millimetres over kilometres of projected coordinates.
    reference: [f64; 3],
    points: Vec<Pt>,
    /// `LAS 1.2, point format 3`.
    pub what: String,
    /// Points in the file.
    pub total: u64,
    /// Points dropped as noise or withheld.
    pub dropped: u64,
    /// Points of LAS class 2 (ground).
    pub class2: u64,
    /// Units the file's CRS records state: `Ok(None)` when they say nothing, an error (the
    /// reason) when they state something unusable.
    pub units: Result<Option<StatedUnits>, String>,
    /// The coordinate system the header's records state, if any.
    pub crs: Option<crate::georef::Crs>,
}

/// What the importer needs of the fixed part of a LAS header (LAS 1.0–1.4, §2.2 of the spec).
struct RawHeader {
    version: (u8, u8),
    format: u8,
    compressed: bool,
}

fn le_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}
fn le_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}
fn le_f64(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Checks the header against the file size before the `las` crate sees it, so that a
/// truncated or corrupt file is an error naming the problem, not a huge allocation or a
/// panic deep inside the reader.
fn precheck(path: &Path, file: &mut File, file_len: u64) -> Result<RawHeader, ImportError> {
    let mut head = Vec::with_capacity(375);
    file.by_ref().take(375).read_to_end(&mut head).map_err(|e| ImportError::io(path, e))?;
    if head.len() < 4 || &head[..4] != b"LASF" {
        return Err(ImportError::corrupt(path, "not a LAS/LAZ file (it does not start with the signature \"LASF\")"));
    }
    if head.len() < 227 {
        return Err(ImportError::corrupt(path, format!("truncated LAS header: the file has {} bytes, a LAS header at least 227", head.len())));
    }
    let version = (head[24], head[25]);
    if version.0 != 1 || version.1 > 4 {
        return Err(ImportError::unsupported(path, format!("LAS version {}.{} is not supported (1.0 to 1.4)", version.0, version.1)));
    }
    let min_header = match version.1 {
        0..=2 => 227,
        3 => 235,
        _ => 375,
    };
    let header_size = u64::from(le_u16(&head, 94));
    let offset = u64::from(le_u32(&head, 96));
    let n_vlrs = u64::from(le_u32(&head, 100));
    let format_byte = head[104];
    let record_len = u64::from(le_u16(&head, 105));
    let legacy_points = u64::from(le_u32(&head, 107));
    if (head.len() as u64) < min_header || header_size < min_header {
        return Err(ImportError::corrupt(path, format!("truncated LAS {}.{} header: {} bytes, expected {min_header}", version.0, version.1, header_size.min(head.len() as u64))));
    }
    if offset < header_size || offset > file_len {
        return Err(ImportError::corrupt(path, format!("corrupt LAS header: the point data is said to start at byte {offset}, but the header has {header_size} bytes and the file {file_len}")));
    }
    if n_vlrs.saturating_mul(54) > offset - header_size {
        return Err(ImportError::corrupt(path, format!("corrupt LAS header: {n_vlrs} variable-length records do not fit in the {} bytes before the points", offset - header_size)));
    }
    // Bits 7 and 6 mark LAZ compression; the low six bits are the point format.
    let compressed = format_byte & 0x80 != 0;
    let format = format_byte & 0x3f;
    if format > 10 {
        return Err(ImportError::unsupported(path, format!("point data record format {format} is not supported (LAS formats 0 to 10)")));
    }
    let base = u64::from(RECORD_LEN[format as usize]);
    if record_len < base {
        return Err(ImportError::corrupt(path, format!("corrupt LAS header: point records of {record_len} bytes are shorter than the {base} bytes of point format {format}")));
    }
    let points = if version.1 >= 4 {
        let n = le_u64(&head, 247);
        if n == 0 { legacy_points } else { n }
    } else {
        legacy_points
    };
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let (scale, off) = (le_f64(&head, 131 + 8 * i), le_f64(&head, 155 + 8 * i));
        if !(scale.is_finite() && scale != 0.0 && off.is_finite()) {
            return Err(ImportError::corrupt(path, format!("corrupt LAS header: {axis} scale {scale} and offset {off} must be finite, the scale non-zero")));
        }
    }
    if points > MAX_POINTS {
        return Err(ImportError::unsupported(path, format!("{points} points is more than the importer handles ({MAX_POINTS}); split the file into tiles")));
    }
    if !compressed {
        let need = offset + points * record_len;
        if need > file_len {
            return Err(ImportError::corrupt(path, format!("truncated: the header promises {points} points of {record_len} bytes from byte {offset} ({need} bytes in all), the file has {file_len}")));
        }
    }
    if compressed {
        check_laz_chunk_table(path, file, offset, points, file_len)?;
    }
    // LAS 1.4 extended VLRs: the reader reads the first one whole, with a 64-bit length.
    if version.1 >= 4 {
        let start = le_u64(&head, 235);
        let count = le_u32(&head, 243);
        if count > 0 && start > 0 {
            let mut evlr = [0u8; 60];
            let ok = start.checked_add(60).is_some_and(|e| e <= file_len) && file.seek(SeekFrom::Start(start)).is_ok() && file.read_exact(&mut evlr).is_ok() && le_u64(&evlr, 20).checked_add(start + 60).is_some_and(|e| e <= file_len);
            if !ok {
                return Err(ImportError::corrupt(path, format!("truncated or corrupt: the extended VLRs at byte {start} do not fit in the {file_len}-byte file")));
            }
        }
    }
    Ok(RawHeader { version, format, compressed })
}

/// LAZ data starts with the offset of its chunk table, which starts with the number of chunks;
/// the `laz` crate reserves memory for that many entries at once, so a corrupt count could
/// abort the process with a failed allocation (which no `catch_unwind` catches). Each chunk
/// holds at least one point and one byte, which bounds the count.
fn check_laz_chunk_table(path: &Path, file: &mut File, offset: u64, points: u64, file_len: u64) -> Result<(), ImportError> {
    let mut b8 = [0u8; 8];
    let read_at = |file: &mut File, at: SeekFrom, buf: &mut [u8]| file.seek(at).is_ok() && file.read_exact(buf).is_ok();
    if !read_at(file, SeekFrom::Start(offset), &mut b8) {
        return Err(ImportError::corrupt(path, "truncated: the LAZ point data is missing"));
    }
    let mut table = i64::from_le_bytes(b8);
    if table <= offset as i64 {
        // A writer that could not seek back stores the offset in the last 8 bytes instead.
        if !read_at(file, SeekFrom::End(-8), &mut b8) {
            return Ok(());
        }
        table = i64::from_le_bytes(b8);
        if table <= offset as i64 {
            return Ok(()); // no chunk table: the decompressor reads sequentially
        }
    }
    let table = table as u64;
    if table.saturating_add(8) > file_len {
        return Err(ImportError::corrupt(path, format!("truncated: the LAZ chunk table should be at byte {table}, the file has {file_len} bytes")));
    }
    let mut head = [0u8; 8];
    if !read_at(file, SeekFrom::Start(table), &mut head) {
        return Err(ImportError::corrupt(path, "truncated: cannot read the LAZ chunk table"));
    }
    let chunks = u64::from(le_u32(&head, 4));
    if chunks > points.min(file_len) + 1 {
        return Err(ImportError::corrupt(path, format!("corrupt LAZ chunk table: {chunks} chunks for {points} points in {file_len} bytes")));
    }
    Ok(())
}

/// The text of a panic payload, for the error message.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_else(|| "unknown panic".into())
}

/// Reads every point of a LAS or LAZ file. `progress(done, total)` is called after each chunk.
///
/// The reader runs under `catch_unwind`: after [`precheck`] the known panics of the `las`
/// crate are out of reach, but LAZ decompression of corrupt chunks happens in code that may
/// still index out of bounds, and a bad file must give an error, not abort the program.
/// (The default panic hook still prints its line to stderr before the error.)
pub(crate) fn read_cloud(path: &Path, progress: &mut dyn FnMut(u64, u64)) -> Result<Cloud, ImportError> {
    let mut file = File::open(path).map_err(|e| ImportError::io(path, e))?;
    let len = file.metadata().map_err(|e| ImportError::io(path, e))?.len();
    let raw = precheck(path, &mut file, len)?;
    file.seek(SeekFrom::Start(0)).map_err(|e| ImportError::io(path, e))?;
    match catch_unwind(AssertUnwindSafe(|| read_points(path, file, &raw, progress))) {
        Ok(r) => r,
        Err(p) => Err(ImportError::corrupt(path, format!("corrupt point data: the LAS reader failed ({})", panic_text(p.as_ref())))),
    }
}

/// Units stated by the CRS records of a LAS header: GeoTIFF keys first (the LAS 1.0–1.3
/// way), then WKT (LAS 1.4; some writers add both).
fn header_units(header: &las::Header) -> Result<Option<StatedUnits>, String> {
    let (keys, doubles, wkt) = crs_records(header);
    if let Some(k) = &keys {
        if geokeys_geographic(k, &doubles) {
            return Err("the coordinate system is geographic (latitude/longitude in degrees); reproject it to a projected CRS in metres or feet".into());
        }
        if let Some(u) = units_from_geokeys(k, &doubles)? {
            return Ok(Some(u));
        }
    }
    match wkt {
        Some(w) => units_from_wkt(&w),
        None => Ok(None),
    }
}

/// The coordinate system of a LAS header's records: GeoKeys first, then WKT.
fn header_crs(header: &las::Header) -> Option<crate::georef::Crs> {
    let (keys, doubles, wkt) = crs_records(header);
    crate::units::crs_of(keys.as_deref().map(|k| (k, doubles.as_slice())), wkt.as_deref())
}

/// The CRS records of a LAS header: the GeoKeyDirectory, its doubles, and WKT.
fn crs_records(header: &las::Header) -> (Option<Vec<u16>>, Vec<f64>, Option<String>) {
    let (mut keys, mut doubles, mut wkt) = (None, vec![], None);
    for v in header.all_vlrs() {
        let proj = v.user_id.trim_end_matches('\0').eq_ignore_ascii_case("LASF_Projection");
        match v.record_id {
            34735 if proj => keys = Some(v.data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect::<Vec<u16>>()),
            34736 if proj => doubles = v.data.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect(),
            // WKT: LASF_Projection in LAS 1.4, other user ids (liblas) in older files.
            2112 => wkt = wkt.or_else(|| Some(String::from_utf8_lossy(&v.data).trim_end_matches('\0').to_string())),
            _ => {}
        }
    }
    (keys, doubles, wkt)
}

fn read_points(path: &Path, file: File, raw: &RawHeader, progress: &mut dyn FnMut(u64, u64)) -> Result<Cloud, ImportError> {
    let mut reader = las::Reader::new(BufReader::new(file)).map_err(|e| ImportError::corrupt(path, format!("not a readable LAS file: {e}")))?;
    let header = reader.header().clone();
    let units = header_units(&header);
    let crs = header_crs(&header);
    let total = header.number_of_points();
    if total == 0 {
        return Err(ImportError::empty(path, "the point cloud has no points"));
    }
    let extended = header.point_format().is_extended;
    let chunk = (CHUNK_BYTES / u64::from(header.point_format().len().max(1))).max(1);
    let mut points: Vec<Pt> = Vec::with_capacity(total.min(chunk) as usize);
    let mut reference: Option<[f64; 3]> = None;
    let (mut done, mut dropped, mut class2) = (0u64, 0u64, 0u64);
    progress(0, total);
    while done < total {
        let pd = reader.read_points(chunk.min(total - done)).map_err(|e| ImportError::corrupt(path, format!("corrupt or truncated point data: reading point {done} of {total}: {e}")))?;
        if pd.is_empty() {
            return Err(ImportError::corrupt(path, format!("truncated: the header promises {total} points, the data ends after {done}")));
        }
        let rl = pd.record_len();
        for ((x, y), (z, rec)) in pd.x().zip(pd.y()).zip(pd.z().zip(pd.raw_bytes().chunks_exact(rl))) {
            // Flag and class bytes: legacy formats pack the class in the low 5 bits of byte 15
            // with "withheld" as bit 7; extended formats (6-10) have flags in byte 15 (withheld
            // is bit 2) and the class in byte 16. Byte 14 holds the return counts.
            let (class, withheld, returns) = if extended { (rec[16], rec[15] & 0x04 != 0, rec[14] >> 4) } else { (rec[15] & 0x1f, rec[15] & 0x80 != 0, (rec[14] >> 3) & 7) };
            if withheld || NOISE.contains(&class) || !(x.is_finite() && y.is_finite() && z.is_finite()) {
                dropped += 1;
                continue;
            }
            let r = *reference.get_or_insert([x, y, z]);
            class2 += u64::from(class == 2);
            points.push(Pt { x: (x - r[0]) as f32, y: (y - r[1]) as f32, z: (z - r[2]) as f32, class, multi: returns > 1 });
        }
        done += pd.len() as u64;
        progress(done, total);
    }
    if points.is_empty() {
        return Err(ImportError::empty(path, format!("all {total} points are noise (class 7 or 18) or withheld")));
    }
    let what = format!("LAS {}.{}, point format {}{}", raw.version.0, raw.version.1, raw.format, if raw.compressed { " (LAZ)" } else { "" });
    Ok(Cloud { reference: reference.expect("points were kept"), points, what, total, dropped, class2, units, crs })
}

impl Cloud {
    /// Points kept for gridding.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the ground comes from the class-2 points: they must be at least 1 % of the
    /// cloud, or a few stray ground points would be interpolated over everything.
    pub fn classified(&self) -> bool {
        self.class2 > 0 && self.class2 * 100 >= self.points.len() as u64
    }

    /// Elevation of the reference point in source units (the points' z are relative to it).
    pub fn reference_z(&self) -> f64 {
        self.reference[2]
    }

    /// Extent of the cloud in source units: (min x, min y, max x, max y), relative to the reference.
    /// Also the z range: (min x, min y, max x, max y, min z, max z).
    fn bounds(&self) -> (f64, f64, f64, f64, f64, f64) {
        let inf = f64::INFINITY;
        let mut b = (inf, inf, -inf, -inf, inf, -inf);
        for p in &self.points {
            let (x, y, z) = (f64::from(p.x), f64::from(p.y), f64::from(p.z));
            b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y), b.4.min(z), b.5.max(z));
        }
        b
    }

    /// Bins the points into cells of `cell` metres: the grid covers the points' bounding box
    /// from its south-west corner, which becomes the world origin. `kh` and `kv` are metres per
    /// horizontal and vertical source unit. Returns the samples and the origin in source units.
    pub fn grid(&self, path: &Path, cell: f64, kh: f64, kv: f64, max_cells: usize) -> Result<(Samples, DVec2), ImportError> {
        let (x0, y0, x1, y1, z0, z1) = self.bounds();
        let (w, d, h) = ((x1 - x0) * kh, (y1 - y0) * kh, (z1 - z0) * kv);
        // Corrupt scale factors or offsets show as absurd extents (or overflow f32 to
        // infinity); no terrain spans 100 km in height, nor a grid a billion metres.
        if !(h.is_finite() && h <= MAX_EXTENT_M / 10.0 && w.is_finite() && d.is_finite() && w.max(d) <= MAX_EXTENT_M) {
            return Err(ImportError::corrupt(path, format!("the points span {w:.1} × {d:.1} m and {h:.1} m in height: corrupt scale factors or offsets, or wrong units")));
        }
        let (cols, rows) = (((w / cell).ceil()).max(1.0), ((d / cell).ceil()).max(1.0));
        if cols * rows > max_cells as f64 {
            return Err(ImportError::option(path, "cell", format!("{cell} m cells over the {w:.1} × {d:.1} m cloud make {cols} × {rows} = {} cells, more than the limit of {max_cells}; use a larger cell", cols * rows)));
        }
        let (cols, rows) = (cols as usize, rows as usize);
        let n = rows * cols;
        let mut top = vec![f64::NAN; n];
        let mut low = vec![f64::NAN; n];
        let mut top_class = vec![0u8; n];
        let mut returns = vec![(0u32, 0u32); n];
        let use_class2 = self.classified();
        let mut gsum = vec![(0.0f64, 0u32); if use_class2 { n } else { 0 }];
        for p in &self.points {
            let c = (((f64::from(p.x) - x0) * kh / cell) as usize).min(cols - 1);
            let ys = (((f64::from(p.y) - y0) * kh / cell) as usize).min(rows - 1);
            let i = (rows - 1 - ys) * cols + c;
            let z = f64::from(p.z) * kv;
            if top[i].is_nan() || z > top[i] {
                top[i] = z;
                top_class[i] = p.class;
            }
            if low[i].is_nan() || z < low[i] {
                low[i] = z;
            }
            let r = &mut returns[i];
            r.0 = r.0.saturating_add(1);
            r.1 = r.1.saturating_add(u32::from(p.multi));
            if use_class2 && p.class == 2 {
                gsum[i].0 += z;
                gsum[i].1 += 1;
            }
        }
        let class2 = use_class2.then(|| gsum.iter().map(|&(s, k)| if k > 0 { s / f64::from(k) } else { f64::NAN }).collect());
        let origin = DVec2::new(self.reference[0] + x0, self.reference[1] + y0);
        Ok((Samples { rows, cols, cell, top, low, class2, top_class, returns }, origin))
    }
}
