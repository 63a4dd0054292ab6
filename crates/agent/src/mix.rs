//! Training across many worlds (the `[mix]` table, issue 25): instead of one world and route
//! for the whole run, every `switch_every_episodes` episodes the run flies a world and route
//! drawn from a list of generators and seed ranges, so the policy sees hundreds of layouts and
//! cannot learn one map by heart.
//!
//! An entry is `NAME`, `NAME@SEED` or `NAME@LO-HI` (a generated layout of the built-in
//! generator NAME, its generator seed drawn uniformly from LO..=HI), optionally followed by
//! `:ROUTE` or `:ROUTE|ROUTE|...`; without routes, any of the world's routes, `roam` included.
//! The draw for a slot of episodes is a pure function of the run's seed and the slot, so a
//! resumed run flies the same worlds as an uninterrupted one.
//!
//! Generator seeds from [`HELD_OUT_SEEDS`] up are refused: they are kept for the held-out
//! suite (1000–1999) and for checks outside the project (2000 up), so no training run can
//! see the worlds its evaluation is scored on.

use cinedrone_sim::ConfigError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The first generator seed training may not use.
pub const HELD_OUT_SEEDS: u64 = 1000;

/// The `[mix]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MixConfig {
    /// The worlds to draw from, e.g. `["neighborhood@0-899", "bigmap@0-899:block|roam"]`
    /// (default [], which trains on the run's one world and route, as the paper).
    pub worlds: Vec<String>,
    /// Episodes flown on one drawn world before the next is drawn (default 10).
    pub switch_every_episodes: u64,
}

impl Default for MixConfig {
    fn default() -> Self {
        MixConfig { worlds: vec![], switch_every_episodes: 10 }
    }
}

/// One parsed entry of `[mix] worlds`.
#[derive(Clone, Debug, PartialEq)]
pub struct MixEntry {
    /// The built-in generator.
    pub base: String,
    /// Generator seeds to draw from (inclusive), or `None` for the built-in layout itself.
    pub seeds: Option<(u64, u64)>,
    /// Routes to draw from; empty for any of the world's routes.
    pub routes: Vec<String>,
}

impl MixEntry {
    /// Parses `NAME[@SEED|@LO-HI][:ROUTE|ROUTE...]`.
    pub fn parse(s: &str) -> Result<MixEntry, String> {
        let (world, routes) = match s.split_once(':') {
            Some((w, r)) => (w, r.split('|').map(|r| r.trim().to_string()).collect::<Vec<_>>()),
            None => (s, vec![]),
        };
        if routes.iter().any(String::is_empty) {
            return Err(format!("'{s}': an empty route name"));
        }
        let (base, seeds) = match world.split_once('@') {
            None => (world.trim(), None),
            Some((b, range)) => {
                let num = |x: &str| x.trim().parse::<u64>().map_err(|_| format!("'{s}': '{x}' is not a generator seed"));
                let (lo, hi) = match range.split_once('-') {
                    Some((lo, hi)) => (num(lo)?, num(hi)?),
                    None => (num(range)?, num(range)?),
                };
                if lo > hi {
                    return Err(format!("'{s}': the seed range {lo}-{hi} is empty"));
                }
                if hi >= HELD_OUT_SEEDS {
                    return Err(format!("'{s}': generator seeds from {HELD_OUT_SEEDS} up are held out (1000-1999 for the held-out suite, 2000 up for checks outside the project); train on 0-999"));
                }
                (b.trim(), Some((lo, hi)))
            }
        };
        if !cinedrone_world::generate::builtin_names().contains(&base) {
            return Err(format!("'{s}': unknown generator '{base}' (one of {})", cinedrone_world::generate::builtin_names().join(", ")));
        }
        Ok(MixEntry { base: base.to_string(), seeds, routes })
    }
}

impl MixConfig {
    /// Whether the run trains on a mix (else on its one world and route).
    pub fn is_on(&self) -> bool {
        !self.worlds.is_empty()
    }

    /// Checks every entry; errors name the field as `mix.FIELD`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field: String, reason: String| Err(ConfigError { path: None, field: format!("mix.{field}"), reason });
        if self.switch_every_episodes == 0 {
            return err("switch_every_episodes".into(), "must be at least 1".into());
        }
        for (i, w) in self.worlds.iter().enumerate() {
            if let Err(e) = MixEntry::parse(w) {
                return err(format!("worlds[{i}]"), e);
            }
        }
        Ok(())
    }

    /// The slot of episodes `episode` (from 0) belongs to.
    pub fn slot(&self, episode: u64) -> u64 {
        episode / self.switch_every_episodes
    }

    /// The world (`NAME` or `NAME@SEED`) and the route entry of slot `slot` draws, for a run
    /// of seed `run_seed`; `None` for the route means "any of the world's routes", drawn by
    /// [`MixConfig::pick_route`] once the world is built.
    pub fn pick(&self, run_seed: u64, slot: u64) -> (String, Draw) {
        let entries: Vec<MixEntry> = self.worlds.iter().map(|w| MixEntry::parse(w).expect("validated")).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(run_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ slot.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ 0x006D_6978);
        let e = &entries[rng.random_range(0..entries.len())];
        let world = match e.seeds {
            None => e.base.clone(),
            Some((lo, hi)) => format!("{}@{}", e.base, rng.random_range(lo..=hi)),
        };
        (world, Draw { routes: e.routes.clone(), u: rng.random() })
    }
}

/// The route part of a draw: chosen among `routes`, or among the world's own routes when
/// empty, by the uniform number `u` drawn with the world.
#[derive(Clone, Debug, PartialEq)]
pub struct Draw {
    /// The entry's routes (empty: any of the world's).
    pub routes: Vec<String>,
    /// A uniform number in [0, 1).
    pub u: f64,
}

impl Draw {
    /// The route, given the world's route names.
    pub fn route(&self, world_routes: &[String]) -> String {
        let from = if self.routes.is_empty() { world_routes } else { &self.routes };
        from[((self.u * from.len() as f64) as usize).min(from.len() - 1)].clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_parse_and_held_out_seeds_are_refused() {
        assert_eq!(MixEntry::parse("neighborhood@0-899").unwrap(), MixEntry { base: "neighborhood".into(), seeds: Some((0, 899)), routes: vec![] });
        assert_eq!(MixEntry::parse("bigmap@7:block|roam").unwrap(), MixEntry { base: "bigmap".into(), seeds: Some((7, 7)), routes: vec!["block".into(), "roam".into()] });
        assert_eq!(MixEntry::parse("blockworld-train:path").unwrap().seeds, None);
        for (bad, why) in [("neighborhood@0-1000", "held out"), ("bigmap@2026", "held out"), ("atlantis@3", "unknown generator"), ("bigmap@9-3", "empty"), ("bigmap@x", "not a generator seed"), ("bigmap@1:", "empty route")] {
            let e = MixEntry::parse(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
        let c = MixConfig { worlds: vec!["bigmap@0-9".into(), "neighborhood@1500".into()], ..Default::default() };
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, "mix.worlds[1]");
    }

    #[test]
    fn draws_are_a_function_of_seed_and_slot_and_cover_the_ranges() {
        let c = MixConfig { worlds: vec!["bigmap@0-999".into(), "neighborhood@5:roam".into()], switch_every_episodes: 4 };
        assert_eq!((c.slot(3), c.slot(4)), (0, 1));
        assert_eq!(c.pick(3, 17), c.pick(3, 17));
        let draws: Vec<(String, Draw)> = (0..200).map(|s| c.pick(3, s)).collect();
        let bigmaps = draws.iter().filter(|(w, _)| w.starts_with("bigmap@")).count();
        assert!((70..130).contains(&bigmaps), "{bigmaps} of 200");
        assert!(draws.iter().filter(|(w, _)| w == "neighborhood@5").all(|(_, d)| d.route(&["test".into(), "roam".into()]) == "roam"));
        let seeds: std::collections::HashSet<&String> = draws.iter().map(|(w, _)| w).collect();
        assert!(seeds.len() > 60, "fresh layouts: {}", seeds.len());
        assert_ne!(c.pick(4, 17), c.pick(3, 17));
        let any = Draw { routes: vec![], u: 0.99 };
        assert_eq!(any.route(&["a".into(), "b".into(), "roam".into()]), "roam");
    }
}
