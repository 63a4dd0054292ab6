//! Flushing denormals (`[agent] flush_denormals`, on by default) changes the speed of
//! training, not its numbers: a run long enough for Adam's moments of never-active weights to
//! decay into the denormal range writes the same model and metrics, byte for byte, with the
//! flags set and without them.

use cinedrone_agent::TrainJob;
use cinedrone_agent::config::{LearnerKind, TrainConfig, files};
use cinedrone_agent::denormals::flushing;
use cinedrone_world::generate;

#[test]
fn flushing_denormals_leaves_the_trained_model_byte_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig::default();
    // The paper's network and Adam; short episodes, the direct planner and small batches give
    // ~1,400 updates in a few seconds: a first moment with zero gradients falls below f32's
    // smallest normal (1.2e-38) after ~830 steps of β₁ = 0.9.
    cfg.sim.time.step_s = 2.0;
    cfg.sim.planner.kind = cinedrone_planner::PlannerKind::Direct;
    cfg.agent.batch_size = 4;
    cfg.agent.epsilon_decay_episodes = 20;
    cfg.agent.checkpoint_every_episodes = 1000;
    for learner in [LearnerKind::Fused, LearnerKind::Burn] {
        cfg.agent.learner = learner;
        let mut outputs = vec![];
        for flush in [false, true] {
            cfg.agent.flush_denormals = flush;
            let out = tmp.path().join(format!("{learner:?}-flush-{flush}"));
            let job = TrainJob { world: generate::builtin("blockworld-train").unwrap(), route: "path".into(), config: Some(cfg.clone()), seed: 5, episodes: 45, out: out.clone(), resume: false };
            cinedrone_agent::train(job, &mut |_, _| {}).unwrap();
            assert!(!flushing(), "the flags are restored after the run");
            outputs.push([files::MODEL, files::METRICS].map(|f| std::fs::read(out.join(f)).unwrap()));
        }
        assert!(outputs[0][0] == outputs[1][0], "{learner:?}: model.safetensors differs with flush_denormals");
        assert!(outputs[0][1] == outputs[1][1], "{learner:?}: metrics.csv differs with flush_denormals");
    }
}
