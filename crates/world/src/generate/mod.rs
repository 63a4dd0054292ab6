//! Built-in worlds of `SPEC.md` "Worlds", each generated deterministically from a fixed seed:
//! the same name always gives the same height map and routes, bit for bit.

mod bigmap;
mod blockworld;
mod neighborhood;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{World, WorldError};

/// A built-in world: its name, seed and one-line description.
pub struct Builtin {
    /// Name given to `--world`.
    pub name: &'static str,
    /// Generator seed (fixed: the world is part of the benchmark).
    pub seed: u64,
    /// What the world is.
    pub description: &'static str,
}

/// Every built-in world, in the order `cinedrone worlds` lists them.
pub const BUILTINS: [Builtin; 6] = [
    Builtin { name: "blockworld-train", seed: 11, description: "straight walking path with blocks (2-15 m) alternating left and right; the paper's training map" },
    Builtin { name: "blockworld-test1", seed: 12, description: "block world test map 1: another layout of blocks along a straight path" },
    Builtin { name: "blockworld-test2", seed: 13, description: "block world test map 2: blocks along a path with two bends" },
    Builtin { name: "blockworld-val", seed: 14, description: "block world validation map: a fourth layout of blocks along a straight path, for choosing hyper-parameters (never a test map)" },
    Builtin { name: "bigmap", seed: 21, description: "480 x 160 m: city-like block section, two rows of lean pillars, three rows of hills" },
    Builtin { name: "neighborhood", seed: 31, description: "suburban streets with gable-roofed houses, trees, bushes and parked cars (0.5 m cells)" },
];

/// Names of the built-in worlds.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTINS.iter().map(|b| b.name).collect()
}

/// Generates the built-in world `name`, or `NAME@SEED`: the generator of the built-in NAME
/// with another seed, a fresh world of the same kind that no policy has seen (e.g.
/// `neighborhood@2026`).
pub fn builtin(name: &str) -> Result<World, WorldError> {
    let unknown = || WorldError::UnknownWorld { name: name.to_string(), valid: builtin_names().join(", ") + ", or NAME@SEED for a fresh layout" };
    let (base, seed) = match name.split_once('@') {
        Some((base, seed)) => (base, Some(seed.parse::<u64>().map_err(|_| unknown())?)),
        None => (name, None),
    };
    let b = BUILTINS.iter().find(|b| b.name == base).ok_or_else(unknown)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed.unwrap_or(b.seed));
    let (map, routes) = match base {
        "blockworld-train" => blockworld::generate(&mut rng, false),
        "blockworld-test1" => blockworld::generate(&mut rng, false),
        "blockworld-test2" => blockworld::generate(&mut rng, true),
        "blockworld-val" => blockworld::generate(&mut rng, false),
        "bigmap" => bigmap::generate(&mut rng),
        "neighborhood" => neighborhood::generate(&mut rng),
        _ => unreachable!("every BUILTINS entry has a generator"),
    };
    let map = std::sync::Arc::new(map);
    let world = match seed {
        Some(seed) => World { name: name.to_string(), description: format!("{} generator with seed {seed} (a fresh layout)", b.name), map, routes, geo: None },
        None => World { name: b.name.to_string(), description: b.description.to_string(), map, routes, geo: None },
    };
    world.check_routes()?;
    Ok(world)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_generates_with_valid_routes() {
        for b in &BUILTINS {
            let w = builtin(b.name).unwrap_or_else(|e| panic!("{}: {e}", b.name));
            assert!(w.map.max_height() > 1.0, "{}", b.name);
            assert!(!w.routes.is_empty());
        }
    }

    #[test]
    fn a_seed_suffix_gives_a_fresh_layout_of_the_same_kind() {
        let fresh = builtin("neighborhood@2026").unwrap();
        let base = builtin("neighborhood").unwrap();
        assert_eq!(fresh.name, "neighborhood@2026");
        assert_eq!(fresh.route_names(), base.route_names());
        assert_ne!(fresh.map, base.map);
        assert_eq!(fresh, builtin("neighborhood@2026").unwrap());
        assert!(builtin("neighborhood@x").is_err());
        assert!(builtin("atlantis@3").is_err());
    }

    #[test]
    fn generation_is_deterministic() {
        let a = builtin("bigmap").unwrap();
        let b = builtin("bigmap").unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn routes_match_the_spec() {
        let names = |w: &str| builtin(w).unwrap().route_names();
        assert_eq!(names("blockworld-train"), ["path", "roam"]);
        assert_eq!(names("bigmap"), ["block", "long", "mountain", "pillar", "roam"]);
        assert_eq!(names("neighborhood"), ["test", "train", "roam"]);
    }
}
