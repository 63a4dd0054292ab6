//! A blocking HTTP client for talking to the apps' own servers: the simulated study
//! participants, `bench rate`'s raters and the tests. A thin wrapper over `ureq` (without
//! TLS: these servers are on loopback) that returns every status as a value, not an error,
//! since the callers check refusals as much as successes.

use std::time::Duration;

/// One blocking HTTP/1.1 request to `addr` with an optional bearer token and JSON body:
/// the status code and the body. An error only when no answer came (refused, timed out
/// after 60 s, not HTTP).
pub fn request(addr: impl std::fmt::Display, method: &str, path: &str, token: Option<&str>, body: Option<&str>) -> std::io::Result<(u16, String)> {
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).timeout_global(Some(Duration::from_secs(60))).build().into();
    let mut req = ureq::http::Request::builder().method(method).uri(format!("http://{addr}{path}"));
    if let Some(t) = token {
        req = req.header("Authorization", format!("Bearer {t}"));
    }
    if body.is_some() {
        req = req.header("Content-Type", "application/json");
    }
    let req = req.body(body.unwrap_or("").to_string()).map_err(std::io::Error::other)?;
    let mut resp = agent.run(req).map_err(std::io::Error::other)?;
    let code = resp.status().as_u16();
    let text = resp.body_mut().with_config().limit(u64::MAX).read_to_string().map_err(std::io::Error::other)?;
    Ok((code, text))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    /// A one-shot server that answers with `reply` and hands back what it was sent.
    fn serve_once(reply: &'static [u8]) -> (std::net::SocketAddr, std::thread::JoinHandle<String>) {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let h = std::thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            let mut buf = vec![0u8; 4096];
            let n = s.read(&mut buf).unwrap();
            s.write_all(reply).unwrap();
            String::from_utf8_lossy(&buf[..n]).into_owned()
        });
        (addr, h)
    }

    #[test]
    fn a_chunked_answer_with_multibyte_text_reads_whole() {
        // "é" is two bytes; a chunk boundary between them must not split the character.
        let (addr, h) = serve_once(b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n3\r\nab\xc3\r\n2\r\n\xa9!\r\n0\r\n\r\n");
        assert_eq!(request(addr, "GET", "/x", Some("tok"), None).unwrap(), (200, "abé!".to_string()));
        let sent = h.join().unwrap();
        assert!(sent.starts_with("GET /x HTTP/1.1\r\n") && sent.to_ascii_lowercase().contains("authorization: bearer tok"), "{sent}");
    }

    #[test]
    fn a_refusal_is_a_status_not_an_error() {
        let (addr, h) = serve_once(b"HTTP/1.1 403 Forbidden\r\nContent-Length: 4\r\nConnection: close\r\n\r\nnope");
        assert_eq!(request(addr, "POST", "/api", None, Some("{}")).unwrap(), (403, "nope".to_string()));
        assert!(h.join().unwrap().to_ascii_lowercase().contains("content-type: application/json"));
    }
}
