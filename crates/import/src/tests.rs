//! End-to-end tests of the importers on small files the tests write themselves (LAS and LAZ
//! with the `las` crate, GeoTIFF with the `tiff` crate, ESRI ASCII grids as text), with
//! known heights and classes, and on every kind of bad input the importers must reject.

use std::path::{Path, PathBuf};

use cinedrone_world::{DVec2, HeightMap, ObjectClass};
use las::point::{Classification, Format};
use las::{Builder, Point, Vlr, Writer};
use tiff::encoder::{TiffEncoder, colortype};
use tiff::tags::Tag;

use crate::*;

/// One test point: x, y, z in file units, LAS class, return number, number of returns.
type P = (f64, f64, f64, u8, u8, u8);

/// A GeoKeyDirectory VLR stating the linear unit `code` (9001 metre, 9002 foot).
fn units_vlr(code: u16) -> Vlr {
    let keys: [u16; 12] = [1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, code];
    Vlr { user_id: "LASF_Projection".into(), record_id: 34735, description: "GeoKeyDirectoryTag".into(), data: keys.iter().flat_map(|k| k.to_le_bytes()).collect() }
}

fn write_las(path: &Path, points: &[P], vlrs: Vec<Vlr>) {
    let mut b = Builder::from((1, 2));
    b.point_format = Format::new(1).unwrap();
    b.vlrs = vlrs;
    let mut w = Writer::from_path(path, b.into_header().unwrap()).unwrap();
    for &(x, y, z, class, ret, nret) in points {
        w.write_point(Point { x, y, z, classification: Classification::new(class).unwrap(), return_number: ret, number_of_returns: nret, gps_time: Some(0.0), ..Default::default() }).unwrap();
    }
    w.close().unwrap();
}

const X0: f64 = 500_000.0;
const Y0: f64 = 1_000_000.0;

/// A 24 × 20 unit scene at ground level 100: a 4 × 4 building 10 units tall (class 6), a
/// 3 × 3 tree 6 units tall whose pulses also reach the ground (class 5 over class 2), a bush
/// of 0.5 (class 3), one cell without points, ground (class 2) everywhere else. With
/// `classified == false` every point is class 1.
fn scene(classified: bool) -> Vec<P> {
    let k = |c: u8| if classified { c } else { 1 };
    let mut pts = vec![];
    for ys in 0..20 {
        for c in 0..24 {
            let (x, y) = (X0 + c as f64 + 0.5, Y0 + ys as f64 + 0.5);
            if (4..8).contains(&c) && (4..8).contains(&ys) {
                pts.push((x, y, 110.0, k(6), 1, 1));
            } else if (14..17).contains(&c) && (10..13).contains(&ys) {
                pts.push((x, y, 106.0, k(5), 1, 2));
                pts.push((x + 0.1, y, 100.0, k(2), 2, 2));
            } else if (c, ys) == (20, 3) {
                pts.push((x, y, 100.5, k(3), 1, 1));
                pts.push((x + 0.1, y, 100.0, k(2), 1, 1));
            } else if (c, ys) == (10, 15) {
                // no return from this cell
            } else {
                pts.push((x, y, 100.0, k(2), 1, 1));
            }
        }
    }
    // Corner points fix the bounding box to exactly 24 × 20 units.
    pts.push((X0, Y0, 100.0, k(2), 1, 1));
    pts.push((X0 + 23.999, Y0 + 19.999, 100.0, k(2), 1, 1));
    pts
}

/// Height and class at a world point.
fn at(m: &HeightMap, x: f64, y: f64) -> (f64, ObjectClass) {
    let (r, c) = m.cell_of(DVec2::new(x, y)).unwrap();
    (m.h(r, c), m.class(r, c))
}

fn check_scene(m: &HeightMap, unit: f64) {
    assert_eq!((m.cols(), m.rows()), (24, 20));
    let (h, k) = at(m, 5.5 * unit, 5.5 * unit);
    assert!((h - 10.0 * unit).abs() < 1e-3 && k == ObjectClass::Building, "building: {h} {k:?}");
    // In feet the tree (6 ft) is a bush and the bush (0.5 ft) is walkable ground.
    let (h, k) = at(m, 15.5 * unit, 11.5 * unit);
    let tree = if 6.0 * unit >= 2.0 { ObjectClass::Tree } else { ObjectClass::Bush };
    assert!((h - 6.0 * unit).abs() < 1e-3 && k == tree, "tree: {h} {k:?}");
    let (h, k) = at(m, 20.5 * unit, 3.5 * unit);
    let bush = if 0.5 * unit >= 0.3 { ObjectClass::Bush } else { ObjectClass::Ground };
    assert!((h - 0.5 * unit).abs() < 1e-3 && k == bush, "bush: {h} {k:?}");
    // The cell without points is a hole inside the cloud: filled as ground.
    assert_eq!(at(m, 10.5 * unit, 15.5 * unit), (0.0, ObjectClass::Ground));
    let tall = m.heights().iter().filter(|h| **h >= 0.3).count();
    assert_eq!(tall, 16 + 9 + usize::from(0.5 * unit >= 0.3), "cells above walkable height");
    assert!(m.classes().iter().all(|c| *c != ObjectClass::OffMap));
}

#[test]
fn las_with_classes_imports_to_known_heights_and_classes() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("scene.las");
    write_las(&p, &scene(true), vec![units_vlr(9001)]);
    let imp = import(&p, &ImportOptions::default()).unwrap();
    check_scene(&imp.world.map, 1.0);
    assert_eq!(imp.world.name, "scene");
    assert_eq!(imp.report.ground, GroundMethod::Class2);
    assert_eq!((imp.report.units, imp.report.filled_cells, imp.report.off_map_cells), (Units::Metre, 1, 0));
    assert!(imp.report.units_from.contains("9001"), "{}", imp.report.units_from);
    assert!((imp.report.origin - DVec2::new(X0, Y0)).length() < 1e-6);
    assert!(imp.world.routes.is_empty() && imp.world.route_names() == ["roam"]);
    let s = imp.summary();
    assert!(s.contains("24.0 × 20.0 m") && s.contains("0.0 % off-map") && s.contains("metre"), "{s}");
}

#[test]
fn unclassified_las_uses_the_ground_filter_and_returns() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("raw.las");
    write_las(&p, &scene(false), vec![units_vlr(9001)]);
    let imp = import(&p, &ImportOptions::default()).unwrap();
    assert!(matches!(imp.report.ground, GroundMethod::Filter { .. }));
    check_scene(&imp.world.map, 1.0);
}

#[test]
fn laz_imports_like_las() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("s.las"), dir.path().join("s.laz"));
    write_las(&a, &scene(true), vec![units_vlr(9001)]);
    write_las(&b, &scene(true), vec![units_vlr(9001)]);
    assert_ne!(std::fs::read(&a).unwrap().len(), std::fs::read(&b).unwrap().len(), "the .laz is compressed");
    let (wa, wb) = (import_las(&a, &ImportOptions::default()).unwrap(), import_las(&b, &ImportOptions::default()).unwrap());
    assert_eq!(wa.map, wb.map);
    assert!(wb.description.contains("(LAZ)"), "{}", wb.description);
}

#[test]
fn feet_are_read_from_the_geokeys_and_can_be_overridden() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("feet.las");
    write_las(&p, &scene(true), vec![units_vlr(9002)]);
    let opts = ImportOptions { cell: 0.3048, ..Default::default() };
    let imp = import(&p, &opts).unwrap();
    assert_eq!(imp.report.units, Units::Foot);
    check_scene(&imp.world.map, 0.3048);
    let forced = import(&p, &ImportOptions { units: Some(Units::Metre), ..Default::default() }).unwrap();
    assert_eq!(forced.report.units_from, "--units");
    check_scene(&forced.world.map, 1.0);
    // No CRS records: metres, with a warning.
    let q = dir.path().join("plain.las");
    write_las(&q, &scene(true), vec![]);
    let imp = import(&q, &ImportOptions::default()).unwrap();
    assert_eq!(imp.report.units, Units::Metre);
    assert!(imp.report.warnings.iter().any(|w| w.contains("assuming metres")));
}

#[test]
fn noise_points_are_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("noisy.las");
    let mut pts = scene(true);
    pts.push((X0 + 12.5, Y0 + 2.5, 180.0, 18, 1, 1)); // a bird
    write_las(&p, &pts, vec![units_vlr(9001)]);
    let imp = import(&p, &ImportOptions::default()).unwrap();
    check_scene(&imp.world.map, 1.0);
    assert!(imp.report.warnings.iter().any(|w| w.contains("dropped 1 ")), "{:?}", imp.report.warnings);
}

#[test]
fn routes_in_world_metres_and_geojson() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("scene.las");
    write_las(&p, &scene(true), vec![units_vlr(9001)]);
    let gj = dir.path().join("walk.geojson");
    std::fs::write(&gj, format!(r#"{{"type":"Feature","geometry":{{"type":"LineString","coordinates":[[{},{}],[{},{}]]}}}}"#, X0 + 1.0, Y0 + 1.0, X0 + 1.0, Y0 + 18.0)).unwrap();
    let opts = ImportOptions { routes: vec![parse_route_arg("street=1,1;22,1").unwrap(), ("walk".into(), RouteSpec::GeoJson(gj.clone()))], ..Default::default() };
    let w = import_las(&p, &opts).unwrap();
    assert_eq!(w.route_names(), ["street", "walk", "roam"]);
    assert_eq!(w.routes["walk"].points, vec![DVec2::new(1.0, 1.0), DVec2::new(1.0, 18.0)]);
    // Through the building: the error names the file, the route segment and the reason.
    let opts = ImportOptions { routes: vec![parse_route_arg("cut=2,6;10,6").unwrap()], ..Default::default() };
    let e = import_las(&p, &opts).unwrap_err().to_string();
    assert!(e.contains("scene.las") && e.contains("routes.cut[0..1]") && e.contains("obstacle"), "{e}");
    let opts = ImportOptions { routes: vec![parse_route_arg("away=1,1;100,1").unwrap()], ..Default::default() };
    let e = import_las(&p, &opts).unwrap_err().to_string();
    assert!(e.contains("routes.away[1]") && e.contains("off the map"), "{e}");
}

/// ESRI ASCII grid of 30 × 20 cells of 2 m: a 5 % slope rising east with a 4 × 4-cell block
/// 8 m tall, one no-data cell inside and a 4 × 4 no-data corner in the north-west.
fn asc_scene() -> String {
    let mut s = String::from("ncols 30\nnrows 20\nxllcorner 1000\nyllcorner 2000\ncellsize 2\nNODATA_value -9999\n");
    for r in 0..20 {
        let row: Vec<String> = (0..30)
            .map(|c| {
                let z = 50.0 + 0.05 * (2.0 * c as f64 + 1.0) + if (8..12).contains(&r) && (10..14).contains(&c) { 8.0 } else { 0.0 };
                if (r < 4 && c < 4) || (r, c) == (3, 20) { "-9999".to_string() } else { format!("{z:.3}") }
            })
            .collect();
        s += &row.join(" ");
        s += "\n";
    }
    s
}

fn check_raster_scene(m: &HeightMap, unit: f64, cell_units: f64) {
    let cells = |n: usize| ((n as f64) * 2.0 / cell_units).round() as usize;
    assert_eq!((m.cols(), m.rows()), (cells(30), cells(20)));
    // The block: 8 units above the slope, in metres.
    let (h, k) = at(m, 24.0 * unit, 20.0 * unit);
    assert!((h - 8.0 * unit).abs() < 0.1, "block: {h} {k:?}");
    assert_eq!(k, ObjectClass::Rock);
    // The slope is walkable ground everywhere but on the block.
    let block_cells = cells(4) * cells(4);
    let tall = m.heights().iter().filter(|h| **h >= 0.3).count();
    assert_eq!(tall, block_cells, "cells above walkable height");
    // The no-data corner touches the edge: off-map. The single no-data cell is filled.
    assert_eq!(at(m, 1.0 * unit, 39.0 * unit).1, ObjectClass::OffMap);
    assert_eq!(m.classes().iter().filter(|c| **c == ObjectClass::OffMap).count(), cells(4) * cells(4));
    assert_eq!(at(m, 41.0 * unit, 33.0 * unit).1, ObjectClass::Ground);
}

#[test]
fn ascii_grid_imports_at_its_own_coarser_and_finer_cells() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("dem.asc");
    std::fs::write(&p, asc_scene()).unwrap();
    for cell in [2.0, 4.0, 1.0] {
        let imp = import(&p, &ImportOptions { cell, ..Default::default() }).unwrap();
        check_raster_scene(&imp.world.map, 1.0, cell);
        assert_eq!(imp.report.origin, DVec2::new(1000.0, 2000.0));
        assert_eq!(imp.report.filled_cells, if cell == 4.0 { 0 } else { cells_per(cell) });
    }
    // Units from a .prj beside the grid.
    std::fs::write(dir.path().join("dem.prj"), r#"PROJCS["x",GEOGCS["y",UNIT["Degree",0.0174532925199433]],UNIT["Foot",0.3048]]"#).unwrap();
    let imp = import(&p, &ImportOptions { cell: 0.6096, ..Default::default() }).unwrap();
    assert_eq!(imp.report.units, Units::Foot);
    check_raster_scene(&imp.world.map, 0.3048, 2.0);
}

/// Cells of `cell` metres covering one 2 m pixel when refining (the filled no-data pixel).
fn cells_per(cell: f64) -> usize {
    if cell < 2.0 { ((2.0 / cell) * (2.0 / cell)) as usize } else { 1 }
}

/// Writes the ASCII scene as a GeoTIFF: float32 in feet with GDAL_NODATA, or u16 in metres
/// (elevations in decimetres would not fit the scene, so u16 samples are whole metres ×1 and
/// the slope is dropped).
fn write_geotiff(path: &Path, feet: bool) {
    let text = asc_scene();
    let vals: Vec<f64> = text.lines().skip(6).flat_map(|l| l.split_whitespace().map(|v| v.parse::<f64>().unwrap()).collect::<Vec<_>>()).collect();
    let mut enc = TiffEncoder::new(std::fs::File::create(path).unwrap()).unwrap();
    let unit: u16 = if feet { 9002 } else { 9001 };
    let keys: [u16; 12] = [1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, unit];
    let scale = [2.0, 2.0, 0.0];
    let tie = [0.0, 0.0, 0.0, 1000.0, 2040.0, 0.0];
    if feet {
        let mut img = enc.new_image::<colortype::Gray32Float>(30, 20).unwrap();
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &scale[..]).unwrap();
        img.encoder().write_tag(Tag::ModelTiepointTag, &tie[..]).unwrap();
        img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
        img.encoder().write_tag(Tag::GdalNodata, "-9999").unwrap();
        let data: Vec<f32> = vals.iter().map(|v| *v as f32).collect();
        img.write_data(&data).unwrap();
    } else {
        let mut img = enc.new_image::<colortype::Gray16>(30, 20).unwrap();
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &scale[..]).unwrap();
        img.encoder().write_tag(Tag::ModelTiepointTag, &tie[..]).unwrap();
        img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
        img.encoder().write_tag(Tag::GdalNodata, "0").unwrap();
        let data: Vec<u16> = vals.iter().map(|v| if *v < 0.0 { 0 } else { v.round() as u16 }).collect();
        img.write_data(&data).unwrap();
    }
}

#[test]
fn geotiff_float_in_feet_and_integer_in_metres() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("dem.tif");
    write_geotiff(&p, true);
    let imp = import(&p, &ImportOptions { cell: 0.6096, ..Default::default() }).unwrap();
    assert_eq!((imp.report.units, imp.report.format), (Units::Foot, SourceFormat::GeoTiff));
    assert!(imp.report.units_from.contains("9002"));
    assert!((imp.report.origin - DVec2::new(1000.0, 2000.0)).length() < 1e-9);
    check_raster_scene(&imp.world.map, 0.3048, 2.0);
    let q = dir.path().join("dem16.tiff");
    write_geotiff(&q, false);
    let w = import_geotiff(&q, &ImportOptions { cell: 2.0, ..Default::default() }).unwrap();
    let (h, k) = at(&w.map, 24.0, 20.0);
    assert!((h - 8.0).abs() < 1.01 && k == ObjectClass::Rock, "{h} {k:?}");
    assert_eq!(w.map.classes().iter().filter(|c| **c == ObjectClass::OffMap).count(), 16);
}

// ---- bad input ----

fn err(path: &Path, opts: &ImportOptions) -> String {
    let e = import(path, opts).unwrap_err().to_string();
    assert!(e.contains(&path.file_name().unwrap().to_string_lossy().to_string()), "the error names the file: {e}");
    e
}

fn good_las(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    write_las(&p, &scene(true), vec![units_vlr(9001)]);
    p
}

#[test]
fn truncated_and_garbage_las_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = ImportOptions::default();
    let bytes = std::fs::read(good_las(dir.path(), "good.las")).unwrap();
    let half = dir.path().join("half.las");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    assert!(err(&half, &o).contains("truncated: the header promises"));
    let head = dir.path().join("head.las");
    std::fs::write(&head, &bytes[..100]).unwrap();
    assert!(err(&head, &o).contains("truncated LAS header"));
    let junk = dir.path().join("junk.las");
    std::fs::write(&junk, (0..5000u32).map(|i| (i * 7919 % 251) as u8).collect::<Vec<u8>>()).unwrap();
    assert!(err(&junk, &o).contains("not a LAS/LAZ file"));
    let zero = dir.path().join("zero.laz");
    std::fs::write(&zero, b"").unwrap();
    assert!(err(&zero, &o).contains("not a LAS/LAZ file"));
    // A point format that does not exist.
    let mut fmt = bytes.clone();
    fmt[104] = 11;
    let f = dir.path().join("format11.las");
    std::fs::write(&f, &fmt).unwrap();
    assert!(err(&f, &o).contains("point data record format 11 is not supported"));
    // A header whose point data offset lies past the end.
    let mut off = bytes.clone();
    off[96..100].copy_from_slice(&u32::MAX.to_le_bytes());
    let f = dir.path().join("offset.las");
    std::fs::write(&f, &off).unwrap();
    assert!(err(&f, &o).contains("corrupt LAS header"));
    assert!(matches!(import(&dir.path().join("missing.las"), &o).unwrap_err(), ImportError::Io { .. }));
}

#[test]
fn corrupt_laz_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("good.laz");
    write_las(&p, &scene(true), vec![units_vlr(9001)]);
    let bytes = std::fs::read(&p).unwrap();
    for (i, cut) in [bytes.len() / 2, bytes.len() - 40].into_iter().enumerate() {
        let q = dir.path().join(format!("cut{i}.laz"));
        std::fs::write(&q, &bytes[..cut]).unwrap();
        eprintln!("{}", err(&q, &ImportOptions::default()));
    }
    // Scrambled compressed data after the header and VLRs.
    let offset = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let mut bad = bytes.clone();
    for (k, b) in bad[offset + 8..].iter_mut().enumerate() {
        *b = ((k as u32).wrapping_mul(2654435761) >> 13) as u8;
    }
    let q = dir.path().join("scrambled.laz");
    std::fs::write(&q, &bad).unwrap();
    assert!(err(&q, &ImportOptions::default()).contains("chunk table"));
    // Scrambled points with the chunk table intact: whatever the decoder makes of them, an
    // error names the file (or garbage points import); nothing panics through.
    let table = i64::from_le_bytes(bytes[offset..offset + 8].try_into().unwrap()) as usize;
    for seed in 0..8u32 {
        let mut bad = bytes.clone();
        for (k, b) in bad[offset + 8..table].iter_mut().enumerate() {
            *b = ((k as u32 + seed * 977).wrapping_mul(2654435761) >> 11) as u8;
        }
        let q = dir.path().join(format!("points{seed}.laz"));
        std::fs::write(&q, &bad).unwrap();
        match import(&q, &ImportOptions::default()) {
            Err(e) => {
                eprintln!("{e}");
                assert!(e.to_string().contains(&format!("points{seed}.laz")), "{e}");
            }
            Ok(imp) => eprintln!("garbage imported: {}", imp.summary()),
        }
    }
}

#[test]
fn empty_and_all_noise_clouds_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = ImportOptions::default();
    let p = dir.path().join("empty.las");
    write_las(&p, &[], vec![]);
    assert!(err(&p, &o).contains("has no points"));
    let q = dir.path().join("noise.las");
    write_las(&q, &[(1.0, 2.0, 3.0, 7, 1, 1), (2.0, 2.0, 3.0, 18, 1, 1)], vec![]);
    assert!(err(&q, &o).contains("all 2 points are noise"));
}

#[test]
fn bad_rasters_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = ImportOptions::default();
    let nd = dir.path().join("nodata.asc");
    std::fs::write(&nd, "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999\n-9999 -9999 -9999\n-9999 -9999 -9999\n").unwrap();
    assert!(err(&nd, &o).contains("every one of the 6 cells is no data (NODATA_value -9999)"));
    let short = dir.path().join("short.asc");
    std::fs::write(&short, "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4\n").unwrap();
    assert!(err(&short, &o).contains("truncated: the header promises nrows × ncols = 2 × 3 = 6 values, the file has 4"));
    let long = dir.path().join("long.asc");
    std::fs::write(&long, "ncols 1\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n").unwrap();
    assert!(err(&long, &o).contains("more values"));
    let word = dir.path().join("word.asc");
    std::fs::write(&word, "ncols 2\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 x\n").unwrap();
    assert!(err(&word, &o).contains("row 1, column 2: 'x' is not a number"));
    let nohead = dir.path().join("nohead.asc");
    std::fs::write(&nohead, "ncols 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n").unwrap();
    assert!(err(&nohead, &o).contains("no 'nrows'"));
    let bin = dir.path().join("binary.asc");
    std::fs::write(&bin, [0xffu8, 0xfe, 0x00, 0x9c, 0x80]).unwrap();
    assert!(err(&bin, &o).contains("not text"));
    let tif = dir.path().join("junk.tif");
    std::fs::write(&tif, b"this is not a tiff at all").unwrap();
    assert!(err(&tif, &o).contains("not a readable TIFF"));
    let tif = dir.path().join("nodata.tif");
    let mut enc = TiffEncoder::new(std::fs::File::create(&tif).unwrap()).unwrap();
    let mut img = enc.new_image::<colortype::Gray32Float>(2, 2).unwrap();
    img.encoder().write_tag(Tag::GdalNodata, "-9999").unwrap();
    img.write_data(&[-9999.0f32, -9999.0, f32::NAN, -9999.0]).unwrap();
    assert!(err(&tif, &o).contains("every one of the 4 pixels is no data"));
    let other = dir.path().join("dem.xyz");
    std::fs::write(&other, "1 2 3\n").unwrap();
    assert!(err(&other, &o).contains("unknown file type '.xyz'"));
}

#[test]
fn absurd_cell_sizes_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = good_las(dir.path(), "cells.las");
    for cell in [0.0, -1.0, f64::NAN, f64::INFINITY, 1000.5] {
        let e = err(&p, &ImportOptions { cell, ..Default::default() });
        assert!(e.contains("cell: must be in [0.01, 1000] metres"), "{e}");
    }
    let e = err(&p, &ImportOptions { cell: 0.001, ..Default::default() });
    assert!(e.contains("cell: must be in [0.01, 1000] metres"), "{e}");
    let e = err(&p, &ImportOptions { cell: 1.0, max_cells: 100, ..Default::default() });
    assert!(e.contains("more than the limit of 100"), "{e}");
    let asc = dir.path().join("cells.asc");
    std::fs::write(&asc, asc_scene()).unwrap();
    let e = err(&asc, &ImportOptions { cell: 0.005, ..Default::default() });
    assert!(e.contains("cell: must be in"), "{e}");
    // A whole world in one cell is too small to fly in (limits::MIN_SIDE_CELLS).
    let e = err(&asc, &ImportOptions { cell: 1000.0, ..Default::default() });
    assert!(e.contains("cells.asc: rows: the world is 1 cell south–north, at least 4 are needed"), "{e}");
}

/// The Autzen sample of the shared data: its units (international feet) come from its
/// GeoKeys, and it imports as a world of about 359 × 172 m.
#[test]
fn autzen_sample_units_are_detected() {
    let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/autzen/autzen_trim.las"));
    if !p.exists() {
        eprintln!("note: {} is absent; skipping the Autzen import test", p.display());
        return;
    }
    let imp = import(p, &ImportOptions::default()).unwrap();
    assert_eq!((imp.report.units, imp.report.vertical_units), (Units::Foot, Units::Foot));
    assert!(imp.report.units_from.contains("ProjLinearUnitsGeoKey = 9002"), "{}", imp.report.units_from);
    assert_eq!(imp.report.ground, GroundMethod::Class2);
    let m = &imp.world.map;
    assert!((m.width_m() - 359.0).abs() < 2.0 && (m.depth_m() - 172.0).abs() < 2.0, "{} × {}", m.width_m(), m.depth_m());
    assert!(m.max_height() > 5.0 && m.max_height() < 40.0, "max height {}", m.max_height());
    let off = imp.off_map_share();
    assert!(off > 0.05 && off < 0.8, "off-map share {off}");
    assert!(m.heights().iter().zip(m.classes()).any(|(h, c)| *c == ObjectClass::Tree && *h > 5.0));
}

// ---- limits (issue 14: tiny worlds, unbounded heights) ----

fn asc(dir: &Path, name: &str, ncols: usize, nrows: usize, cellsize: f64, value: impl Fn(usize, usize) -> f64) -> PathBuf {
    let mut t = format!("ncols {ncols}\nnrows {nrows}\nxllcorner 0\nyllcorner 0\ncellsize {cellsize}\nNODATA_value -9999\n");
    for r in 0..nrows {
        let row: Vec<String> = (0..ncols).map(|c| value(r, c).to_string()).collect();
        t.push_str(&row.join(" "));
        t.push('\n');
    }
    let p = dir.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

#[test]
fn tiny_rasters_and_clouds_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = ImportOptions::default();
    for (name, ncols, nrows, cellsize) in [("one.asc", 1, 1, 1.0), ("row.asc", 5000, 1, 1.0), ("col.asc", 1, 5000, 1.0), ("nano.asc", 20, 20, 1e-9)] {
        let p = asc(dir.path(), name, ncols, nrows, cellsize, |_, _| 100.0);
        let e = err(&p, &o);
        assert!(e.contains("at least"), "{name}: {e}");
    }
    let tif = dir.path().join("pixel.tif");
    let mut enc = TiffEncoder::new(std::fs::File::create(&tif).unwrap()).unwrap();
    enc.write_image::<colortype::Gray32Float>(1, 1, &[5.0f32]).unwrap();
    assert!(err(&tif, &o).contains("at least"));
    let same = dir.path().join("same.las");
    write_las(&same, &[(X0, Y0, 100.0, 2, 1, 1); 50], vec![units_vlr(9001)]);
    assert!(err(&same, &o).contains("at least"));
}

#[test]
fn heights_above_the_limit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = asc(dir.path(), "spike.asc", 40, 40, 1.0, |r, c| if (r, c) == (20, 20) { 100_000.0 } else { 100.0 });
    let e = err(&p, &ImportOptions::default());
    assert!(e.contains("spike.asc: heights: cell (row 20, col 20)") && e.contains("limit is 1000 m"), "{e}");
    // 900 m above the ground is allowed.
    let p = asc(dir.path(), "tower.asc", 40, 40, 1.0, |r, c| if (r, c) == (20, 20) { 1000.0 } else { 100.0 });
    import(&p, &ImportOptions::default()).unwrap();
}

/// A minimal little-endian baseline TIFF of 16-bit float samples (the `tiff` crate's encoder
/// has no f16 colour type), all `bits` (an IEEE half).
fn f16_tiff(path: &Path, w: u16, h: u16, bits: u16) {
    let entries: [(u16, u16, u32); 10] = [(256, 3, w as u32), (257, 3, h as u32), (258, 3, 16), (259, 3, 1), (262, 3, 1), (273, 4, 8 + 2 + 10 * 12 + 4), (277, 3, 1), (278, 3, h as u32), (279, 4, w as u32 * h as u32 * 2), (339, 3, 3)];
    let mut b: Vec<u8> = b"II".to_vec();
    b.extend(42u16.to_le_bytes());
    b.extend(8u32.to_le_bytes());
    b.extend((entries.len() as u16).to_le_bytes());
    for (tag, kind, value) in entries {
        b.extend(tag.to_le_bytes());
        b.extend(kind.to_le_bytes());
        b.extend(1u32.to_le_bytes());
        if kind == 3 {
            b.extend((value as u16).to_le_bytes());
            b.extend([0, 0]);
        } else {
            b.extend(value.to_le_bytes());
        }
    }
    b.extend(0u32.to_le_bytes());
    for _ in 0..w as usize * h as usize {
        b.extend(bits.to_le_bytes());
    }
    std::fs::write(path, b).unwrap();
}

#[test]
fn f16_and_u64_tiffs_import() {
    let dir = tempfile::tempdir().unwrap();
    let o = ImportOptions { units: Some(Units::Metre), ..Default::default() };
    let p = dir.path().join("half.tif");
    f16_tiff(&p, 20, 12, 0x5640); // 100.0
    let w = import_geotiff(&p, &o).unwrap();
    assert_eq!((w.map.rows(), w.map.cols()), (12, 20));
    let p = dir.path().join("wide.tif");
    let mut enc = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
    enc.write_image::<colortype::Gray64>(20, 12, &[100u64; 240]).unwrap();
    let w = import_geotiff(&p, &o).unwrap();
    assert_eq!((w.map.rows(), w.map.cols()), (12, 20));
}

#[test]
fn a_projected_crs_gives_the_world_its_place_on_earth() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("utm.las");
    // UTM zone 32N (EPSG:32632): easting 500,000 m is the zone's central meridian, 9° E; the
    // scene's ground lies at 100 m.
    let keys: [u16; 16] = [1, 1, 0, 3, 1024, 0, 1, 1, 3072, 0, 1, 32632, 3076, 0, 1, 9001];
    let vlr = Vlr { user_id: "LASF_Projection".into(), record_id: 34735, description: "GeoKeyDirectoryTag".into(), data: keys.iter().flat_map(|k| k.to_le_bytes()).collect() };
    write_las(&p, &scene(true), vec![vlr]);
    let imp = import(&p, &ImportOptions::default()).unwrap();
    let g = imp.world.geo.expect("a [geo] reference");
    assert!((g.lon - 9.0).abs() < 1e-6, "{g:?}");
    // Northing 1,000,000 m is about 9.04° N on the central meridian.
    assert!((g.lat - 9.043).abs() < 0.01, "{g:?}");
    assert!((g.alt - 100.0).abs() < 1e-6, "{g:?}");
    // Saved and loaded with the world; --origin overrides it.
    let out = dir.path().join("w/utm.world.toml");
    cinedrone_world::file::save(&imp.world, &out).unwrap();
    assert_eq!(cinedrone_world::file::load(&out).unwrap().geo, Some(g));
    let given = cinedrone_world::GeoRef { lat: 47.0, lon: 8.0, alt: 400.0 };
    let imp = import(&p, &ImportOptions { origin: Some(given), ..Default::default() }).unwrap();
    assert_eq!(imp.world.geo, Some(given));
    // Without a stated CRS there is no reference.
    let q = dir.path().join("plain.las");
    write_las(&q, &scene(true), vec![units_vlr(9001)]);
    assert_eq!(import(&q, &ImportOptions::default()).unwrap().world.geo, None);
}
