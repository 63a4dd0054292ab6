//! Integration tests of `cinedrone import`: elevation rasters (ESRI ASCII, GeoTIFF) and the
//! real Autzen LiDAR sample become world files that `cinedrone eval` flies, and bad input
//! exits with code 2 and a one-line error naming the file.

use std::path::Path;
use std::process::{Command, Output};

use tiff::encoder::{TiffEncoder, colortype};
use tiff::tags::Tag;

fn cinedrone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinedrone")).args(args).output().expect("binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs `import` and checks it succeeded, wrote the world, its rasters and the map, and
/// printed the summary line.
fn import_ok(input: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["import", input.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = cinedrone(&args);
    assert!(o.status.success(), "import failed: {}", stderr(&o));
    let dir = out.parent().unwrap();
    let stem = out.file_name().unwrap().to_str().unwrap().trim_end_matches(".world.toml");
    for f in [format!("{stem}.world.toml"), format!("{stem}.height.tif"), format!("{stem}.class.tif"), format!("{stem}.png")] {
        assert!(dir.join(&f).is_file(), "{f} was not written");
    }
    let err = stderr(&o);
    assert!(err.contains("imported ") && err.contains("off-map") && err.contains("max height"), "{err}");
    err
}

/// Evaluates `back` on the world's `route` for 2 episodes and returns the record.
fn eval(world: &Path, route: &str) -> serde_json::Value {
    let o = cinedrone(&["eval", "--world", world.to_str().unwrap(), "--route", route, "--policy", "back", "--episodes", "2", "--json"]);
    assert!(o.status.success(), "eval failed: {}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert!(v["mean_reward_per_step"].is_number(), "{v}");
    v
}

/// Elevations of a 90 × 60 m terrain at `s` m per pixel: ground at 120 m rising 2 % to the
/// east, with two blocks (12 m and 6 m tall) and a hill.
fn terrain(cols: usize, rows: usize, s: f64) -> Vec<f64> {
    let mut v = Vec::with_capacity(cols * rows);
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = ((c as f64 + 0.5) * s, ((rows - r) as f64 - 0.5) * s);
            let mut z = 120.0 + 0.02 * x;
            if (20.0..30.0).contains(&x) && (35.0..50.0).contains(&y) {
                z += 12.0;
            }
            if (60.0..66.0).contains(&x) && (10.0..20.0).contains(&y) {
                z += 6.0;
            }
            z += 5.0 * (-((x - 70.0).powi(2) + (y - 45.0).powi(2)) / 30.0).exp();
            v.push(z);
        }
    }
    v
}

#[test]
fn ascii_grid_imports_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let asc = dir.path().join("dem.asc");
    let (cols, rows) = (45, 30);
    let z = terrain(cols, rows, 2.0);
    let mut text = format!("ncols {cols}\nnrows {rows}\nxllcorner 500000\nyllcorner 4000000\ncellsize 2\nNODATA_value -9999\n");
    for r in 0..rows {
        let row: Vec<String> = (0..cols).map(|c| format!("{:.2}", z[r * cols + c])).collect();
        text += &row.join(" ");
        text += "\n";
    }
    std::fs::write(&asc, text).unwrap();
    let out = dir.path().join("worlds/dem.world.toml");
    let err = import_ok(&asc, &out, &["--cell", "1", "--units", "m", "--route", "walk=5,5;5,55;85,55"]);
    assert!(err.contains("90.0 × 60.0 m"), "{err}");
    eval(&out, "roam");
    let v = eval(&out, "walk");
    assert_eq!(v["route"], "walk");
}

#[test]
fn geotiff_imports_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("dem.tif");
    let (cols, rows) = (90, 60);
    let z: Vec<f32> = terrain(cols, rows, 1.0).into_iter().map(|v| v as f32).collect();
    let mut enc = TiffEncoder::new(std::fs::File::create(&tif).unwrap()).unwrap();
    let mut img = enc.new_image::<colortype::Gray32Float>(cols as u32, rows as u32).unwrap();
    img.encoder().write_tag(Tag::ModelPixelScaleTag, &[1.0, 1.0, 0.0][..]).unwrap();
    img.encoder().write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, 500000.0, 4000060.0, 0.0][..]).unwrap();
    // Projected CRS, linear units metre (EPSG 9001).
    img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &[1u16, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, 9001][..]).unwrap();
    img.write_data(&z).unwrap();
    let out = dir.path().join("dem.world.toml");
    let err = import_ok(&tif, &out, &[]);
    assert!(err.contains("units metre (GeoTIFF ProjLinearUnitsGeoKey = 9001)"), "{err}");
    eval(&out, "roam");
}

#[test]
fn bad_files_exit_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.world.toml");
    let check = |input: &Path, extra: &[&str], needle: &str| {
        let mut args = vec!["import", input.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        let o = cinedrone(&args);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        let err = stderr(&o);
        let line = err.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("no error line: {err}"));
        let name = input.file_name().unwrap().to_str().unwrap();
        assert!(line.contains(name) && line.contains(needle), "'{name}' or '{needle}' not in: {line}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "no world is written on error");
    };
    let junk = dir.path().join("junk.las");
    std::fs::write(&junk, b"definitely not a point cloud").unwrap();
    check(&junk, &[], "not a LAS/LAZ file");
    let empty = dir.path().join("empty.asc");
    std::fs::write(&empty, "ncols 2\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -1\n-1 -1\n").unwrap();
    check(&empty, &[], "no data");
    let ok = dir.path().join("ok.asc");
    std::fs::write(&ok, "ncols 2\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n").unwrap();
    check(&ok, &["--cell", "0"], "cell");
    check(&ok, &["--cell", "NaN"], "cell");
    check(&dir.path().join("missing.tif"), &[], "missing.tif");
    check(&dir.path().join("points.xyz"), &[], "unknown file type");
}

/// The real LiDAR sample of the shared data, at 1 m cells: units (feet) come from the file.
#[test]
fn autzen_sample_imports_and_evaluates() {
    let las = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/autzen/autzen_trim.las"));
    if !las.exists() {
        eprintln!("note: {} is absent; skipping the Autzen import test", las.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("autzen.world.toml");
    let err = import_ok(las, &out, &["--cell", "1"]);
    assert!(err.contains("international foot") && err.contains("359.0 × 172.0 m"), "{err}");
    eval(&out, "roam");
}
