//! The rating page in a real headless Chromium (Debian's `chromium`, driven over CDP): open
//! the page with the token, see camera frames arrive, click stars for 5 steps, then find
//! those ratings in SQLite and the run advanced and finished.
//!
//! With `CINEDRONE_SCREENSHOTS=DIR` set it also saves `DIR/rate-page.png`.

mod common;

use std::time::Duration;

use common::cdp::Browser;
use common::rate_run::{TOKEN, quick_config, start};

#[test]
fn a_rater_in_chromium_trains_the_run() {
    // 3 episodes of 2 steps at 4× real time: 1.5 s of film per step.
    let mut run = start(quick_config(30.0), 3, 4.0);
    let mut b = Browser::launch(1280, 800);
    let url = format!("http://{}/?token={TOKEN}", run.host());
    b.goto(&url);
    b.eval("document.getElementById('name').value = 'chromium-rater'; document.getElementById('name').dispatchEvent(new Event('change')); true");
    let mut ids: Vec<i64> = vec![];
    for k in 0..6 {
        // Frames arrive over the WebSocket and show as a decoded JPEG of the camera's size.
        b.wait_for("window.cd.status && window.cd.status.awaiting !== null && !document.getElementById('star1').disabled", Duration::from_secs(60));
        let id = b.eval("window.cd.status.awaiting.id").as_i64().unwrap();
        assert!(!ids.contains(&id));
        if k == 5 && std::env::var_os("CINEDRONE_SCREENSHOTS").is_some() {
            let dir = std::path::PathBuf::from(std::env::var_os("CINEDRONE_SCREENSHOTS").unwrap());
            std::fs::create_dir_all(&dir).unwrap();
            b.screenshot(&dir.join("rate-page.png"));
        }
        let stars = 1 + k % 5;
        // Alternate the mouse and the keyboard.
        if k % 2 == 0 {
            b.eval(&format!("document.getElementById('star{stars}').click(); true"));
        } else {
            b.eval(&format!("document.dispatchEvent(new KeyboardEvent('keydown', {{key: '{stars}'}})); true"));
        }
        b.wait_for(&format!("window.cd.rated[{id}] === {stars}"), Duration::from_secs(30));
        ids.push(id);
        if k == 0 {
            // The browser remembers the rater's name.
            b.goto(&url);
            assert_eq!(b.eval("document.getElementById('name').value"), "chromium-rater");
        }
    }
    let frames = b.eval("window.cd.frames").as_i64().unwrap();
    assert!(frames >= 6, "frames shown: {frames}");
    let size = b.eval("[document.getElementById('cam').naturalWidth, document.getElementById('cam').naturalHeight]");
    assert_eq!(size, serde_json::json!([640, 360]));
    // The replay button replays the last step's frames.
    b.eval("document.getElementById('replay').click(); true");
    // The run is done after 6 steps; the page said who rated.
    let report = run.finish();
    assert_eq!(report.episodes, 3);
    assert!(b.console.iter().all(|m| !m.starts_with("exception")), "{:?}", b.console);
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    for (k, id) in ids.iter().enumerate() {
        let stars: i64 = conn.query_row("SELECT stars FROM ratings WHERE step_id = ?1 AND rater = 'chromium-rater'", [id], |r| r.get(0)).unwrap();
        assert_eq!(stars, 1 + k as i64 % 5);
    }
    let closed: i64 = conn.query_row("SELECT COUNT(*) FROM steps WHERE status = 'closed'", [], |r| r.get(0)).unwrap();
    assert_eq!(closed, 6);
    let metrics = std::fs::read_to_string(run.dir.path().join("run/metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 4, "{metrics}");
}

#[test]
fn a_rater_who_joins_while_a_step_waits_is_shown_it_before_being_asked() {
    // Issue 22, item 9: a rater opening the page while a step waited saw a broken image and
    // "rate this step" for a step they never saw.
    let mut run = start(quick_config(30.0), 1, 8.0);
    let id = run.next_open(0);
    let mut b = Browser::launch(1280, 800);
    b.goto(&format!("http://{}/?token={TOKEN}", run.host()));
    b.eval("document.getElementById('name').value = 'late'; document.getElementById('name').dispatchEvent(new Event('change')); true");
    // No broken image before the first frame, and no stars until the step has been shown.
    let before = b.eval("[getComputedStyle(document.getElementById('cam')).visibility, window.cd.replayFrames, document.getElementById('star3').disabled]");
    assert!(before[1].as_i64() == Some(0) || before[0] == "visible", "{before}");
    if before[1].as_i64() == Some(0) {
        assert_eq!(before, serde_json::json!(["hidden", 0, true]));
    }
    b.wait_for(&format!("window.cd.status && window.cd.status.awaiting && window.cd.status.awaiting.id === {id} && !document.getElementById('star3').disabled"), Duration::from_secs(60));
    // The step was shown as a replay, never live to this page, before the stars opened.
    let shown = b.eval("[window.cd.replayFrames, window.cd.frames, document.getElementById('prompt').style.display]");
    assert!(shown[0].as_i64().unwrap() > 0 && shown[1] == 0 && shown[2] == "block", "{shown}");
    // Spoken names for the stars, the saved message announced, the six buttons on one row.
    let a11y = b.eval("[document.getElementById('star3').getAttribute('aria-label'), document.getElementById('msg').getAttribute('aria-live'), new Set([0,1,2,3,4,5].map(s => document.getElementById('star' + s).offsetTop)).size]");
    assert_eq!(a11y, serde_json::json!(["3 stars, good", "polite", 1]));
    // Nothing rated yet: no "rated" curve legend.
    assert_eq!(b.eval("document.getElementById('curve').textContent.includes('rated')"), false);
    b.eval("document.getElementById('star3').click(); true");
    b.wait_for(&format!("window.cd.rated[{id}] === 3"), Duration::from_secs(30));
    let id = run.next_open(id);
    assert_eq!(run.rate(id, 3, "late").0, 200);
    run.finish();
    assert!(b.console.iter().all(|m| !m.starts_with("exception")), "{:?}", b.console);
}

#[test]
fn an_assisted_run_asks_only_some_steps_and_the_page_says_why() {
    // rate --assist: 4 episodes of 2 steps, a budget of 4 with a warmup of 2. The page says
    // how many steps it asked and why this one; the model rewards the rest unseen.
    let mut cfg = quick_config(30.0);
    cfg.agent.reward_source = cinedrone_agent::config::RewardSourceKind::Human;
    cfg.assist.budget = 4;
    cfg.assist.warmup = 2;
    cfg.assist.random_share = 0.5;
    cfg.assist.model.members = 2;
    cfg.assist.model.max_updates = 300;
    let mut run = start(cfg, 4, 8.0);
    let mut b = Browser::launch(1280, 800);
    b.goto(&format!("http://{}/?token={TOKEN}", run.host()));
    b.eval("document.getElementById('name').value = 'chromium-rater'; document.getElementById('name').dispatchEvent(new Event('change')); true");
    let mut texts = vec![];
    let mut ids: Vec<i64> = vec![];
    loop {
        // Wait for the next asked step, or the end of the run.
        b.wait_for(
            &format!(
                "window.cd.status && (window.cd.status.done || (window.cd.status.awaiting !== null && ![{}].includes(window.cd.status.awaiting.id) && !document.getElementById('star3').disabled))",
                ids.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",")
            ),
            Duration::from_secs(60),
        );
        if b.eval("window.cd.status.done").as_bool() == Some(true) {
            break;
        }
        let id = b.eval("window.cd.status.awaiting.id").as_i64().unwrap();
        let text = b.eval("document.getElementById('assist').hidden ? null : document.getElementById('assist').textContent").as_str().unwrap_or_default().to_string();
        texts.push(text);
        b.eval("document.getElementById('star4').click(); true");
        b.wait_for(&format!("window.cd.rated[{id}] === 4"), Duration::from_secs(30));
        ids.push(id);
    }
    let report = run.finish();
    assert_eq!(report.episodes, 4);
    assert!((2..=4).contains(&ids.len()), "asked {ids:?}: {texts:?}");
    assert!(texts[0].starts_with("Asked 1 of 4 steps") && texts[0].contains("still learning"), "{texts:?}");
    assert!(texts[1].starts_with("Asked 2 of 4 steps"), "{texts:?}");
    for t in &texts[2..] {
        assert!(t.contains("it guessed") && (t.contains("unsure") || t.contains("random check")), "{t}");
    }
    let last = b.eval("document.getElementById('assist').textContent").as_str().unwrap().to_string();
    assert!(last.contains(&format!("the model rewarded {} itself", 8 - ids.len())), "{last}");
    assert!(b.console.iter().all(|m| !m.starts_with("exception")), "{:?}", b.console);
    let conn = rusqlite::Connection::open(run.dir.path().join("run/ratings.sqlite")).unwrap();
    let by: Vec<(String, i64)> = conn.prepare("SELECT reward_by, COUNT(*) FROM steps GROUP BY reward_by ORDER BY reward_by").unwrap().query_map([], |r| Ok((r.get(0)?, r.get(1)?))).unwrap().map(Result::unwrap).collect();
    assert_eq!(by, vec![("model".to_string(), 8 - ids.len() as i64), ("people".to_string(), ids.len() as i64)]);
}
