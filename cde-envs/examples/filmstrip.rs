//! Writes a strip of wrist-camera frames along a scripted solve, with the task object's
//! ground-truth mask tinted over them, one PNG per task.
//!
//! ```text
//! cargo run --release -p cde-envs --example filmstrip -- --task microwave --out docs/img
//! cargo run --release -p cde-envs --example filmstrip -- --task all --out docs/img
//! cargo run --release -p cde-envs --example filmstrip -- --task all --out docs/img --randomize 6
//! ```
//!
//! With `--randomize N` it writes `randomized_<task>.png` instead: the reset frame of N episodes
//! (seeds `seed .. seed + N`) with `randomize.enabled = true` and the default ranges, without the
//! mask overlay.

use std::path::PathBuf;
use std::sync::Arc;

use cde_core::{Env, Image, Mask, Observation, TaskSpec};
use cde_envs::{EnvConfig, RandomizeConfig, make_env, scripted_policy};
use cde_render::RendererBuilder;
use clap::Parser;

#[derive(Parser)]
#[command(
    about = "PNG strips of wrist frames with the concept mask overlaid, along a scripted solve"
)]
struct Args {
    /// Task id, or `all` for the five tasks.
    #[arg(long, default_value = "all")]
    task: String,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Frames per strip.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Pixel upscale of each frame (nearest neighbour), for a readable README.
    #[arg(long, default_value_t = 2)]
    zoom: u32,
    /// Instead of a solve, the first frames of this many randomised resets
    /// (`randomize.enabled = true`, default ranges), written to `randomized_<task>.png`.
    #[arg(long)]
    randomize: Option<usize>,
}

/// Tint the masked pixels towards green, so the mask and the picture both stay readable.
fn overlay(obs: &Observation) -> Image {
    let mut out = obs.rgb.clone();
    let mask: &Mask = &obs.masks[0];
    for y in 0..out.height() {
        for x in 0..out.width() {
            if mask.get(x, y) {
                let p = out.pixel_mut(x, y);
                p[0] = (f32::from(p[0]) * 0.45) as u8;
                p[1] = (f32::from(p[1]) * 0.45 + 255.0 * 0.55) as u8;
                p[2] = (f32::from(p[2]) * 0.45) as u8;
            }
        }
    }
    out
}

/// Lays frames side by side, 2 px apart, each upscaled by `zoom`.
fn strip(frames: &[Image], zoom: u32) -> Image {
    let (w, h) = (frames[0].width() * zoom, frames[0].height() * zoom);
    let gap = 2;
    let n = frames.len() as u32;
    let mut out = Image::new(n * w + (n - 1) * gap, h, 3);
    for p in out.as_bytes_mut() {
        *p = 255;
    }
    for (i, frame) in frames.iter().enumerate() {
        let x0 = i as u32 * (w + gap);
        for y in 0..h {
            for x in 0..w {
                let src = frame.pixel(x / zoom, y / zoom).to_vec();
                out.pixel_mut(x0 + x, y).copy_from_slice(&src);
            }
        }
    }
    out
}

fn run_randomized(
    task: &str,
    episodes: usize,
    args: &Args,
    renderer: &Arc<cde_render::Renderer>,
) -> cde_core::Result<PathBuf> {
    let cfg = EnvConfig {
        randomize: RandomizeConfig {
            enabled: true,
            ..RandomizeConfig::default()
        },
        ..EnvConfig::default()
    };
    let mut env = make_env(task, &cfg, Some(renderer.clone()))?;
    let seeds: Vec<u64> = (args.seed..).take(episodes.max(1)).collect();
    let frames = seeds
        .iter()
        .map(|&seed| Ok(env.reset(seed)?.rgb))
        .collect::<cde_core::Result<Vec<Image>>>()?;
    std::fs::create_dir_all(&args.out).map_err(|e| cde_core::Error::io(&args.out, e))?;
    let path = args.out.join(format!("randomized_{task}.png"));
    strip(&frames, args.zoom).save_png(&path)?;
    println!(
        "{task}: randomised resets of seeds {seeds:?} -> {}",
        path.display()
    );
    Ok(path)
}

fn run(task: &str, args: &Args, renderer: &Arc<cde_render::Renderer>) -> cde_core::Result<PathBuf> {
    let mut env = make_env(task, &EnvConfig::default(), Some(renderer.clone()))?;
    let mut policy = scripted_policy(task)?;
    let mut observations = vec![env.reset(args.seed)?];
    let mut first_success = None;
    for t in 0..env.episode_steps() as usize {
        let step = env.step(&policy.act(&env.privileged())?)?;
        let done = step.done();
        if step.info.success && first_success.is_none() {
            first_success = Some(t + 1);
        }
        observations.push(step.obs);
        // Show a few frames past the first success, then stop.
        if first_success.is_some_and(|f| t + 1 >= f + 10) || done {
            break;
        }
    }
    let last = observations.len() - 1;
    let picks: Vec<usize> = (0..args.frames)
        .map(|i| i * last / (args.frames - 1).max(1))
        .collect();
    let frames: Vec<Image> = picks.iter().map(|&i| overlay(&observations[i])).collect();
    std::fs::create_dir_all(&args.out).map_err(|e| cde_core::Error::io(&args.out, e))?;
    let path = args.out.join(format!("filmstrip_{task}.png"));
    strip(&frames, args.zoom).save_png(&path)?;
    let solved = match first_success {
        Some(f) => format!("solved at step {f}"),
        None => "NOT solved".to_owned(),
    };
    println!(
        "{task}: {} steps, {solved}, frames {picks:?} -> {}",
        last,
        path.display()
    );
    Ok(path)
}

fn main() -> cde_core::Result<()> {
    cde_render::set_runtime_dir_if_unset();
    let args = Args::parse();
    let tasks: Vec<&str> = if args.task == "all" {
        TaskSpec::ids()
    } else {
        vec![TaskSpec::get(&args.task)?.id]
    };
    let renderer = Arc::new(
        RendererBuilder::new()
            .size(84, 84)
            .build()
            .map_err(|e| cde_core::Error::Env(Box::new(e)))?,
    );
    for task in tasks {
        match args.randomize {
            Some(episodes) => run_randomized(task, episodes, &args, &renderer)?,
            None => run(task, &args, &renderer)?,
        };
    }
    Ok(())
}
