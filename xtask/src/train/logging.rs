//! What the loop logs besides the evaluations: one train.csv row and TensorBoard scalars per
//! episode (its reward, the exploration measures, the update metrics' means, where the time
//! went), the concept object's place for the heatmaps, and the progress bar.

use std::time::Instant;

use anyhow::Result;
use cde_core::write_atomic;
use indicatif::{ProgressBar, ProgressStyle};

use super::Workspace;

impl Workspace {
    /// Writes where the concept object is (for the heatmaps' marker), once per run directory.
    pub(super) fn write_concept_object(&self) -> Result<()> {
        let path = self.run_dir.join(crate::plot::CONCEPT_OBJECT_FILE);
        if path.exists() {
            return Ok(());
        }
        let state = self.env.privileged();
        let object = crate::plot::ConceptObject {
            name: self.env.spec().concepts.join(", "),
            position_m: state.grasp_point_m.to_array().map(f64::from),
        };
        Ok(write_atomic(&path, &serde_json::to_vec_pretty(&object)?)?)
    }

    pub(super) fn log_train(&mut self, row: &[(String, f64)]) -> Result<()> {
        self.train_log.write(row)?;
        let frame = self.global_frame();
        for (name, value) in row.iter().filter(|(n, _)| !["frame", "step", "episode"].contains(&n.as_str())) {
            let tag = if name.starts_with("timing/") {
                name.clone()
            } else if name.starts_with("episode") || ["fps", "total_time", "buffer_size"].contains(&name.as_str()) {
                format!("train/{name}")
            } else {
                format!("losses/{name}")
            };
            self.tb.scalar(&tag, *value as f32, frame)?;
        }
        Ok(())
    }

}

/// How one training episode explored, from the env's ground truth (never the agent's input), so
/// exploration shows in the curves before any success does: the fraction of steps with the
/// concept object in view (its ground-truth mask has at least
/// [`cde_core::PAPER_VISIBILITY_THRESHOLD_PX`] pixels), the minimum and mean distance from the
/// tool point to the object's grasp point, and the task joint's best progress toward its success
/// threshold in [0, 1] (`cde_envs::ExplorationMeasures`). The steps after the reset count.
///
/// Of the actions taken it keeps the mean absolute component and the fraction of components at
/// the bound (|a| >= [`SATURATED_ACTION`]): a policy pinned against a side of the workspace box
/// shows as a fraction near 1 (`episode_action_saturated_fraction`, `episode_mean_abs_action`).
#[derive(Debug, Default)]
pub(super) struct EpisodeMeasures {
    steps: u64,
    visible: u64,
    min_distance_m: f64,
    sum_distance_m: f64,
    best_progress: f64,
    action_components: u64,
    saturated_components: u64,
    sum_abs_action: f64,
}

/// An action component at least this far from 0 counts as saturated (the actor's tanh and the
/// exploration noise's clip bound it at 1).
const SATURATED_ACTION: f32 = 0.99;

impl EpisodeMeasures {
    pub(super) fn new() -> EpisodeMeasures {
        EpisodeMeasures { min_distance_m: f64::INFINITY, ..EpisodeMeasures::default() }
    }

    /// One step's measures and the clean pixel count of each concept in its frame.
    pub(super) fn observe(&mut self, measures: cde_envs::ExplorationMeasures, clean_counts: &[u32]) {
        let distance = f64::from(measures.object_distance_m);
        self.steps += 1;
        self.visible += u64::from(clean_counts.iter().any(|&c| c >= cde_core::PAPER_VISIBILITY_THRESHOLD_PX));
        self.min_distance_m = self.min_distance_m.min(distance);
        self.sum_distance_m += distance;
        self.best_progress = self.best_progress.max(f64::from(measures.progress));
    }

    /// One action the agent took (before the env clips it).
    pub(super) fn observe_action(&mut self, action: &[f32]) {
        self.action_components += action.len() as u64;
        self.saturated_components += action.iter().filter(|a| a.abs() >= SATURATED_ACTION).count() as u64;
        self.sum_abs_action += action.iter().map(|a| f64::from(a.abs())).sum::<f64>();
    }

    pub(super) fn columns(&self) -> Vec<(String, f64)> {
        let steps = self.steps.max(1) as f64;
        let components = self.action_components.max(1) as f64;
        vec![
            ("episode_visible_fraction".to_owned(), self.visible as f64 / steps),
            ("episode_min_distance_m".to_owned(), self.min_distance_m),
            ("episode_mean_distance_m".to_owned(), self.sum_distance_m / steps),
            ("episode_best_progress".to_owned(), self.best_progress),
            ("episode_action_saturated_fraction".to_owned(), self.saturated_components as f64 / components),
            ("episode_mean_abs_action".to_owned(), self.sum_abs_action / components),
        ]
    }
}

/// Seconds the loop spent in each of its parts during one training episode, logged in
/// `train.csv` as `timing/*` (the episode's checkpoint and the logging of the episode before are
/// in `store_and_log`; an evaluation run at the episode's start is in `eval`).
#[derive(Debug, Default)]
pub(super) struct Timing {
    /// The policy's forward pass on the current observation (`Agent::act`).
    pub(super) act: f64,
    /// Drawing the replay batch.
    pub(super) sample: f64,
    /// Agent updates.
    pub(super) update: f64,
    /// The env's steps: physics and rendering the wrist camera.
    pub(super) env: f64,
    /// The mask source turning ground truth into the given masks.
    pub(super) masks: f64,
    /// Collection-time intrinsic rewards (`Agent::collection_rewards`).
    pub(super) intrinsic: f64,
    /// Storing transitions, the episode file, logs and the checkpoint.
    pub(super) store_and_log: f64,
    /// Evaluation episodes.
    pub(super) eval: f64,
}

impl Timing {
    pub(super) fn columns(&self) -> Vec<(String, f64)> {
        [
            ("act", self.act),
            ("sample", self.sample),
            ("update", self.update),
            ("env", self.env),
            ("masks", self.masks),
            ("intrinsic", self.intrinsic),
            ("store_and_log", self.store_and_log),
            ("eval", self.eval),
        ]
        .into_iter()
        .map(|(name, seconds)| (format!("timing/{name}_s"), seconds))
        .collect()
    }
}

/// Seconds since `clock`, which restarts.
pub(super) fn lap(clock: &mut Instant) -> f64 {
    let seconds = clock.elapsed().as_secs_f64();
    *clock = Instant::now();
    seconds
}

/// The sums of the update metrics since the last train.csv row, per name in the order first
/// reported: the row logs their means.
#[derive(Debug, Default)]
pub(super) struct MetricSums {
    sums: Vec<(String, f64)>,
    count: usize,
}

impl MetricSums {
    /// Adds one update's metrics.
    pub(super) fn add<'a>(&mut self, metrics: impl Iterator<Item = (&'a str, f64)>) {
        for (name, value) in metrics {
            match self.sums.iter_mut().find(|(n, _)| n == name) {
                Some((_, total)) => *total += value,
                None => self.sums.push((name.to_owned(), value)),
            }
        }
        self.count += 1;
    }

    /// The mean of each metric since the last call, which starts the sums again.
    pub(super) fn take_means(&mut self) -> Vec<(String, f64)> {
        let MetricSums { sums, count } = std::mem::take(self);
        sums.into_iter().map(|(name, total)| (name, total / count.max(1) as f64)).collect()
    }
}

/// The progress bar, with the env steps and updates per second of the last few seconds.
pub(super) struct Progress {
    bar: ProgressBar,
    clock: Instant,
    steps: u64,
    updates: u64,
}

impl Progress {
    /// A bar of `total` steps, `done` of them done.
    pub(super) fn new(total: u64, done: u64) -> Progress {
        let bar = ProgressBar::new(total).with_position(done);
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}<{eta_precise}] {bar:30} {pos}/{len} steps  {msg}")
                .expect("progress template is valid"),
        );
        Progress { bar, clock: Instant::now(), steps: 0, updates: 0 }
    }

    /// Counts one update.
    pub(super) fn updated(&mut self) {
        self.updates += 1;
    }

    /// Counts one env step, the loop now at `global_step`; every 2 s the rates are redrawn.
    pub(super) fn stepped(&mut self, global_step: u64, last_eval_success: Option<f64>) {
        self.steps += 1;
        self.bar.set_position(global_step);
        if self.clock.elapsed().as_secs_f64() > 2.0 {
            let seconds = self.clock.elapsed().as_secs_f64();
            let eval = last_eval_success.map_or("–".to_owned(), |s| format!("{s:.2}"));
            self.bar.set_message(format!(
                "{:.1} env steps/s  {:.2} updates/s  last eval success {eval}",
                self.steps as f64 / seconds,
                self.updates as f64 / seconds
            ));
            (self.clock, self.steps, self.updates) = (Instant::now(), 0, 0);
        }
    }

    /// Removes the bar.
    pub(super) fn finish(self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The action columns: the fraction of components at the bound and the mean |a|.
    #[test]
    fn episode_measures_count_saturated_action_components() {
        let mut measures = EpisodeMeasures::new();
        measures.observe_action(&[1.0, -1.0, 0.5, 0.0]);
        measures.observe_action(&[0.995, 0.2, -0.2, -0.9]);
        let columns: std::collections::HashMap<String, f64> = measures.columns().into_iter().collect();
        assert_eq!(columns["episode_action_saturated_fraction"], 3.0 / 8.0);
        let mean = (1.0 + 1.0 + 0.5 + 0.995 + 0.2 + 0.2 + 0.9) / 8.0;
        assert!((columns["episode_mean_abs_action"] - mean).abs() < 1e-6);
    }
}
