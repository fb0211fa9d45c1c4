//! Exports frames along each task's scripted solve for the side-by-side check against MuJoCo
//! (`scripts/mujoco_side_by_side.py`): per task a `frames.json` with, for each picked frame, the
//! arm's joint angles, the finger openings, the task object's joint state and pose, the wrist
//! camera's world pose, and beside it our 84x84 RGB and per-pixel object ids as PNGs.
//!
//! ```text
//! cargo run --release -p cde-envs --example export_solve -- --task all --out target/mujoco_check
//! ```
//!
//! Layout: `{out}/{task}/frames.json`, `{out}/{task}/frame_{k:02}_rgb.png` (RGB, the default
//! `render_quality = "textured"`), `{out}/{task}/frame_{k:02}_rgb_flat.png` (the same scene as
//! `"flat"` draws it) and
//! `{out}/{task}/frame_{k:02}_ids.png` (8-bit grey, the raw object id of each pixel, see
//! `cde_envs::object_ids`; row 0 at the top). Joint angles are in the standard Panda convention
//! (`PrivilegedState::arm_q_rad`); the kitchen XML's joint 6 and 7 zeros differ (the script
//! converts). Only the task object's joint is exported: the other kitchen joints are at their
//! reset value 0, which the scripted solves do not disturb.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use cde_core::{Env, TaskSpec};
use cde_envs::{EnvConfig, PrivilegedState, RenderQuality, make_env, scripted_policy};
use cde_render::{Renderer, RendererBuilder, Scene};
use clap::Parser;
use serde_json::{Value, json};

#[derive(Parser)]
#[command(about = "Joint states, camera poses, RGB and object ids along scripted solves")]
struct Args {
    /// Task id, or `all` for the five tasks.
    #[arg(long, default_value = "all")]
    task: String,
    /// Output directory (one folder per task is created in it).
    #[arg(long)]
    out: PathBuf,
    /// Frames picked, evenly spaced from the reset frame to the last one.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Near clip plane of the wrist camera (m); the config's default when left out. MuJoCo's
    /// FrankaKitchen-v1 clips at 0.0667 (`vis.map.znear * stat.extent`), see docs/mujoco_check.md.
    #[arg(long)]
    near_m: Option<f32>,
}

/// The privileged state and scenes of one step of the solve, in both looks.
struct Record {
    state: PrivilegedState,
    scene: Scene,
    flat: Scene,
}

fn vec3(v: glam::Vec3) -> Value {
    json!([v.x, v.y, v.z])
}

fn frame_json(k: usize, step: usize, record: &Record, stem: &str) -> Value {
    let s = &record.state;
    let cam = &record.scene.camera;
    let m = cam.world_from_camera.matrix3;
    json!({
        "index": k,
        "step": step,
        "arm_q_rad_standard": s.arm_q_rad,
        "finger_opening_m": s.finger_opening_m,
        "object_q": s.object_q,
        "object_position_m": vec3(s.object_position_m),
        "object_rotation_xyzw": s.object_rotation.to_array(),
        "object_half_size_m": s.object_half_size_m,
        "tcp_m": vec3(s.tcp_m),
        "success": s.success,
        "camera": {
            "position_m": vec3(cam.world_from_camera.translation.into()),
            // Columns of the world-from-camera rotation: image right, image up, backwards
            // (the camera looks along -z, as MuJoCo's cameras do).
            "x_axis": vec3(m.x_axis.into()),
            "y_axis": vec3(m.y_axis.into()),
            "z_axis": vec3(m.z_axis.into()),
            "fovy_deg": cam.fovy_deg,
            "near_m": cam.near,
            "far_m": cam.far,
        },
        "rgb_png": format!("{stem}_rgb.png"),
        "rgb_flat_png": format!("{stem}_rgb_flat.png"),
        "ids_png": format!("{stem}_ids.png"),
    })
}

fn write_ids(path: &Path, frame: &cde_render::Frame) -> cde_core::Result<()> {
    let mut grey = cde_core::Image::new(frame.width(), frame.height(), 1);
    for (out, &id) in grey.as_bytes_mut().iter_mut().zip(&frame.ids) {
        *out = u8::try_from(id).map_err(|_| {
            cde_core::Error::Env(format!("object id {id} does not fit the 8-bit id PNG").into())
        })?;
    }
    grey.save_png(path)
}

fn run(task: &str, args: &Args, renderer: &Arc<Renderer>) -> cde_core::Result<()> {
    let mut cfg = EnvConfig::default();
    if let Some(near_m) = args.near_m {
        cfg.camera.near_m = near_m;
    }
    let mut env = make_env(task, &cfg, Some(renderer.clone()))?;
    let mut policy = scripted_policy(task)?;
    env.reset(args.seed)?;
    let record = |env: &cde_envs::TaskEnv| {
        let scene = |quality| {
            env.scene_with(quality)
                .expect("the env was built with a renderer")
        };
        Record {
            state: env.privileged(),
            scene: scene(RenderQuality::Textured),
            flat: scene(RenderQuality::Flat),
        }
    };
    let mut records = vec![record(&env)];
    let mut first_success = None;
    for t in 0..env.episode_steps() as usize {
        let step = env.step(&policy.act(&env.privileged())?)?;
        records.push(record(&env));
        if step.info.success && first_success.is_none() {
            first_success = Some(t + 1);
        }
        // The same stopping rule as the filmstrip example: a few frames past the first success.
        if first_success.is_some_and(|f| t + 1 >= f + 10) || step.done() {
            break;
        }
    }
    let last = records.len() - 1;
    let picks: Vec<usize> = (0..args.frames)
        .map(|i| i * last / (args.frames - 1).max(1))
        .collect();
    let dir = args.out.join(task);
    std::fs::create_dir_all(&dir).map_err(|e| cde_core::Error::io(&dir, e))?;
    let mut frames = Vec::new();
    for (k, &i) in picks.iter().enumerate() {
        let stem = format!("frame_{k:02}");
        let frame = renderer
            .render(&records[i].scene)
            .map_err(|e| cde_core::Error::Env(Box::new(e)))?;
        frame.rgb.save_png(dir.join(format!("{stem}_rgb.png")))?;
        renderer
            .render(&records[i].flat)
            .map_err(|e| cde_core::Error::Env(Box::new(e)))?
            .rgb
            .save_png(dir.join(format!("{stem}_rgb_flat.png")))?;
        write_ids(&dir.join(format!("{stem}_ids.png")), &frame)?;
        frames.push(frame_json(k, i, &records[i], &stem));
    }
    let doc = json!({
        "task": task,
        "seed": args.seed,
        "steps": last,
        "first_success_step": first_success,
        "concept_names": env.concepts(),
        "concept_object_ids": env.concept_object_ids(),
        "width": renderer.width(),
        "height": renderer.height(),
        "frames": frames,
    });
    let path = dir.join("frames.json");
    let text = serde_json::to_string_pretty(&doc).map_err(|e| cde_core::Error::Env(Box::new(e)))?;
    std::fs::write(&path, text).map_err(|e| cde_core::Error::io(&path, e))?;
    println!(
        "{task}: {last} steps, first success {first_success:?}, frames {picks:?} -> {}",
        path.display()
    );
    Ok(())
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
        run(task, &args, &renderer)?;
    }
    Ok(())
}
