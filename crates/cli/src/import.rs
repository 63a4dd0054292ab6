//! `cinedrone import`: turns a LiDAR point cloud (LAS/LAZ) or an elevation raster (GeoTIFF,
//! ESRI ASCII grid) into a world file with its rasters, plus a shaded map image beside it,
//! and prints a one-line summary of what was imported.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use cinedrone_import::{ImportOptions, SourceFormat, Units, import_with_progress, parse_route_arg};
use cinedrone_render::{MapOptions, draw_map};
use cinedrone_world::file::world_file_stem;
use clap::Args;
use indicatif::ProgressBar;

use crate::common::progress;

/// Files smaller than this read in well under a second: no progress bar for them.
const PROGRESS_MIN_BYTES: u64 = 8 << 20;

#[derive(Args)]
pub struct ImportArgs {
    /// Input file: .las or .laz point cloud, .tif/.tiff (GeoTIFF) or .asc (ESRI ASCII grid)
    /// elevation raster.
    input: PathBuf,
    /// Output world file, DIR/NAME.world.toml; its rasters and the map DIR/NAME.png go beside it.
    #[arg(long)]
    out: PathBuf,
    /// Cell size of the world grid, metres (0.01 <= cell <= 1000; see README "Limits").
    #[arg(long, default_value_t = 1.0)]
    cell: f64,
    /// Units of the input coordinates: m, ft (international foot) or us-ft (US survey foot).
    /// Default: the units the file states, metres if it states none.
    #[arg(long, value_parser = parse_units)]
    units: Option<Units>,
    /// An actor route: NAME=x1,y1;x2,y2;... in world metres from the grid's south-west corner,
    /// or NAME=FILE.geojson with a LineString in the input's coordinates. Repeatable.
    #[arg(long = "route", value_name = "NAME=POINTS|NAME=FILE")]
    routes: Vec<String>,
    /// Half-width of the ground filter's window, metres, for clouds without ground classes and
    /// for rasters: anything narrower than about twice this stands out as an obstacle.
    #[arg(long, default_value_t = 15.0)]
    ground_window: f64,
    /// Where the world's south-west corner at height 0 lies on Earth, `LAT,LON,ALT` (WGS84
    /// degrees, metres above mean sea level): written as the world's `[geo]` table, which
    /// `fly` needs to map GPS positions to the map.
    #[arg(long, value_name = "LAT,LON,ALT", value_parser = parse_origin)]
    origin: Option<cinedrone_world::GeoRef>,
}

fn parse_origin(s: &str) -> Result<cinedrone_world::GeoRef, String> {
    cinedrone_world::GeoRef::parse(s).map_err(|e| e.to_string())
}

fn parse_units(s: &str) -> Result<Units, String> {
    s.parse()
}

pub fn run(a: ImportArgs) -> Result<()> {
    let name = world_file_stem(&a.out);
    let out_name = a.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if !out_name.ends_with(".toml") || name.is_empty() {
        bail!("--out {}: must be a DIR/NAME.world.toml path", a.out.display());
    }
    // Check the input type before any work, so a typo fails at once.
    SourceFormat::from_path(&a.input)?;
    let routes = a.routes.iter().map(|r| parse_route_arg(r)).collect::<Result<Vec<_>, _>>()?;
    let opts = ImportOptions { cell: a.cell, units: a.units, routes, ground_window_m: a.ground_window, name: Some(name.clone()), origin: a.origin, ..Default::default() };
    let large = std::fs::metadata(&a.input).map(|m| m.len() >= PROGRESS_MIN_BYTES).unwrap_or(false);
    let mut bar: Option<ProgressBar> = None;
    let mut on_progress = |done: u64, total: u64| {
        if large && total > 1 {
            bar.get_or_insert_with(|| progress(total, "import")).set_position(done);
        }
    };
    // The import errors name the input file and the problem already: no extra context.
    let imported = import_with_progress(&a.input, &opts, &mut on_progress);
    if let Some(b) = bar.take() {
        b.finish_and_clear();
    }
    let imported = imported?;
    for w in &imported.report.warnings {
        eprintln!("warning: {}: {w}", a.input.display());
    }
    cinedrone_world::file::save(&imported.world, &a.out)?;
    let png = map_path(&a.out, &name);
    let title = format!("{} (imported from {}, {} m cells)", imported.world.name, a.input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), imported.world.map.cell());
    let map_opts = MapOptions { route: None, episode: None, occluded_threshold: 0.5, title };
    if let Err(e) = draw_map(&imported.world, &map_opts, &png) {
        // An import is its world and its map: without the map, the world goes too, so a
        // failed import leaves nothing behind.
        remove_world_files(&a.out);
        return Err(anyhow::Error::new(e).context(format!("drawing the map to {}", png.display())));
    }
    eprintln!("imported {} -> {} (map {}): {}", a.input.display(), a.out.display(), png.display(), imported.summary());
    Ok(())
}

/// `DIR/NAME.png` beside `DIR/NAME.world.toml`.
fn map_path(out: &Path, name: &str) -> PathBuf {
    out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).join(format!("{name}.png"))
}

/// Removes the files [`cinedrone_world::file::save`] wrote for `out`.
fn remove_world_files(out: &Path) {
    let dir = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let stem = world_file_stem(out);
    let _ = std::fs::remove_file(out);
    for f in [format!("{stem}.height.tif"), format!("{stem}.class.tif")] {
        let _ = std::fs::remove_file(dir.join(f));
    }
}
