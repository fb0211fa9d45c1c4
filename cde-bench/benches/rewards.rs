//! The intrinsic rewards per replay batch (B = 256, 84x84): CDE's reconstruction reward (mask
//! decoder from c+, per-sample BCE, γ·clip), DRND's bonus (5 targets and the predictor on the
//! newest frame, running normalisation) and RGBM's pixel count. Reported per batch; no Python
//! reference exists for these. `CDE_BENCH_DEVICE=wgpu` runs them on the GPU device.

cde_bench::use_mimalloc!();

use std::hint::black_box;
use std::time::Duration;

use cde_agents::burn::tensor::{Tensor, TensorData};
use cde_agents::{Drnd, DrndConfig, Exploration, ExplorationInput, MaskDecoder, PixelReward, RewardFrame, bce_per_sample};
use cde_bench::bench_device;
use cde_core::Batch;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BATCH: usize = 256;
const SIZE: usize = 84;

fn batch(rng: &mut ChaCha8Rng) -> Batch {
    let frames = BATCH * 9 * SIZE * SIZE;
    let masks = BATCH * 3 * SIZE * SIZE;
    Batch {
        batch_size: BATCH,
        frame_stack: 3,
        height: SIZE,
        width: SIZE,
        num_concepts: 1,
        action_dim: 4,
        obs: (0..frames).map(|_| rng.random()).collect(),
        next_obs: (0..frames).map(|_| rng.random()).collect(),
        obs_masks: (0..masks).map(|_| u8::from(rng.random_bool(0.1))).collect(),
        next_obs_masks: (0..masks).map(|_| u8::from(rng.random_bool(0.1))).collect(),
        action: vec![0.0; BATCH * 4],
        reward: vec![0.0; BATCH],
        discount: vec![0.97; BATCH],
        ee_pos: vec![0.0; BATCH * 3],
        ..Batch::default()
    }
    .with_unshifted_counts()
}

fn rewards(c: &mut Criterion) {
    let (choice, device) = bench_device();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let batch = batch(&mut rng);
    let as_tensor = |bytes: &[u8]| {
        let values: Vec<f32> = bytes.iter().map(|&b| f32::from(b)).collect();
        Tensor::<4>::from_data(TensorData::new(values, [BATCH, 9, SIZE, SIZE]), &device)
    };
    let obs = as_tensor(&batch.obs);
    let next_obs = as_tensor(&batch.next_obs);
    let features = Tensor::<2>::zeros([BATCH, 39200], &device);
    let train_device = device.clone().autodiff();
    let input = ExplorationInput {
        batch: &batch,
        step: 0,
        obs: &obs,
        next_obs: &next_obs,
        channels_per_frame: 3,
        features: &features,
        reconstruction: None,
        device: &device,
        train_device: &train_device,
        reward_at_update: true,
    };

    let mut group = c.benchmark_group("rewards");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    group.throughput(Throughput::Elements(BATCH as u64));

    let decoder = MaskDecoder::new(50, 32, SIZE, &device, 0).unwrap();
    let c_plus: Vec<f32> = (0..BATCH * 50).map(|_| rng.random_range(-1.0..1.0)).collect();
    let c_plus = Tensor::<3>::from_data(TensorData::new(c_plus, [BATCH, 1, 50]), &device);
    let target: Vec<f32> = batch.last_obs_masks().iter().map(|&m| f32::from(m)).collect();
    let target = Tensor::<4>::from_data(TensorData::new(target, [BATCH, 1, SIZE, SIZE]), &device);
    group.bench_function(format!("{choice}/cde_reconstruction/{BATCH}x84x84"), |b| {
        b.iter(|| {
            let loss = bce_per_sample(decoder.forward(c_plus.clone()), target.clone());
            black_box(loss.clamp(0.0, 1.0).mul_scalar(0.5).into_data())
        })
    });

    let mut drnd = Drnd::new(&DrndConfig::default(), 9, 3, SIZE, &device, ChaCha8Rng::seed_from_u64(1)).unwrap();
    group.bench_function(format!("{choice}/drnd/{BATCH}x3x84x84"), |b| {
        b.iter(|| black_box(drnd.evaluate(&input).unwrap().intrinsic_reward.unwrap().into_data()))
    });

    let mut pixel = PixelReward::new(1.0, RewardFrame::NextObs);
    group.bench_function(format!("{choice}/pixel/{BATCH}x84x84"), |b| {
        b.iter(|| black_box(pixel.evaluate(&input).unwrap().intrinsic_reward.unwrap().into_data()))
    });
    group.finish();
}

criterion_group!(benches, rewards);
criterion_main!(benches);
