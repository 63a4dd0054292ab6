//! `cinedrone worlds`: the built-in worlds with their sizes and routes.

use std::path::PathBuf;

use anyhow::{Context, Result};
use cinedrone_world::generate::{BUILTINS, builtin};
use clap::Args;
use serde::Serialize;

#[derive(Args)]
pub struct WorldsArgs {
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct RouteEntry {
    name: String,
    length_m: Option<f64>,
}

#[derive(Serialize)]
struct WorldEntry {
    name: String,
    description: String,
    width_m: f64,
    depth_m: f64,
    cell_m: f64,
    max_height_m: f64,
    routes: Vec<RouteEntry>,
}

pub fn run(a: WorldsArgs) -> Result<()> {
    let mut worlds = vec![];
    for b in &BUILTINS {
        let w = builtin(b.name)?;
        let routes = w
            .route_names()
            .into_iter()
            .map(|r| {
                let length_m = w.routes.get(&r).map(|x| (x.length() * 10.0).round() / 10.0);
                RouteEntry { name: r, length_m }
            })
            .collect();
        worlds.push(WorldEntry { name: w.name.clone(), description: w.description.clone(), width_m: w.map.width_m(), depth_m: w.map.depth_m(), cell_m: w.map.cell(), max_height_m: (w.map.max_height() * 10.0).round() / 10.0, routes });
    }
    if a.json {
        println!("{}", serde_json::to_string(&serde_json::json!({ "worlds": worlds }))?);
        return Ok(());
    }
    println!("{:<18} {:>11} {:>6}  routes", "world", "size (m)", "cell");
    for w in &worlds {
        let routes: Vec<String> = w
            .routes
            .iter()
            .map(|r| match r.length_m {
                Some(l) => format!("{} ({l:.0} m)", r.name),
                None => r.name.clone(),
            })
            .collect();
        println!("{:<18} {:>11} {:>6}  {}", w.name, format!("{:.0}x{:.0}", w.width_m, w.depth_m), w.cell_m, routes.join(", "));
        println!("{:<18} {}", "", w.description);
    }
    Ok(())
}

#[derive(Args)]
pub struct ExportArgs {
    /// Built-in world name or path to a NAME.world.toml file.
    #[arg(long)]
    world: String,
    /// Output world file (DIR/NAME.world.toml); the rasters go beside it.
    #[arg(long)]
    out: PathBuf,
}

pub fn export(a: ExportArgs) -> Result<()> {
    let w = crate::common::load_world(&a.world)?;
    cinedrone_world::file::save(&w, &a.out).with_context(|| format!("saving {}", a.out.display()))?;
    eprintln!("wrote {} ({} x {} cells of {} m)", a.out.display(), w.map.cols(), w.map.rows(), w.map.cell());
    Ok(())
}
