//! One full agent update (critic with encoder, actor, target EMA; for CDE also concept head,
//! decoder and the reconstruction reward) at the paper's sizes: 9x84x84 frames, repr 39200,
//! hidden 1024, batch 256 and 64, action_dim 4. Compare updates per second with PyTorch's DrQ-v2
//! update at the same sizes, 2 threads, run in the same session (the README's speed section; the
//! goal: >= 1.5x PyTorch's updates/s at batch 256). The `collect` group times what
//! an env step costs the agent at batch 1: acting alone against the collection-time intrinsic
//! reward plus acting. On a shared machine compare
//! CPU time: `CDE_BENCH_CLOCK=cpu` reports CPU-seconds of the process per update, the figure the
//! script prints as `cpu_s_per_update`. `CDE_BENCH_DEVICE=wgpu` runs the update on the GPU device.

cde_bench::use_mimalloc!();

use std::hint::black_box;
use std::time::Duration;

use cde_agents::{Agent, AgentConfig, Method};
use cde_core::Batch;
use cde_bench::cases::UpdateCase;
use cde_bench::{Clock, bench_device};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn update(c: &mut Criterion<Clock>) {
    let (choice, device) = bench_device();
    let sizes: Vec<usize> = std::env::var("CDE_BENCH_BATCHES")
        .map(|s| s.split(',').map(|b| b.trim().parse().expect("CDE_BENCH_BATCHES: comma-separated sizes")).collect())
        .unwrap_or_else(|_| vec![64, 256]);
    let mut group = c.benchmark_group("update");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(30));
    for method in [Method::Rgb, Method::Cde] {
        for &batch_size in &sizes {
            let mut case = UpdateCase::new(method, &device, batch_size).unwrap();
            group.throughput(Throughput::Elements(1));
            group.bench_function(format!("{choice}/{method}/{batch_size}x9x84x84"), |b| b.iter(|| black_box(case.run().unwrap())));
        }
    }
    group.finish();
}

/// What one env step costs the agent in the training loop, at batch 1 and the paper's sizes:
/// `act` alone (the loop before collection-time rewards, and RGB's loop now), and `collect+act`,
/// the intrinsic reward of the new observation (Algorithm 1: the decoder's pass on c+ for CDE, the
/// mask count for RGBM, the DRND networks for DRND) followed by the action on the same
/// observation, which reuses the reward's encoder pass. Two observations alternate, so every
/// iteration sees a new one as the loop does.
fn collect(c: &mut Criterion<Clock>) {
    let (choice, device) = bench_device();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let observations: Vec<(Vec<u8>, Vec<u8>)> = (0..2)
        .map(|_| {
            let frames: Vec<u8> = (0..9 * 84 * 84).map(|_| rng.random()).collect();
            let masks: Vec<u8> = (0..3 * 84 * 84).map(|i| u8::from((i % (84 * 84)) / 84 < 20)).collect();
            (frames, masks)
        })
        .collect();
    let mut group = c.benchmark_group("collect");
    group.sample_size(20).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    for method in [Method::Rgb, Method::Cde, Method::Rgbm, Method::RgbDrnd] {
        let mut agent = Agent::new(AgentConfig::for_method(method), &device, 0).unwrap();
        if method.components().drnd {
            // DRND pays its bonus once an update has set its normalisation.
            agent.update(&Batch::random(16, 16), 10_000).unwrap();
        }
        let masks_for = |masks: &[u8]| -> Option<Vec<u8>> { method.uses_masks().then(|| masks.to_vec()) };
        let mut i = 0usize;
        group.bench_function(format!("{choice}/{method}/act"), |b| {
            b.iter(|| {
                i += 1;
                let (obs, masks) = &observations[i % 2];
                black_box(agent.act(obs, masks_for(masks).as_deref(), None, 10_000, false).unwrap())
            })
        });
        group.bench_function(format!("{choice}/{method}/collect+act"), |b| {
            b.iter(|| {
                i += 1;
                let (obs, masks) = &observations[i % 2];
                let masks = masks_for(masks);
                let reward = agent.collection_rewards(obs, masks.as_deref(), 1, 10_000).unwrap();
                black_box((reward, agent.act(obs, masks.as_deref(), None, 10_000, false).unwrap()))
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = cde_bench::criterion();
    targets = update, collect
}
criterion_main!(benches);
