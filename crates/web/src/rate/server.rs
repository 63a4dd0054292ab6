//! The rating app's HTTP API and WebSocket (axum). Every route needs the token (see
//! [`crate::auth`]); request bodies are limited to 4 KiB; a rating is answered only after its
//! row is committed to SQLite.
//!
//! - `GET /` — the rating page.
//! - `GET /api/status[?rater=NAME]` — `{"episode", "step", "awaiting": null | {"id",
//!   "episode", "step"}, "done", "ratings", ...}`; with `rater`, marks that rater present.
//! - `POST /api/ratings` — `{"step_id", "stars" (integer 0–5), "rater" (1–64 chars)}` → 200
//!   after the commit; 400 for a bad field; 409 when the step is not open or this rater
//!   already rated it; 413 for a body over 4 KiB.
//! - `GET /api/ratings.csv` — every rating.
//! - `GET /ws` — status (text, JSON) and camera frames (binary: `[u32 LE n][n bytes of JSON
//!   header][JPEG]`); the client sends `{"type": "hello", "rater": NAME}` to be counted
//!   present and `{"type": "replay"}` to see the last step again.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::json;

use super::{Broadcast, Hub, RaterName, RatingRefused, Stars};
use crate::errors::ApiError;
use crate::json_body::JsonBody;

/// Largest request body accepted, in bytes.
pub const MAX_BODY: usize = 4096;

const PAGE: &str = include_str!("page.html");

/// The app's routes, all behind the token.
pub fn router(hub: Arc<Hub>, token: &str) -> Router {
    let token: Arc<str> = Arc::from(token);
    Router::new()
        .route("/", get(page))
        .route("/api/status", get(status))
        .route("/api/ratings", post(post_rating))
        .route("/api/ratings.csv", get(ratings_csv))
        .route("/ws", get(ws))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn(|req, next| crate::serve::limits(MAX_BODY, req, next)))
        .layer(axum::middleware::from_fn_with_state(token, crate::auth::require_token))
        .layer(axum::middleware::from_fn(crate::errors::json_errors))
        .with_state(hub)
}

async fn page() -> Response {
    let mut r = Html(PAGE).into_response();
    // The page carries the token in its URL: keep it out of other sites' Referer headers and
    // out of caches, as the study's page does.
    r.headers_mut().insert(header::REFERRER_POLICY, header::HeaderValue::from_static("no-referrer"));
    r.headers_mut().insert(header::CACHE_CONTROL, header::HeaderValue::from_static("no-store"));
    r
}

#[derive(Deserialize)]
struct RaterQuery {
    rater: Option<String>,
}

async fn status(State(hub): State<Arc<Hub>>, Query(q): Query<RaterQuery>) -> Result<Response, ApiError> {
    if let Some(r) = q.rater.as_deref() {
        let name = RaterName::try_from(r).map_err(|e| ApiError::BadRequest(format!("rater: {e}")))?;
        hub.seen(name.as_str());
    }
    Ok(([(header::CONTENT_TYPE, "application/json")], hub.status_json()).into_response())
}

/// A rating, as `POST /api/ratings` takes it: each field typed, no other field allowed.
#[derive(Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RatingIn {
    /// The step.
    pub step_id: i64,
    /// 0–5 stars.
    pub stars: Stars,
    /// Who rates.
    pub rater: RaterName,
}

async fn post_rating(State(hub): State<Arc<Hub>>, JsonBody(r): JsonBody<RatingIn>) -> Result<Response, ApiError> {
    // The commit waits for the disk (synchronous = FULL): off the async workers.
    let h = hub.clone();
    let (step_id, stars, rater) = (r.step_id, r.stars, r.rater.clone());
    let stored = tokio::task::spawn_blocking(move || h.rate(step_id, &rater, stars)).await.map_err(|e| ApiError::internal("not stored", &e))?;
    match stored {
        Ok(()) => Ok(axum::Json(json!({"ok": true, "step_id": step_id, "rater": r.rater, "stars": stars.get(), "reward": stars.reward()})).into_response()),
        Err(RatingRefused::NotOpen(why)) => Err(ApiError::Conflict(why)),
        Err(RatingRefused::AlreadyRated) => Err(ApiError::Conflict(format!("rater {:?} already rated step {step_id}", r.rater.as_str()))),
        Err(e @ RatingRefused::Storage(_)) => Err(ApiError::internal("rating", &e)),
    }
}

async fn ratings_csv(State(hub): State<Arc<Hub>>) -> Result<Response, ApiError> {
    let csv = tokio::task::spawn_blocking(move || hub.ratings_csv()).await.map_err(|e| ApiError::internal("ratings", &e))?.map_err(|e| ApiError::internal("ratings", &e))?;
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], csv).into_response())
}

/// What a WebSocket client may say.
#[derive(Debug, PartialEq, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
enum ClientMessage {
    /// "I am here": counts `rater` present.
    Hello { rater: RaterName },
    /// Plays the last step again.
    Replay,
}

async fn ws(State(hub): State<Arc<Hub>>, up: WebSocketUpgrade) -> Response {
    up.on_upgrade(move |socket| stream(hub, socket))
}

async fn stream(hub: Arc<Hub>, mut socket: WebSocket) {
    let mut rx = hub.subscribe();
    if socket.send(Message::Text(hub.status_json().into())).await.is_err() {
        return;
    }
    let gap = Duration::from_secs_f64(1.0 / hub.cfg.stream_fps);
    let mut replay: VecDeque<Arc<Vec<u8>>> = VecDeque::new();
    let mut next = tokio::time::Instant::now();
    loop {
        tokio::select! {
            b = rx.recv() => match b {
                Ok(Broadcast::Status(s)) => {
                    if socket.send(Message::Text(s.as_str().into())).await.is_err() { return; }
                }
                Ok(Broadcast::Frame(f)) => {
                    if socket.send(Message::Binary(Bytes::from(f.as_slice().to_vec()))).await.is_err() { return; }
                }
                // A slow client misses frames rather than slowing the run.
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
            },
            m = socket.recv() => match m {
                // A message that is not one of ours (a bad name, an unknown type) is ignored:
                // the page sends only these two.
                Some(Ok(Message::Text(t))) => match serde_json::from_str::<ClientMessage>(t.as_str()) {
                    Ok(ClientMessage::Hello { rater }) => {
                        let h = hub.clone();
                        let _ = tokio::task::spawn_blocking(move || h.hello(rater.as_str())).await;
                    }
                    Ok(ClientMessage::Replay) => {
                        replay = hub.lock().last_frames.iter().cloned().collect();
                        next = tokio::time::Instant::now();
                    }
                    Err(_) => {}
                },
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                Some(Ok(_)) => {}
            },
            _ = tokio::time::sleep_until(next), if !replay.is_empty() => {
                if let Some(f) = replay.pop_front().and_then(|f| super::frame::as_replay(&f))
                    && socket.send(Message::Binary(Bytes::from(f))).await.is_err()
                {
                    return;
                }
                next = tokio::time::Instant::now() + gap;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderMap;

    fn parse_rating(body: &str) -> Result<RatingIn, String> {
        let mut h = HeaderMap::new();
        h.insert(header::CONTENT_TYPE, "application/json".parse().unwrap());
        crate::json_body::parse::<RatingIn>(&h, body.as_bytes()).map_err(|e| e.to_string())
    }

    #[test]
    fn rating_bodies_are_validated_field_by_field() {
        let r = parse_rating(r#"{"step_id": 3, "stars": 5, "rater": "ana"}"#).unwrap();
        assert_eq!((r.step_id, r.stars.get(), r.rater.as_str()), (3, 5, "ana"));
        assert_eq!(parse_rating(r#"{"step_id": 3, "stars": 0, "rater": "ana"}"#).unwrap().stars.get(), 0);
        for (body, field) in [
            (r#"{"stars": 5, "rater": "a"}"#, "step_id"),
            (r#"{"step_id": 1.5, "stars": 5, "rater": "a"}"#, "step_id"),
            (r#"{"step_id": "1", "stars": 5, "rater": "a"}"#, "step_id"),
            (r#"{"step_id": 1, "stars": 6, "rater": "a"}"#, "stars"),
            (r#"{"step_id": 1, "stars": -1, "rater": "a"}"#, "stars"),
            (r#"{"step_id": 1, "stars": 2.5, "rater": "a"}"#, "stars"),
            (r#"{"step_id": 1, "stars": "3", "rater": "a"}"#, "stars"),
            (r#"{"step_id": 1, "stars": 3}"#, "rater"),
            (r#"{"step_id": 1, "stars": 3, "rater": ""}"#, "rater"),
            (r#"{"step_id": 1, "stars": 3, "rater": 7}"#, "rater"),
            (r#"{"step_id": 1, "stars": 3, "rater": "a", "extra": 1}"#, "extra"),
            (r#"{"step_id": 1, "stars": 3, "rater": "a", "rater": "b"}"#, "body"),
            ("[1, 2]", "body"),
            // By position, serde would read it as a rating: bodies are objects.
            (r#"[3, 5, "ana"]"#, "body"),
            ("not json", "body"),
        ] {
            let e = parse_rating(body).unwrap_err();
            assert!(e.starts_with(&format!("{field}:")), "{body}: {e}");
        }
        assert_eq!(parse_rating(r#"{"step_id": 1, "stars": 6, "rater": "a"}"#).unwrap_err(), "stars: must be an integer 0-5 (0 = collision), got 6");
        assert_eq!(parse_rating(r#"{"step_id": 1, "rater": "a"}"#).unwrap_err(), "stars: missing");
        assert_eq!(parse_rating("").unwrap_err(), "step_id: missing", "an empty body is an empty object");
        let e = parse_rating(r#"{"step_id": 1, "stars": 3, "rater": "a", "extra": 1}"#).unwrap_err();
        assert!(e.starts_with("extra: unknown field (expected one of step_id, stars, rater"), "{e}");
        let long = format!(r#"{{"step_id": 1, "stars": 3, "rater": "{}"}}"#, "é".repeat(65));
        assert_eq!(parse_rating(&long).unwrap_err(), "rater: must be 1-64 characters, got 65");
        let ok64 = format!(r#"{{"step_id": 1, "stars": 3, "rater": "{}"}}"#, "é".repeat(64));
        assert!(parse_rating(&ok64).is_ok());
        // Declared as something else than JSON: 415.
        assert!(matches!(crate::json_body::parse::<RatingIn>(&HeaderMap::new(), b"{}"), Err(ApiError::UnsupportedMedia(_))));
    }

    #[test]
    fn websocket_messages_are_typed() {
        let m = |t: &str| serde_json::from_str::<ClientMessage>(t).ok();
        assert_eq!(m(r#"{"type": "hello", "rater": "e\u0301ve"}"#), Some(ClientMessage::Hello { rater: RaterName::try_from("\u{e9}ve").unwrap() }));
        assert_eq!(m(r#"{"type": "replay"}"#), Some(ClientMessage::Replay));
        for bad in [r#"{"type": "hello", "rater": ""}"#, r#"{"type": "hello"}"#, r#"{"type": "admin"}"#, "{}", "hello"] {
            assert_eq!(m(bad), None, "{bad}");
        }
    }
}
