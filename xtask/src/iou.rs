//! `xtask iou`: how good is a mask source? Rolls out each task's scripted solver (noise-free
//! actions, so the object is approached as a trained policy would) and random-action episodes (so
//! out-of-view frames are represented), renders the wrist camera, and measures the source's masks
//! against the renderer's ground truth, printed beside the paper's VLM IoU table.
//!
//! `xtask iou --calibrate` fits the VLM-like presets' severities to the paper's table on such
//! rollouts (the protocol of `VlmPreset`'s calibration constants) and prints them for
//! `VlmPreset::for_task`.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use cde_core::{TaskSpec, VlmCalibration, VlmPreset, calibrate_vlm_severity};
use cde_render::Renderer;
use rayon::prelude::*;

/// Measures the mask source `spec` on every task in `tasks` and prints the table.
pub fn run(tasks: &[String], spec: &str, episodes: u32, steps: u32, seed: u64) -> Result<String> {
    let renderer = crate::train::renderer(84)?;
    let mut reports = Vec::new();
    for id in tasks {
        let task = TaskSpec::get(id)?;
        let rollouts = cde_envs::record_rollouts_with(renderer.clone(), task.id, episodes, steps, seed)
            .with_context(|| format!("recording {id} rollouts"))?;
        let mut source = cde_core::mask_source_from_spec(spec, task, seed)?;
        let report = cde_core::iou_report(source.as_mut(), &rollouts)?;
        println!("{id}: {} episodes, mean IoU over visible frames {:.3} ({})", report.episodes, report.mean_iou_visible(), report.source);
        reports.push((task.id, report));
    }
    let table: Vec<(&str, &cde_core::IouReport)> = reports.iter().map(|(id, report)| (*id, report)).collect();
    Ok(cde_core::format_iou_table(&table))
}

/// Fits each task's VLM-like severity to the paper's IoU on `episodes` scripted and as many
/// random-action rollouts of `steps` steps from rollout seed `seed`, each replayed `draws` times,
/// and returns the table of fitted severities (tasks in parallel on rayon's pool, one per core).
pub fn calibrate(tasks: &[String], episodes: u32, steps: u32, seed: u64, draws: u32) -> Result<String> {
    let presets = tasks.iter().map(|id| VlmPreset::for_task(id)).collect::<cde_core::Result<Vec<_>>>()?;
    let renderer = crate::train::renderer(84)?;
    let results: Vec<Result<(VlmCalibration, f64)>> =
        presets.par_iter().map(|preset| fit_preset(renderer.clone(), preset, episodes, steps, seed, draws)).collect();
    let mut fits = Vec::new();
    for (result, preset) in results.into_iter().zip(&presets) {
        fits.push((preset, result?));
    }
    let mut out = format!(
        "VLM-like severities fitted on {episodes} scripted + {episodes} random-action env rollouts of {steps} steps per \
         task (rollout seed {seed}, {draws} error draws per episode, tolerance {}); paste the severities into \
         VlmPreset::for_task\n{:<10} {:>9} {:>9} {:>7} {:>15} {:>9}\n",
        VlmPreset::CALIBRATION_TOLERANCE,
        "task",
        "severity",
        "IoU",
        "paper",
        "reachable",
        "shipped",
    );
    for (preset, (fit, seconds)) in fits {
        let _ = writeln!(
            out,
            "{:<10} {:>9.4} {:>9.3} {:>7.3} {:>7.3}..{:<7.3} {:>9.4}   ({} passes, {seconds:.0} s)",
            preset.task,
            fit.severity,
            fit.mean_iou,
            preset.paper_iou,
            fit.range.1,
            fit.range.0,
            preset.severity,
            fit.evaluations,
        );
    }
    Ok(out)
}

/// Records one task's calibration rollouts and fits its preset's severity; also returns seconds.
fn fit_preset(
    renderer: Arc<Renderer>,
    preset: &VlmPreset,
    episodes: u32,
    steps: u32,
    seed: u64,
    draws: u32,
) -> Result<(VlmCalibration, f64)> {
    let started = Instant::now();
    let rollouts = cde_envs::record_rollouts_with(renderer, preset.task, episodes, steps, seed)
        .with_context(|| format!("recording {} rollouts", preset.task))?;
    tracing::info!(task = preset.task, episodes = rollouts.len(), seconds = started.elapsed().as_secs_f64(), "rollouts recorded");
    let fit = calibrate_vlm_severity(&preset.profile, preset.paper_iou, VlmPreset::CALIBRATION_TOLERANCE, seed, || {
        VlmPreset::redrawn(&rollouts, draws)
    })
    .with_context(|| format!("calibrating the {} preset", preset.task))?;
    tracing::info!(task = preset.task, severity = fit.severity, iou = fit.mean_iou, "fitted");
    Ok((fit, started.elapsed().as_secs_f64()))
}
