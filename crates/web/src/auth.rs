//! Access tokens shared by the web apps: every route requires the token, given as
//! `?token=T` or `Authorization: Bearer T`; anything else is answered 401. Tokens are compared
//! in constant time, so a wrong guess does not leak how many characters were right.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// A random token of 32 hex digits from the operating system's generator.
pub fn random_token() -> String {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    // /dev/urandom is always there on the Linux machines this runs on; a failed read is a
    // broken system, and a predictable token would be worse than stopping.
    std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut bytes)).expect("reading /dev/urandom for a token");
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Creates `path` readable and writable by its owner only (mode 600) unless it exists, so a
/// database that will hold tokens, names and ratings is never readable by other users of
/// the machine, not even for a moment. SQLite gives its `-wal` and `-shm` files the mode of
/// the database, so they are private too.
pub fn create_private_file(path: &std::path::Path) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    match std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(path) {
        Ok(_) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(e),
    }
}

/// Checks a token given on the command line: 8–128 characters of `[A-Za-z0-9_-]`, so that it
/// survives a URL unescaped.
pub fn validate_token(token: &str) -> Result<(), String> {
    if !(8..=128).contains(&token.len()) {
        return Err(format!("must be 8 to 128 characters long, not {}", token.len()));
    }
    if !token.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_') {
        return Err("may hold only letters, digits, '-' and '_'".into());
    }
    Ok(())
}

/// A warning to print when `addr` is reachable from other machines.
pub fn bind_warning(addr: &SocketAddr) -> Option<String> {
    (!addr.ip().is_loopback()).then(|| format!("warning: listening on {addr}, reachable from other machines; anyone with the token can use it, and the token travels in the URL unencrypted: put TLS in front (README, \"Serving beyond this machine\")"))
}

/// The URLs by which a server listening on `addr` can be reached, `path` appended: `addr`
/// itself, unless it is the unspecified address (`0.0.0.0`, `::`), which is no address to
/// send anyone; then each of this machine's addresses of that family, those other
/// machines can reach first and loopback last. (`--bind 0.0.0.0` printed
/// `http://0.0.0.0:PORT/...` as the link to send.)
pub fn reachable_urls(addr: SocketAddr, path: &str) -> Vec<String> {
    let url = |ip: std::net::IpAddr| format!("http://{}{path}", SocketAddr::new(ip, addr.port()));
    if !addr.ip().is_unspecified() {
        return vec![url(addr.ip())];
    }
    let mut ips: Vec<std::net::IpAddr> = if_addrs::get_if_addrs().unwrap_or_default().into_iter().map(|i| i.ip()).filter(|ip| ip.is_ipv4() == addr.is_ipv4() || addr.is_ipv6()).collect();
    // Link-local IPv6 needs a zone id, which a URL cannot carry.
    ips.retain(|ip| !matches!(ip, std::net::IpAddr::V6(v6) if v6.is_unicast_link_local()));
    ips.sort_by_key(|ip| (ip.is_loopback(), !ip.is_ipv4(), *ip));
    ips.dedup();
    if ips.is_empty() {
        ips.push(if addr.is_ipv4() { std::net::Ipv4Addr::LOCALHOST.into() } else { std::net::Ipv6Addr::LOCALHOST.into() });
    }
    ips.into_iter().map(url).collect()
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The token a request carries, from `Authorization: Bearer T` or the `token` query parameter.
pub fn request_token(req: &Request) -> Option<String> {
    if let Some(v) = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok())
        && let Some(t) = v.strip_prefix("Bearer ")
    {
        return Some(t.trim().to_string());
    }
    let query = req.uri().query()?;
    query.split('&').find_map(|kv| kv.strip_prefix("token=")).map(|t| t.to_string())
}

/// Middleware: passes requests with the right token, answers 401 to the rest.
pub async fn require_token(State(token): State<Arc<str>>, req: Request, next: Next) -> Response {
    // The icon is the one thing served without the token: browsers ask for it on their own.
    if req.uri().path() == "/favicon.ico" {
        return ([(header::CONTENT_TYPE, "image/svg+xml"), (header::CACHE_CONTROL, "public, max-age=86400")], crate::errors::FAVICON_SVG).into_response();
    }
    match request_token(&req) {
        Some(t) if constant_time_eq(t.as_bytes(), token.as_bytes()) => next.run(req).await,
        _ => (StatusCode::UNAUTHORIZED, [(header::WWW_AUTHENTICATE, "Bearer"), (header::CONTENT_TYPE, "application/json")], crate::errors::body("unauthorized: pass the token as ?token=T or Authorization: Bearer T")).into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unspecified_bind_prints_the_machines_addresses_not_0_0_0_0() {
        let urls = reachable_urls("0.0.0.0:8080".parse().unwrap(), "/?token=t");
        assert!(!urls.is_empty());
        let machine: Vec<std::net::IpAddr> = if_addrs::get_if_addrs().unwrap().into_iter().map(|i| i.ip()).collect();
        for u in &urls {
            assert!(u.starts_with("http://") && u.ends_with(":8080/?token=t") && !u.contains("0.0.0.0"), "{u}");
            let ip: SocketAddr = u.trim_start_matches("http://").trim_end_matches("/?token=t").parse().unwrap();
            assert!(ip.is_ipv4() && machine.contains(&ip.ip()), "{u} is not an address of this machine ({machine:?})");
        }
        // Loopback, if listed, comes last: the first URL is the one to send.
        assert!(urls.iter().rev().skip(1).all(|u| !u.contains("127.0.0.1")), "{urls:?}");
        assert_eq!(reachable_urls("127.0.0.1:9".parse().unwrap(), "/"), ["http://127.0.0.1:9/"]);
        assert_eq!(reachable_urls("[::1]:9".parse().unwrap(), "/"), ["http://[::1]:9/"]);
    }

    #[test]
    fn tokens_are_random_hex_and_validated() {
        let (a, b) = (random_token(), random_token());
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
        assert!(validate_token(&a).is_ok());
        assert!(validate_token("short").is_err());
        assert!(validate_token("has space in it").is_err());
        assert!(validate_token(&"x".repeat(129)).is_err());
    }

    #[test]
    fn only_loopback_binds_quietly() {
        assert!(bind_warning(&"127.0.0.1:8080".parse().unwrap()).is_none());
        assert!(bind_warning(&"[::1]:8080".parse().unwrap()).is_none());
        assert!(bind_warning(&"0.0.0.0:8080".parse().unwrap()).is_some());
    }

    #[test]
    fn constant_time_compare() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"ab"));
    }
}
