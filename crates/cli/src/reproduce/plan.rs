//! The plan of `reproduce`: which trainings, evaluations, maps and clips the tables need,
//! at which scale, each a job with its place in the cache.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;

use super::cache::{Cache, code_version, file_digest, world_digest};
use super::runner::Job;
use super::{FRESH_WORLD, ReproduceArgs};

/// Episodes of each part of the run.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scale {
    /// Table I training episodes (the paper: 300).
    pub block_train: u64,
    /// Table II training episodes per bigmap route (the paper: 1000–2000).
    pub bigmap_train: u64,
    /// Table III: neighborhood `train` route (the paper: 500).
    pub hood_train: u64,
    /// Table III: neighborhood `roam` (the paper: 2000).
    pub hood_roam: u64,
    /// Evaluation episodes per cell.
    pub eval: usize,
    /// Oracle episodes per map (the first `oracle` of the evaluation's episodes).
    pub oracle: usize,
    /// MP4 clips in the report.
    pub clips: usize,
    /// Episodes per point of the reward curves.
    pub curve_bin: usize,
    /// Training episodes of the `generalist` preset (its own: 3000).
    #[serde(default)]
    pub general_train: u64,
    /// Episodes per cell and evaluation seed of the held-out suite (issue 25: 50).
    #[serde(default)]
    pub suite_eval: usize,
    /// Evaluation seeds of the held-out suite (`--eval-seed` and the ones after it).
    #[serde(default)]
    pub suite_seeds: usize,
}

impl Scale {
    /// The scale of a run with these flags.
    pub fn of(a: &ReproduceArgs) -> Scale {
        if a.smoke {
            Scale { block_train: 2, bigmap_train: 2, hood_train: 2, hood_roam: 2, eval: 2, oracle: 1, clips: 0, curve_bin: 1, general_train: 2, suite_eval: 1, suite_seeds: 1 }
        } else if a.quick {
            Scale { block_train: 100, bigmap_train: 200, hood_train: 100, hood_roam: 200, eval: 20, oracle: 4, clips: 1, curve_bin: 10, general_train: 300, suite_eval: 4, suite_seeds: 1 }
        } else {
            Scale { block_train: 300, bigmap_train: 1500, hood_train: 500, hood_roam: 2000, eval: 100, oracle: 20, clips: 3, curve_bin: 30, general_train: crate::train::GENERALIST_EPISODES, suite_eval: 50, suite_seeds: 2 }
        }
    }
}

/// A trained policy of the run.
#[derive(Clone, Debug)]
pub struct Trained {
    /// Training world.
    pub world: String,
    /// Training route.
    pub route: String,
    /// Training seed.
    pub seed: u64,
    /// Training episodes.
    pub episodes: u64,
    /// The run directory (in the cache).
    pub dir: PathBuf,
}

impl Trained {
    /// The policy argument of an evaluation, and the policy name in its record.
    pub fn policy(&self) -> String {
        self.dir.display().to_string()
    }
}

/// Everything the run builds, before it is run.
pub struct Plan {
    pub cache: Cache,
    pub eval_seed: u64,
    pub scale: Scale,
    pub configs: BTreeMap<String, String>,
    pub trainings: Vec<Job>,
    pub later: Vec<Job>,
    /// Table I policies per seed; Tables II/III per (world, route).
    pub block: Vec<Trained>,
    pub bigmap: BTreeMap<String, Trained>,
    pub hood: BTreeMap<String, Trained>,
    /// The `generalist` preset's policy (trained on the first seed).
    pub generalist: Trained,
    /// The held-out suite's result file (`cinedrone suite --out`), and the policies it scores.
    pub suite: PathBuf,
    pub suite_policies: Vec<String>,
    /// Evaluations: (world, route, planner, "main" or "oracle") → record file.
    pub evals: BTreeMap<(String, String, String, &'static str), PathBuf>,
    /// The Autzen world file, if there is one to use, and how it was found.
    pub autzen: Option<PathBuf>,
    pub autzen_note: String,
    pub maps: Vec<(String, PathBuf)>,
    pub clips: Vec<(String, PathBuf)>,
    /// Digests of the world files evaluations read that are not outputs of the run itself
    /// (whose paths already carry the digest of what they were made from).
    pub world_digests: BTreeMap<String, String>,
}

fn s(x: impl ToString) -> String {
    x.to_string()
}

/// The training config of a run of `episodes` episodes: ε decays over half of them for the
/// long runs, with an update round every 5 episodes (the bigmap runs of docs/results.md);
/// the defaults (ε over 150 episodes, a round after every episode) for 300 or fewer.
fn train_config(episodes: u64) -> Option<String> {
    (episodes > 300).then(|| format!("# cinedrone reproduce: a long training run\n[agent]\nepsilon_decay_episodes = {}\nupdate_every_episodes = 5\n", episodes / 2))
}

impl Plan {
    /// The plan of a run with flags `a` into `out`, its jobs run by the binary `exe`.
    pub fn new(a: &ReproduceArgs, out: &Path, exe: &Path) -> Result<Plan> {
        let scale = Scale::of(a);
        let cache = Cache { root: out.join("cache"), version: code_version(exe)? };
        let seeds: Vec<u64> = if a.quick || a.smoke { a.seeds.iter().take(1).copied().collect() } else { a.seeds.clone() };
        anyhow::ensure!(!seeds.is_empty(), "--seeds: give at least one seed");
        let first = seeds[0];
        let mut p = Plan {
            cache,
            eval_seed: a.eval_seed,
            scale,
            configs: BTreeMap::new(),
            trainings: vec![],
            later: vec![],
            block: vec![],
            bigmap: BTreeMap::new(),
            hood: BTreeMap::new(),
            generalist: Trained { world: String::new(), route: String::new(), seed: first, episodes: 0, dir: PathBuf::new() },
            suite: PathBuf::new(),
            suite_policies: vec![],
            evals: BTreeMap::new(),
            autzen: None,
            autzen_note: String::new(),
            maps: vec![],
            clips: vec![],
            world_digests: BTreeMap::new(),
        };

        // Trainings.
        for &seed in &seeds {
            let t = p.train("blockworld-train", "path", scale.block_train, seed)?;
            p.block.push(t);
        }
        for route in ["mountain", "block", "pillar", "long"] {
            let t = p.train("bigmap", route, scale.bigmap_train, first)?;
            p.bigmap.insert(route.to_string(), t);
        }
        let t = p.train("neighborhood", "train", scale.hood_train, first)?;
        p.hood.insert("train".into(), t);
        let t = p.train("neighborhood", "roam", scale.hood_roam, first)?;
        p.hood.insert("roam".into(), t);
        // The generalising director (issue 25): `train --preset generalist`.
        let args = vec![s("train"), s("--preset"), s("generalist"), s("--episodes"), scale.general_train.to_string(), s("--seed"), first.to_string()];
        let dir = p.cache.path("train", &format!("generalist-e{}-s{first}", scale.general_train), &args, Some(crate::train::preset("generalist")?.config), &[], "");
        let mut full = args;
        full.extend([s("--out"), dir.display().to_string()]);
        p.trainings.push(Job { name: format!("train generalist s{first}"), args: full, out: dir.clone(), is_dir: true });
        p.generalist = Trained { world: "generalist".into(), route: "mix".into(), seed: first, episodes: scale.general_train, dir };

        // The Autzen world: imported from the shared LiDAR file, else the one in docs/.
        let las = a.autzen.clone().or_else(|| ["../shared/data/autzen/autzen_trim.las", "shared/data/autzen/autzen_trim.las"].iter().map(PathBuf::from).find(|p| p.is_file()));
        if let Some(las) = las {
            anyhow::ensure!(las.is_file(), "--autzen: {}: no such file", las.display());
            // Keyed by the file's contents: a different file at the same path imports again.
            let digest = file_digest(&las)?;
            let dir = p.cache.path("worlds", "autzen", &[las.display().to_string()], None, &[digest], "");
            let file = dir.join("autzen.world.toml");
            p.trainings.push(Job { name: "import autzen".into(), args: vec![s("import"), las.display().to_string(), s("--out"), file.display().to_string(), s("--cell"), s("1")], out: file.clone(), is_dir: false });
            p.autzen_note = format!("imported from {} at 1 m cells", las.display());
            p.autzen = Some(file);
        } else if Path::new("docs/autzen/autzen.world.toml").is_file() {
            let file = PathBuf::from("docs/autzen/autzen.world.toml");
            // Evaluations on it are keyed by its contents and its rasters', not its path.
            p.world_digests.insert(file.display().to_string(), world_digest(&file)?);
            p.autzen = Some(file);
            p.autzen_note = "docs/autzen/autzen.world.toml (no LiDAR file found to import)".into();
        } else {
            p.autzen_note = "left out: no Autzen LiDAR file (--autzen) and no docs/autzen world".into();
            // The default paths are relative to where the command runs, so a run started
            // elsewhere would drop Autzen's cells with only the report saying so.
            eprintln!(
                "warning: Autzen is left out of this run: no ../shared/data/autzen/autzen_trim.las or shared/data/autzen/autzen_trim.las from {}, and no docs/autzen world; run from the repository root or pass --autzen FILE",
                std::env::current_dir().map(|d| d.display().to_string()).unwrap_or_else(|_| "here".into())
            );
        }

        // Evaluations. Table I, each planner.
        let block_policies: Vec<String> = p.block.iter().map(|t| t.policy()).collect();
        for world in ["blockworld-train", "blockworld-test1", "blockworld-test2"] {
            for planner in ["chomp", "direct"] {
                let mut pols = vec![s("random"), s("back")];
                pols.extend(block_policies.clone());
                p.eval(world, "path", planner, &pols, scale.eval)?;
                let mut gap = vec![s("oracle")];
                gap.extend(block_policies.clone());
                p.eval(world, "path", planner, &gap, scale.oracle)?;
            }
        }
        // Table II: each route's own policy; the cross-route matrix of the `long` policy.
        let long = p.bigmap["long"].policy();
        for route in ["mountain", "block", "pillar", "long"] {
            let own = p.bigmap[route].policy();
            let mut pols = vec![s("random"), s("back"), own.clone()];
            if route != "long" {
                pols.push(long.clone());
            }
            p.eval("bigmap", route, "chomp", &pols, scale.eval)?;
            p.eval("bigmap", route, "chomp", &[s("oracle"), own], scale.oracle)?;
        }
        // Table III.
        let hood_pols = vec![s("random"), s("back"), long.clone(), p.bigmap["block"].policy(), p.hood["train"].policy(), p.hood["roam"].policy()];
        p.eval("neighborhood", "test", "chomp", &hood_pols, scale.eval)?;
        p.eval("neighborhood", "test", "chomp", &[s("oracle"), p.hood["train"].policy()], scale.oracle)?;
        // Fig. 6 generalisation: worlds no policy trained on.
        let general = vec![s("random"), s("back"), p.block[0].policy(), long.clone(), p.hood["roam"].policy()];
        p.eval("bigmap", "roam", "chomp", &general, scale.eval)?;
        p.eval(FRESH_WORLD, "roam", "chomp", &general, scale.eval)?;
        if let Some(autzen) = p.autzen.clone() {
            p.eval(&autzen.display().to_string(), "roam", "chomp", &general, scale.eval)?;
        }

        // The held-out suite (issue 25): the generalist, the generalist searching guessed
        // futures before each decision (the lookahead director), the paper's block-world
        // policy and the neighborhood roam policy against the oracle, on worlds none of them
        // trained on.
        let suite_seeds: Vec<String> = (0..scale.suite_seeds as u64).map(|k| (a.eval_seed + k).to_string()).collect();
        p.suite_policies = vec![p.generalist.policy(), format!("lookahead:{}", p.generalist.policy()), p.block[0].policy(), p.hood["roam"].policy()];
        let mut args = vec![s("suite"), s("--suite"), s("heldout"), s("--policy"), p.suite_policies.join(","), s("--episodes"), scale.suite_eval.to_string(), s("--seeds"), suite_seeds.join(",")];
        let mut inputs = vec![];
        if let Some(az) = &p.autzen {
            args.extend([s("--world-file"), az.display().to_string()]);
            inputs.extend(p.world_digests.get(&az.display().to_string()).cloned());
        }
        let out = p.cache.path("eval", &format!("suite-heldout-n{}", scale.suite_eval), &args, None, &inputs, ".json");
        let records = p.cache.root.join("suite-records");
        let mut full = args;
        full.extend([s("--cache"), records.display().to_string(), s("--out"), out.display().to_string()]);
        p.later.push(Job { name: "suite heldout".into(), args: full, out: out.clone(), is_dir: false });
        p.suite = out;

        // Maps with trajectories and clips.
        let shows = [("blockworld-test1", "path", p.block[0].dir.clone()), ("bigmap", "pillar", p.bigmap["pillar"].dir.clone()), ("neighborhood", "test", p.hood["train"].dir.clone())];
        for (k, (w, r, pol)) in shows.iter().enumerate() {
            let caption = format!("{w} / {r}, trained policy, seed {}", a.eval_seed);
            let map = p.show_job("map", w, r, pol, a.eval_seed, ".png");
            p.maps.push((caption.clone(), map));
            if k < scale.clips {
                let clip = p.show_job("film", w, r, pol, a.eval_seed, ".mp4");
                p.clips.push((caption, clip));
            }
        }
        Ok(p)
    }

    /// A `map` or `film` job of one episode of `policy` (a trained run directory); its output.
    fn show_job(&mut self, command: &str, world: &str, route: &str, policy: &Path, seed: u64, ext: &str) -> PathBuf {
        let args = vec![s(command), s("--world"), s(world), s("--route"), s(route), s("--policy"), policy.display().to_string(), s("--seed"), seed.to_string()];
        let kind = if command == "map" { "maps" } else { "clips" };
        let out = self.cache.path(kind, &format!("{world}-{route}"), &args, None, &[], ext);
        let mut full = args;
        full.extend([s("--out"), out.display().to_string()]);
        self.later.push(Job { name: format!("{command} {world}/{route}"), args: full, out: out.clone(), is_dir: false });
        out
    }

    fn train(&mut self, world: &str, route: &str, episodes: u64, seed: u64) -> Result<Trained> {
        let cfg = train_config(episodes);
        let mut args = vec![s("train"), s("--world"), s(world), s("--route"), s(route), s("--episodes"), episodes.to_string(), s("--seed"), seed.to_string()];
        let dir = self.cache.path("train", &format!("{world}-{route}-e{episodes}-s{seed}"), &args, cfg.as_deref(), &[], "");
        if let Some(text) = &cfg {
            let file = self.cache.root.join("configs").join(format!("train-e{episodes}.toml"));
            self.configs.insert(file.display().to_string(), text.clone());
            args.extend([s("--config"), file.display().to_string()]);
        }
        args.extend([s("--out"), dir.display().to_string()]);
        self.trainings.push(Job { name: format!("train {world}/{route} s{seed}"), args, out: dir.clone(), is_dir: true });
        Ok(Trained { world: world.into(), route: route.into(), seed, episodes, dir })
    }

    fn eval(&mut self, world: &str, route: &str, planner: &str, policies: &[String], episodes: usize) -> Result<()> {
        let tag = if policies.first().map(String::as_str) == Some("oracle") { "oracle" } else { "main" };
        let args = vec![s("eval"), s("--world"), s(world), s("--route"), s(route), s("--planner"), s(planner), s("--policy"), policies.join(","), s("--episodes"), episodes.to_string(), s("--seed"), self.eval_seed.to_string()];
        let name = Path::new(world).file_stem().and_then(|x| x.to_str()).unwrap_or(world).trim_end_matches(".world").to_string();
        let inputs: Vec<String> = self.world_digests.get(world).cloned().into_iter().collect();
        let out = self.cache.path("eval", &format!("{name}-{route}-{planner}-n{episodes}"), &args, None, &inputs, ".json");
        let mut full = args.clone();
        full.extend([s("--out"), out.display().to_string()]);
        self.later.push(Job { name: format!("eval {name}/{route} {planner} ({} policies)", policies.len()), args: full, out: out.clone(), is_dir: false });
        self.evals.insert((world.to_string(), route.to_string(), planner.to_string(), tag), out);
        Ok(())
    }
}
