//! Env steps: `TaskEnv::step` of the kitchen microwave task with its 84x84 wrist-camera render
//! (RGB + object ids, masks built), a single env and `BatchEnv`s of 8 and 32 envs (physics on
//! rayon, one `render_batch` per step); and the same without rendering (physics + controller
//! only). Actions are seeded uniform random in `[-1, 1]^4`; an env that finishes its episode is
//! reset (inside the timing, as the Python reference does).
//!
//! Two measurements per case: `env_step/wall_*` (wall clock) and `env_step/cpu_*`, whose "time" is
//! the CPU time of the whole process (all threads, lavapipe's and rayon's included), so its
//! throughput reads as env steps per CPU-second. Compare the latter with Gymnasium-Robotics
//! FrankaKitchen-v1 (MuJoCo 3.3.7, 84x84 RGB + segmentation: ~16 steps per CPU-second on a project
//! machine) run in the same session; the goal is 50x its figure.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use cde_core::{Action, Env, VecEnv};
use cde_envs::{BatchEnv, EnvConfig, TaskEnv, make_env, make_vec_env};
use cde_render::RendererBuilder;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use cde_bench::process_cpu_time;

const TASK: &str = "microwave";
const BATCH_SIZES: [usize; 2] = [8, 32];

fn random_action(rng: &mut ChaCha8Rng) -> Action {
    Action::new((0..4).map(|_| rng.random_range(-1.0f32..=1.0)).collect())
}

/// One env, stepped with random actions, reset when its episode ends.
struct Single {
    env: TaskEnv,
    rng: ChaCha8Rng,
    episode: u64,
}

impl Single {
    fn new(env: TaskEnv) -> Self {
        let mut single = Single {
            env,
            rng: ChaCha8Rng::seed_from_u64(1),
            episode: 0,
        };
        single.env.reset(0).expect("reset");
        single
    }

    fn step(&mut self) {
        let step = self.env.step(&random_action(&mut self.rng)).expect("step");
        if step.done() {
            self.episode += 1;
            self.env.reset(self.episode).expect("reset");
        }
        black_box(step);
    }
}

/// N envs, stepped together, each reset when its episode ends.
struct Batch {
    env: BatchEnv,
    rng: ChaCha8Rng,
    episode: u64,
}

impl Batch {
    fn new(env: BatchEnv) -> Self {
        let n = env.num_envs() as u64;
        let mut batch = Batch {
            env,
            rng: ChaCha8Rng::seed_from_u64(2),
            episode: n,
        };
        batch.env.reset(&(0..n).collect::<Vec<_>>()).expect("reset");
        batch
    }

    fn step(&mut self) {
        let actions: Vec<Action> = (0..self.env.num_envs())
            .map(|_| random_action(&mut self.rng))
            .collect();
        let steps = self.env.step(&actions).expect("step");
        for (i, step) in steps.iter().enumerate() {
            if step.done() {
                self.episode += 1;
                self.env.reset_one(i, self.episode).expect("reset");
            }
        }
        black_box(steps);
    }
}

fn bench_case(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    n: usize,
    mut step: impl FnMut(),
) {
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function(BenchmarkId::new(format!("wall_{name}"), n), |b| {
        b.iter(&mut step)
    });
    group.bench_function(BenchmarkId::new(format!("cpu_{name}"), n), |b| {
        b.iter_custom(|iterations| {
            let start = process_cpu_time();
            for _ in 0..iterations {
                step();
            }
            process_cpu_time() - start
        })
    });
}

fn env_step(c: &mut Criterion) {
    let renderer = Arc::new(
        RendererBuilder::new()
            .size(84, 84)
            .max_batch(32)
            .build()
            .expect("a renderer (install mesa-vulkan-drivers)"),
    );
    eprintln!("env_step benchmark adapter: {}", renderer.adapter_info());
    let render = EnvConfig::default();
    let state = EnvConfig::without_render();

    let mut group = c.benchmark_group("env_step");
    group
        .measurement_time(Duration::from_secs(10))
        .sample_size(20);

    let mut single = Single::new(make_env(TASK, &render, Some(renderer.clone())).expect("env"));
    bench_case(&mut group, "render_84x84", 1, || single.step());
    for n in BATCH_SIZES {
        let mut batch =
            Batch::new(make_vec_env(TASK, &render, n, Some(renderer.clone())).expect("vec env"));
        bench_case(&mut group, "render_84x84", n, || batch.step());
    }

    let mut single = Single::new(make_env(TASK, &state, None).expect("env"));
    bench_case(&mut group, "physics", 1, || single.step());
    for n in BATCH_SIZES {
        let mut batch = Batch::new(make_vec_env(TASK, &state, n, None).expect("vec env"));
        bench_case(&mut group, "physics", n, || batch.step());
    }
    group.finish();
}

criterion_group!(benches, env_step);

/// `criterion_main!`, after silencing Mesa's Wayland probe while the process has one thread.
fn main() {
    cde_render::set_runtime_dir_if_unset();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
