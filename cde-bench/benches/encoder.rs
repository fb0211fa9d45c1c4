//! The DrQ-v2 encoder (4 convs, 32 channels, 9x84x84 -> 39200) forward and forward + backward at
//! batch 256 and 64: the part of every update that dominates its cost on the CPU. The backward is
//! timed twice: through Burn's autodiff (`forward_backward_autodiff`) and the hand-written one the
//! agent uses (`forward_backward`, cde-agents `encoder_grad.rs`), so one run gives their ratio. Compare with
//! the encoder share of the PyTorch DrQ-v2 update's critic step (README, speed) on the same machine.
//! `CDE_BENCH_DEVICE=wgpu` runs it on the GPU device instead of flex; `CDE_BENCH_CLOCK=cpu`
//! measures CPU-seconds of the process instead of wall time.

cde_bench::use_mimalloc!();

use std::hint::black_box;
use std::time::Duration;

use cde_agents::burn::tensor::{Tensor, TensorData};
use cde_bench::cases::EncoderCase;
use cde_bench::{Clock, bench_device};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn encoder(c: &mut Criterion<Clock>) {
    let (choice, device) = bench_device();
    let mut group = c.benchmark_group("encoder");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(20));
    for batch in [64usize, 256] {
        let case = EncoderCase::new(&device, batch);
        group.throughput(Throughput::Elements(batch as u64));
        // What acting and the next_obs features run: the encoder without autodiff (on flex, the
        // cpu_conv kernels).
        group.bench_function(format!("{choice}/forward/{batch}x9x84x84"), |b| b.iter(|| black_box(case.forward())));
        // Burn's autodiff through the convs (burn-flex's generic conv weight gradient).
        group.bench_function(format!("{choice}/forward_backward_autodiff/{batch}x9x84x84"), |b| {
            b.iter(|| {
                let h = case.encoder().forward(Tensor::from_inner(case.obs().clone()));
                let grads = h.sum().backward();
                black_box(grads)
            })
        });
        // What the agent's update runs: the taped forward and the hand-written backward.
        group.bench_function(format!("{choice}/forward_backward/{batch}x9x84x84"), |b| b.iter(|| black_box(case.forward_backward())));
    }
    group.finish();
}

/// Burn's own conv per distinct layer, forward + backward (weight and input gradients) at batch
/// 256: what the wgpu device runs, and on flex the baseline cde-agents' `cpu_conv` replaced.
fn conv_layers(c: &mut Criterion<Clock>) {
    use cde_agents::burn::nn::PaddingConfig2d;
    use cde_agents::burn::nn::conv::Conv2dConfig;
    let (choice, device) = bench_device();
    let device = device.autodiff();
    let batch = 256usize;
    let mut group = c.benchmark_group("encoder_layers");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    // (name, c_in, side in, stride): conv1 9 -> 32 at 84 (stride 2), conv2 32 -> 32 at 41.
    for (name, c_in, side, stride) in [("conv1_9to32_s2", 9usize, 84usize, 2usize), ("conv2_32to32", 32, 41, 1)] {
        let conv = Conv2dConfig::new([c_in, 32], [3, 3]).with_stride([stride, stride]).with_padding(PaddingConfig2d::Valid).init(&device);
        let values: Vec<f32> = (0..batch * c_in * side * side).map(|i| ((i * 2654435761) >> 24) as u8 as f32 / 255.0).collect();
        let x = Tensor::<4>::from_data(TensorData::new(values, [batch, c_in, side, side]), &device.clone().without_autodiff());
        group.bench_function(format!("{choice}/{name}/forward/{batch}"), |b| {
            b.iter(|| black_box(conv.forward(Tensor::from_inner(x.clone())).sum().into_scalar::<f32>()))
        });
        group.bench_function(format!("{choice}/{name}/forward_backward_weights/{batch}"), |b| {
            b.iter(|| black_box(conv.forward(Tensor::from_inner(x.clone())).sum().backward()))
        });
        group.bench_function(format!("{choice}/{name}/forward_backward_weights_and_input/{batch}"), |b| {
            b.iter(|| black_box(conv.forward(Tensor::from_inner(x.clone()).require_grad()).sum().backward()))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = cde_bench::criterion();
    targets = encoder, conv_layers
}
criterion_main!(benches);
