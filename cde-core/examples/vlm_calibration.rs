//! Re-fits the VLM-like presets' severities to the paper's IoU table and checks them on held-out
//! episodes.
//!
//! Until the envs' recorded rollouts are wired in, the episodes are the synthetic scenes of
//! `SyntheticScene::for_task` (the data the shipped presets were fitted on). The calibration set
//! is generated afresh for every evaluation, so memory stays at one episode.
//!
//! ```text
//! cargo run --release -p cde-core --example vlm_calibration [TASK...]
//! ```
//!
//! It prints, per task, the fitted severity (paste it into `VlmPreset::for_task`), the IoU it
//! reaches on the calibration set, and the IoU of the shipped preset on three held-out sets (their
//! spread shows the sampling noise), then the paper's table beside ours for the first of them.

use std::time::Instant;

use cde_core::{
    IouReport, SyntheticEpisodes, SyntheticScene, TaskSpec, VlmLike, VlmPreset, calibrate_vlm_severity,
    format_iou_table, iou_report,
};

/// Seeds of the held-out episode sets and sources (any seeds other than the calibration seed).
const HELD_OUT_SEEDS: [u64; 3] = [77, 78, 79];
/// How close the fit must get to the paper's value on the calibration set.
const FIT_TOLERANCE: f64 = 0.002;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let wanted: Vec<String> = std::env::args().skip(1).collect();
    let mut held_out: Vec<(&str, IouReport)> = Vec::new();
    for task in TaskSpec::all().iter().filter(|t| wanted.is_empty() || wanted.iter().any(|w| w == t.id)) {
        let preset = VlmPreset::for_task(task.id)?;
        let scene = SyntheticScene::for_task(task.id)?;
        let started = Instant::now();
        let calibration_set = || {
            SyntheticEpisodes::new(
                scene.clone(),
                VlmPreset::CALIBRATION_EPISODES,
                VlmPreset::CALIBRATION_FRAMES,
                VlmPreset::CALIBRATION_SEED,
            )
        };
        let fit = calibrate_vlm_severity(
            &preset.profile,
            preset.paper_iou,
            FIT_TOLERANCE,
            VlmPreset::CALIBRATION_SEED,
            calibration_set,
        )?;
        let fit_seconds = started.elapsed().as_secs_f64();
        let mut reports = Vec::new();
        for seed in HELD_OUT_SEEDS {
            let episodes = SyntheticEpisodes::new(
                scene.clone(),
                VlmPreset::CALIBRATION_EPISODES,
                VlmPreset::CALIBRATION_FRAMES,
                seed,
            );
            reports.push(iou_report(&mut VlmLike::from_preset(&preset, seed), episodes)?);
        }
        let held_out_ious: Vec<String> = reports.iter().map(|r| format!("{:.3}", r.mean_iou_visible())).collect();
        println!(
            "{:<10} paper {:.3}  fitted severity {:.4} (IoU {:.3} on the calibration set, range {:.3}..{:.3}, \
             {} passes, {fit_seconds:.1} s)  shipped severity {:.4}: held-out IoU {}",
            task.id,
            preset.paper_iou,
            fit.severity,
            fit.mean_iou,
            fit.range.1,
            fit.range.0,
            fit.evaluations,
            preset.severity,
            held_out_ious.join(" / "),
        );
        let report = reports.swap_remove(0);
        held_out.push((task.id, report));
    }
    let rows: Vec<(&str, &IouReport)> = held_out.iter().map(|(task, report)| (*task, report)).collect();
    println!("\nheld-out synthetic episodes, shipped presets:\n{}", format_iou_table(&rows));
    Ok(())
}
