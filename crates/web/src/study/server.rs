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
use axum::body::Body;
use axum::extract::{ConnectInfo, DefaultBodyLimit, Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::from_fn_with_state;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::{Value, json};
use tower::ServiceExt as _;
use tower_http::services::ServeFile;

use super::db::{Db, DbError, SubmitError};
use super::report::Report;
use super::spec::Study;
use crate::auth::require_token;
use crate::errors::ApiError;
use crate::json_body::JsonBody;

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

impl From<DbError> for ApiError {
    fn from(e: DbError) -> ApiError {
        ApiError::internal("database", &e)
    }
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

/// `POST /api/participants` and `/api/admin/participants`: `{"consent": true}`, and on the
/// admin side `"synthetic"` too.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewParticipant {
    #[serde(default)]
    consent: bool,
    /// Read only to refuse it on the participant side (any value).
    #[serde(default)]
    synthetic: Option<serde_json::Value>,
}

/// `POST /api/participants` `{"consent": true}` → `{"id"}`. Consent is required: a person who
/// did not agree gets no id, so no ranking of theirs can be stored. `synthetic` is not the
/// participant's to set (only `study simulate`, through the admin API, makes synthetic
/// participants), and each client may create only so many participants (see
/// [`CreationLimit`]).
async fn new_participant(State(st): State<Arc<AppState>>, ConnectInfo(client): ConnectInfo<SocketAddr>, body: Result<JsonBody<NewParticipant>, ApiError>) -> Result<Response, ApiError> {
    // The limit first, so that bad bodies count too.
    if let Err(wait_s) = st.creations.take(client.ip()) {
        return Err(ApiError::TooMany { reason: format!("too many new participants from {}: try again in {wait_s} s", client.ip()), retry_after_s: wait_s });
    }
    let JsonBody(p) = body?;
    if p.synthetic.is_some() {
        return Err(ApiError::Forbidden("synthetic: only `cinedrone study simulate` (the admin API) makes synthetic participants".into()));
    }
    add_participant(&st, p.consent, false).await
}

/// `POST /api/admin/participants` `{"consent": true, "synthetic": true}` (admin token): the
/// simulator's participants, marked synthetic.
async fn new_admin_participant(State(st): State<Arc<AppState>>, JsonBody(p): JsonBody<NewParticipant>) -> Result<Response, ApiError> {
    let synthetic = match p.synthetic {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => b,
        Some(_) => return Err(ApiError::BadRequest("synthetic: must be true or false".into())),
    };
    add_participant(&st, p.consent, synthetic).await
}

async fn add_participant(st: &Arc<AppState>, consent: bool, synthetic: bool) -> Result<Response, ApiError> {
    if !consent {
        return Err(ApiError::BadRequest("consent: must be true (rankings are kept only with the participant's consent)".into()));
    }
    let id = with_db(st, move |db, study| db.add_participant(study, synthetic, true)).await?;
    Ok(axum::Json(json!({"id": id})).into_response())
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
async fn next(State(st): State<Arc<AppState>>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let r = with_db(&st, move |db, study| -> Result<Option<Option<super::db::NextScene>>, DbError> {
        if !db.has_participant(&id)? {
            return Ok(None);
        }
        db.next_scene(study, &id).map(Some)
    })
    .await?;
    let n = st.study.spec.scenes.len();
    match r {
        None => Err(ApiError::NotFound("participant: no such participant".into())),
        Some(None) => Ok(axum::Json(json!({"done": true, "scenes": n})).into_response()),
        Some(Some(next)) => {
            let clips: Vec<Value> = next.clips.iter().map(|c| json!({"label": c.label, "url": format!("/clips/{}", c.file), "poster": format!("/clips/{}", c.poster)})).collect();
            Ok(axum::Json(json!({"scene": next.scene, "index": next.index, "scenes": n, "clips": clips})).into_response())
        }
    }
}

/// `POST /api/rankings`: one scene's ranking, every field typed, no other field allowed.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RankingIn {
    participant: String,
    scene: String,
    /// The clip labels, best first.
    order: Vec<String>,
    /// Comments by label (optional).
    #[serde(default)]
    comments: Option<BTreeMap<String, String>>,
}

/// `POST /api/rankings` `{"participant", "scene", "order": [labels best first], "comments": {label: text}}`.
async fn rank(State(st): State<Arc<AppState>>, JsonBody(r): JsonBody<RankingIn>) -> Result<Response, ApiError> {
    let comments = r.comments.unwrap_or_default();
    match with_db(&st, move |db, study| db.submit(study, &r.participant, &r.scene, &r.order, &comments)).await {
        Ok(()) => Ok(axum::Json(json!({"ok": true})).into_response()),
        Err(SubmitError::Invalid(f, why)) => Err(ApiError::BadRequest(format!("{f}: {why}"))),
        Err(SubmitError::NotFound(f, why)) => Err(ApiError::NotFound(format!("{f}: {why}"))),
        Err(SubmitError::AlreadyRanked) => Err(ApiError::Conflict("scene: this participant has ranked this scene already".into())),
        Err(SubmitError::Db(e)) => Err(e.into()),
    }
}

/// `GET /clips/{file}`: a clip or poster of the study, whole or a byte range, served by
/// tower-http's `ServeFile` (Range, 206 and 416, streaming). It serves the file opened at the
/// start through `/proc/self/fd/N`, the kernel's handle of that open file, so a path swapped
/// for a link (or deleted) since changes nothing.
///
/// The blinding (issue 22, item 1) reaches the headers: no `Last-Modified`, and the
/// request's date conditions are dropped before `ServeFile` sees them, since the order the
/// clips were rendered in (their times) could tell the policies apart.
async fn clip(State(st): State<Arc<AppState>>, Path(name): Path<String>, mut req: Request) -> Result<Response, ApiError> {
    use std::os::fd::AsRawFd;
    let Some((file, mime)) = st.files.get(&name).cloned() else {
        return Err(ApiError::NotFound("file: not a clip of this study".into()));
    };
    for h in [header::IF_MODIFIED_SINCE, header::IF_UNMODIFIED_SINCE, header::IF_RANGE] {
        req.headers_mut().remove(h);
    }
    let served = ServeFile::new(format!("/proc/self/fd/{}", file.as_raw_fd())).oneshot(req).await;
    let mut r = match served {
        Ok(r) => r.map(Body::new),
        Err(never) => match never {},
    };
    // The file is held open, so only a broken system fails to open it again.
    if r.status().is_server_error() || r.status() == StatusCode::NOT_FOUND {
        return Err(ApiError::Internal(format!("file: {name}: could not be read")));
    }
    let ok = r.status().is_success();
    let h = r.headers_mut();
    h.remove(header::LAST_MODIFIED);
    // The bytes' type on 200 and 206; a refusal (416, a multipart range) stays text, which
    // the error middleware turns into the JSON shape.
    if ok {
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static(mime));
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("private, max-age=3600"));
    h.insert(header::REFERRER_POLICY, HeaderValue::from_static("no-referrer"));
    Ok(r)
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
async fn admin_page(State(st): State<Arc<AppState>>) -> Result<Response, ApiError> {
    let (report, parts) = report_of(&st).await?;
    let n = st.study.spec.scenes.len();
    let mut extra = String::from("<h2>Participants</h2><table><tr><th>#</th><th>id</th><th>scenes ranked</th><th>synthetic</th></tr>");
    for p in &parts {
        extra.push_str(&format!("<tr><td>{}</td><td><code>{}</code></td><td>{} / {n}</td><td>{}</td></tr>", p.seq, super::report::xml(&p.id[..8.min(p.id.len())]), p.scenes_ranked, if p.synthetic { "yes" } else { "" }));
    }
    extra.push_str("</table>");
    let mut r = Html(report.html("User study: results so far", &extra)).into_response();
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    Ok(r)
}

/// `GET /api/admin/report`: the report as JSON.
async fn admin_report(State(st): State<Arc<AppState>>) -> Result<Response, ApiError> {
    let (report, _) = report_of(&st).await?;
    Ok(axum::Json(report).into_response())
}
