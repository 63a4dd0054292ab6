//! The rating app through its real HTTP API and WebSocket: a real training run, a real SQLite
//! file and a real server on loopback. Auth, every validation case, the 409s,
//! commit-before-acknowledge, the frame stream and replay, the CSV, and the run's outputs.

mod common;

use std::time::{Duration, Instant};

use common::cdp::{http, raw_http};
use common::rate_run::{TOKEN, quick_config, start, start_manual};
use serde_json::Value;
use tungstenite::Message;

#[test]
fn the_api_needs_the_token_everywhere() {
    let mut run = start(quick_config(0.5), 1, 50.0);
    let host = run.host();
    for path in ["/", "/api/status", "/api/ratings.csv", "/ws", "/nothing-here"] {
        assert_eq!(http(&host, "GET", path, None, None).0, 401, "{path} without a token");
        assert_eq!(http(&host, "GET", path, Some("wrong-token-000"), None).0, 401, "{path} with a wrong token");
        assert_eq!(http(&host, "GET", &format!("{path}?token=wrong-token-000"), None, None).0, 401, "{path} with a wrong query token");
    }
    assert_eq!(http(&host, "POST", "/api/ratings", None, Some(r#"{"step_id":1,"stars":3,"rater":"a"}"#)).0, 401);
    // Every error in the documented shape, {"error": reason} as JSON (issue 22, item 11).
    let post_big = format!(r#"{{"pad": "{}"}}"#, "x".repeat(5000));
    for (method, path, token, body, code) in [
        ("GET", "/api/status", None, None, 401),
        ("GET", "/nothing-here", Some(TOKEN), None, 404),
        ("GET", "/api/ratings", Some(TOKEN), None, 405),
        ("DELETE", "/api/status", Some(TOKEN), None, 405),
        ("POST", "/api/ratings", Some(TOKEN), Some(post_big.as_str()), 413),
    ] {
        let (got, text) = http(&host, method, path, token, body);
        assert_eq!(got, code, "{method} {path}: {text}");
        let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{method} {path} -> {code}: not JSON ({e}): {text:?}"));
        assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()), "{method} {path}: {text}");
    }
    // The icon needs no token (browsers ask for it on their own).
    let (code, raw) = raw_http(&host, b"GET /favicon.ico HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
    assert_eq!(code, 200);
    assert!(raw.to_ascii_lowercase().contains("content-type: image/svg+xml") && raw.contains("<svg"), "{raw}");
    // Both ways of passing the right one work.
    assert_eq!(http(&host, "GET", &format!("/api/status?token={TOKEN}"), None, None).0, 200);
    let (code, page) = http(&host, "GET", "/", Some(TOKEN), None);
    assert_eq!(code, 200);
    assert!(page.contains("rate the shots") && page.contains("/api/ratings"), "{page}");
    // The page's URL holds the token: no Referer to other sites, no cached copy (issue 22,
    // item 12).
    let (code, raw) = raw_http(&host, format!("GET /?token={TOKEN} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes());
    assert_eq!(code, 200);
    let head = raw.split("\r\n\r\n").next().unwrap().to_ascii_lowercase();
    assert!(head.contains("referrer-policy: no-referrer") && head.contains("cache-control: no-store"), "{head}");
    // Finish the run so the test ends cleanly.
    let id = run.next_open(0);
    assert_eq!(run.rate(id, 3, "closer").0, 200);
    let id = run.next_open(id);
    assert_eq!(run.rate(id, 3, "closer").0, 200);
    run.finish();
}

#[test]
fn bad_ratings_are_400_naming_the_field_and_oversized_bodies_413() {
    let mut run = start(quick_config(0.5), 1, 50.0);
    let id = run.next_open(0);
    for (body, field) in [
        (format!(r#"{{"step_id": {id}, "stars": 6, "rater": "ana"}}"#), "stars"),
        (format!(r#"{{"step_id": {id}, "stars": -1, "rater": "ana"}}"#), "stars"),
        (format!(r#"{{"step_id": {id}, "stars": 2.5, "rater": "ana"}}"#), "stars"),
        (format!(r#"{{"step_id": {id}, "stars": "4", "rater": "ana"}}"#), "stars"),
        (format!(r#"{{"step_id": {id}, "rater": "ana"}}"#), "stars"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": ""}}"#), "rater"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": "{}"}}"#, "x".repeat(65)), "rater"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": "a\u0007b"}}"#), "rater"),
        (format!(r#"{{"step_id": {id}, "stars": 4}}"#), "rater"),
        (r#"{"step_id": "one", "stars": 4, "rater": "ana"}"#.to_string(), "step_id"),
        (r#"{"stars": 4, "rater": "ana"}"#.to_string(), "step_id"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": "ana", "admin": true}}"#), "admin"),
        ("{not json".to_string(), "body"),
        // Issue 22, item 12: a repeated key (which one counts?) and names that show nothing.
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": "ana", "rater": "bob"}}"#), "body"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": "\u200b\u200d\ufeff"}}"#), "rater"),
        (format!(r#"{{"step_id": {id}, "stars": 4, "rater": " \u2060 "}}"#), "rater"),
    ] {
        let (code, resp) = run.post("/api/ratings", &body);
        assert_eq!(code, 400, "{body} -> {resp}");
        let err: Value = serde_json::from_str(&resp).unwrap();
        assert!(err["error"].as_str().unwrap().starts_with(&format!("{field}:")), "{body} -> {resp}");
    }
    // Over 4 KiB: refused before it is read.
    let big = format!(r#"{{"step_id": {id}, "stars": 4, "rater": "ana", "pad": "{}"}}"#, "x".repeat(5000));
    assert_eq!(run.post("/api/ratings", &big).0, 413);
    let req = format!("POST /api/ratings HTTP/1.1\r\nHost: x\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n{}", "x".repeat(5000));
    assert_eq!(raw_http(&run.host(), req.as_bytes()).0, 413);
    // Not declared as JSON: 415, whatever the body.
    let good = format!(r#"{{"step_id": {id}, "stars": 4, "rater": "ana"}}"#);
    for ct in ["text/plain", "application/x-www-form-urlencoded"] {
        let req = format!("POST /api/ratings HTTP/1.1\r\nHost: x\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: {ct}\r\nContent-Length: {}\r\n\r\n{good}", good.len());
        assert_eq!(raw_http(&run.host(), req.as_bytes()).0, 415, "{ct}");
    }
    let req = format!("POST /api/ratings HTTP/1.1\r\nHost: x\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Length: {}\r\n\r\n{good}", good.len());
    assert_eq!(raw_http(&run.host(), req.as_bytes()).0, 415, "no Content-Type");
    // None of that was stored; a good rating still is.
    assert_eq!(run.status()["ratings"], 0);
    // "José" typed with a combining accent is the same rater as with the one character (ana
    // is present, so the step stays open after José's rating).
    run.hub.hello("ana");
    assert_eq!(run.rate(id, 3, "Jose\u{301}").0, 200);
    let (code, body) = run.rate(id, 3, "Jos\u{e9}");
    assert!(code == 409 && body.contains("already rated"), "the NFC form is one rater: {code} {body}");
    assert_eq!(run.status()["rated_by"], serde_json::json!(["Jos\u{e9}"]));
    assert_eq!(run.rate(id, 4, "ana").0, 200);
    let id2 = run.next_open(id);
    assert_eq!(run.rate(id2, 4, "ana").0, 200);
    run.finish();
}

#[test]
fn conflicts_commit_before_ack_and_the_closing_rules() {
    // A long window: a step closes only when every present rater has rated.
    let mut run = start(quick_config(30.0), 2, 50.0);
    let db = run.dir.path().join("run/ratings.sqlite");
    let id = run.next_open(0);
    // An unknown step and a future one are not open.
    assert_eq!(run.rate(9999, 3, "ana").0, 409);
    assert_eq!(run.rate(id + 1, 3, "ana").0, 409);
    // Bob is watching (his page said hello over the WebSocket): the step waits for him.
    let (mut bob, _) = tungstenite::connect(format!("ws://{}/ws?token={TOKEN}", run.host())).unwrap();
    bob.send(Message::Text(r#"{"type": "hello", "rater": "bob"}"#.into())).unwrap();
    run.wait("bob's hello", |s| s["raters_present"].as_array().unwrap().iter().any(|r| r == "bob"));
    let (code, body) = run.rate(id, 5, "ana");
    assert_eq!(code, 200, "{body}");
    // Acknowledged means committed: another connection sees the row at once.
    let conn = rusqlite::Connection::open(&db).unwrap();
    let stars: i64 = conn.query_row("SELECT stars FROM ratings WHERE step_id = ?1 AND rater = 'ana'", [id], |r| r.get(0)).unwrap();
    assert_eq!(stars, 5);
    let s = run.status();
    assert_eq!(s["awaiting"]["id"], id, "the step stays open for bob: {s}");
    assert_eq!(s["rated_by"], serde_json::json!(["ana"]));
    // Ana again: 409, and nothing changes.
    let (code, body) = run.rate(id, 1, "ana");
    assert_eq!(code, 409, "{body}");
    assert!(body.contains("already rated"), "{body}");
    // Bob's rating closes it: reward = mean of mapped stars = (1.0 + (−0.5)) / 2.
    assert_eq!(run.rate(id, 1, "bob").0, 200);
    let next = run.next_open(id);
    assert_eq!(run.rate(id, 4, "carol").0, 409, "a closed step takes no ratings");
    // Carol has been seen now: the open steps wait for her too.
    assert!(run.status()["raters_present"].as_array().unwrap().iter().any(|r| r == "carol"));
    let (status, reward, n, reason): (String, f64, i64, String) = conn.query_row("SELECT status, reward, n_ratings, close_reason FROM steps WHERE id = ?1", [id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))).unwrap();
    assert_eq!((status.as_str(), n, reason.as_str()), ("closed", 2, "all_raters"));
    assert!((reward - 0.25).abs() < 1e-12, "{reward}");
    // Every rating so far, as CSV, with its step's hand-crafted reward beside it.
    let (code, csv) = run.get("/api/ratings.csv");
    assert_eq!(code, 200);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "rating_id,step_id,episode,step,shot,rater,stars,reward,rated_at,handcrafted_reward");
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(lines[1].contains(",ana,5,1,") && lines[2].contains(",bob,1,-0.5,"), "{csv}");
    assert_eq!(run.rate(next, 3, "ana").0, 200);
    assert_eq!(run.rate(next, 3, "bob").0, 200);
    assert_eq!(run.status()["awaiting"]["id"], next, "waiting for carol");
    assert_eq!(run.rate(next, 3, "carol").0, 200);
    let mut last = next;
    for _ in 0..2 {
        let id = run.next_open(last);
        last = id;
        assert_eq!(run.rate(id, 2, "ana").0, 200);
        assert_eq!(run.rate(id, 2, "carol").0, 200);
        let (code, body) = run.rate(id, 2, "bob");
        let row: (String, String, i64) = conn.query_row("SELECT status, close_reason, n_ratings FROM steps WHERE id = ?1", [id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?))).unwrap_or_default();
        assert_eq!(code, 200, "step {id}: {body}; status {}; row {row:?}", run.status());
        run.wait("the step to close", |s| s["awaiting"]["id"].as_i64() != Some(id));
    }
    let report = run.finish();
    assert_eq!(report.episodes, 2);
    let rows: i64 = conn.query_row("SELECT COUNT(*) FROM ratings", [], |r| r.get(0)).unwrap();
    assert_eq!(rows, 11);
    // metrics.csv carries both rewards per episode.
    let metrics = std::fs::read_to_string(run.dir.path().join("run/metrics.csv")).unwrap();
    assert!(metrics.starts_with("episode,steps,mean_reward_per_step,return,epsilon,loss,updates,collided,rated_steps,mean_handcrafted_reward_per_step\n"), "{metrics}");
    let first: Vec<&str> = metrics.lines().nth(1).unwrap().split(',').collect();
    assert!((first[2].parse::<f64>().unwrap() - (0.25 + 0.25) / 2.0).abs() < 1e-9, "{metrics}");
    let config = std::fs::read_to_string(run.dir.path().join("run/config.toml")).unwrap();
    assert!(config.contains("reward_source = \"human\""), "{config}");
    // The [rate] table, resolved: every setting of the run, defaults included.
    assert!(config.contains("[rate]") && config.contains("jpeg_quality = 80") && config.contains("presence_s = 30.0"), "{config}");
}

#[test]
fn the_window_closes_a_step_without_the_absent() {
    // On a manual clock at real-time speed: the playback takes no real time, and the window
    // passes exactly when the test says (issue 22: a clock the tests control).
    let mut cfg = quick_config(20.0);
    cfg.rate.insert("presence_s".into(), toml::Value::Float(30.0));
    let mut run = start_manual(cfg, 1, 1.0);
    let id = run.next_open(0);
    // Dan opened the page (its WebSocket said hello) but never rates.
    run.hub.hello("dan");
    assert_eq!(run.rate(id, 5, "eve").0, 200);
    // Dan is present and has not rated: the step stays open, however long real time runs,
    // until 20 s of the run's clock have passed since eve's rating.
    std::thread::sleep(Duration::from_millis(300));
    run.hub.advance(Duration::from_millis(19_900));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(run.status()["awaiting"]["id"].as_i64(), Some(id), "the window has not passed yet");
    run.hub.advance(Duration::from_millis(100));
    let next = run.next_open(id);
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    let reason: String = conn.query_row("SELECT close_reason FROM steps WHERE id = ?1", [id], |r| r.get(0)).unwrap();
    assert_eq!(reason, "window");
    assert_eq!(run.rate(next, 5, "eve").0, 200);
    run.hub.advance(Duration::from_secs(20));
    run.finish();
}

#[test]
fn ratings_csv_neutralises_rater_names_a_spreadsheet_would_run() {
    // Issue 22, item 2: a rater named `=1+1` appeared as a formula in the export.
    let cfg = quick_config(0.3);
    let steps = cfg.sim.time.steps_per_episode;
    let mut run = start(cfg, 1, 50.0);
    let id = run.next_open(0);
    let names = ["=1+1", "@SUM(A1)", "+cmd|' /C calc'!A0", "-2", "plain, \"quoted\""];
    // All present, so that the step stays open until the last of them has rated.
    for name in names {
        run.hub.hello(name);
    }
    for (k, name) in names.iter().enumerate() {
        assert_eq!(run.rate(id, 1 + k as u8, name).0, 200, "{name}");
    }
    let (code, csv) = run.get("/api/ratings.csv");
    assert_eq!(code, 200);
    let raters: Vec<String> = csv::Reader::from_reader(csv.as_bytes()).records().map(|r| r.unwrap()[5].to_string()).collect();
    assert_eq!(raters, ["'=1+1", "'@SUM(A1)", "'+cmd|' /C calc'!A0", "'-2", "plain, \"quoted\""], "{csv}");
    // The stored names are what the raters typed.
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    let first: String = conn.query_row("SELECT rater FROM ratings ORDER BY id LIMIT 1", [], |r| r.get(0)).unwrap();
    assert_eq!(first, "=1+1");
    // The rest of the episode, one rating a step (each closes by the window).
    let mut last = id;
    for _ in 1..steps {
        last = run.next_open(last);
        assert_eq!(run.rate(last, 3, "=1+1").0, 200);
    }
    run.finish();
}

#[test]
fn an_unattended_run_times_out_into_its_recorded_fallback() {
    // A 5-minute timeout at real-time speed, on a manual clock: the test moves the clock.
    let mut cfg = quick_config(1.0);
    cfg.rate.insert("timeout_s".into(), toml::Value::Float(300.0));
    let mut run = start_manual(cfg, 2, 1.0);
    let mut last = 0;
    for _ in 0..4 {
        let id = run.next_open(last);
        run.hub.advance(Duration::from_secs(299));
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(run.status()["awaiting"]["id"].as_i64(), Some(id), "299 s of 300: still open");
        run.hub.advance(Duration::from_secs(1));
        last = id;
    }
    let report = run.finish();
    assert_eq!(report.episodes, 2);
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    let skipped: i64 = conn.query_row("SELECT COUNT(*) FROM steps WHERE status = 'skipped' AND close_reason = 'timeout' AND reward IS NULL", [], |r| r.get(0)).unwrap();
    assert_eq!(skipped, 4);
    let metrics = std::fs::read_to_string(run.dir.path().join("run/metrics.csv")).unwrap();
    // No transition stored: 0 rated steps per episode.
    for line in metrics.lines().skip(1) {
        assert_eq!(line.split(',').nth(8), Some("0"), "{metrics}");
    }
}

#[test]
fn the_websocket_streams_jpeg_frames_status_and_replays() {
    let mut run = start(quick_config(0.5), 1, 20.0);
    let (mut ws, _) = tungstenite::connect(format!("ws://{}/ws?token={TOKEN}", run.host())).unwrap();
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    }
    // Without a token the upgrade is refused.
    assert!(tungstenite::connect(format!("ws://{}/ws", run.host())).is_err());
    ws.send(Message::text(r#"{"type": "hello", "rater": "wsuser"}"#)).unwrap();
    let (mut frames, mut statuses, mut open_id) = (0, 0, None);
    let start = Instant::now();
    while open_id.is_none() || frames == 0 {
        assert!(start.elapsed() < Duration::from_secs(60), "no frames/open step over the WebSocket");
        match ws.read().unwrap() {
            Message::Binary(b) => {
                let n = u32::from_le_bytes(b[..4].try_into().unwrap()) as usize;
                let head: Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
                assert_eq!(head["replay"], false);
                assert!(head["shot"].is_string() && head["episode"] == 1);
                let jpeg = &b[4 + n..];
                let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).unwrap();
                assert_eq!((img.width(), img.height()), (640, 360));
                frames += 1;
            }
            Message::Text(t) => {
                let s: Value = serde_json::from_str(t.as_str()).unwrap();
                statuses += 1;
                if let Some(id) = s["awaiting"]["id"].as_i64() {
                    open_id = Some(id);
                }
            }
            _ => {}
        }
    }
    assert!(statuses >= 1);
    // The hello counted: wsuser is present, so the step waits for them.
    let s = run.status();
    assert!(s["raters_present"].as_array().unwrap().iter().any(|r| r == "wsuser"), "{s}");
    // A replay sends the last step's frames again, flagged as such.
    ws.send(Message::text(r#"{"type": "replay"}"#)).unwrap();
    let mut replayed = 0;
    while replayed < frames {
        if let Message::Binary(b) = ws.read().unwrap() {
            let n = u32::from_le_bytes(b[..4].try_into().unwrap()) as usize;
            let head: Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
            if head["replay"] == true {
                replayed += 1;
            }
        }
    }
    let id = open_id.unwrap();
    assert_eq!(run.rate(id, 4, "wsuser").0, 200);
    let id = run.next_open(id);
    assert_eq!(run.rate(id, 4, "wsuser").0, 200);
    run.finish();
}

#[test]
fn slow_clients_are_cut_off_and_huge_declared_bodies_refused_at_once() {
    // Issue 22, item 5: slow-header and slow-body connections stayed open for ever, and a
    // declared Content-Length of 10^12 with a 2-byte body waited instead of answering 413.
    use std::io::{Read, Write};
    let mut run = start(quick_config(0.5), 1, 50.0);
    let host = run.host();
    // Declared too large: 413 at once, the body never read.
    let t = Instant::now();
    let req = format!("POST /api/ratings HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: 1000000000000\r\n\r\n{{}}");
    let mut s = std::net::TcpStream::connect(&host).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut buf = [0u8; 512];
    let n = s.read(&mut buf).unwrap();
    let head = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(head.starts_with("HTTP/1.1 413") && head.contains("\"error\""), "{head}");
    assert!(t.elapsed() < Duration::from_secs(3), "answered after {:?}", t.elapsed());
    // A slow header and a slow body, side by side: both connections end within the limits.
    let slow = |first: String| {
        let host = host.clone();
        std::thread::spawn(move || {
            let mut s = std::net::TcpStream::connect(&host).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
            s.write_all(first.as_bytes()).unwrap();
            let t = Instant::now();
            let mut out = vec![];
            let _ = s.read_to_end(&mut out);
            (t.elapsed(), String::from_utf8_lossy(&out).to_string())
        })
    };
    let header = slow(format!("GET /api/status HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"));
    let body = slow(format!("POST /api/ratings HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"st"));
    let (t_header, _) = header.join().unwrap();
    let (t_body, answer) = body.join().unwrap();
    let (h, r) = (cinedrone_web::serve::HEADER_TIMEOUT, cinedrone_web::serve::REQUEST_TIMEOUT);
    assert!(t_header >= h - Duration::from_secs(1) && t_header < h + Duration::from_secs(5), "slow header closed after {t_header:?}");
    assert!(t_body >= r - Duration::from_secs(1) && t_body < r + Duration::from_secs(5), "slow body closed after {t_body:?}");
    assert!(answer.starts_with("HTTP/1.1 408") && answer.contains("\"error\""), "{answer}");
    // The server still serves.
    assert_eq!(run.get("/api/status").0, 200);
    let id = run.next_open(0);
    assert_eq!(run.rate(id, 3, "ana").0, 200);
    let id = run.next_open(id);
    assert_eq!(run.rate(id, 3, "ana").0, 200);
    run.finish();
}

#[test]
fn a_flood_of_made_up_rater_names_changes_nothing() {
    // Issue 22, item 6: 5,000 calls to /api/status?rater=floodN grew the status message from
    // 6 KB to 321 KB, listed 302 strangers on every page and made steps wait for the window.
    // On the manual clock: the 400 hellos below are present raters, whom the last step waits
    // for until its 30 s window passes (the test moves the clock rather than waiting).
    let mut run = start_manual(quick_config(30.0), 1, 50.0);
    let id = run.next_open(0);
    for k in 0..500 {
        assert_eq!(run.get(&format!("/api/status?rater=flood{k}")).0, 200);
    }
    let s = run.status();
    assert_eq!((s["raters_present"].as_array().unwrap().len(), s["raters_present_count"].as_u64()), (0, Some(0)), "{s}");
    // A real rater's rating closes the step at once: nobody made-up is waited for.
    assert_eq!(run.rate(id, 4, "ana").0, 200);
    let next = run.next_open(id);
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    let reason: String = conn.query_row("SELECT close_reason FROM steps WHERE id = ?1", [id], |r| r.get(0)).unwrap();
    assert_eq!(reason, "all_raters");
    // Ana, known now, stays present through the status endpoint.
    assert_eq!(run.get("/api/status?rater=ana").0, 200);
    assert_eq!(run.status()["raters_present"], serde_json::json!(["ana"]));
    // Hellos are capped too: the list and the message stay bounded.
    for k in 0..400 {
        run.hub.hello(&format!("hello{k:03}"));
    }
    let (code, body) = run.get("/api/status");
    assert_eq!(code, 200);
    let s: Value = serde_json::from_str(&body).unwrap();
    let listed = s["raters_present"].as_array().unwrap().len();
    let count = s["raters_present_count"].as_u64().unwrap() as usize;
    assert!(listed <= cinedrone_web::rate::hub::STATUS_PRESENT && count <= cinedrone_web::rate::hub::MAX_PRESENT, "{listed} listed, {count} present");
    assert!(body.len() < 8 * 1024, "status message of {} bytes", body.len());
    assert_eq!(run.rate(next, 4, "ana").0, 200);
    run.hub.advance(Duration::from_secs(31));
    run.finish();
}
