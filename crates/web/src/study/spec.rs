//! `STUDY/study.toml`: what a study is — its scenes (world, route, episode seed), its
//! policies (label and policy name), and one clip per (scene, policy) with the SHA-256 of
//! its files — and the checks a loaded study passes before anyone is shown a clip.
//!
//! Clip files have opaque names (a hash of the order seed, scene and label), never their
//! policy's, so that a participant who looks at a clip's URL learns nothing about which
//! policy filmed it; their SHA-256 is recorded and checked when the study is served.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The version of the study.toml layout this build reads and writes.
pub const STUDY_VERSION: u32 = 1;

/// The rows of the paper's Table IV, for `paper_row`.
pub const PAPER_ROWS: [&str; 4] = ["hand-crafted", "human", "back", "random"];

/// The paper's Table IV (average, then scenes 1–5), in the order of [`PAPER_ROWS`].
pub const PAPER_TABLE: [[f64; 6]; 4] = [[8.2, 10.0, 5.3, 9.3, 7.7, 8.7], [7.1, 5.0, 9.0, 6.0, 7.7, 8.0], [3.8, 4.0, 4.7, 4.3, 4.0, 2.0], [0.9, 1.0, 1.0, 0.3, 0.7, 1.3]];

/// A bad study file: the file, the field and the reason, printed as `FILE: FIELD: reason`.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct SpecError {
    pub file: String,
    pub field: String,
    pub reason: String,
}

/// The whole of `study.toml`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    pub study: StudyMeta,
    pub policies: Vec<PolicySpec>,
    pub scenes: Vec<SceneSpec>,
    pub clips: Vec<ClipSpec>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StudyMeta {
    /// Layout version ([`STUDY_VERSION`]).
    pub version: u32,
    /// Length of each clip in seconds.
    pub duration_s: f64,
    /// Frame rate of the clips.
    pub fps: f64,
    /// Seed of the clip orders shown to participants.
    pub order_seed: u64,
    /// The cinedrone version that made the study.
    pub made_by: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// Name in the report (never shown to participants).
    pub label: String,
    /// What `--policy` was: a built-in policy name or a trained model directory.
    pub policy: String,
    /// The row of the paper's Table IV this policy stands for, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper_row: Option<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// `s1`, `s2`, ...: the scene's id in the API and the database.
    pub id: String,
    pub world: String,
    pub route: String,
    /// Episode seed (episode 0 of `eval --seed S`, as `film` flies it).
    pub seed: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ClipSpec {
    pub scene: String,
    /// The policy's label.
    pub policy: String,
    /// The MP4, in `STUDY/clips/`.
    pub file: String,
    pub sha256: String,
    /// The poster frame (PNG), in `STUDY/clips/`.
    pub poster: String,
    pub poster_sha256: String,
    pub frames: usize,
    /// The episode's shots, one per decision step.
    pub shots: Vec<String>,
    /// The episode's hand-crafted reward per decision step (the simulated participants' cue).
    pub mean_reward_per_step: f64,
    pub collided: bool,
}

/// A study directory: its spec and where its files are.
#[derive(Clone, Debug)]
pub struct Study {
    pub dir: PathBuf,
    pub spec: StudySpec,
}

/// The file names inside a study directory.
pub const SPEC_FILE: &str = "study.toml";
pub const DB_FILE: &str = "study.sqlite";
pub const CLIP_DIR: &str = "clips";

/// Hex SHA-256 of a byte string.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The blind label of the clip shown at `position` (0 → `A`).
pub fn blind_label(position: usize) -> String {
    assert!(position < 26, "at most 26 clips per scene");
    char::from(b'A' + position as u8).to_string()
}

fn valid_label(s: &str) -> bool {
    !s.is_empty() && s.len() <= 40 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.()".contains(&b))
}

fn plain_file_name(s: &str) -> bool {
    !s.is_empty() && !s.starts_with('.') && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-' || b == b'_')
}

impl StudySpec {
    /// Checks the spec's own consistency; `file` names it in errors.
    pub fn validate(&self, file: &str) -> Result<(), SpecError> {
        let err = |field: &str, reason: String| SpecError { file: file.into(), field: field.into(), reason };
        if self.study.version != STUDY_VERSION {
            return Err(err("study.version", format!("this build reads version {STUDY_VERSION}, not {}", self.study.version)));
        }
        if !(self.study.duration_s.is_finite() && self.study.duration_s > 0.0) {
            return Err(err("study.duration_s", "must be a number of seconds > 0".into()));
        }
        if !(self.study.fps.is_finite() && self.study.fps > 0.0) {
            return Err(err("study.fps", "must be > 0".into()));
        }
        if !(2..=26).contains(&self.policies.len()) {
            return Err(err("policies", format!("a study compares 2 to 26 policies, not {}", self.policies.len())));
        }
        let mut labels = HashSet::new();
        for (i, p) in self.policies.iter().enumerate() {
            if !valid_label(&p.label) {
                return Err(err(&format!("policies[{i}].label"), format!("'{}' must be 1-40 characters of letters, digits and -_.()", p.label)));
            }
            if !labels.insert(p.label.as_str()) {
                return Err(err(&format!("policies[{i}].label"), format!("'{}' appears twice", p.label)));
            }
            if let Some(r) = &p.paper_row
                && !PAPER_ROWS.contains(&r.as_str())
            {
                return Err(err(&format!("policies[{i}].paper_row"), format!("'{r}' is not one of {}", PAPER_ROWS.join(", "))));
            }
        }
        if self.scenes.is_empty() {
            return Err(err("scenes", "a study needs at least one scene".into()));
        }
        let mut ids = HashSet::new();
        for (i, s) in self.scenes.iter().enumerate() {
            if !valid_label(&s.id) || !ids.insert(s.id.as_str()) {
                return Err(err(&format!("scenes[{i}].id"), format!("'{}' must be a unique name of letters, digits and -_.()", s.id)));
            }
        }
        let mut seen = HashSet::new();
        let mut files = HashSet::new();
        for (i, c) in self.clips.iter().enumerate() {
            if !ids.contains(c.scene.as_str()) {
                return Err(err(&format!("clips[{i}].scene"), format!("'{}' is not a scene of the study", c.scene)));
            }
            if !labels.contains(c.policy.as_str()) {
                return Err(err(&format!("clips[{i}].policy"), format!("'{}' is not a policy label of the study", c.policy)));
            }
            if !seen.insert((c.scene.as_str(), c.policy.as_str())) {
                return Err(err(&format!("clips[{i}]"), format!("a second clip of scene '{}' and policy '{}'", c.scene, c.policy)));
            }
            for (field, name) in [("file", &c.file), ("poster", &c.poster)] {
                if !plain_file_name(name) || !files.insert(name.as_str()) {
                    return Err(err(&format!("clips[{i}].{field}"), format!("'{name}' must be a unique plain file name inside {CLIP_DIR}/")));
                }
            }
        }
        if seen.len() != self.scenes.len() * self.policies.len() {
            return Err(err("clips", format!("needs one clip per scene and policy ({} × {}), has {}", self.scenes.len(), self.policies.len(), seen.len())));
        }
        Ok(())
    }

    /// The clip of `scene` by the policy labelled `policy`.
    pub fn clip(&self, scene: &str, policy: &str) -> Option<&ClipSpec> {
        self.clips.iter().find(|c| c.scene == scene && c.policy == policy)
    }

    /// The scene with id `id`.
    pub fn scene(&self, id: &str) -> Option<&SceneSpec> {
        self.scenes.iter().find(|s| s.id == id)
    }

    /// Whether the policies are the paper's four rows, each once.
    pub fn is_paper_set(&self) -> bool {
        let rows: HashSet<&str> = self.policies.iter().filter_map(|p| p.paper_row.as_deref()).collect();
        self.policies.len() == 4 && rows.len() == 4
    }
}

impl Study {
    /// Loads `DIR/study.toml` and checks it; with `verify`, also that every clip file is there
    /// with the hash the spec records.
    pub fn open(dir: &Path, verify: bool) -> Result<Study, SpecError> {
        let path = dir.join(SPEC_FILE);
        let file = path.display().to_string();
        let err = |field: &str, reason: String| SpecError { file: file.clone(), field: field.into(), reason };
        let text = std::fs::read_to_string(&path).map_err(|e| err("file", format!("cannot read: {e} (is {} a study made by `cinedrone study make`?)", dir.display())))?;
        let spec: StudySpec = cinedrone_world::file::from_toml(&text).map_err(|(field, reason)| err(&field, reason))?;
        spec.validate(&file)?;
        let study = Study { dir: dir.to_path_buf(), spec };
        if verify {
            for (i, c) in study.spec.clips.iter().enumerate() {
                for (field, name, hash) in [("sha256", &c.file, &c.sha256), ("poster_sha256", &c.poster, &c.poster_sha256)] {
                    let p = study.clip_path(name);
                    let bytes = std::fs::read(&p).map_err(|e| SpecError { file: p.display().to_string(), field: "file".into(), reason: format!("cannot read: {e}") })?;
                    if &sha256_hex(&bytes) != hash {
                        return Err(err(&format!("clips[{i}].{field}"), format!("{} has changed since the study was made", p.display())));
                    }
                }
            }
        }
        Ok(study)
    }

    /// Where a clip or poster file of the study lives.
    pub fn clip_path(&self, name: &str) -> PathBuf {
        self.dir.join(CLIP_DIR).join(name)
    }

    /// The study's database file.
    pub fn db_path(&self) -> PathBuf {
        self.dir.join(DB_FILE)
    }

    /// The served files: name → (path, content type). Only these names are served, so no
    /// request path can reach outside the clip folder.
    pub fn served_files(&self) -> HashMap<String, (PathBuf, &'static str)> {
        let mut m = HashMap::new();
        for c in &self.spec.clips {
            m.insert(c.file.clone(), (self.clip_path(&c.file), "video/mp4"));
            m.insert(c.poster.clone(), (self.clip_path(&c.poster), "image/png"));
        }
        m
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid spec of `scenes` scenes and the given policy labels (files need not exist).
    pub fn spec(scenes: usize, labels: &[&str]) -> StudySpec {
        let policies = labels.iter().map(|l| PolicySpec { label: l.to_string(), policy: l.to_string(), paper_row: None }).collect();
        let scenes: Vec<SceneSpec> = (1..=scenes).map(|i| SceneSpec { id: format!("s{i}"), world: "blockworld-test1".into(), route: "path".into(), seed: i as u64 }).collect();
        let mut clips = vec![];
        for s in &scenes {
            for l in labels {
                clips.push(ClipSpec {
                    scene: s.id.clone(),
                    policy: l.to_string(),
                    file: format!("{}-{l}.mp4", s.id),
                    sha256: "0".into(),
                    poster: format!("{}-{l}.png", s.id),
                    poster_sha256: "0".into(),
                    frames: 1,
                    shots: vec!["back".into()],
                    mean_reward_per_step: 0.5,
                    collided: false,
                });
            }
        }
        StudySpec { study: StudyMeta { version: STUDY_VERSION, duration_s: 30.0, fps: 15.0, order_seed: 0, made_by: "test".into() }, policies, scenes, clips }
    }

    #[test]
    fn spec_round_trips_and_validates() {
        let s = spec(2, &["hc", "back"]);
        s.validate("t").unwrap();
        let text = toml::to_string(&s).unwrap();
        assert_eq!(toml::from_str::<StudySpec>(&text).unwrap(), s);
        let mut bad = s.clone();
        bad.clips.pop();
        assert!(bad.validate("t").unwrap_err().to_string().starts_with("t: clips"));
        let mut bad = s.clone();
        bad.clips[0].file = "../x.mp4".into();
        assert_eq!(bad.validate("t").unwrap_err().field, "clips[0].file");
        let mut bad = s.clone();
        bad.policies[1].label = "hc".into();
        assert_eq!(bad.validate("t").unwrap_err().field, "policies[1].label");
        let mut bad = s;
        bad.policies[0].paper_row = Some("humans".into());
        assert_eq!(bad.validate("t").unwrap_err().field, "policies[0].paper_row");
        assert_eq!(blind_label(0), "A");
        assert_eq!(blind_label(3), "D");
    }
}
