//! The HTTP server loop of both apps, with the limits a public page needs that
//! `axum::serve` does not set: a client must send its request headers within
//! [`HEADER_TIMEOUT`] and its whole request (headers and body) within [`REQUEST_TIMEOUT`], or
//! its connection is dropped (408 for a slow body); a body declared larger than the route's
//! limit is refused with 413 at once, before any of it is read. (40 slow-header and 40
//! slow-body connections were still open after 65 s, and `Content-Length: 10^12` with a
//! 2-byte body waited instead of answering.) Each request carries the client's address as
//! axum's `ConnectInfo`.

use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::extract::{ConnectInfo, Request};
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto::Builder;
use hyper_util::service::TowerToHyperService;
use tower::ServiceExt as _;

/// Time a client has to send its request headers (s).
pub const HEADER_TIMEOUT: Duration = Duration::from_secs(10);
/// Time a request has to arrive whole and be answered, body included (s).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(20);

/// Serves `app` on `listener` until the listener fails.
pub async fn serve(listener: tokio::net::TcpListener, app: Router) -> std::io::Result<()> {
    loop {
        let (stream, peer) = match listener.accept().await {
            Ok(x) => x,
            // Out of file descriptors and the like: back off and go on, as axum does.
            Err(e) if is_transient(&e) => {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
            Err(e) => return Err(e),
        };
        let svc = app.clone().map_request(move |req: Request<hyper::body::Incoming>| {
            let mut req = req.map(Body::new);
            req.extensions_mut().insert(ConnectInfo(peer));
            req
        });
        tokio::spawn(async move {
            let mut b = Builder::new(TokioExecutor::new());
            b.http1().timer(TokioTimer::new()).header_read_timeout(HEADER_TIMEOUT);
            // A connection that errs (a timeout, a reset) is simply closed.
            let _ = b.serve_connection_with_upgrades(TokioIo::new(stream), TowerToHyperService::new(svc)).await;
        });
    }
}

fn is_transient(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::*;
    matches!(e.kind(), ConnectionRefused | ConnectionAborted | ConnectionReset | Interrupted | WouldBlock) || e.raw_os_error().is_some_and(|c| c == 24 || c == 23)
}

/// A middleware: refuses a body declared over `max` bytes with 413 before reading it, and
/// answers 408 when the request is not done within [`REQUEST_TIMEOUT`].
pub async fn limits(max: usize, req: Request, next: Next) -> Response {
    let declared = req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.trim().parse::<u64>().ok());
    if declared.is_some_and(|n| n > max as u64) {
        let mut r = (StatusCode::PAYLOAD_TOO_LARGE, crate::errors::body(&format!("body: declared {} bytes, at most {max} are taken", declared.unwrap_or(0)))).into_response();
        r.headers_mut().insert(header::CONTENT_TYPE, header::HeaderValue::from_static("application/json"));
        // The unread body stays on the connection: close it rather than read gigabytes.
        r.headers_mut().insert(header::CONNECTION, header::HeaderValue::from_static("close"));
        return r;
    }
    match tokio::time::timeout(REQUEST_TIMEOUT, next.run(req)).await {
        Ok(r) => r,
        Err(_) => {
            let mut r = (StatusCode::REQUEST_TIMEOUT, crate::errors::body("request: not received in time")).into_response();
            r.headers_mut().insert(header::CONTENT_TYPE, header::HeaderValue::from_static("application/json"));
            r.headers_mut().insert(header::CONNECTION, header::HeaderValue::from_static("close"));
            r
        }
    }
}
