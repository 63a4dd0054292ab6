//! Criterion benches of the DQN: one minibatch update by each learner (batch 32 and 256:
//! targets, forward, backward, Adam step) and one single-state forward pass (burn, and the plain-Rust copy the
//! policy acts with). `cinedrone bench agent` prints the same figures without Criterion.

use criterion::{Criterion, criterion_group, criterion_main};

use cinedrone_agent::config::LearnerKind;
use cinedrone_agent::dqn::infer_device;
use cinedrone_agent::speed::{random_transitions, update_fixture};

// As in the `cinedrone` binary: burn's many small allocations are much cheaper with mimalloc.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn updates(c: &mut Criterion) {
    for batch in [32, 256] {
        for (learner, name) in [(LearnerKind::Fused, "fused"), (LearnerKind::Burn, "burn")] {
            let (mut dqn, target) = update_fixture(learner);
            let data = random_transitions(batch, 2);
            c.bench_function(&format!("update_batch_{batch}_{name}"), |b| b.iter(|| dqn.update(&data, &target)));
        }
    }
}

fn forward(c: &mut Criterion) {
    let (dqn, _) = update_fixture(LearnerKind::Fused);
    let net = dqn.net();
    let fast = dqn.actor();
    let dev = infer_device();
    let s = random_transitions(1, 3)[0].s;
    c.bench_function("forward_single_state_burn", |b| b.iter(|| net.q_values(std::hint::black_box(&s), &dev)));
    c.bench_function("forward_single_state_fast", |b| b.iter(|| fast.q_values(std::hint::black_box(&s))));
}

criterion_group!(benches, updates, forward);
criterion_main!(benches);
