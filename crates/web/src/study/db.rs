//! `STUDY/study.sqlite`: participants, the clip order each was shown per scene (seeded and
//! recorded), and their rankings and comments. SQLite in WAL mode with `synchronous=FULL`:
//! a ranking is on disk before the server acknowledges it, and one ranking per participant
//! and scene is the table's primary key, not a check that two requests could race past.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;

use super::spec::{Study, blind_label};

/// The longest comment, in characters.
pub const MAX_COMMENT_CHARS: usize = 2000;

/// A database error, naming the file; SQLite's or the system's error is the source.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    /// SQLite failed.
    #[error("{path}")]
    Sqlite {
        /// The database file.
        path: String,
        /// What SQLite said.
        #[source]
        source: rusqlite::Error,
    },
    /// The database file could not be made.
    #[error("{path}")]
    File {
        /// The database file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The database holds something the study does not know.
    #[error("{path}: {reason}")]
    Inconsistent {
        /// The database file.
        path: String,
        /// What does not fit.
        reason: String,
    },
}

/// Why a ranking was refused.
#[derive(Debug)]
pub enum SubmitError {
    /// No such participant or scene: the field and the reason.
    NotFound(&'static str, String),
    /// A field is invalid: the field and the reason (400).
    Invalid(String, String),
    /// The participant has ranked this scene already (409).
    AlreadyRanked,
    /// The database failed.
    Db(DbError),
}

/// One clip as a participant sees it: its blind label and its files.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ShownClip {
    pub label: String,
    /// The policy's label (never sent to participants).
    #[serde(skip)]
    pub policy: String,
    pub file: String,
    pub poster: String,
}

/// The next scene a participant is to rank.
#[derive(Clone, Debug, PartialEq)]
pub struct NextScene {
    pub scene: String,
    /// 1-based position of the scene in the study.
    pub index: usize,
    pub clips: Vec<ShownClip>,
}

/// One stored ranking of one clip.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RankingRow {
    pub participant: String,
    /// Order of the participant's creation (1, 2, ...).
    pub participant_seq: i64,
    pub synthetic: bool,
    pub scene: String,
    pub label: String,
    pub policy: String,
    /// 1 = most pleasing.
    pub rank: f64,
    pub comment: String,
    /// Unix time (s) of the submission.
    pub submitted_at: i64,
}

/// A participant and how far they got.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ParticipantRow {
    pub id: String,
    pub seq: i64,
    pub synthetic: bool,
    pub created_at: i64,
    pub scenes_ranked: usize,
}

/// The open database of a study.
pub struct Db {
    conn: Connection,
    path: String,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS participants (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    created_at INTEGER NOT NULL,
    synthetic INTEGER NOT NULL,
    consent INTEGER NOT NULL,
    order_seed INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS assignments (
    participant TEXT NOT NULL REFERENCES participants(id),
    scene TEXT NOT NULL,
    label TEXT NOT NULL,
    policy TEXT NOT NULL,
    PRIMARY KEY (participant, scene, label)
);
CREATE TABLE IF NOT EXISTS submissions (
    participant TEXT NOT NULL REFERENCES participants(id),
    scene TEXT NOT NULL,
    submitted_at INTEGER NOT NULL,
    PRIMARY KEY (participant, scene)
);
CREATE TABLE IF NOT EXISTS rankings (
    participant TEXT NOT NULL,
    scene TEXT NOT NULL,
    label TEXT NOT NULL,
    policy TEXT NOT NULL,
    rank INTEGER NOT NULL,
    comment TEXT NOT NULL,
    PRIMARY KEY (participant, scene, label),
    FOREIGN KEY (participant, scene) REFERENCES submissions(participant, scene)
);
";

fn now() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs() as i64).unwrap_or(0)
}

/// SplitMix64: spreads (study seed, participant, scene) into independent generator seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The policies in the order participant `seq` sees them in scene `scene_index` (position
/// 0 gets label A): a ChaCha8 shuffle seeded from the study's order seed, the participant's
/// number and the scene, so the same study and participant number give the same orders.
pub fn clip_order(order_seed: u64, seq: i64, scene_index: usize, policies: &[String]) -> Vec<String> {
    let seed = mix(mix(order_seed ^ mix(seq as u64)) ^ scene_index as u64);
    let mut v = policies.to_vec();
    v.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    v
}

impl Db {
    /// Opens (creating if needed) the database at `path`.
    pub fn open(path: &Path) -> Result<Db, DbError> {
        let name = path.display().to_string();
        let e = |source: rusqlite::Error| DbError::Sqlite { path: name.clone(), source };
        crate::auth::create_private_file(path).map_err(|source| DbError::File { path: name.clone(), source })?;
        let conn = Connection::open(path).map_err(e)?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(e)?;
        conn.pragma_update(None, "synchronous", "FULL").map_err(e)?;
        conn.pragma_update(None, "foreign_keys", "ON").map_err(e)?;
        // As a pragma: rusqlite's busy_timeout() links sqlite3_set_clientdata (SQLite 3.44+), newer than
        // some distributions' libsqlite3.
        conn.pragma_update(None, "busy_timeout", 5000).map_err(e)?;
        conn.execute_batch(SCHEMA).map_err(e)?;
        Ok(Db { conn, path: name })
    }

    fn err(&self, source: rusqlite::Error) -> DbError {
        DbError::Sqlite { path: self.path.clone(), source }
    }

    /// A value of the meta table.
    pub fn meta(&self, key: &str) -> Result<Option<String>, DbError> {
        self.conn.query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0)).optional().map_err(|e| self.err(e))
    }

    /// Sets a value of the meta table.
    pub fn set_meta(&self, key: &str, value: &str) -> Result<(), DbError> {
        self.conn.execute("INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET value = excluded.value", params![key, value]).map(|_| ()).map_err(|e| self.err(e))
    }

    /// Registers a participant with a fresh random id and records the clip order of every
    /// scene for them; returns the id.
    pub fn add_participant(&mut self, study: &Study, synthetic: bool, consent: bool) -> Result<String, DbError> {
        let id = crate::auth::random_token();
        let policies: Vec<String> = study.spec.policies.iter().map(|p| p.label.clone()).collect();
        let path = self.path.clone();
        let e = move |source: rusqlite::Error| DbError::Sqlite { path: path.clone(), source };
        let tx = self.conn.transaction().map_err(&e)?;
        tx.execute("INSERT INTO participants (id, created_at, synthetic, consent, order_seed) VALUES (?1, ?2, ?3, ?4, ?5)", params![id, now(), synthetic, consent, study.spec.study.order_seed as i64]).map_err(&e)?;
        let seq = tx.last_insert_rowid();
        for (si, scene) in study.spec.scenes.iter().enumerate() {
            for (pos, policy) in clip_order(study.spec.study.order_seed, seq, si, &policies).iter().enumerate() {
                tx.execute("INSERT INTO assignments (participant, scene, label, policy) VALUES (?1, ?2, ?3, ?4)", params![id, scene.id, blind_label(pos), policy]).map_err(&e)?;
            }
        }
        tx.commit().map_err(&e)?;
        Ok(id)
    }

    /// Whether `id` is a participant.
    pub fn has_participant(&self, id: &str) -> Result<bool, DbError> {
        self.conn.query_row("SELECT 1 FROM participants WHERE id = ?1", [id], |_| Ok(())).optional().map(|o| o.is_some()).map_err(|e| self.err(e))
    }

    /// The clips of `scene` as `participant` sees them, by label.
    pub fn shown(&self, study: &Study, participant: &str, scene: &str) -> Result<Vec<ShownClip>, DbError> {
        let mut st = self.conn.prepare("SELECT label, policy FROM assignments WHERE participant = ?1 AND scene = ?2 ORDER BY label").map_err(|e| self.err(e))?;
        let rows = st.query_map([participant, scene], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?))).map_err(|e| self.err(e))?;
        let mut out = vec![];
        for row in rows {
            let (label, policy) = row.map_err(|e| self.err(e))?;
            let clip = study.spec.clip(scene, &policy).ok_or_else(|| DbError::Inconsistent { path: self.path.clone(), reason: format!("assignment of scene '{scene}' names policy '{policy}', which the study has no clip of") })?;
            out.push(ShownClip { label, policy, file: clip.file.clone(), poster: clip.poster.clone() });
        }
        Ok(out)
    }

    /// The scenes `participant` has ranked.
    pub fn ranked_scenes(&self, participant: &str) -> Result<HashSet<String>, DbError> {
        let mut st = self.conn.prepare("SELECT scene FROM submissions WHERE participant = ?1").map_err(|e| self.err(e))?;
        let rows = st.query_map([participant], |r| r.get::<_, String>(0)).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The first scene (in study order) that `participant` has not ranked, or `None` when
    /// they are done. `Ok(None)` is also what an unknown participant gets: check first.
    pub fn next_scene(&self, study: &Study, participant: &str) -> Result<Option<NextScene>, DbError> {
        let done = self.ranked_scenes(participant)?;
        for (i, s) in study.spec.scenes.iter().enumerate() {
            if !done.contains(&s.id) {
                return Ok(Some(NextScene { scene: s.id.clone(), index: i + 1, clips: self.shown(study, participant, &s.id)? }));
            }
        }
        Ok(None)
    }

    /// Stores one ranking: `order` the labels best first, `comments` by label. Validated in
    /// full before anything is written; committed before it returns.
    pub fn submit(&mut self, study: &Study, participant: &str, scene: &str, order: &[String], comments: &BTreeMap<String, String>) -> Result<(), SubmitError> {
        let dberr = SubmitError::Db;
        if !self.has_participant(participant).map_err(dberr)? {
            return Err(SubmitError::NotFound("participant", format!("no participant '{participant}'")));
        }
        // Participants are created only with consent now; a database from before may hold
        // some without, whose rankings are refused (and left out of every report).
        if !self.consented(participant).map_err(dberr)? {
            return Err(SubmitError::Invalid("participant".into(), "gave no consent: rankings are kept only with consent".into()));
        }
        if study.spec.scene(scene).is_none() {
            return Err(SubmitError::NotFound("scene", format!("no scene '{scene}' in this study")));
        }
        let shown = self.shown(study, participant, scene).map_err(dberr)?;
        let labels: Vec<&str> = shown.iter().map(|c| c.label.as_str()).collect();
        let mut seen = HashSet::new();
        let permutation = order.len() == labels.len() && order.iter().all(|l| labels.contains(&l.as_str()) && seen.insert(l.as_str()));
        if !permutation {
            return Err(SubmitError::Invalid("order".into(), format!("must list each of the scene's labels {} once, best first", labels.join(", "))));
        }
        for (label, text) in comments {
            if !labels.contains(&label.as_str()) {
                return Err(SubmitError::Invalid(format!("comments.{label}"), format!("'{label}' is not a label of this scene ({})", labels.join(", "))));
            }
            let n = text.chars().count();
            if n > MAX_COMMENT_CHARS {
                return Err(SubmitError::Invalid(format!("comments.{label}"), format!("{n} characters, more than {MAX_COMMENT_CHARS}")));
            }
        }
        let path = self.path.clone();
        let e = move |source: rusqlite::Error| SubmitError::Db(DbError::Sqlite { path: path.clone(), source });
        let tx = self.conn.transaction().map_err(&e)?;
        let inserted = tx.execute("INSERT INTO submissions (participant, scene, submitted_at) VALUES (?1, ?2, ?3) ON CONFLICT DO NOTHING", params![participant, scene, now()]).map_err(&e)?;
        if inserted == 0 {
            return Err(SubmitError::AlreadyRanked);
        }
        for (rank, label) in order.iter().enumerate() {
            let policy = &shown.iter().find(|c| &c.label == label).expect("checked above").policy;
            let comment = comments.get(label).map(String::as_str).unwrap_or("");
            tx.execute("INSERT INTO rankings (participant, scene, label, policy, rank, comment) VALUES (?1, ?2, ?3, ?4, ?5, ?6)", params![participant, scene, label, policy, rank as i64 + 1, comment]).map_err(&e)?;
        }
        tx.commit().map_err(&e)
    }

    /// Whether `participant` consented.
    fn consented(&self, participant: &str) -> Result<bool, DbError> {
        self.conn.query_row("SELECT consent FROM participants WHERE id = ?1", [participant], |r| r.get::<_, bool>(0)).map_err(|e| self.err(e))
    }

    /// Every stored ranking of a consenting participant, by participant, scene and rank.
    pub fn rankings(&self) -> Result<Vec<RankingRow>, DbError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT r.participant, p.seq, p.synthetic, r.scene, r.label, r.policy, r.rank, r.comment, s.submitted_at
                 FROM rankings r JOIN participants p ON p.id = r.participant AND p.consent = 1
                 JOIN submissions s ON s.participant = r.participant AND s.scene = r.scene
                 ORDER BY p.seq, r.scene, r.rank",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| {
                Ok(RankingRow { participant: r.get(0)?, participant_seq: r.get(1)?, synthetic: r.get(2)?, scene: r.get(3)?, label: r.get(4)?, policy: r.get(5)?, rank: r.get::<_, i64>(6)? as f64, comment: r.get(7)?, submitted_at: r.get(8)? })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Every participant with the number of scenes ranked.
    pub fn participants(&self) -> Result<Vec<ParticipantRow>, DbError> {
        let mut st = self.conn.prepare("SELECT p.id, p.seq, p.synthetic, p.created_at, (SELECT COUNT(*) FROM submissions s WHERE s.participant = p.id) FROM participants p WHERE p.consent = 1 ORDER BY p.seq").map_err(|e| self.err(e))?;
        let rows = st.query_map([], |r| Ok(ParticipantRow { id: r.get(0)?, seq: r.get(1)?, synthetic: r.get(2)?, created_at: r.get(3)?, scenes_ranked: r.get::<_, i64>(4)? as usize })).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::super::spec::tests::spec;
    use super::*;

    fn setup() -> (tempfile::TempDir, Study, Db) {
        let dir = tempfile::tempdir().unwrap();
        let study = Study { dir: dir.path().to_path_buf(), spec: spec(2, &["hc", "human", "back", "random"]) };
        let db = Db::open(&study.db_path()).unwrap();
        (dir, study, db)
    }

    #[test]
    fn orders_are_seeded_recorded_and_differ() {
        let p: Vec<String> = ["a", "b", "c", "d"].iter().map(|s| s.to_string()).collect();
        assert_eq!(clip_order(7, 1, 0, &p), clip_order(7, 1, 0, &p));
        let orders: HashSet<Vec<String>> = (1..20).map(|seq| clip_order(7, seq, 0, &p)).collect();
        assert!(orders.len() > 5, "orders should vary over participants");
        let (_d, study, mut db) = setup();
        let id = db.add_participant(&study, false, true).unwrap();
        let shown: Vec<String> = db.shown(&study, &id, "s2").unwrap().iter().map(|c| c.policy.clone()).collect();
        let labels: Vec<String> = study.spec.policies.iter().map(|p| p.label.clone()).collect();
        assert_eq!(shown, clip_order(0, 1, 1, &labels));
    }

    #[test]
    fn submit_validates_refuses_twice_and_resumes() {
        let (_d, study, mut db) = setup();
        let id = db.add_participant(&study, false, true).unwrap();
        let order: Vec<String> = ["B", "A", "D", "C"].iter().map(|s| s.to_string()).collect();
        let none = BTreeMap::new();
        assert!(matches!(db.submit(&study, &id, "s1", &order[..3], &none), Err(SubmitError::Invalid(f, _)) if f == "order"));
        let dup: Vec<String> = ["A", "A", "B", "C"].iter().map(|s| s.to_string()).collect();
        assert!(matches!(db.submit(&study, &id, "s1", &dup, &none), Err(SubmitError::Invalid(f, _)) if f == "order"));
        let long = BTreeMap::from([("A".to_string(), "x".repeat(2001))]);
        assert!(matches!(db.submit(&study, &id, "s1", &order, &long), Err(SubmitError::Invalid(f, _)) if f == "comments.A"));
        let bad = BTreeMap::from([("E".to_string(), "?".to_string())]);
        assert!(matches!(db.submit(&study, &id, "s1", &order, &bad), Err(SubmitError::Invalid(f, _)) if f == "comments.E"));
        assert!(matches!(db.submit(&study, "nobody", "s1", &order, &none), Err(SubmitError::NotFound("participant", _))));
        assert!(matches!(db.submit(&study, &id, "s9", &order, &none), Err(SubmitError::NotFound("scene", _))));
        // Exactly 2,000 characters (not bytes: 'é' is two) is allowed.
        let ok = BTreeMap::from([("A".to_string(), "é".repeat(2000))]);
        assert_eq!(db.next_scene(&study, &id).unwrap().unwrap().scene, "s1");
        db.submit(&study, &id, "s1", &order, &ok).unwrap();
        assert!(matches!(db.submit(&study, &id, "s1", &order, &none), Err(SubmitError::AlreadyRanked)));
        // A fresh connection (the tab closed, the server restarted) resumes at scene 2.
        drop(db);
        let db = Db::open(&study.db_path()).unwrap();
        let next = db.next_scene(&study, &id).unwrap().unwrap();
        assert_eq!((next.scene.as_str(), next.index), ("s2", 2));
        let rows = db.rankings().unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[0].label, "B");
        assert_eq!(rows[0].rank, 1.0);
        assert_eq!(db.participants().unwrap()[0].scenes_ranked, 1);
    }
}
