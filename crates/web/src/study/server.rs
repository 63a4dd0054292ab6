//! The study's web server (axum): the participant page and its API behind the participant
//! token, the admin page behind a second token, and the clip files with HTTP range requests
//! (browsers seek in a `<video>` with them).
//!
//! Every route requires a token; every field of a request is checked and a refusal names
//! it; a ranking is committed to SQLite before it is acknowledged; request bodies are
//! limited in size (413 above [`BODY_LIMIT`]).

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::{ConnectInfo, DefaultBodyLimit, Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::from_fn_with_state;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};

use super::db::{Db, DbError, SubmitError};
use super::report::Report;
use super::spec::Study;
use crate::auth::require_token;

/// The largest request body accepted (a ranking with k comments of 2,000 characters each
/// fits many times over).
pub const BODY_LIMIT: usize = 256 * 1024;

/// Shared state of the server.
pub struct AppState {
    pub study: Study,
    db: Mutex<Db>,
    /// Every clip and poster, opened once when the server starts: what is served is the file
    /// that was there then, whatever replaces the path later (a poster swapped for a link to
    /// `/etc/passwd` after the start was served as `image/png`).
    files: HashMap<String, (Arc<std::fs::File>, &'static str)>,
    /// New participants per client.
    creations: CreationLimit,
}

impl AppState {
    /// The server state of an opened study and its database; every clip file is opened
    /// now, and must be a regular file, not a link.
    pub fn new(study: Study, db: Db) -> Result<Arc<AppState>, String> {
        let mut files = HashMap::new();
        for (name, (path, mime)) in study.served_files() {
            files.insert(name, (Arc::new(open_regular(&path)?), mime));
        }
        Ok(Arc::new(AppState { study, db: Mutex::new(db), files, creations: CreationLimit::new() }))
    }
}

/// Opens `path` for reading if it is a regular file itself, never through a symbolic link:
/// the file opened is checked to be the one `lstat` saw, so a link put in its place between
/// the check and the open is caught too.
fn open_regular(path: &std::path::Path) -> Result<std::fs::File, String> {
    use std::os::unix::fs::MetadataExt;
    let err = |why: String| format!("{}: {why}", path.display());
    let link = std::fs::symlink_metadata(path).map_err(|e| err(e.to_string()))?;
    if !link.file_type().is_file() {
        return Err(err("not a regular file (a link or a directory is never served)".into()));
    }
    let f = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    let opened = f.metadata().map_err(|e| err(e.to_string()))?;
    if (opened.dev(), opened.ino()) != (link.dev(), link.ino()) {
        return Err(err("changed while it was being opened".into()));
    }
    Ok(f)
}

/// Runs `f` on the database off the async threads (SQLite blocks while it syncs).
async fn with_db<T: Send + 'static>(st: &Arc<AppState>, f: impl FnOnce(&mut Db, &Study) -> T + Send + 'static) -> T {
    let st = st.clone();
    tokio::task::spawn_blocking(move || {
        // A panic while the lock was held leaves SQLite consistent (transactions roll back),
        // so a poisoned lock is safe to use.
        let mut db = st.db.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut db, &st.study)
    })
    .await
    .expect("database task panicked")
}

fn json_error(code: StatusCode, msg: impl Into<String>) -> Response {
    (code, axum::Json(json!({"error": msg.into()}))).into_response()
}

fn db_error(e: DbError) -> Response {
    json_error(StatusCode::INTERNAL_SERVER_ERROR, format!("database: {e}"))
}

/// The router: participant routes behind `token`, admin routes behind `admin_token`.
pub fn router(state: Arc<AppState>, token: &str, admin_token: &str) -> Router {
    let participant = Router::new()
        .route("/", get(page))
        .route("/api/study", get(study_info))
        .route("/api/participants", post(new_participant))
        .route("/api/participants/{id}/next", get(next))
        .route("/api/rankings", post(rank))
        .route("/clips/{file}", get(clip))
        .route_layer(from_fn_with_state(Arc::<str>::from(token), require_token));
    let admin = Router::new().route("/admin", get(admin_page)).route("/api/admin/report", get(admin_report)).route("/api/admin/participants", post(new_admin_participant)).route_layer(from_fn_with_state(Arc::<str>::from(admin_token), require_token));
    // The icon without a token (`require_token` answers it), and every error as JSON.
    let icon = Router::new().route("/favicon.ico", get(|| async {})).route_layer(from_fn_with_state(Arc::<str>::from(token), require_token));
    participant.merge(admin).merge(icon).layer(DefaultBodyLimit::max(BODY_LIMIT)).layer(axum::middleware::from_fn(|req, next| crate::serve::limits(BODY_LIMIT, req, next))).layer(axum::middleware::from_fn(crate::errors::json_errors)).with_state(state)
}

async fn page() -> Response {
    let mut r = Html(include_str!("page.html")).into_response();
    // The page carries the token in its URL: keep it out of other sites' Referer headers.
    r.headers_mut().insert(header::REFERRER_POLICY, HeaderValue::from_static("no-referrer"));
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

/// What the page needs to know before it starts: the number of scenes and clips per scene,
/// never the policies.
async fn study_info(State(st): State<Arc<AppState>>) -> Response {
    axum::Json(json!({"scenes": st.study.spec.scenes.len(), "clips_per_scene": st.study.spec.policies.len(), "duration_s": st.study.spec.study.duration_s})).into_response()
}

/// Parses a JSON object body, declared as JSON and without a repeated key; empty means `{}`.
fn object(headers: &HeaderMap, body: &Bytes) -> Result<serde_json::Map<String, Value>, Response> {
    use crate::json_body::{BodyError, object, require_json};
    if body.iter().all(|b| b.is_ascii_whitespace()) {
        return Ok(Default::default());
    }
    require_json(headers).and_then(|()| object(body)).map_err(|e| match e {
        BodyError::MediaType(e) => json_error(StatusCode::UNSUPPORTED_MEDIA_TYPE, e),
        BodyError::Bad(e) => json_error(StatusCode::BAD_REQUEST, e),
    })
}

fn optional_bool(m: &serde_json::Map<String, Value>, key: &str) -> Result<bool, Response> {
    match m.get(key) {
        None | Some(Value::Null) => Ok(false),
        Some(Value::Bool(b)) => Ok(*b),
        Some(_) => Err(json_error(StatusCode::BAD_REQUEST, format!("{key}: must be true or false"))),
    }
}

/// `POST /api/participants` `{"consent": true}` → `{"id"}`. Consent is required: a person who
/// did not agree gets no id, so no ranking of theirs can be stored. `synthetic` is not the
/// participant's to set (only `study simulate`, through the admin API, makes synthetic
/// participants), and each client may create only so many participants (see
/// [`CreationLimit`]).
async fn new_participant(State(st): State<Arc<AppState>>, ConnectInfo(client): ConnectInfo<SocketAddr>, headers: HeaderMap, body: Bytes) -> Response {
    if let Err(wait_s) = st.creations.take(client.ip()) {
        let mut r = json_error(StatusCode::TOO_MANY_REQUESTS, format!("too many new participants from {}: try again in {wait_s} s", client.ip()));
        r.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(wait_s));
        return r;
    }
    let m = match object(&headers, &body) {
        Ok(m) => m,
        Err(r) => return r,
    };
    if m.contains_key("synthetic") {
        return json_error(StatusCode::FORBIDDEN, "synthetic: only `cinedrone study simulate` (the admin API) makes synthetic participants");
    }
    add_participant(&st, &m, false).await
}

/// `POST /api/admin/participants` `{"consent": true, "synthetic": true}` (admin token): the
/// simulator's participants, marked synthetic.
async fn new_admin_participant(State(st): State<Arc<AppState>>, headers: HeaderMap, body: Bytes) -> Response {
    let m = match object(&headers, &body) {
        Ok(m) => m,
        Err(r) => return r,
    };
    let synthetic = match optional_bool(&m, "synthetic") {
        Ok(s) => s,
        Err(r) => return r,
    };
    add_participant(&st, &m, synthetic).await
}

async fn add_participant(st: &Arc<AppState>, m: &serde_json::Map<String, Value>, synthetic: bool) -> Response {
    if let Some(k) = m.keys().find(|k| !["consent", "synthetic"].contains(&k.as_str())) {
        return json_error(StatusCode::BAD_REQUEST, format!("{k}: unknown field (fields: consent)"));
    }
    match optional_bool(m, "consent") {
        Ok(true) => {}
        Ok(false) => return json_error(StatusCode::BAD_REQUEST, "consent: must be true (rankings are kept only with the participant's consent)"),
        Err(r) => return r,
    }
    match with_db(st, move |db, study| db.add_participant(study, synthetic, true)).await {
        Ok(id) => (StatusCode::OK, axum::Json(json!({"id": id}))).into_response(),
        Err(e) => db_error(e),
    }
}

/// How many participants one client (an IP address) may create: a bucket of
/// `BURST` that refills at one a second. A whole class behind one address can still start
/// together; a script cannot mint thousands (the audit made 3,121 in 8 s).
pub struct CreationLimit {
    buckets: Mutex<HashMap<std::net::IpAddr, (f64, std::time::Instant)>>,
}

impl CreationLimit {
    /// Participants a client may create at once.
    pub const BURST: f64 = 60.0;
    /// Participants a second the bucket refills by.
    pub const PER_S: f64 = 1.0;

    fn new() -> CreationLimit {
        CreationLimit { buckets: Mutex::new(HashMap::new()) }
    }

    /// Takes one creation for `ip`; `Err(seconds to wait)` when its bucket is empty.
    fn take(&self, ip: std::net::IpAddr) -> Result<(), u64> {
        let mut b = self.buckets.lock().unwrap_or_else(|p| p.into_inner());
        let now = std::time::Instant::now();
        // Full buckets are forgotten, so the map stays as small as the set of active clients.
        b.retain(|_, (level, at)| *level + at.elapsed().as_secs_f64() * Self::PER_S < Self::BURST);
        let (level, at) = b.entry(ip).or_insert((Self::BURST, now));
        *level = (*level + now.duration_since(*at).as_secs_f64() * Self::PER_S).min(Self::BURST);
        *at = now;
        if *level >= 1.0 {
            *level -= 1.0;
            Ok(())
        } else {
            Err(((1.0 - *level) / Self::PER_S).ceil() as u64)
        }
    }
}

/// `GET /api/participants/{id}/next` → the next scene to rank, or `{"done": true}`.
async fn next(State(st): State<Arc<AppState>>, Path(id): Path<String>) -> Response {
    let r = with_db(&st, move |db, study| -> Result<Option<Option<super::db::NextScene>>, DbError> {
        if !db.has_participant(&id)? {
            return Ok(None);
        }
        db.next_scene(study, &id).map(Some)
    })
    .await;
    let n = st.study.spec.scenes.len();
    match r {
        Err(e) => db_error(e),
        Ok(None) => json_error(StatusCode::NOT_FOUND, "participant: no such participant"),
        Ok(Some(None)) => axum::Json(json!({"done": true, "scenes": n})).into_response(),
        Ok(Some(Some(next))) => {
            let clips: Vec<Value> = next.clips.iter().map(|c| json!({"label": c.label, "url": format!("/clips/{}", c.file), "poster": format!("/clips/{}", c.poster)})).collect();
            axum::Json(json!({"scene": next.scene, "index": next.index, "scenes": n, "clips": clips})).into_response()
        }
    }
}

/// `POST /api/rankings` `{"participant", "scene", "order": [labels best first], "comments": {label: text}}`.
async fn rank(State(st): State<Arc<AppState>>, headers: HeaderMap, body: Bytes) -> Response {
    let m = match object(&headers, &body) {
        Ok(m) => m,
        Err(r) => return r,
    };
    let bad = |f: &str, why: &str| json_error(StatusCode::BAD_REQUEST, format!("{f}: {why}"));
    if let Some(k) = m.keys().find(|k| !["participant", "scene", "order", "comments"].contains(&k.as_str())) {
        return bad(k, "unknown field (fields: participant, scene, order, comments)");
    }
    let Some(participant) = m.get("participant").and_then(Value::as_str).map(str::to_string) else {
        return bad("participant", "required, a participant id string");
    };
    let Some(scene) = m.get("scene").and_then(Value::as_str).map(str::to_string) else {
        return bad("scene", "required, a scene id string");
    };
    let Some(order) = m.get("order").and_then(Value::as_array) else {
        return bad("order", "required, an array of the clip labels, best first");
    };
    let Some(order) = order.iter().map(|v| v.as_str().map(str::to_string)).collect::<Option<Vec<String>>>() else {
        return bad("order", "every entry must be a label string");
    };
    let mut comments = BTreeMap::new();
    match m.get("comments") {
        None | Some(Value::Null) => {}
        Some(Value::Object(c)) => {
            for (k, v) in c {
                let Some(t) = v.as_str() else {
                    return bad(&format!("comments.{k}"), "must be a string");
                };
                comments.insert(k.clone(), t.to_string());
            }
        }
        Some(_) => return bad("comments", "must be an object of label: text"),
    }
    match with_db(&st, move |db, study| db.submit(study, &participant, &scene, &order, &comments)).await {
        Ok(()) => axum::Json(json!({"ok": true})).into_response(),
        Err(SubmitError::Invalid(f, why)) => bad(&f, &why),
        Err(SubmitError::NotFound(f, why)) => json_error(StatusCode::NOT_FOUND, format!("{f}: {why}")),
        Err(SubmitError::AlreadyRanked) => json_error(StatusCode::CONFLICT, "scene: this participant has ranked this scene already"),
        Err(SubmitError::Db(e)) => json_error(StatusCode::INTERNAL_SERVER_ERROR, format!("database: {e}")),
    }
}

/// A parsed `Range: bytes=...` header: `Some((start, end_inclusive))`, `Err(())` when it is
/// unsatisfiable, `None` when absent or not a single byte range (served whole, as RFC 9110
/// allows).
fn parse_range(h: Option<&HeaderValue>, len: u64) -> Option<Result<(u64, u64), ()>> {
    let spec = h?.to_str().ok()?.trim().strip_prefix("bytes=")?;
    if spec.contains(',') {
        return None;
    }
    let (a, b) = spec.split_once('-')?;
    let (a, b) = (a.trim(), b.trim());
    let r = if a.is_empty() {
        let n: u64 = b.parse().ok()?;
        if n == 0 || len == 0 {
            return Some(Err(()));
        }
        (len.saturating_sub(n), len - 1)
    } else {
        let start: u64 = a.parse().ok()?;
        let end = if b.is_empty() { len.saturating_sub(1) } else { b.parse::<u64>().ok()?.min(len.saturating_sub(1)) };
        if start >= len || end < start {
            return Some(Err(()));
        }
        (start, end)
    };
    Some(Ok(r))
}

/// What a clip request read: the file's length, the range asked for, the bytes to send.
type ClipRead = (u64, Option<Result<(u64, u64), ()>>, Vec<u8>);

/// `GET /clips/{file}`: a clip or poster of the study, whole or a byte range.
async fn clip(State(st): State<Arc<AppState>>, Path(name): Path<String>, headers: HeaderMap) -> Response {
    let Some((file, mime)) = st.files.get(&name).cloned() else {
        return json_error(StatusCode::NOT_FOUND, "file: not a clip of this study");
    };
    let range = headers.get(header::RANGE).cloned();
    // Plain blocking file reads off the async threads: clips are a few MB and read in ranges,
    // by position, so concurrent requests share the one open file.
    let read = tokio::task::spawn_blocking(move || -> std::io::Result<ClipRead> {
        use std::os::unix::fs::FileExt;
        let len = file.metadata()?.len();
        let r = parse_range(range.as_ref(), len);
        let buf = match r {
            Some(Err(())) => vec![],
            Some(Ok((start, end))) => {
                let mut buf = vec![0u8; (end - start + 1) as usize];
                file.read_exact_at(&mut buf, start)?;
                buf
            }
            None => {
                let mut buf = vec![0u8; len as usize];
                file.read_exact_at(&mut buf, 0)?;
                buf
            }
        };
        Ok((len, r, buf))
    })
    .await
    .expect("file task panicked");
    let (len, range, buf) = match read {
        Ok(x) => x,
        Err(e) => {
            return json_error(StatusCode::INTERNAL_SERVER_ERROR, format!("file: {name}: {e}"));
        }
    };
    let base = |code: StatusCode| Response::builder().status(code).header(header::CONTENT_TYPE, mime).header(header::ACCEPT_RANGES, "bytes").header(header::CACHE_CONTROL, "private, max-age=3600").header(header::REFERRER_POLICY, "no-referrer");
    match range {
        Some(Err(())) => base(StatusCode::RANGE_NOT_SATISFIABLE).header(header::CONTENT_RANGE, format!("bytes */{len}")).body(Body::empty()).expect("valid response"),
        Some(Ok((start, end))) => base(StatusCode::PARTIAL_CONTENT).header(header::CONTENT_RANGE, format!("bytes {start}-{end}/{len}")).header(header::CONTENT_LENGTH, buf.len()).body(Body::from(buf)).expect("valid response"),
        None => base(StatusCode::OK).header(header::CONTENT_LENGTH, buf.len()).body(Body::from(buf)).expect("valid response"),
    }
}

async fn report_of(st: &Arc<AppState>) -> Result<(Report, Vec<super::db::ParticipantRow>), DbError> {
    with_db(st, |db, study| {
        let parts = db.participants()?;
        let rows = db.rankings()?;
        Ok((Report::new(&study.spec, &parts, &rows), parts))
    })
    .await
}

/// `GET /admin`: the report so far and every participant's progress.
async fn admin_page(State(st): State<Arc<AppState>>) -> Response {
    match report_of(&st).await {
        Err(e) => db_error(e),
        Ok((report, parts)) => {
            let n = st.study.spec.scenes.len();
            let mut extra = String::from("<h2>Participants</h2><table><tr><th>#</th><th>id</th><th>scenes ranked</th><th>synthetic</th></tr>");
            for p in &parts {
                extra.push_str(&format!("<tr><td>{}</td><td><code>{}</code></td><td>{} / {n}</td><td>{}</td></tr>", p.seq, super::report::xml(&p.id[..8.min(p.id.len())]), p.scenes_ranked, if p.synthetic { "yes" } else { "" }));
            }
            extra.push_str("</table>");
            let mut r = Html(report.html("User study: results so far", &extra)).into_response();
            r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
            r
        }
    }
}

/// `GET /api/admin/report`: the report as JSON.
async fn admin_report(State(st): State<Arc<AppState>>) -> Response {
    match report_of(&st).await {
        Err(e) => db_error(e),
        Ok((report, _)) => axum::Json(report).into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        let h = |s: &str| HeaderValue::from_str(s).unwrap();
        assert_eq!(parse_range(None, 100), None);
        assert_eq!(parse_range(Some(&h("bytes=0-9")), 100), Some(Ok((0, 9))));
        assert_eq!(parse_range(Some(&h("bytes=90-")), 100), Some(Ok((90, 99))));
        assert_eq!(parse_range(Some(&h("bytes=-10")), 100), Some(Ok((90, 99))));
        assert_eq!(parse_range(Some(&h("bytes=50-1000")), 100), Some(Ok((50, 99))));
        assert_eq!(parse_range(Some(&h("bytes=100-")), 100), Some(Err(())));
        assert_eq!(parse_range(Some(&h("bytes=5-2")), 100), Some(Err(())));
        assert_eq!(parse_range(Some(&h("bytes=0-1,5-6")), 100), None);
        assert_eq!(parse_range(Some(&h("items=0-1")), 100), None);
    }
}
