//! The agent end to end, in process: a smoke training run, weight files (save → load gives
//! the same Q-values bit for bit; damaged or mismatched files are refused), and a
//! checkpoint that continues the run exactly.

use std::path::Path;

use cinedrone_agent::checkpoint;
use cinedrone_agent::config::{LearnerKind, TrainConfig, files};
use cinedrone_agent::dqn::{Dqn, infer_device};
use cinedrone_agent::net::{FastNet, NetShape, QNet, State};
use cinedrone_agent::weights;
use cinedrone_agent::{AgentError, DqnPolicy, TrainJob};
use cinedrone_world::{CROP_CELLS, generate};

/// A small, fast training config: 3 steps of 2 s, the direct planner, a small network.
fn small() -> TrainConfig {
    let mut c = TrainConfig::default();
    c.sim.time.step_s = 2.0;
    c.sim.time.steps_per_episode = 3;
    c.sim.planner.kind = cinedrone_planner::PlannerKind::Direct;
    c.agent.map_hidden = vec![16];
    c.agent.shot_hidden = vec![4];
    c.agent.count_hidden = vec![2];
    c.agent.joint_hidden = vec![8];
    c.agent.batch_size = 4;
    c.agent.checkpoint_every_episodes = 2;
    c.agent.epsilon_decay_episodes = 4;
    c
}

fn job(out: &Path, episodes: u64, config: Option<TrainConfig>, resume: bool) -> TrainJob {
    TrainJob { world: generate::builtin("blockworld-train").unwrap(), route: "path".into(), config, seed: 11, episodes, out: out.to_path_buf(), resume }
}

fn states() -> Vec<State> {
    (0..6u8).map(|k| State::new(std::array::from_fn(|i| if (i + k as usize).is_multiple_of(7) { 20 + k * 9 } else { 0 }), k % 4, k as f32 / 5.0)).collect()
}

#[test]
fn smoke_training_learns_something_and_saves_a_loadable_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let mut seen = 0;
    // More passes over the replay than the paper's one, so that five episodes teach it.
    let mut cfg = small();
    cfg.agent.epochs_per_update = 20;
    let report = cinedrone_agent::train(job(&out, 5, Some(cfg), false), &mut |log, _| {
        assert_eq!(log.episode, seen);
        seen += 1;
    })
    .unwrap();
    assert_eq!((report.episodes, seen), (5, 5));
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    let csv = std::fs::read_to_string(out.join(files::METRICS)).unwrap();
    assert_eq!(csv.lines().count(), 6);
    // Every episode was followed by an update round (K = 1), with a finite loss.
    for line in csv.lines().skip(1) {
        let loss: f64 = line.split(',').nth(5).unwrap().parse().unwrap();
        assert!(loss.is_finite() && loss >= 0.0, "{line}");
    }
    let policy = DqnPolicy::load(&out).unwrap();
    assert_eq!(policy.net().shape(), NetShape::of(&small().agent));
    // Something was learnt: on the run's own replay, the trained network's Q-values fit the
    // TD targets (r + γ max Q(s′), by the trained network) better than the same network
    // before training (its initial weights, from the same seed), by a clear margin.
    let (_, cfg, dqn) = checkpoint::load(&out.join(files::CHECKPOINT)).unwrap();
    let (trained, initial) = (dqn.actor(), Dqn::new(&cfg, 11).actor());
    let items: Vec<_> = (0..dqn.replay.len()).map(|i| *dqn.replay.get(i)).collect();
    assert!(items.len() >= 10, "{} transitions", items.len());
    let max_next: Vec<f32> = items.iter().map(|t| trained.q_values(&t.s2).into_iter().fold(f32::MIN, f32::max)).collect();
    let rewards: Vec<f32> = items.iter().map(|t| t.r).collect();
    let done: Vec<bool> = items.iter().map(|t| t.done).collect();
    let targets = cinedrone_agent::dqn::td_targets(&rewards, &max_next, &done, cfg.agent.gamma);
    let fit = |net: &FastNet| {
        let q: Vec<f32> = items.iter().map(|t| net.q_values(&t.s)[t.a as usize]).collect();
        cinedrone_agent::dqn::huber_loss(&q, &targets, cfg.agent.huber_delta)
    };
    let (after, before) = (fit(&trained), fit(&initial));
    assert!(after < 0.5 * before, "TD loss {after} after training, {before} before");
}

#[test]
fn save_then_load_gives_identical_q_values() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = TrainConfig::default();
    let mut dqn = Dqn::new(&cfg, 4);
    // A few updates, so the weights are not the initial ones.
    let data: Vec<_> = cinedrone_agent::speed::random_transitions(32, 1);
    let target = dqn.target();
    for _ in 0..3 {
        dqn.update(&data, &target);
    }
    let path = tmp.path().join("model.safetensors");
    weights::save(&dqn.net(), &path).unwrap();
    // The same weights give the same bytes.
    assert_eq!(std::fs::read(&path).unwrap(), weights::to_bytes(&dqn.net()));
    let loaded = DqnPolicy::load(&path).unwrap();
    let dev = infer_device();
    let net = dqn.net();
    let fast = dqn.actor();
    for s in states() {
        let want = net.q_values(&s, &dev);
        assert_eq!(loaded.net().q_values(&s, &dev), want);
        assert_eq!(FastNet::of(loaded.net()).q_values(&s), fast.q_values(&s));
    }
    // PyTorch names and layouts: map.0.weight is [out, in].
    let shapes = weights::tensor_shapes(&std::fs::read(&path).unwrap(), &path).unwrap();
    assert!(shapes.contains(&("map.0.weight".to_string(), vec![256, CROP_CELLS])), "{shapes:?}");
    assert!(shapes.contains(&("joint.2.bias".to_string(), vec![4])), "{shapes:?}");
}

#[test]
fn damaged_or_mismatched_weights_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let net = QNet::new(&NetShape::of(&small().agent), 1, &infer_device());
    let good = weights::to_bytes(&net);
    let path = tmp.path().join("w.safetensors");
    let reason = |bytes: &[u8]| {
        std::fs::write(&path, bytes).unwrap();
        match DqnPolicy::load(&path) {
            Err(e @ AgentError::Weights { .. }) => e.to_string(),
            other => panic!("expected a weights error, got {other:?}"),
        }
    };
    assert!(reason(&good[..good.len() - 3]).contains("truncated or corrupt"));
    assert!(reason(&good[..5]).contains("truncated or corrupt"));
    let mut flipped = good.clone();
    flipped[12] = b'{';
    flipped[13] = b'{';
    assert!(reason(&flipped).contains("truncated or corrupt"));
    // The default network's loader refuses the small network's file.
    let mut default_net = QNet::new(&NetShape::of(&TrainConfig::default().agent), 1, &infer_device());
    let e = weights::load_bytes(&mut default_net, good.clone(), &path).unwrap_err().to_string();
    assert!(e.contains("does not fit the network") && e.contains("w.safetensors"), "{e}");
}

#[test]
fn a_checkpoint_continues_the_run_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = tmp.path().join("whole");
    let parts = tmp.path().join("parts");
    cinedrone_agent::train(job(&whole, 6, Some(small()), false), &mut |_, _| {}).unwrap();
    cinedrone_agent::train(job(&parts, 2, Some(small()), false), &mut |_, _| {}).unwrap();
    let r = cinedrone_agent::train(job(&parts, 6, None, true), &mut |_, _| {}).unwrap();
    assert_eq!(r.resumed_from, Some(2));
    for f in [files::MODEL, files::METRICS, files::CONFIG] {
        assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(parts.join(f)).unwrap(), "{f} differs");
    }
    let (info, cfg, dqn) = checkpoint::load(&parts.join(files::CHECKPOINT)).unwrap();
    assert_eq!((info.episodes_done, info.seed, info.route.as_str()), (6, 11, "path"));
    assert_eq!(cfg, small());
    assert_eq!(dqn.log.len(), 6);
    // Another config for the same run is refused.
    let mut other = small();
    other.agent.gamma = 0.5;
    let e = cinedrone_agent::train(job(&parts, 8, Some(other), true), &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("another config"), "{e}");
}

#[test]
fn a_stopped_run_saves_its_checkpoint_and_resumes_to_the_same_model() {
    // Both learners: each writes its own optimiser state, and a resumed run reads it back.
    for learner in [LearnerKind::Fused, LearnerKind::Burn] {
        let tmp = tempfile::tempdir().unwrap();
        let whole = tmp.path().join("whole");
        let stopped = tmp.path().join("stopped");
        let mut cfg = small();
        cfg.agent.learner = learner;
        cinedrone_agent::train(job(&whole, 6, Some(cfg.clone()), false), &mut |_, _| {}).unwrap();
        // Stop after episode 3: not a checkpoint episode (every 2), so the stop itself saves.
        let done = std::cell::Cell::new(0u64);
        let e = cinedrone_agent::train_stoppable(job(&stopped, 6, Some(cfg.clone()), false), &mut cinedrone_agent::run::builtin_source, &|| done.get() >= 3, &mut |_, _| done.set(done.get() + 1)).unwrap_err();
        assert!(matches!(e, AgentError::Stopped { episodes: 3, .. }), "{e}");
        assert!(e.to_string().contains("--resume"), "{e}");
        let (info, saved, _) = checkpoint::load(&stopped.join(files::CHECKPOINT)).unwrap();
        assert_eq!(info.episodes_done, 3);
        assert_eq!(saved.agent.learner, learner);
        let r = cinedrone_agent::train(job(&stopped, 6, None, true), &mut |_, _| {}).unwrap();
        assert_eq!(r.resumed_from, Some(3));
        for f in [files::MODEL, files::METRICS] {
            assert!(std::fs::read(whole.join(f)).unwrap() == std::fs::read(stopped.join(f)).unwrap(), "{learner:?}: {f} differs");
        }
    }
}
