//! CPU time per env step with the wrist image rendered, per kitchen task: scripted solves and
//! random-action episodes, resets counted. For comparing builds of the scene run back to back
//! (the process CPU clock counts lavapipe's threads too).
//!
//! ```text
//! cargo run --release -p cde-envs --example step_time -- --episodes 2
//! cargo run --release -p cde-envs --example step_time -- --episodes 2 --render-quality flat
//! ```

use std::sync::Arc;
use std::time::{Duration, Instant};

use cde_core::{Action, Env};
use cde_envs::{EnvConfig, RenderQuality, make_env, scripted_policy};
use cde_render::RendererBuilder;
use clap::Parser;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Parser)]
#[command(about = "CPU-ms per rendered env step of the kitchen tasks")]
struct Args {
    /// Episodes per task and kind (scripted, random).
    #[arg(long, default_value_t = 2)]
    episodes: u64,
    /// Comma-separated task ids.
    #[arg(long, default_value = "microwave,knob,switch,cabinet")]
    tasks: String,
    /// Step without rendering (physics only).
    #[arg(long)]
    no_render: bool,
    /// `textured` (the default) or `flat`: the look to render, for comparing their cost.
    #[arg(long, default_value = "textured")]
    render_quality: RenderQuality,
}

/// CPU time of the whole process, all threads (`CLOCK_PROCESS_CPUTIME_ID`).
fn process_cpu_time() -> Duration {
    let mut time = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `time` is a valid, writable timespec and the clock exists on Linux.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut time) };
    assert_eq!(status, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    Duration::new(time.tv_sec as u64, time.tv_nsec as u32)
}

fn main() -> cde_core::Result<()> {
    cde_render::set_runtime_dir_if_unset();
    let args = Args::parse();
    let renderer = if args.no_render {
        None
    } else {
        Some(Arc::new(
            RendererBuilder::new()
                .size(84, 84)
                .build()
                .map_err(|e| cde_core::Error::Env(Box::new(e)))?,
        ))
    };
    let mut cfg = if args.no_render {
        EnvConfig::without_render()
    } else {
        EnvConfig::default()
    };
    cfg.camera.render_quality = args.render_quality;
    let (mut all_cpu, mut all_steps) = (Duration::ZERO, 0u64);
    for task in args.tasks.split(',') {
        let mut env = make_env(task, &cfg, renderer.clone())?;
        // One untimed episode warms the caches and the renderer's pipelines.
        env.reset(999)?;
        for _ in 0..20 {
            env.step(&Action::new(vec![0.0; 4]))?;
        }
        for scripted in [true, false] {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let (cpu0, wall0) = (process_cpu_time(), Instant::now());
            let mut steps = 0u64;
            for seed in 0..args.episodes {
                env.reset(seed)?;
                let mut policy = scripted_policy(task)?;
                policy.reset();
                for _ in 0..env.episode_steps() {
                    let action = if scripted {
                        policy.act(&env.privileged())?
                    } else {
                        Action::new((0..4).map(|_| rng.random_range(-1.0f32..=1.0)).collect())
                    };
                    let step = env.step(&action)?;
                    steps += 1;
                    if step.done() {
                        break;
                    }
                }
            }
            let cpu = process_cpu_time() - cpu0;
            let wall = wall0.elapsed();
            all_cpu += cpu;
            all_steps += steps;
            println!(
                "{task:9} {:8} {steps:5} steps  {:.3} CPU-ms/step  {:.3} wall-ms/step",
                if scripted { "scripted" } else { "random" },
                1e3 * cpu.as_secs_f64() / steps as f64,
                1e3 * wall.as_secs_f64() / steps as f64,
            );
        }
    }
    println!(
        "all       {all_steps:5} steps  {:.3} CPU-ms/step",
        1e3 * all_cpu.as_secs_f64() / all_steps as f64
    );
    Ok(())
}
