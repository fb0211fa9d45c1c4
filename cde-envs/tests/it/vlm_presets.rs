//! The VLM-like mask presets against the paper's IoU table on env rollouts they were not fitted
//! on, by `cargo xtask iou`'s protocol (`cde_core::VlmPreset`'s: scripted and random-action
//! episodes of `PROTOCOL_STEPS` steps, `PROTOCOL_DRAWS` error draws each, the source built from
//! the run seed as a run builds it), at another rollout and run seed and fewer episodes.
//! `cargo xtask iou --calibrate` refits the presets when this fails after a change to the scenes,
//! camera, renderer or scripted policies.

use cde_core::{TaskSpec, VlmPreset, iou_report_redrawn, mask_source_from_spec};
use cde_envs::rollouts_with;

use crate::common::{ALL_TASKS, renderer};

/// The tolerance around the paper's per-task IoU.
const PAPER_IOU_TOLERANCE: f64 = 0.03;
/// Rollout and run seed of the held-out episodes (not `VlmPreset::CALIBRATION_SEED`).
const HELD_OUT_SEED: u64 = 7;
/// Scripted episodes per task (as many random-action ones are added): a quarter of
/// `VlmPreset::PROTOCOL_EPISODES`, so the test stays well under a minute in release. The spread
/// between trajectories is small, so with the protocol's error draws the standard error is still
/// about 0.01 to 0.02 (printed beside each IoU).
const EPISODES: u32 = 8;

#[test]
fn vlm_presets_match_the_papers_iou_on_held_out_rollouts() {
    assert_ne!(HELD_OUT_SEED, VlmPreset::CALIBRATION_SEED);
    // One thread per task: recording and measuring are independent per task.
    let measured: Vec<(&str, f64, f64, f64)> = std::thread::scope(|scope| {
        let handles = ALL_TASKS.map(|task| {
            scope.spawn(move || {
                let preset = VlmPreset::for_task(task).unwrap();
                let steps = VlmPreset::PROTOCOL_STEPS;
                let episodes = rollouts_with(renderer(), task, EPISODES, steps, HELD_OUT_SEED).unwrap();
                let mut source = mask_source_from_spec("vlm", TaskSpec::get(task).unwrap(), HELD_OUT_SEED).unwrap();
                let report = iou_report_redrawn(source.as_mut(), episodes.map(Result::unwrap), VlmPreset::PROTOCOL_DRAWS)
                    .unwrap();
                (task, preset.paper_iou, report.mean_iou_visible(), report.standard_error_visible())
            })
        });
        handles.into_iter().map(|handle| handle.join().unwrap()).collect()
    });
    let table: Vec<String> = measured
        .iter()
        .map(|(task, paper, ours, se)| format!("{task} {ours:.3} ± {se:.3} (paper {paper:.3})"))
        .collect();
    let table = table.join(", ");
    eprintln!("VLM-like presets, mean IoU on held-out rollouts: {table}");
    for (task, paper, ours, _) in &measured {
        assert!(
            (ours - paper).abs() <= PAPER_IOU_TOLERANCE,
            "{task}: mean IoU {ours:.3} on held-out rollouts, paper {paper:.3}; all: {table}"
        );
    }
}
