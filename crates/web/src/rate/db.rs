//! The rating run's SQLite database, `DIR/ratings.sqlite` (WAL, `synchronous = FULL`): the
//! run, its episodes, every decision step (shot, hand-crafted reward and its parts, frame
//! range, what became of it) and every rating. A rating is inserted in its own transaction
//! and the web server answers only after the commit, so an acknowledged rating survives a
//! killed process; a resumed run reads the steps back instead of asking again.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};

use super::RateError;

/// Seconds since the Unix epoch (for the record; nothing in training reads it).
pub fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS run (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    world TEXT NOT NULL,
    route TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config TEXT NOT NULL,
    started_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    episode INTEGER PRIMARY KEY,
    seed TEXT NOT NULL,
    started_at REAL NOT NULL,
    ended_at REAL,
    steps INTEGER,
    rated_steps INTEGER,
    mean_rated_reward REAL,
    mean_handcrafted_reward REAL,
    collided INTEGER
);
CREATE TABLE IF NOT EXISTS steps (
    id INTEGER PRIMARY KEY,
    episode INTEGER NOT NULL,
    step INTEGER NOT NULL,
    shot TEXT NOT NULL,
    prev_shot TEXT NOT NULL,
    count INTEGER NOT NULL,
    handcrafted REAL NOT NULL,
    r_avg REAL NOT NULL,
    alpha REAL NOT NULL,
    r_discounted REAL NOT NULL,
    collided INTEGER NOT NULL,
    frame_start INTEGER NOT NULL,
    frame_end INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('playing', 'open', 'closed', 'skipped', 'fallback')),
    reward REAL,
    n_ratings INTEGER NOT NULL DEFAULT 0,
    opened_at REAL,
    closed_at REAL,
    close_reason TEXT,
    switch_180 INTEGER,
    metrics TEXT,
    reward_by TEXT,
    predicted REAL,
    spread REAL,
    asked_why TEXT,
    UNIQUE (episode, step)
);
CREATE TABLE IF NOT EXISTS ratings (
    id INTEGER PRIMARY KEY,
    step_id INTEGER NOT NULL REFERENCES steps (id),
    rater TEXT NOT NULL,
    stars INTEGER NOT NULL CHECK (stars BETWEEN 0 AND 5),
    reward REAL NOT NULL,
    rated_at REAL NOT NULL,
    UNIQUE (step_id, rater)
);
";

/// A step as stored.
#[derive(Clone, Debug, PartialEq)]
pub struct StepRow {
    /// Row id (the API's `step_id`).
    pub id: i64,
    /// Episode, from 1.
    pub episode: u64,
    /// Step in the episode, from 1.
    pub step: u32,
    /// Shot flown.
    pub shot: String,
    /// `playing`, `open`, `closed`, `skipped` or `fallback`.
    pub status: String,
    /// The step's reward, once closed (or given by the fallback).
    pub reward: Option<f64>,
}

/// A new step's record.
pub struct NewStep<'a> {
    /// Episode, from 1.
    pub episode: u64,
    /// Step, from 1.
    pub step: u32,
    /// Shot flown and the one before.
    pub shot: &'a str,
    /// The previous shot.
    pub prev_shot: &'a str,
    /// Repetition count c.
    pub count: u32,
    /// Hand-crafted reward R and its parts.
    pub reward: cinedrone_reward::RewardBreakdown,
    /// Frames of the step in the episode: [start, end).
    pub frames: (u64, u64),
    /// Whether the shot changed by 180°.
    pub switch_180: bool,
    /// What the camera saw in each frame (for fitting a reward model: `reward fit`).
    pub metrics: &'a [cinedrone_reward::FrameMetrics],
}

/// The columns a database made before reward models lacks, added when it is opened.
const ADDED_COLUMNS: [(&str, &str); 6] = [("switch_180", "INTEGER"), ("metrics", "TEXT"), ("reward_by", "TEXT"), ("predicted", "REAL"), ("spread", "REAL"), ("asked_why", "TEXT")];

/// A step's frame metrics as stored: `[[tilt, presence, occlusion, collision], ...]`.
pub fn metrics_json(m: &[cinedrone_reward::FrameMetrics]) -> String {
    let rows: Vec<serde_json::Value> = m.iter().map(|f| serde_json::json!([f.tilt, f.presence, f.occlusion, f.collision as u8])).collect();
    serde_json::Value::Array(rows).to_string()
}

/// Reads [`metrics_json`] back.
pub fn parse_metrics(text: &str) -> Result<Vec<cinedrone_reward::FrameMetrics>, String> {
    let rows: Vec<(f64, f64, f64, u8)> = serde_json::from_str(text).map_err(|e| format!("frame metrics are not [[tilt, presence, occlusion, collision], ...]: {e}"))?;
    Ok(rows.into_iter().map(|(tilt, presence, occlusion, c)| cinedrone_reward::FrameMetrics { tilt, presence, occlusion, collision: c != 0 }).collect())
}

/// A rated step as a reward model is fitted to it.
#[derive(Clone, Debug, PartialEq)]
pub struct RatedRow {
    /// Episode.
    pub episode: u64,
    /// Step in the episode.
    pub step: u32,
    /// Shot flown and the one before.
    pub shot: String,
    pub prev_shot: String,
    /// Repetition count.
    pub count: u32,
    /// Whether it switched by 180°.
    pub switch_180: bool,
    /// Its frames' metrics.
    pub metrics: Vec<cinedrone_reward::FrameMetrics>,
    /// Every rating's stars.
    pub stars: Vec<u8>,
}

/// The rated steps of the rating database at `path` (which is only read): every step with
/// at least one rating, with its frames. Steps recorded before frames were stored are left
/// out and counted in the second value.
pub fn read_rated_steps(path: &Path) -> Result<(Vec<RatedRow>, usize), RateError> {
    use rusqlite::OpenFlags;
    let sq = |source| RateError::Sqlite { path: path.to_path_buf(), source };
    if !path.is_file() {
        return Err(RateError::File { path: path.to_path_buf(), source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such ratings database") });
    }
    let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX).map_err(sq)?;
    let tables: Vec<String> = conn.prepare("SELECT name FROM sqlite_master WHERE type = 'table'").and_then(|mut st| st.query_map([], |r| r.get(0))?.collect()).map_err(sq)?;
    if !(tables.iter().any(|t| t == "steps") && tables.iter().any(|t| t == "ratings")) {
        return Err(RateError::Inconsistent { path: path.to_path_buf(), reason: "not a ratings database of `cinedrone rate` (it has no steps and ratings tables)".into() });
    }
    let cols: Vec<String> = conn.prepare("SELECT name FROM pragma_table_info('steps')").and_then(|mut st| st.query_map([], |r| r.get(0))?.collect()).map_err(sq)?;
    let has = |c: &str| cols.iter().any(|x| x == c);
    let select = if has("metrics") && has("switch_180") { "s.switch_180, s.metrics" } else { "NULL, NULL" };
    let sql = format!("SELECT s.id, s.episode, s.step, s.shot, s.prev_shot, s.count, {select}, r.stars FROM steps s JOIN ratings r ON r.step_id = s.id ORDER BY s.id, r.id");
    let mut st = conn.prepare(&sql).map_err(sq)?;
    let rows = st
        .query_map([], |r| {
            Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)? as u64, r.get::<_, u32>(2)?, r.get::<_, String>(3)?, r.get::<_, String>(4)?, r.get::<_, u32>(5)?, r.get::<_, Option<i64>>(6)?, r.get::<_, Option<String>>(7)?, r.get::<_, i64>(8)?))
        })
        .map_err(sq)?;
    let mut out: Vec<RatedRow> = vec![];
    let mut last_id = None;
    let mut without = 0;
    for row in rows {
        let (id, episode, step, shot, prev_shot, count, switch, metrics, stars) = row.map_err(sq)?;
        if !(0..=5).contains(&stars) {
            return Err(RateError::Inconsistent { path: path.to_path_buf(), reason: format!("step {id}: a rating of {stars} stars (0-5)") });
        }
        if last_id == Some(id) {
            if let Some(r) = out.last_mut() {
                r.stars.push(stars as u8);
            }
            continue;
        }
        last_id = Some(id);
        let (Some(switch), Some(metrics)) = (switch, metrics) else {
            without += 1;
            continue;
        };
        let metrics = parse_metrics(&metrics).map_err(|reason| RateError::Inconsistent { path: path.to_path_buf(), reason: format!("step {id}: {reason}") })?;
        out.push(RatedRow { episode, step, shot, prev_shot, count, switch_180: switch != 0, metrics, stars: vec![stars as u8] });
    }
    // Steps without metrics were counted once per rating above only at their first row.
    Ok((out, without))
}

/// The database.
pub struct Db {
    conn: Connection,
    path: PathBuf,
}

impl Db {
    /// Opens (creating) the database at `path`.
    pub fn open(path: &Path) -> Result<Db, RateError> {
        crate::auth::create_private_file(path).map_err(|source| RateError::File { path: path.to_path_buf(), source })?;
        let conn = Connection::open(path).map_err(|source| RateError::Sqlite { path: path.to_path_buf(), source })?;
        let db = Db { conn, path: path.to_path_buf() };
        db.conn.busy_timeout(std::time::Duration::from_secs(10)).map_err(|e| db.err(e))?;
        // WAL lets readers (a CSV export, a test) look while the run writes; FULL syncs the WAL
        // at every commit, so an acknowledged rating is on disk, not only in the OS cache.
        db.conn.pragma_update(None, "journal_mode", "WAL").map_err(|e| db.err(e))?;
        db.conn.pragma_update(None, "synchronous", "FULL").map_err(|e| db.err(e))?;
        db.conn.pragma_update(None, "foreign_keys", "ON").map_err(|e| db.err(e))?;
        db.conn.execute_batch(SCHEMA).map_err(|e| db.err(e))?;
        // A database from before reward models gains the new (nullable) columns.
        let cols: Vec<String> = db.conn.prepare("SELECT name FROM pragma_table_info('steps')").and_then(|mut st| st.query_map([], |r| r.get(0))?.collect()).map_err(|e| db.err(e))?;
        for (name, ty) in ADDED_COLUMNS {
            if !cols.iter().any(|c| c == name) {
                db.conn.execute_batch(&format!("ALTER TABLE steps ADD COLUMN {name} {ty}")).map_err(|e| db.err(e))?;
            }
        }
        Ok(db)
    }

    fn err(&self, e: rusqlite::Error) -> RateError {
        RateError::Sqlite { path: self.path.clone(), source: e }
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the database holds a run.
    pub fn has_run(&self) -> Result<Option<(String, String, u64)>, RateError> {
        self.conn.query_row("SELECT world, route, seed FROM run WHERE id = 1", [], |r| Ok((r.get(0)?, r.get(1)?, r.get::<_, i64>(2)? as u64))).optional().map_err(|e| self.err(e))
    }

    /// Records the run (once).
    pub fn set_run(&self, world: &str, route: &str, seed: u64, config: &str) -> Result<(), RateError> {
        self.conn.execute("INSERT OR IGNORE INTO run (id, world, route, seed, config, started_at) VALUES (1, ?1, ?2, ?3, ?4, ?5)", params![world, route, seed as i64, config, now()]).map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Records the start of an episode (again, when a resumed run re-flies it).
    pub fn start_episode(&self, episode: u64, seed: u64) -> Result<(), RateError> {
        self.conn.execute("INSERT INTO episodes (episode, seed, started_at) VALUES (?1, ?2, ?3) ON CONFLICT (episode) DO UPDATE SET started_at = excluded.started_at", params![episode as i64, seed.to_string(), now()]).map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Records the end of an episode.
    pub fn end_episode(&self, episode: u64, log: &cinedrone_agent::EpisodeLog) -> Result<(), RateError> {
        let rated = (log.rated_steps > 0).then(|| log.mean_reward_per_step());
        self.conn
            .execute(
                "UPDATE episodes SET ended_at = ?2, steps = ?3, rated_steps = ?4, mean_rated_reward = ?5, mean_handcrafted_reward = ?6, collided = ?7 WHERE episode = ?1",
                params![episode as i64, now(), log.steps, log.rated_steps, rated, log.mean_handcrafted_per_step(), log.collided as i64],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// The finished episodes' (episode, mean rated reward, mean hand-crafted reward).
    pub fn curve(&self) -> Result<Vec<(u64, Option<f64>, f64)>, RateError> {
        let mut st = self.conn.prepare("SELECT episode, mean_rated_reward, mean_handcrafted_reward FROM episodes WHERE ended_at IS NOT NULL ORDER BY episode").map_err(|e| self.err(e))?;
        let rows = st.query_map([], |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?, r.get(2)?))).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The stored step `step` of `episode`, if any.
    pub fn step(&self, episode: u64, step: u32) -> Result<Option<StepRow>, RateError> {
        self.conn
            .query_row("SELECT id, episode, step, shot, status, reward FROM steps WHERE episode = ?1 AND step = ?2", params![episode as i64, step], |r| {
                Ok(StepRow { id: r.get(0)?, episode: r.get::<_, i64>(1)? as u64, step: r.get(2)?, shot: r.get(3)?, status: r.get(4)?, reward: r.get(5)? })
            })
            .optional()
            .map_err(|e| self.err(e))
    }

    /// Inserts a new step as `playing`; returns its id.
    pub fn insert_step(&self, s: &NewStep) -> Result<i64, RateError> {
        self.conn
            .execute(
                "INSERT INTO steps (episode, step, shot, prev_shot, count, handcrafted, r_avg, alpha, r_discounted, collided, frame_start, frame_end, status, switch_180, metrics)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, 'playing', ?13, ?14)",
                params![
                    s.episode as i64,
                    s.step,
                    s.shot,
                    s.prev_shot,
                    s.count,
                    s.reward.total,
                    s.reward.r_avg,
                    s.reward.alpha,
                    s.reward.r_discounted,
                    s.reward.collided as i64,
                    s.frames.0 as i64,
                    s.frames.1 as i64,
                    s.switch_180 as i64,
                    metrics_json(s.metrics)
                ],
            )
            .map_err(|e| self.err(e))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Marks a step open for ratings.
    pub fn open_step(&self, id: i64) -> Result<(), RateError> {
        self.conn.execute("UPDATE steps SET status = 'open', opened_at = ?2 WHERE id = ?1", params![id, now()]).map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Closes a step with `status` (`closed`, `skipped`, `fallback`), its reward and why.
    pub fn close_step(&self, id: i64, status: &str, reward: Option<f64>, reason: &str) -> Result<(), RateError> {
        // Who gave the reward is written in the same statement: a run killed right after a
        // close must not leave a closed step that says nothing about it.
        let by = match status {
            "closed" => Some("people"),
            "fallback" => Some("handcrafted"),
            _ => None,
        };
        self.conn
            .execute("UPDATE steps SET status = ?2, reward = ?3, closed_at = ?4, close_reason = ?5, reward_by = ?6, n_ratings = (SELECT COUNT(*) FROM ratings WHERE step_id = ?1) WHERE id = ?1", params![id, status, reward, now(), reason, by])
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Records what the assisted loop thought of a step it asked people about: why it asked,
    /// and the model's prediction and doubt beside the people's ratings.
    pub fn set_step_assist(&self, id: i64, why: &str, predicted: Option<f64>, spread: Option<f64>) -> Result<(), RateError> {
        self.conn.execute("UPDATE steps SET asked_why = ?2, predicted = ?3, spread = ?4 WHERE id = ?1", params![id, why, predicted, spread]).map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Records a step nobody was asked about, closed with the reward `by` gave it (`model`
    /// or `rule`); a step already stored (a resumed run re-flying it) is left as it is.
    pub fn insert_unasked_step(&self, s: &NewStep, reward: f64, by: &str, predicted: Option<f64>, spread: Option<f64>) -> Result<(), RateError> {
        self.conn
            .execute(
                "INSERT INTO steps (episode, step, shot, prev_shot, count, handcrafted, r_avg, alpha, r_discounted, collided, frame_start, frame_end, status, switch_180, metrics, reward, closed_at, close_reason, reward_by, predicted, spread, asked_why)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, 'closed', ?13, ?14, ?15, ?16, ?17, ?17, ?18, ?19, ?17)
                 ON CONFLICT (episode, step) DO NOTHING",
                params![s.episode as i64, s.step, s.shot, s.prev_shot, s.count, s.reward.total, s.reward.r_avg, s.reward.alpha, s.reward.r_discounted, s.reward.collided as i64, s.frames.0 as i64, s.frames.1 as i64, s.switch_180 as i64, metrics_json(s.metrics), reward, now(), by, predicted, spread],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// The (rater, stars) of a step's ratings, in the order they came.
    pub fn ratings_of(&self, step_id: i64) -> Result<Vec<(String, u8)>, RateError> {
        let mut st = self.conn.prepare("SELECT rater, stars FROM ratings WHERE step_id = ?1 ORDER BY id").map_err(|e| self.err(e))?;
        let rows = st.query_map([step_id], |r| Ok((r.get(0)?, r.get(1)?))).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Inserts a rating (one transaction: committed when this returns `Ok`). `Ok(None)` when
    /// this rater has rated this step already (the table's UNIQUE constraint, matched by its
    /// SQLite error code, not by the message's text).
    pub fn insert_rating(&self, step_id: i64, rater: &str, stars: u8, reward: f64) -> Result<Option<i64>, RateError> {
        match self.conn.execute("INSERT INTO ratings (step_id, rater, stars, reward, rated_at) VALUES (?1, ?2, ?3, ?4, ?5)", params![step_id, rater, stars, reward, now()]) {
            Ok(_) => Ok(Some(self.conn.last_insert_rowid())),
            Err(rusqlite::Error::SqliteFailure(e, _)) if e.extended_code == rusqlite::ffi::SQLITE_CONSTRAINT_UNIQUE => Ok(None),
            Err(e) => Err(self.err(e)),
        }
    }

    /// Every rater who has rated in this database.
    pub fn raters(&self) -> Result<Vec<String>, RateError> {
        let mut st = self.conn.prepare("SELECT DISTINCT rater FROM ratings").map_err(|e| self.err(e))?;
        let rows = st.query_map([], |r| r.get(0)).map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Number of ratings stored.
    pub fn rating_count(&self) -> Result<u64, RateError> {
        self.conn.query_row("SELECT COUNT(*) FROM ratings", [], |r| r.get::<_, i64>(0)).map(|n| n as u64).map_err(|e| self.err(e))
    }

    /// Every rating as CSV, with its step's episode, step, shot and hand-crafted reward.
    pub fn ratings_csv(&self) -> Result<String, RateError> {
        use crate::csv_out::{Cell, CsvDoc, plain};
        let mut out = CsvDoc::new(&["rating_id", "step_id", "episode", "step", "shot", "rater", "stars", "reward", "rated_at", "handcrafted_reward"]);
        let mut st = self.conn.prepare("SELECT r.id, r.step_id, s.episode, s.step, s.shot, r.rater, r.stars, r.reward, r.rated_at, s.handcrafted FROM ratings r JOIN steps s ON s.id = r.step_id ORDER BY r.id").map_err(|e| self.err(e))?;
        let mut rows = st.query([]).map_err(|e| self.err(e))?;
        while let Some(r) = rows.next().map_err(|e| self.err(e))? {
            let get = |i| r.get_ref(i).map(|v| v.as_i64().map(|x| x.to_string()).or_else(|_| v.as_f64().map(|x| x.to_string())).unwrap_or_default()).unwrap_or_default();
            let rater: String = r.get(5).map_err(|e| self.err(e))?;
            let shot: String = r.get(4).map_err(|e| self.err(e))?;
            out.row(&[plain(get(0)), plain(get(1)), plain(get(2)), plain(get(3)), plain(shot), Cell::Typed(&rater), plain(get(6)), plain(get(7)), plain(get(8)), plain(get(9))]);
        }
        Ok(out.finish())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_rating_by_the_same_rater_is_known_by_its_constraint_code() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&dir.path().join("ratings.sqlite")).unwrap();
        let step = NewStep { episode: 1, step: 1, shot: "back", prev_shot: "back", count: 1, reward: Default::default(), frames: (0, 60), switch_180: false, metrics: &[] };
        let id = db.insert_step(&step).unwrap();
        assert!(db.insert_rating(id, "ana", 4, 0.625).unwrap().is_some());
        assert_eq!(db.insert_rating(id, "ana", 2, -0.125).unwrap(), None, "the UNIQUE (step_id, rater) constraint");
        assert!(db.insert_rating(id, "bob", 2, -0.125).unwrap().is_some());
        // Another constraint (the foreign key: a rating of no step) is an error, not a duplicate.
        assert!(db.insert_rating(id + 100, "ana", 4, 0.625).is_err());
        assert_eq!(db.rating_count().unwrap(), 2);
    }
}
