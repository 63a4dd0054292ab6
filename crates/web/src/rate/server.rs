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
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde::Deserialize;
use serde_json::{Value, json};

use super::{Broadcast, Hub, RatingRefused, rater_name};
use crate::json_body::{self, BodyError};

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

async fn status(State(hub): State<Arc<Hub>>, Query(q): Query<RaterQuery>) -> Response {
    if let Some(r) = q.rater.as_deref() {
        match rater_name(r) {
            Ok(name) => hub.seen(&name),
            Err(e) => return bad(format!("rater: {e}")),
        }
    }
    ([(header::CONTENT_TYPE, "application/json")], hub.status_json()).into_response()
}

fn bad(reason: String) -> Response {
    (StatusCode::BAD_REQUEST, axum::Json(json!({ "error": reason }))).into_response()
}

/// A validated rating.
#[derive(Debug, PartialEq)]
pub struct RatingIn {
    /// The step.
    pub step_id: i64,
    /// 0–5 stars.
    pub stars: u8,
    /// Who rates.
    pub rater: String,
}

/// Parses and validates a rating body; the error names the field.
pub fn parse_rating(body: &[u8]) -> Result<RatingIn, String> {
    let map = match json_body::object(body) {
        Ok(m) => m,
        Err(BodyError::Bad(e) | BodyError::MediaType(e)) => return Err(e),
    };
    if let Some(k) = map.keys().find(|k| !matches!(k.as_str(), "step_id" | "stars" | "rater")) {
        return Err(format!("{k}: unknown field (expected step_id, stars, rater)"));
    }
    let step_id = match map.get("step_id") {
        None => return Err("step_id: missing".into()),
        Some(x) => x.as_i64().filter(|_| x.is_i64() || x.is_u64()).ok_or_else(|| format!("step_id: must be an integer, got {x}"))?,
    };
    let stars = match map.get("stars") {
        None => return Err("stars: missing".into()),
        Some(x) => x.as_u64().filter(|s| *s <= 5).ok_or_else(|| format!("stars: must be an integer 0-5 (0 = collision), got {x}"))? as u8,
    };
    let rater = match map.get("rater") {
        None => return Err("rater: missing".into()),
        Some(Value::String(s)) => s.clone(),
        Some(x) => return Err(format!("rater: must be a string, got {x}")),
    };
    let rater = rater_name(&rater).map_err(|e| format!("rater: {e}"))?;
    Ok(RatingIn { step_id, stars, rater })
}

async fn post_rating(State(hub): State<Arc<Hub>>, headers: HeaderMap, body: Bytes) -> Response {
    if let Err(BodyError::MediaType(e) | BodyError::Bad(e)) = json_body::require_json(&headers) {
        return (StatusCode::UNSUPPORTED_MEDIA_TYPE, axum::Json(json!({ "error": e }))).into_response();
    }
    let r = match parse_rating(&body) {
        Ok(r) => r,
        Err(e) => return bad(e),
    };
    // The commit waits for the disk (synchronous = FULL): off the async workers.
    let h = hub.clone();
    let (step_id, stars, rater) = (r.step_id, r.stars, r.rater.clone());
    let res = tokio::task::spawn_blocking(move || h.rate(step_id, &rater, stars)).await;
    match res {
        Ok(Ok(())) => {
            let reward = cinedrone_reward::stars_to_reward(stars as i64).unwrap_or(f64::NAN);
            (StatusCode::OK, axum::Json(json!({"ok": true, "step_id": step_id, "rater": r.rater, "stars": stars, "reward": reward}))).into_response()
        }
        Ok(Err(RatingRefused::NotOpen(why))) => (StatusCode::CONFLICT, axum::Json(json!({ "error": why }))).into_response(),
        Ok(Err(RatingRefused::AlreadyRated)) => (StatusCode::CONFLICT, axum::Json(json!({ "error": format!("rater {:?} already rated step {step_id}", r.rater) }))).into_response(),
        Ok(Err(RatingRefused::Storage(why))) => (StatusCode::INTERNAL_SERVER_ERROR, axum::Json(json!({ "error": format!("not stored: {why}") }))).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, axum::Json(json!({ "error": format!("not stored: {e}") }))).into_response(),
    }
}

async fn ratings_csv(State(hub): State<Arc<Hub>>) -> Response {
    match tokio::task::spawn_blocking(move || hub.ratings_csv()).await {
        Ok(Ok(csv)) => ([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], csv).into_response(),
        Ok(Err(e)) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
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
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                    match v["type"].as_str() {
                        Some("hello") => {
                            if let Some(r) = v["rater"].as_str().and_then(|r| rater_name(r).ok()) {
                                let h = hub.clone();
                                let _ = tokio::task::spawn_blocking(move || h.hello(&r)).await;
                            }
                        }
                        Some("replay") => {
                            replay = hub.lock().last_frames.iter().cloned().collect();
                            next = tokio::time::Instant::now();
                        }
                        _ => {}
                    }
                }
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

    #[test]
    fn rating_bodies_are_validated_field_by_field() {
        assert_eq!(parse_rating(br#"{"step_id": 3, "stars": 5, "rater": "ana"}"#), Ok(RatingIn { step_id: 3, stars: 5, rater: "ana".into() }));
        assert_eq!(parse_rating(br#"{"step_id": 3, "stars": 0, "rater": "ana"}"#).unwrap().stars, 0);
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
            ("[1, 2]", "body"),
            ("not json", "body"),
        ] {
            let e = parse_rating(body.as_bytes()).unwrap_err();
            assert!(e.starts_with(&format!("{field}:")), "{body}: {e}");
        }
        let long = format!(r#"{{"step_id": 1, "stars": 3, "rater": "{}"}}"#, "é".repeat(65));
        assert!(parse_rating(long.as_bytes()).unwrap_err().starts_with("rater:"));
        let ok64 = format!(r#"{{"step_id": 1, "stars": 3, "rater": "{}"}}"#, "é".repeat(64));
        assert!(parse_rating(ok64.as_bytes()).is_ok());
    }
}
