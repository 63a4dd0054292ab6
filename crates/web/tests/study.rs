//! The user study through real HTTP: the API's validation, 401s, 409s and 413s, resuming a
//! participant across a server restart, clips with range requests, simulated participants,
//! and a headless Chromium participant going through every scene of the page.
//!
//! The fixture study has tiny MP4s made by ffmpeg from its test source (a real H.264 file
//! that Chromium plays), not rendered episodes: rendering is `study make`'s, tested in the CLI.

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use cinedrone_web::study::spec::{CLIP_DIR, ClipSpec, PolicySpec, SPEC_FILE, STUDY_VERSION, SceneSpec, StudyMeta, StudySpec, sha256_hex};
use cinedrone_web::study::{Db, Server, Study};
use common::cdp::{Browser, http, raw_http};
use serde_json::{Value, json};

const TOKEN: &str = "participant-token-1";
const ADMIN: &str = "admin-token-1";
const LABELS: [&str; 4] = ["hc", "human", "back", "random"];
/// The rewards the fixture's clips claim, per policy: what simulated participants rank by.
const REWARDS: [f64; 4] = [0.6, 0.5, 0.4, 0.1];

/// Writes a study of `scenes` scenes × the four policies into `dir`, with 2 s test-pattern
/// clips (each a different hue, so each file differs).
fn make_fixture(dir: &Path, scenes: usize) {
    let clips = dir.join(CLIP_DIR);
    std::fs::create_dir_all(&clips).unwrap();
    let mut spec = StudySpec {
        study: StudyMeta { version: STUDY_VERSION, duration_s: 2.0, fps: 10.0, order_seed: 3, made_by: "test".into() },
        policies: LABELS.iter().map(|l| PolicySpec { label: l.to_string(), policy: l.to_string(), paper_row: None }).collect(),
        scenes: (1..=scenes).map(|i| SceneSpec { id: format!("s{i}"), world: "blockworld-test1".into(), route: "path".into(), seed: i as u64 }).collect(),
        clips: vec![],
    };
    for s in 0..scenes {
        for (p, label) in LABELS.iter().enumerate() {
            let n = s * LABELS.len() + p;
            let file = format!("clip{n}.mp4");
            let status = std::process::Command::new("ffmpeg")
                .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi", "-i", "testsrc=duration=2:size=160x90:rate=10", "-vf", &format!("hue=h={}", n * 40), "-c:v", "libx264", "-pix_fmt", "yuv420p", "-movflags", "+faststart"])
                .arg(clips.join(&file))
                .status()
                .expect("ffmpeg (installed by ./scripts/setup)");
            assert!(status.success());
            let poster = format!("clip{n}.png");
            image::RgbImage::from_pixel(16, 9, image::Rgb([n as u8 * 20, 100, 200])).save(clips.join(&poster)).unwrap();
            let sha = sha256_hex(&std::fs::read(clips.join(&file)).unwrap());
            let poster_sha = sha256_hex(&std::fs::read(clips.join(&poster)).unwrap());
            spec.clips.push(ClipSpec { scene: format!("s{}", s + 1), policy: label.to_string(), file, sha256: sha, poster, poster_sha256: poster_sha, frames: 20, shots: vec!["back".into()], mean_reward_per_step: REWARDS[p], collided: false });
        }
    }
    std::fs::write(dir.join(SPEC_FILE), toml::to_string(&spec).unwrap()).unwrap();
}

/// Starts a study server for `dir` on an ephemeral loopback port in a background thread;
/// returns its address. `tokens` as `study serve` takes them (None: stored or random).
fn start(dir: &Path, token: Option<&str>, admin: Option<&str>) -> SocketAddr {
    let (tx, rx) = std::sync::mpsc::channel();
    let (dir, token, admin) = (dir.to_path_buf(), token.map(String::from), admin.map(String::from));
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        rt.block_on(async move {
            let server = Server::bind(&dir, "127.0.0.1:0".parse().unwrap(), token.as_deref(), admin.as_deref()).await.unwrap();
            tx.send(server.addr).unwrap();
            server.run().await.unwrap();
        });
    });
    rx.recv().unwrap()
}

fn get(addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, Value) {
    let (code, body) = http(&addr.to_string(), "GET", path, token, None);
    (code, serde_json::from_str(&body).unwrap_or(Value::String(body)))
}

fn post(addr: SocketAddr, path: &str, body: &str) -> (u16, Value) {
    let (code, body) = http(&addr.to_string(), "POST", path, Some(TOKEN), Some(body));
    (code, serde_json::from_str(&body).unwrap_or(Value::String(body)))
}

fn labels(next: &Value) -> Vec<String> {
    next["clips"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap().to_string()).collect()
}

#[test]
fn api_validates_refuses_twice_and_resumes_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 2);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let a = addr.to_string();

    // Every route wants the token: none, a wrong one, the admin token on participant routes
    // and the reverse are 401; the query form works.
    assert_eq!(http(&a, "GET", "/", None, None).0, 401);
    assert_eq!(http(&a, "GET", "/api/study", Some("wrong-token-x"), None).0, 401);
    assert_eq!(http(&a, "GET", "/clips/clip0.mp4", None, None).0, 401);
    assert_eq!(http(&a, "POST", "/api/participants", None, Some("{}")).0, 401);
    assert_eq!(http(&a, "GET", "/api/study", Some(ADMIN), None).0, 401);
    assert_eq!(http(&a, "GET", "/admin", Some(TOKEN), None).0, 401);
    assert_eq!(http(&a, "GET", &format!("/?token={TOKEN}"), None, None).0, 200);
    assert_eq!(http(&a, "GET", &format!("/admin?token={ADMIN}"), None, None).0, 200);
    let (code, info) = get(addr, "/api/study", Some(TOKEN));
    assert_eq!((code, info["scenes"].as_u64(), info["clips_per_scene"].as_u64()), (200, Some(2), Some(4)));
    assert!(!info.to_string().contains("random"), "the page must not learn the policies: {info}");

    // Participants. Consent is required, `synthetic` is the admin side's (issue 22, item 3:
    // `{"consent": false}` and an empty body got ids and their rankings counted, and anyone
    // with the invite could mark themselves synthetic).
    for (body, code, field) in [
        ("{\"consent\": true, \"synthetic\": true}", 403, "synthetic"),
        ("{\"consent\": true, \"synthetic\": 3}", 403, "synthetic"),
        ("{\"consent\": true, \"nickname\": \"x\"}", 400, "nickname"),
        ("{\"consent\": false}", 400, "consent"),
        ("{\"consent\": \"yes\"}", 400, "consent"),
        ("{}", 400, "consent"),
        ("", 400, "consent"),
    ] {
        let (got, v) = post(addr, "/api/participants", body);
        assert_eq!(got, code, "{body}: {v}");
        assert!(v["error"].as_str().unwrap().starts_with(&format!("{field}:")), "{body}: {v}");
    }
    let (code, v) = http(&a, "POST", "/api/admin/participants", Some(TOKEN), Some("{\"consent\": true, \"synthetic\": true}"));
    assert_eq!(code, 401, "the admin API needs the admin token: {v}");
    let (code, v) = post(addr, "/api/participants", "{\"consent\": true}");
    assert_eq!(code, 200);
    let id = v["id"].as_str().unwrap().to_string();
    assert_eq!(get(addr, "/api/participants/nobody/next", Some(TOKEN)).0, 404);
    let (code, next) = get(addr, &format!("/api/participants/{id}/next"), Some(TOKEN));
    assert_eq!(code, 200);
    assert_eq!(next["scene"], "s1");
    assert_eq!(labels(&next), ["A", "B", "C", "D"]);
    for c in next["clips"].as_array().unwrap() {
        let url = c["url"].as_str().unwrap();
        assert!(url.starts_with("/clips/clip") && !LABELS.iter().any(|l| url.contains(l)), "{url}");
    }

    // Rankings: every field checked, named in the 400.
    let err = |body: Value| {
        let (code, v) = post(addr, "/api/rankings", &body.to_string());
        (code, v["error"].as_str().unwrap_or("").split(':').next().unwrap_or("").to_string())
    };
    let order = json!(["C", "A", "D", "B"]);
    assert_eq!(post(addr, "/api/rankings", "not json").0, 400);
    assert_eq!(err(json!({"scene": "s1", "order": order})), (400, "participant".into()));
    assert_eq!(err(json!({"participant": id, "order": order})), (400, "scene".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1"})), (400, "order".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": ["A", "B", "C"]})), (400, "order".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": ["A", "A", "B", "C"]})), (400, "order".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": ["A", "B", "C", "E"]})), (400, "order".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": [1, 2, 3, 4]})), (400, "order[0]".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": order, "comments": {"A": "x".repeat(2001)}})), (400, "comments.A".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": order, "comments": {"A": 5}})), (400, "comments.A".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": order, "comments": {"Z": "?"}})), (400, "comments.Z".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s1", "order": order, "extra": 1})), (400, "extra".into()));
    assert_eq!(err(json!({"participant": "nobody", "scene": "s1", "order": order})), (404, "participant".into()));
    assert_eq!(err(json!({"participant": id, "scene": "s7", "order": order})), (404, "scene".into()));
    // A body over the limit is refused before it is read in full.
    let big = format!("{{\"participant\": \"{id}\", \"pad\": \"{}\"}}", "x".repeat(300 * 1024));
    let req = format!("POST /api/rankings HTTP/1.1\r\nHost: {a}\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{big}", big.len());
    assert_eq!(raw_http(&a, req.as_bytes()).0, 413);

    let ok = json!({"participant": id, "scene": "s1", "order": order, "comments": {"A": "smooth, \"nice\"", "C": "é".repeat(2000)}});
    assert_eq!(post(addr, "/api/rankings", &ok.to_string()).0, 200);
    let (code, v) = post(addr, "/api/rankings", &ok.to_string());
    assert_eq!(code, 409, "{v}");
    let other_order = json!({"participant": id, "scene": "s1", "order": ["A", "B", "C", "D"]});
    assert_eq!(post(addr, "/api/rankings", &other_order.to_string()).0, 409);

    // The participant resumes at scene 2, also on a restarted server that finds the tokens it
    // stored (the invite URL keeps working).
    let (_, next) = get(addr, &format!("/api/participants/{id}/next"), Some(TOKEN));
    assert_eq!((next["scene"].as_str(), next["index"].as_u64()), (Some("s2"), Some(2)));
    let addr2 = start(dir.path(), None, None);
    let (code, next2) = get(addr2, &format!("/api/participants/{id}/next"), Some(TOKEN));
    assert_eq!(code, 200);
    assert_eq!(next2, next);
    let (code, _) = get(addr2, "/api/study", Some(ADMIN));
    assert_eq!(code, 401);
    let (code, v) = http(&addr2.to_string(), "POST", "/api/rankings", Some(TOKEN), Some(&json!({"participant": id, "scene": "s2", "order": ["B", "A", "C", "D"]}).to_string()));
    assert_eq!(code, 200, "{v}");
    assert_eq!(get(addr2, &format!("/api/participants/{id}/next"), Some(TOKEN)).1, json!({"done": true, "scenes": 2}));

    // The report holds the ranking: C first in scene 1 is the policy that C was.
    let db = Db::open(&dir.path().join("study.sqlite")).unwrap();
    let study = Study::open(dir.path(), true).unwrap();
    let shown = db.shown(&study, &id, "s1").unwrap();
    let c_policy = shown.iter().find(|c| c.label == "C").unwrap().policy.clone();
    let (_, report) = cinedrone_web::study::report(dir.path()).unwrap();
    let top = report.rankings.iter().find(|r| r.scene == "s1" && r.rank == 1.0).unwrap();
    assert_eq!(top.policy, c_policy);
    assert_eq!(report.blocks, 2);
    let a_comment = report.rankings.iter().find(|r| r.scene == "s1" && r.label == "A").unwrap();
    assert_eq!(a_comment.comment, "smooth, \"nice\"");
    let (code, admin) = get(addr2, "/api/admin/report", Some(ADMIN));
    assert_eq!((code, admin["blocks"].as_u64()), (200, Some(2)));
}

/// Sends a GET with extra headers; returns the raw response head and body bytes length.
fn get_raw(addr: SocketAddr, path: &str, extra: &str) -> (u16, String, usize) {
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {TOKEN}\r\n{extra}Connection: close\r\n\r\n");
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = vec![];
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (code, head.to_ascii_lowercase(), raw.len() - split - 4)
}

/// Sends a HEAD; returns the status and the response head.
fn head_raw(addr: SocketAddr, path: &str) -> (u16, String) {
    let req = format!("HEAD {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n");
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = vec![];
    s.read_to_end(&mut raw).unwrap();
    let head = String::from_utf8_lossy(&raw).to_string();
    (head.split_whitespace().nth(1).unwrap().parse().unwrap(), head.to_ascii_lowercase())
}

#[test]
fn clips_are_served_with_range_requests_and_nothing_else_is() {
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 1);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let len = std::fs::metadata(dir.path().join("clips/clip0.mp4")).unwrap().len() as usize;
    let (code, head, n) = get_raw(addr, "/clips/clip0.mp4", "");
    assert_eq!((code, n), (200, len));
    assert!(head.contains("accept-ranges: bytes") && head.contains("content-type: video/mp4"), "{head}");
    let (code, head, n) = get_raw(addr, "/clips/clip0.mp4", "Range: bytes=0-99\r\n");
    assert_eq!((code, n), (206, 100));
    assert!(head.contains(&format!("content-range: bytes 0-99/{len}")), "{head}");
    let (code, head, n) = get_raw(addr, "/clips/clip0.mp4", "Range: bytes=-10\r\n");
    assert_eq!((code, n), (206, 10));
    assert!(head.contains(&format!("content-range: bytes {}-{}/{len}", len - 10, len - 1)), "{head}");
    let (code, head, _) = get_raw(addr, "/clips/clip0.mp4", &format!("Range: bytes={len}-\r\n"));
    assert_eq!(code, 416);
    assert!(head.contains(&format!("content-range: bytes */{len}")), "{head}");
    let (code, head, _) = get_raw(addr, "/clips/clip0.png", "");
    assert_eq!(code, 200);
    assert!(head.contains("content-type: image/png"));
    // No file times: the order clips were rendered in could tell the policies apart. No
    // Last-Modified, and date conditions are ignored, so probing with them learns nothing.
    assert!(!head.contains("last-modified"), "{head}");
    for probe in ["If-Modified-Since: Tue, 01 Jan 2999 00:00:00 GMT\r\n", "If-Unmodified-Since: Thu, 01 Jan 1970 00:00:00 GMT\r\n", "Range: bytes=0-9\r\nIf-Range: Thu, 01 Jan 1970 00:00:00 GMT\r\n"] {
        let (code, head, n) = get_raw(addr, "/clips/clip0.mp4", probe);
        assert!((code, n) == (200, len) || (code, n) == (206, 10), "{probe}: {code} {n} {head}");
        assert!(!head.contains("last-modified"), "{head}");
    }
    // Several ranges at once: tower-http serves no multipart ranges, and says so (416) in
    // the JSON error shape.
    let (code, head, _) = get_raw(addr, "/clips/clip0.mp4", "Range: bytes=0-1,5-6\r\n");
    assert!(code == 416 && head.contains("content-type: application/json"), "{head}");
    // A HEAD says the length without the bytes.
    let (code, head) = head_raw(addr, "/clips/clip0.mp4");
    assert!(code == 200 && head.contains(&format!("content-length: {len}")), "{head}");
    for bad in ["/clips/study.toml", "/clips/..%2Fstudy.toml", "/clips/study.sqlite", "/clips/nothing.mp4"] {
        assert_eq!(get_raw(addr, bad, "").0, 404, "{bad}");
    }
    // Issue 22, item 7: a poster replaced by a link to another file after the start is
    // not followed; the server keeps serving the poster it opened.
    let poster = dir.path().join("clips/clip0.png");
    let png_len = std::fs::metadata(&poster).unwrap().len() as usize;
    let copy = dir.path().join("copy.png");
    std::fs::copy(&poster, &copy).unwrap();
    let secret = dir.path().join("secret.txt");
    std::fs::write(&secret, "root:x:0:0:not a picture").unwrap();
    std::fs::remove_file(&poster).unwrap();
    std::os::unix::fs::symlink(&secret, &poster).unwrap();
    let (code, head, n) = get_raw(addr, "/clips/clip0.png", "");
    assert_eq!((code, n), (200, png_len), "{head}");
    // And a study whose poster is a link does not start, even a link to the same bytes.
    std::fs::remove_file(&poster).unwrap();
    std::os::unix::fs::symlink(&copy, &poster).unwrap();
    let e = cinedrone_web::study::Server::bind_private(dir.path(), "127.0.0.1:0".parse().unwrap(), cinedrone_web::study::Tokens { participant: TOKEN.into(), admin: ADMIN.into() });
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let e = rt.block_on(e).err().expect("a linked poster is refused");
    assert!(e.contains("clip0.png") && e.contains("not a regular file"), "{e}");
    // A changed clip stops the server from starting.
    std::fs::write(dir.path().join("clips/clip1.mp4"), b"tampered").unwrap();
    let e = cinedrone_web::study::Study::open(dir.path(), true).unwrap_err();
    assert_eq!(e.field, "clips[1].sha256");
}

#[test]
fn simulated_participants_go_through_the_api_and_are_marked_synthetic() {
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 2);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let study = Study::open(dir.path(), false).unwrap();
    // Without noise they rank by the clips' rewards: hc, human, back, random.
    let done = cinedrone_web::study::simulate::simulate(&study, addr, &cinedrone_web::study::Tokens { participant: TOKEN.into(), admin: ADMIN.into() }, 3, 1, 0.0).unwrap();
    assert_eq!(done.iter().map(|d| d.scenes).collect::<Vec<_>>(), [2, 2, 2]);
    let (_, r) = cinedrone_web::study::report(dir.path()).unwrap();
    assert_eq!((r.participants, r.synthetic_participants, r.blocks), (3, 3, 6));
    let scores: Vec<f64> = r.table.iter().map(|p| p.average.unwrap()).collect();
    let want = [10.0, 20.0 / 3.0, 10.0 / 3.0, 0.0];
    for (s, w) in scores.iter().zip(want) {
        assert!((s - w).abs() < 1e-12, "{scores:?}");
    }
    assert_eq!(r.kendall_w, Some(1.0));
    assert!(r.rankings.iter().all(|x| x.synthetic && x.comment.starts_with("synthetic participant")));
    // With noise, the same seed gives the same rankings.
    let dir2 = tempfile::tempdir().unwrap();
    make_fixture(dir2.path(), 2);
    let mut orders = vec![];
    for d in [dir.path(), dir2.path()] {
        let fresh = tempfile::tempdir().unwrap();
        for e in std::fs::read_dir(d).unwrap() {
            let e = e.unwrap();
            if e.file_name() != "study.sqlite" && !e.file_name().to_string_lossy().starts_with("study.sqlite") {
                let to = fresh.path().join(e.file_name());
                if e.path().is_dir() {
                    std::fs::create_dir_all(&to).unwrap();
                    for f in std::fs::read_dir(e.path()).unwrap() {
                        let f = f.unwrap();
                        std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
                    }
                } else {
                    std::fs::copy(e.path(), to).unwrap();
                }
            }
        }
        let addr = start(fresh.path(), Some(TOKEN), Some(ADMIN));
        let study = Study::open(fresh.path(), false).unwrap();
        cinedrone_web::study::simulate::simulate(&study, addr, &cinedrone_web::study::Tokens { participant: TOKEN.into(), admin: ADMIN.into() }, 4, 9, 0.2).unwrap();
        let (_, r) = cinedrone_web::study::report(fresh.path()).unwrap();
        orders.push(r.rankings.iter().map(|x| (x.participant_seq, x.scene.clone(), x.policy.clone(), x.rank)).collect::<Vec<_>>());
    }
    assert_eq!(orders[0], orders[1]);
}

/// Sets a clip's position with its select, as a keyboard user would.
fn choose(b: &mut Browser, label: &str, pos: usize) {
    b.eval(&format!("(() => {{ const s = document.getElementById('pos-{label}'); s.value = '{pos}'; s.dispatchEvent(new Event('change')); return true; }})()"));
}

/// Drops a clip's label on a position slot, as a mouse user would.
fn drop_on(b: &mut Browser, label: &str, pos: usize) {
    b.eval(&format!(
        "(() => {{ const dt = new DataTransfer(); dt.setData('text/plain', '{label}'); document.getElementById('slot-{pos}').dispatchEvent(new DragEvent('drop', {{ dataTransfer: dt, bubbles: true, cancelable: true }})); return true; }})()"
    ));
}

#[test]
fn a_participant_ranks_every_scene_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 2);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let mut b = Browser::launch(1280, 900);
    let invite = format!("http://{addr}/?token={TOKEN}");
    b.goto(&invite);
    b.wait_for("!document.getElementById('consent').classList.contains('hidden')", Duration::from_secs(20));
    assert_eq!(b.eval("document.getElementById('start').disabled"), json!(true), "no start before consent");
    b.eval("document.getElementById('agree').click(), document.getElementById('start').click(), true");
    b.wait_for("document.getElementById('scene-title').textContent === 'Scene 1 of 2'", Duration::from_secs(20));
    // Every <video> loads its metadata over the range-serving clip route and reports a duration.
    let durations = b.wait_for("(() => { const v = [...document.querySelectorAll('video')]; return v.length === 4 && v.every(x => x.duration > 0) ? v.map(x => x.duration) : null; })()", Duration::from_secs(30));
    for d in durations.as_array().unwrap() {
        assert!((d.as_f64().unwrap() - 2.0).abs() < 0.2, "{durations}");
    }
    if let Ok(shots) = std::env::var("CINEDRONE_STUDY_SCREENSHOTS") {
        b.screenshot(&Path::new(&shots).join("study-participant-fixture.png"));
    }
    // Scene 1 with the selects; a position taken twice swaps, so it stays a permutation.
    choose(&mut b, "B", 1);
    choose(&mut b, "D", 2);
    choose(&mut b, "A", 2); // D goes back to unplaced
    assert_eq!(b.eval("document.getElementById('pos-D').value"), json!(""));
    assert_eq!(b.eval("document.getElementById('submit').disabled"), json!(true));
    choose(&mut b, "D", 3);
    choose(&mut b, "C", 4);
    b.eval("document.getElementById('comment-B').value = 'the best one', true");
    b.eval("document.getElementById('submit').click(), true");
    b.wait_for("document.getElementById('scene-title').textContent === 'Scene 2 of 2'", Duration::from_secs(20));
    // Close the tab and come back: the page resumes at scene 2 (localStorage).
    b.goto("about:blank");
    b.goto(&invite);
    b.wait_for("document.getElementById('scene-title').textContent === 'Scene 2 of 2' && !document.getElementById('scene').classList.contains('hidden')", Duration::from_secs(20));
    b.wait_for("[...document.querySelectorAll('video')].every(x => x.duration > 0)", Duration::from_secs(30));
    // Scene 2 by drag and drop.
    drop_on(&mut b, "C", 1);
    drop_on(&mut b, "A", 2);
    drop_on(&mut b, "D", 3);
    drop_on(&mut b, "B", 4);
    drop_on(&mut b, "B", 1); // swaps with C
    assert_eq!(b.eval("document.getElementById('pos-C').value"), json!("4"));
    b.eval("document.getElementById('submit').click(), true");
    b.wait_for("!document.getElementById('done').classList.contains('hidden')", Duration::from_secs(20));
    assert!(b.console.iter().all(|m| !m.starts_with("exception")), "{:?}", b.console);

    // The report (what `study report --json` prints) holds exactly that participant's orders.
    let (study, r) = cinedrone_web::study::report(dir.path()).unwrap();
    let json = serde_json::to_value(&r).unwrap();
    let db = Db::open(&study.db_path()).unwrap();
    let id = db.participants().unwrap()[0].id.clone();
    assert_eq!(json["blocks"], 2);
    let order_of = |scene: &str| -> Vec<String> {
        let mut rows: Vec<&Value> = json["rankings"].as_array().unwrap().iter().filter(|x| x["scene"] == scene && x["participant"] == id.as_str()).collect();
        rows.sort_by(|a, b| a["rank"].as_f64().partial_cmp(&b["rank"].as_f64()).unwrap());
        rows.iter().map(|x| x["label"].as_str().unwrap().to_string()).collect()
    };
    assert_eq!(order_of("s1"), ["B", "A", "D", "C"]);
    assert_eq!(order_of("s2"), ["B", "A", "D", "C"]);
    let comment = json["rankings"].as_array().unwrap().iter().find(|x| x["scene"] == "s1" && x["label"] == "B").unwrap()["comment"].clone();
    assert_eq!(comment, "the best one");
}

#[test]
fn keyboard_ranking_with_arrow_keys_is_predictable_in_chromium() {
    // Issue 22, item 8: setting A-D to 1st-4th with ArrowDown on each position select ended
    // as {A: null, B: null, C: 2, D: 4}: every option passed fired a change, and each change
    // swapped clips.
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 1);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let mut b = Browser::launch(1280, 900);
    b.goto(&format!("http://{addr}/?token={TOKEN}"));
    b.wait_for("!document.getElementById('consent').classList.contains('hidden')", Duration::from_secs(20));
    b.eval("document.getElementById('agree').click(), document.getElementById('start').click(), true");
    b.wait_for("document.getElementById('scene-title').textContent === 'Scene 1 of 1'", Duration::from_secs(20));
    let positions = |b: &mut Browser| b.eval("['A','B','C','D'].map(l => document.getElementById('pos-' + l).value)");
    for (k, label) in ["A", "B", "C", "D"].iter().enumerate() {
        b.eval(&format!("document.getElementById('pos-{label}').focus(), true"));
        for _ in 0..=k {
            b.press("ArrowDown");
        }
        b.press("Tab");
    }
    assert_eq!(positions(&mut b), json!(["1", "2", "3", "4"]));
    // Moving A down to 3rd with the keyboard swaps it with C only, as choosing 3rd would.
    b.eval("document.getElementById('pos-A').focus(), true");
    b.press("ArrowDown");
    b.press("ArrowDown");
    b.press("Tab");
    assert_eq!(positions(&mut b), json!(["3", "2", "1", "4"]));
    b.eval("document.getElementById('submit').click(), true");
    b.wait_for("!document.getElementById('done').classList.contains('hidden')", Duration::from_secs(20));
    let (_, r) = cinedrone_web::study::report(dir.path()).unwrap();
    let mut order: Vec<(f64, String)> = r.rankings.iter().map(|x| (x.rank, x.label.clone())).collect();
    order.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    assert_eq!(order.into_iter().map(|x| x.1).collect::<Vec<_>>(), ["C", "B", "A", "D"]);
    assert!(b.console.iter().all(|m| !m.starts_with("exception")), "{:?}", b.console);
}

/// Screenshots for the docs of a real study (made by `study make` and filled by `study
/// simulate`): `CINEDRONE_STUDY_DIR=STUDY CINEDRONE_STUDY_REPORT=DIR/index.html
/// CINEDRONE_STUDY_SCREENSHOTS=docs/img cargo test --release -p cinedrone-web --test study -- --ignored`.
#[test]
#[ignore]
fn screenshots_for_the_docs() {
    let study = std::env::var("CINEDRONE_STUDY_DIR").expect("CINEDRONE_STUDY_DIR");
    let out = std::env::var("CINEDRONE_STUDY_SCREENSHOTS").expect("CINEDRONE_STUDY_SCREENSHOTS");
    // A copy, so that the screenshot's participant does not join the study.
    let tmp = tempfile::tempdir().unwrap();
    std::fs::copy(Path::new(&study).join(SPEC_FILE), tmp.path().join(SPEC_FILE)).unwrap();
    std::fs::create_dir_all(tmp.path().join(CLIP_DIR)).unwrap();
    for f in std::fs::read_dir(Path::new(&study).join(CLIP_DIR)).unwrap() {
        let f = f.unwrap();
        std::fs::copy(f.path(), tmp.path().join(CLIP_DIR).join(f.file_name())).unwrap();
    }
    let addr = start(tmp.path(), Some(TOKEN), Some(ADMIN));
    let mut b = Browser::launch(1280, 1000);
    b.goto(&format!("http://{addr}/?token={TOKEN}"));
    b.wait_for("!document.getElementById('consent').classList.contains('hidden')", Duration::from_secs(20));
    b.eval("document.getElementById('agree').click(), document.getElementById('start').click(), true");
    b.wait_for("[...document.querySelectorAll('video')].length > 0 && [...document.querySelectorAll('video')].every(x => x.duration > 0)", Duration::from_secs(30));
    choose(&mut b, "C", 1);
    drop_on(&mut b, "A", 2);
    b.eval("document.getElementById('comment-C').value = 'Keeps the walker in view and shows the street.', true");
    std::thread::sleep(Duration::from_millis(500));
    b.screenshot(&Path::new(&out).join("study-participant.png"));
    if let Ok(report) = std::env::var("CINEDRONE_STUDY_REPORT") {
        let mut r = Browser::launch(1280, 1500);
        r.goto(&format!("file://{}", std::fs::canonicalize(report).unwrap().display()));
        r.screenshot(&Path::new(&out).join("study-report.png"));
    }
}

#[test]
fn one_client_cannot_mint_participants_without_limit() {
    // Issue 22, item 3: 3,121 participants in 8 s from one client.
    let dir = tempfile::tempdir().unwrap();
    make_fixture(dir.path(), 1);
    let addr = start(dir.path(), Some(TOKEN), Some(ADMIN));
    let start = std::time::Instant::now();
    let codes: Vec<u16> = (0..80).map(|_| post(addr, "/api/participants", "{\"consent\": true}").0).collect();
    let made = codes.iter().filter(|&&c| c == 200).count();
    // A burst of 60, plus the refill of one a second while the loop ran.
    let refill = start.elapsed().as_secs_f64().ceil() as usize;
    assert!((60..=60 + refill).contains(&made), "{made} created in {:?}: {codes:?}", start.elapsed());
    assert!(codes.iter().all(|&c| c == 200 || c == 429), "{codes:?}");
    let body = "{\"consent\": true}";
    let req = format!("POST /api/participants HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len());
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    std::io::Write::write_all(&mut s, req.as_bytes()).unwrap();
    let mut raw = String::new();
    std::io::Read::read_to_string(&mut s, &mut raw).unwrap();
    let head = raw.to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 429") && head.contains("retry-after: 1") && raw.contains("\"error\""), "{raw}");
    // The admin side (the simulator) is not limited by the participants' bucket.
    let (code, _) = http(&addr.to_string(), "POST", "/api/admin/participants", Some(ADMIN), Some("{\"consent\": true, \"synthetic\": true}"));
    assert_eq!(code, 200);
}
