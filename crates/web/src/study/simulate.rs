//! Simulated participants, to show the study end to end without people: each goes through
//! the real HTTP API of a running study server (registering as `synthetic`), and ranks the
//! clips of every scene by a noisy score — the clip's episode's mean hand-crafted reward per
//! step (from `study.toml`) plus Gaussian noise — highest first. They say nothing about what
//! people prefer; the report marks them.

use std::net::SocketAddr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use super::spec::Study;

/// A standard normal draw from the generator (Box–Muller, as the synthetic raters draw).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    cinedrone_reward::raters::box_muller(rng.random::<f64>(), rng.random::<f64>())
}

/// What one simulated participant did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Simulated {
    pub id: String,
    pub scenes: usize,
}

/// Runs `participants` simulated participants against the study server at `addr`
/// (participant token `tokens.participant`; they are registered as synthetic through the
/// admin API with `tokens.admin`), seeded by `seed` (participant i draws from ChaCha8(seed,
/// i)), with noise of standard deviation `noise` (reward units per step).
pub fn simulate(study: &Study, addr: SocketAddr, tokens: &super::Tokens, participants: usize, seed: u64, noise: f64) -> Result<Vec<Simulated>, String> {
    let call_as = |token: &str, method: &str, path: &str, body: Option<&str>| -> Result<Value, String> {
        let (code, text) = crate::http::request(addr, method, path, Some(token), body).map_err(|e| format!("{method} {path}: {e}"))?;
        if code != 200 {
            return Err(format!("{method} {path}: HTTP {code}: {text}"));
        }
        serde_json::from_str(&text).map_err(|e| format!("{method} {path}: {e}: {text}"))
    };
    let call = |method: &str, path: &str, body: Option<&str>| call_as(&tokens.participant, method, path, body);
    let mut out = vec![];
    for i in 0..participants {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(i as u64 + 1);
        let v = call_as(&tokens.admin, "POST", "/api/admin/participants", Some(&json!({"consent": true, "synthetic": true}).to_string()))?;
        let id = v["id"].as_str().ok_or("POST /api/admin/participants: no id")?.to_string();
        let mut scenes = 0;
        loop {
            let next = call("GET", &format!("/api/participants/{id}/next"), None)?;
            if next["done"].as_bool() == Some(true) {
                break;
            }
            let scene = next["scene"].as_str().ok_or("next: no scene")?.to_string();
            let mut scored = vec![];
            let mut comments = serde_json::Map::new();
            for c in next["clips"].as_array().ok_or("next: no clips")? {
                let label = c["label"].as_str().ok_or("next: clip without label")?.to_string();
                let url = c["url"].as_str().ok_or("next: clip without url")?;
                // The simulated viewer "watches" the clip it is given: it looks the file up in
                // the study to find its episode's reward, its only notion of quality.
                let file = url.rsplit('/').next().unwrap_or("");
                let clip = study.spec.clips.iter().find(|k| k.file == file).ok_or_else(|| format!("next: clip {url} is not in the study"))?;
                let e = noise * gaussian(&mut rng);
                let score = clip.mean_reward_per_step + e;
                comments.insert(label.clone(), json!(format!("synthetic participant: reward {:.3} per step {} noise {:.3} = score {:.3}", clip.mean_reward_per_step, if e < 0.0 { "-" } else { "+" }, e.abs(), score)));
                scored.push((score, label));
            }
            scored.sort_by(|a, b| b.0.total_cmp(&a.0));
            let order: Vec<&str> = scored.iter().map(|(_, l)| l.as_str()).collect();
            call("POST", "/api/rankings", Some(&json!({"participant": id, "scene": scene, "order": order, "comments": comments}).to_string()))?;
            scenes += 1;
        }
        out.push(Simulated { id, scenes });
    }
    Ok(out)
}
