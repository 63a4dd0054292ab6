//! Experiment: how much of the oracle a short lookahead with the TRUE future gets.
use cinedrone_sim::{Config, Env, Geometry, Shot, eval::episode_seed, policy::best_sequence};
use rayon::prelude::*;
use std::sync::Arc;

fn best_k(env: &Env, k: usize) -> (f64, Shot) {
    let mut best = (f64::NEG_INFINITY, Shot::Back);
    for a in Shot::ALL {
        let mut c = env.clone();
        let out = c.step(a);
        let mut v = out.reward;
        if k > 1 && !out.done() {
            v += best_k(&c, k - 1).0;
        }
        if v > best.0 {
            best = (v, a);
        }
    }
    best
}

fn best_guess(env: &Env, k: usize, samples: u64, depth: usize) -> Shot {
    let mut best = (f64::NEG_INFINITY, Shot::Back);
    let base = env.step_index() as u64 * 1000 + k as u64;
    let guesses: Vec<Env> = (0..samples).map(|j| env.with_actor_guess(base * 7919 + j)).collect();
    for a in Shot::ALL {
        let mut v = 0.0;
        for g in &guesses {
            let mut c = g.clone();
            let out = c.step(a);
            v += out.reward;
            if depth > 1 && !out.done() {
                v += best_k(&c, depth - 1).0;
            }
        }
        if v > best.0 {
            best = (v, a);
        }
    }
    best.1
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let world = &args[1];
    let route = &args[2];
    let n: u64 = args[3].parse().unwrap();
    let seed: u64 = args[4].parse().unwrap();
    let cfg = Config::default();
    let w = cinedrone_world::generate::builtin(world).unwrap();
    let geo = Arc::new(Geometry::new(w, &cfg));
    let env0 = Env::new(geo, Arc::new(cfg), route).unwrap();
    let res: Vec<[f64; 14]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let s = episode_seed(seed, i);
            let mut out = [0.0; 14];
            let mut e = env0.clone();
            e.reset(s);
            let (ov, oseq) = best_sequence(&e);
            out[0] = ov;
            out[1] = oseq.len() as f64;
            let only_guess = std::env::var("ONLY_GUESS").is_ok();
            for (slot, k) in [(2usize, 1usize), (4, 2), (6, 3)] {
                if only_guess && slot != 2 {
                    continue;
                }
                let mut e = env0.clone();
                e.reset(s);
                let (mut tot, mut steps) = (0.0, 0.0);
                loop {
                    let (_, a) = best_k(&e, k);
                    let o = e.step(a);
                    tot += o.reward;
                    steps += 1.0;
                    if o.done() {
                        break;
                    }
                }
                out[slot] = tot;
                out[slot + 1] = steps;
            }
            for (slot, (kk, depth)) in [(8usize, (4u64, 1usize)), (10, (8, 1)), (12, (4, 2))] {
                if only_guess && slot != 8 {
                    continue;
                }
                let mut e = env0.clone();
                e.reset(s);
                let (mut tot, mut steps) = (0.0, 0.0);
                loop {
                    let a = best_guess(&e, i as usize, kk, depth);
                    let o = e.step(a);
                    tot += o.reward;
                    steps += 1.0;
                    if o.done() {
                        break;
                    }
                }
                out[slot] = tot;
                out[slot + 1] = steps;
            }
            out
        })
        .collect();
    let sum = |j: usize| res.iter().map(|r| r[j]).sum::<f64>();
    let o = sum(0) / sum(1);
    println!("{world} {route}: oracle {:.3}", o);
    for (name, j) in [("greedy1", 2), ("greedy2", 4), ("greedy3", 6), ("guess1 K4", 8), ("guess1 K8", 10), ("guess2 K4", 12)] {
        let v = sum(j) / sum(j + 1).max(1.0);
        println!("  {name} {:.3} ({:.1} %)", v, 100.0 * v / o);
    }
}
