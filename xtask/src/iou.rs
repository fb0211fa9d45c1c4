//! `xtask iou`: how good is a mask source? Rolls out each task's scripted solver (noise-free
//! actions, so the object is approached as a trained policy would) and random-action episodes (so
//! out-of-view frames are represented), renders the wrist camera, and measures the source's masks
//! against the renderer's ground truth, printed beside the paper's VLM IoU table with standard
//! errors over episodes.
//!
//! `xtask iou --calibrate` fits the VLM-like presets' severities to the paper's table by the same
//! protocol (whole episodes, the same error draws per episode, the source seeded as a run's is)
//! on more episodes from `VlmPreset::CALIBRATION_SEED`, and prints them for `VlmPreset::for_task`.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use cde_core::{IouReport, TaskSpec, VlmCalibration, VlmPreset, calibrate_vlm_severity, iou_report_redrawn};
use cde_render::Renderer;
use rayon::prelude::*;

/// Which rollouts a measurement or calibration runs on, and how many error draws each gets.
#[derive(Clone, Copy, Debug)]
pub struct Protocol {
    /// Scripted episodes per task; as many random-action ones are added.
    pub episodes: u32,
    /// Steps per episode (an episode that ends sooner stops there).
    pub steps: u32,
    /// Rollout seed, and the run seed the mask source is built from.
    pub seed: u64,
    /// Error draws per recorded episode.
    pub draws: u32,
}

impl Protocol {
    fn describe(&self) -> String {
        let Protocol { episodes, steps, seed, draws } = self;
        format!(
            "{episodes} scripted + {episodes} random-action episodes of {steps} steps per task, rollout seed {seed}, \
             {draws} error draws per episode"
        )
    }
}

/// Measures the mask source `spec` on every task in `tasks` (in parallel on rayon's pool, one
/// task per core; each task's episodes are recorded and measured one at a time) and prints the
/// table.
pub fn run(tasks: &[String], spec: &str, protocol: Protocol) -> Result<String> {
    let renderer = crate::train::renderer(84)?;
    let results: Vec<Result<(IouReport, f64)>> =
        tasks.par_iter().map(|id| measure(renderer.clone(), id, spec, protocol)).collect();
    let mut reports = Vec::new();
    for (id, result) in tasks.iter().zip(results) {
        let (report, seconds) = result?;
        println!(
            "{id}: mean IoU over visible frames {:.3} ± {:.3} (s.e. over {} episodes x {} draws, {seconds:.0} s; {})",
            report.mean_iou_visible(),
            report.standard_error_visible(),
            report.episodes,
            report.draws,
            report.source
        );
        reports.push((TaskSpec::get(id)?.id, report));
    }
    let table: Vec<(&str, &IouReport)> = reports.iter().map(|(id, report)| (*id, report)).collect();
    Ok(format!("{}\n{}", protocol.describe(), cde_core::format_iou_table(&table)))
}

/// One task's measurement; also returns seconds.
fn measure(renderer: Arc<Renderer>, id: &str, spec: &str, protocol: Protocol) -> Result<(IouReport, f64)> {
    let started = Instant::now();
    let task = TaskSpec::get(id)?;
    let mut source = cde_core::mask_source_from_spec(spec, task, protocol.seed)?;
    let rollouts = cde_envs::rollouts_with(renderer, task.id, protocol.episodes, protocol.steps, protocol.seed)
        .with_context(|| format!("recording {id} rollouts"))?;
    let mut failure = None;
    let episodes = rollouts.map_while(|episode| episode.map_err(|err| failure = Some(err)).ok());
    let report = iou_report_redrawn(source.as_mut(), episodes, protocol.draws);
    if let Some(err) = failure {
        return Err(err).with_context(|| format!("recording {id} rollouts"));
    }
    let report = report.with_context(|| format!("measuring `{spec}` on {id}"))?;
    Ok((report, started.elapsed().as_secs_f64()))
}

/// Fits each task's VLM-like severity to the paper's IoU by `protocol` (tasks in parallel on
/// rayon's pool, one per core) and returns the table of fitted severities.
pub fn calibrate(tasks: &[String], protocol: Protocol) -> Result<String> {
    let presets = tasks.iter().map(|id| VlmPreset::for_task(id)).collect::<cde_core::Result<Vec<_>>>()?;
    let renderer = crate::train::renderer(84)?;
    // A fit is many passes over a task's rollouts (minutes each on 2 cores): the bar counts the
    // tasks done, its message names the last one.
    let bar = indicatif::ProgressBar::new(presets.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:20} {pos}/{len} tasks fitted  {msg}")
            .expect("progress template is valid"),
    );
    bar.enable_steady_tick(std::time::Duration::from_secs(1));
    let results: Vec<Result<(VlmCalibration, f64)>> = presets
        .par_iter()
        .map(|preset| {
            let fit = fit_preset(renderer.clone(), preset, protocol);
            bar.set_message(format!("{} done", preset.task));
            bar.inc(1);
            fit
        })
        .collect();
    bar.finish_and_clear();
    let mut fits = Vec::new();
    for (result, preset) in results.into_iter().zip(&presets) {
        fits.push((preset, result?));
    }
    let mut out = format!(
        "VLM-like severities fitted on {} (tolerance {}); paste the severities into VlmPreset::for_task\n\
         {:<10} {:>9} {:>15} {:>7} {:>15} {:>9}\n",
        protocol.describe(),
        VlmPreset::CALIBRATION_TOLERANCE,
        "task",
        "severity",
        "IoU ± s.e.",
        "paper",
        "reachable",
        "shipped",
    );
    for (preset, (fit, seconds)) in fits {
        let iou = format!("{:.3} ± {:.3}", fit.mean_iou, fit.standard_error);
        let _ = writeln!(
            out,
            "{:<10} {:>9.4} {iou:>15} {:>7.3} {:>7.3}..{:<7.3} {:>9.4}   ({} passes, {seconds:.0} s)",
            preset.task,
            fit.severity,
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
fn fit_preset(renderer: Arc<Renderer>, preset: &VlmPreset, protocol: Protocol) -> Result<(VlmCalibration, f64)> {
    let started = Instant::now();
    let Protocol { episodes, steps, seed, draws } = protocol;
    let rollouts = cde_envs::record_rollouts_with(renderer, preset.task, episodes, steps, seed)
        .with_context(|| format!("recording {} rollouts", preset.task))?;
    tracing::info!(task = preset.task, episodes = rollouts.len(), seconds = started.elapsed().as_secs_f64(), "rollouts recorded");
    // The source is seeded as `xtask iou` (and a run) seeds one built from run seed `seed`.
    let source_seed = cde_core::mask_source_seed(seed);
    let fit = calibrate_vlm_severity(
        &preset.profile,
        preset.paper_iou,
        VlmPreset::CALIBRATION_TOLERANCE,
        source_seed,
        draws,
        || rollouts.iter(),
    )
    .with_context(|| format!("calibrating the {} preset", preset.task))?;
    tracing::info!(task = preset.task, severity = fit.severity, iou = fit.mean_iou, "fitted");
    Ok((fit, started.elapsed().as_secs_f64()))
}
