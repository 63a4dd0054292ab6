//! The one shape of every error answer of both apps: `{"error": "reason"}`, typed
//! `application/json`, whoever made it — a handler, the token check, axum's router (404,
//! 405) or its body limit (413). A middleware rewrites the answers that are not in that
//! shape yet, keeping their status and headers (`Allow`, `WWW-Authenticate`). Handlers and
//! extractors refuse with [`ApiError`], whose `IntoResponse` is that shape.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::Response;

/// A refused request: its status and the reason the answer gives, `{"error": reason}`. Every
/// handler and extractor of both apps answers errors through this one type.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ApiError {
    /// 400: a field or the body is invalid; the reason starts with the field's name.
    #[error("{0}")]
    BadRequest(String),
    /// 403: a field the caller may not set.
    #[error("{0}")]
    Forbidden(String),
    /// 404: no such thing.
    #[error("{0}")]
    NotFound(String),
    /// 409: the request conflicts with what is stored (a step not open, a second ranking).
    #[error("{0}")]
    Conflict(String),
    /// 413: the body is over the route's limit.
    #[error("{0}")]
    TooLarge(String),
    /// 415: the body is not declared as JSON.
    #[error("{0}")]
    UnsupportedMedia(String),
    /// 429: too many requests; try again after `retry_after_s` seconds (the `Retry-After`
    /// header).
    #[error("{reason}")]
    TooMany {
        /// Why.
        reason: String,
        /// Seconds to wait.
        retry_after_s: u64,
    },
    /// 500: the server failed (the database, a file).
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    /// A 500 for `e`, its causes included.
    pub fn internal(what: &str, e: &(dyn std::error::Error + 'static)) -> ApiError {
        ApiError::Internal(format!("{what}: {}", chain(e)))
    }

    /// The answer's status.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMedia(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::TooMany { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

impl axum::response::IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut r = Response::new(body(&self.to_string()));
        *r.status_mut() = self.status();
        r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
        if let ApiError::TooMany { retry_after_s, .. } = self {
            r.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s));
        }
        r
    }
}

/// An error and its causes on one line, `outer: cause: cause`, as the binary prints errors.
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut next = e.source();
    while let Some(c) = next {
        s.push_str(": ");
        s.push_str(&c.to_string());
        next = c.source();
    }
    s
}

/// The error body: `{"error": reason}`.
pub fn body(reason: &str) -> Body {
    Body::from(serde_json::json!({ "error": reason }).to_string())
}

/// What an error of `code` says when its maker said nothing of use.
fn reason_of(code: StatusCode) -> String {
    match code {
        StatusCode::NOT_FOUND => "not found: no such page or API".into(),
        StatusCode::METHOD_NOT_ALLOWED => "method not allowed (see the Allow header)".into(),
        StatusCode::PAYLOAD_TOO_LARGE => "body: too large".into(),
        c => c.canonical_reason().unwrap_or("error").to_lowercase(),
    }
}

/// Rewrites an error answer that is not JSON into `{"error": ...}` (its text, if it had
/// one, as the reason).
pub async fn json_errors(req: Request, next: Next) -> Response {
    let resp = next.run(req).await;
    let code = resp.status();
    let is_json = resp.headers().get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(code.is_client_error() || code.is_server_error()) || is_json {
        return resp;
    }
    let (mut parts, old) = resp.into_parts();
    let text = axum::body::to_bytes(old, 16 * 1024).await.map(|b| String::from_utf8_lossy(&b).trim().to_string()).unwrap_or_default();
    // axum's own texts ("Failed to buffer the request body: length limit exceeded") say less
    // than ours for the limit.
    let reason = if text.is_empty() || code == StatusCode::PAYLOAD_TOO_LARGE { reason_of(code) } else { text };
    parts.headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, body(&reason))
}

/// The apps' icon (both pages ask for `/favicon.ico`, which used to answer 401 or 404): a
/// small drone over a camera frame, as SVG.
pub const FAVICON_SVG: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 32 32"><rect x="3" y="9" width="26" height="18" rx="3" fill="#1f77b4"/><circle cx="16" cy="18" r="5.5" fill="#fff"/><circle cx="16" cy="18" r="3" fill="#1f77b4"/><rect x="7" y="4" width="18" height="3" rx="1.5" fill="#444"/></svg>"##;
