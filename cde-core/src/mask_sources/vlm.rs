//! `vlm`: a structured error model of Grounded-SAM2 as the paper uses it, with per-task presets
//! calibrated to the paper's IoU table.
//!
//! # The model
//!
//! The paper segments the first frame of each episode with Grounded-SAM2 (Grounding-DINO boxes,
//! SAM2 masks) and tracks that mask through the rest of the episode. [`VlmLike`] imitates the ways
//! this goes wrong, per concept and per episode, from the frame and its ground-truth mask only:
//!
//! 1. **Detection**, once per episode, when the object is first in view. With probability `miss`
//!    nothing is found and the concept's mask stays empty all episode. With probability
//!    `wrong_object` a *wrong nearby object* is segmented: a flood fill on the RGB frame from a
//!    point just outside the target, over pixels of similar colour (within `colour_tolerance`),
//!    excluding the target and capped at `region_max_area_ratio` target areas; where the fill
//!    finds no region, the target's shape is moved to that point instead. With probability
//!    `oversegment` the target is segmented *together with the part it sits on* (the whole door
//!    instead of its handle): the target plus the flood-filled region adjacent to it. Otherwise the
//!    target itself is found.
//! 2. **Boundary error**: the episode's mask is eroded or dilated by a radius drawn uniformly in
//!    `[-boundary_px, +boundary_px]` (rounded), as SAM2's masks are consistently loose or tight.
//! 3. **Tracking**: the segmented region follows the object (it is re-derived from each frame's
//!    ground truth and image) while a random-walk offset with a per-frame standard deviation of
//!    `drift_px_per_frame` pixels accumulates: the tracker drifts. Each frame the track is lost
//!    for good with probability `track_loss_per_frame`. When the target leaves the view, a track
//!    of the target is empty; a track of a wrong object stays on that object's last position.
//!
//! [`VlmErrorProfile`] holds these rates at severity 1; a preset scales all of them by one number,
//! the severity in `[0, 1]` (0 = ground truth), which [`calibrate_vlm_severity`] fits by bisection
//! so that the mean IoU against ground truth over frames with the object in view matches a
//! target. Random draws are made in a fixed pattern per episode and per frame, so two severities
//! see the same random numbers and the IoU falls with severity (up to the steps that rounding the
//! boundary radius makes), which is what the bisection needs.
//!
//! # Calibration
//!
//! The severities in [`VlmPreset::for_task`] are fitted on **recorded rollouts of the real envs**
//! by the protocol `cargo xtask iou` measures with, so the two agree:
//!
//! - **Rollouts**: `cde_envs::rollouts_with` in the default env config with the wgpu renderer
//!   (84 x 84 wrist camera), per task [`VlmPreset::PROTOCOL_EPISODES`] episodes of the scripted
//!   solver and as many of uniform random actions, each a whole episode
//!   ([`VlmPreset::PROTOCOL_STEPS`] steps, the kitchen's episode length; Lift's end at 250).
//! - **Source**: built from the rollout seed as a run builds its source from the run seed
//!   ([`mask_source_seed`](super::mask_source_seed)); reset with each episode's seed, so the first
//!   draw of each episode is exactly what an agent trained on those frames would be given.
//! - **Draws**: each recorded episode is measured with [`VlmPreset::PROTOCOL_DRAWS`] error draws
//!   ([`iou_report_redrawn`]). The source never changes the frames, so every draw has the
//!   distribution of the one draw an agent sees and the mean's expectation is the same as with one
//!   draw; but a source draws its detection outcome once per episode, so one draw over 64 episodes
//!   leaves a standard error of 0.02 to 0.04 on Microwave, Switch and Cabinet (the numbers at rollout
//!   seeds 777 and 424242 that once looked 0.04 to 0.09 low were within two such errors),
//!   while the spread between trajectories is small (about 0.05 per episode).
//! - **Statistic**: the mean IoU over frames with the object in view, pooled over episodes and
//!   draws, with its standard error over recorded episodes, the independent unit
//!   ([`IouReport::standard_error_visible`](super::IouReport::standard_error_visible)).
//!
//! The fit uses rollout seed [`VlmPreset::CALIBRATION_SEED`] and matches the paper's IoU to within
//! [`VlmPreset::CALIBRATION_TOLERANCE`] on that set; `cargo xtask iou --calibrate` re-runs it and
//! prints the severities to paste into [`VlmPreset::for_task`] (about 9 minutes on 2 idle cores,
//! the bisection's passes over 64 episodes x 48 draws dominating; over 10 minutes when the cores
//! are shared). The shipped severities come from the first such fit, on these rollouts, sizes and
//! draw count (fitted IoU microwave 0.229, knob 0.008, switch 0.655, cabinet 0.169, lift 0.910),
//! whose source was seeded with the raw seed and redrew every copy of an episode: the same
//! distribution of errors, other random numbers. On held-out rollout seeds, by `cargo xtask iou`'s
//! default protocol (mean ± standard error; paper 0.228 / 0.007 / 0.657 / 0.170 / 0.910):
//!
//! | rollout seed | microwave | knob | switch | cabinet | lift |
//! |---|---|---|---|---|---|
//! | 2024 (the fit's rollouts, this protocol's draws) | 0.222 ± 0.013 | 0.008 ± 0.001 | 0.641 ± 0.010 | 0.163 ± 0.010 | 0.912 ± 0.005 |
//! | 777 | 0.221 ± 0.011 | 0.008 ± 0.001 | 0.653 ± 0.009 | 0.157 ± 0.009 | 0.915 ± 0.004 |
//! | 424242 | 0.223 ± 0.012 | 0.008 ± 0.001 | 0.650 ± 0.008 | 0.154 ± 0.009 | 0.910 ± 0.005 |
//!
//! (Cabinet sits 0.013 to 0.016 under the paper at both held-out seeds, and Switch 0.016 under it
//! on the fit's own rollouts with other draws: the old fit's draws were part of its noise. A refit
//! by the current code, on more calibration episodes, would centre them.)
//!
//! cde-envs' integration test `vlm_presets` checks every preset against the paper's value (within
//! 0.03) on a smaller held-out set by the same protocol (rollout seed 7, 8 + 8 episodes: 0.221 ±
//! 0.023, 0.009 ± 0.002, 0.664 ± 0.017, 0.160 ± 0.016, 0.920 ± 0.009; 40 s of 2 cores). Re-run the fit after any
//! change to the scenes, the camera, the renderer or the scripted policies: the IoU a profile
//! reaches depends on how large and how well separated the objects are in the frames. (The
//! synthetic episodes of [`SyntheticScene`](super::SyntheticScene), on which earlier severities
//! were fitted, give other IoUs at the same severity; they remain for tests of the error model.)
//! The paper's IoU table was measured with Grounded-SAM2 run on each image separately; its
//! training masks used first-frame segmentation plus tracking, which is what this model imitates.

use std::borrow::Borrow;
use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;
use crate::task::TaskSpec;

use super::iou::{RecordedEpisode, iou_report_redrawn, paper_vlm_iou};
use super::{check_frame, mix_seed};

/// The error rates of a VLM-like source at severity 1 (see the [module docs](self)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VlmErrorProfile {
    /// Probability that detection finds nothing (the mask stays empty all episode).
    pub miss: f64,
    /// Probability that a wrong nearby object is segmented.
    pub wrong_object: f64,
    /// Probability that the target is segmented together with its adjacent part.
    pub oversegment: f64,
    /// Largest erosion (negative) or dilation (positive) of the mask's boundary, pixels.
    pub boundary_px: f64,
    /// Standard deviation of the tracker's per-frame random-walk drift, pixels per frame per axis.
    pub drift_px_per_frame: f64,
    /// Probability per frame that the track is lost for the rest of the episode.
    pub track_loss_per_frame: f64,
    /// Largest per-channel colour difference a flood fill accepts from its seed pixel.
    pub colour_tolerance: u8,
    /// Largest wrong or adjacent region, in multiples of the target's area (at most a quarter of
    /// the image).
    pub region_max_area_ratio: f64,
}

impl VlmErrorProfile {
    fn validate(&self) -> Result<()> {
        let rates = [self.miss, self.wrong_object, self.oversegment, self.track_loss_per_frame];
        let lengths = [self.boundary_px, self.drift_px_per_frame, self.region_max_area_ratio];
        if rates.iter().any(|r| !(0.0..=1.0).contains(r)) || lengths.iter().any(|l| !l.is_finite() || *l < 0.0) {
            return Err(Error::MaskSource(format!(
                "VLM error profile {self:?}: rates must lie in [0, 1] and lengths be finite and >= 0"
            )));
        }
        if self.miss + self.wrong_object + self.oversegment > 1.0 + 1e-9 {
            return Err(Error::MaskSource(format!(
                "VLM error profile: miss + wrong_object + oversegment = {} exceeds 1",
                self.miss + self.wrong_object + self.oversegment
            )));
        }
        Ok(())
    }

    /// The profile with every error scaled by `severity` (colour tolerance and region cap are
    /// properties of the scene, not errors, and stay).
    pub fn at_severity(&self, severity: f64) -> VlmErrorProfile {
        VlmErrorProfile {
            miss: self.miss * severity,
            wrong_object: self.wrong_object * severity,
            oversegment: self.oversegment * severity,
            boundary_px: self.boundary_px * severity,
            drift_px_per_frame: self.drift_px_per_frame * severity,
            track_loss_per_frame: self.track_loss_per_frame * severity,
            ..*self
        }
    }
}

/// A task's VLM-like error model: the profile, the calibrated severity and the paper's IoU.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VlmPreset {
    /// The task id.
    pub task: &'static str,
    /// The error rates at severity 1.
    pub profile: VlmErrorProfile,
    /// The severity fitted by [`calibrate_vlm_severity`] (see the module docs for the data).
    pub severity: f64,
    /// The paper's mean IoU for this task, the calibration target.
    pub paper_iou: f64,
}

impl VlmPreset {
    /// Steps per episode of the IoU protocol, measurement and calibration alike: a whole kitchen
    /// episode (Lift's end at 250), as an agent trains on whole episodes.
    pub const PROTOCOL_STEPS: u32 = 280;
    /// Scripted episodes per task in the IoU protocol (`cargo xtask iou`'s default, and the
    /// calibration set); as many random-action episodes are added.
    pub const PROTOCOL_EPISODES: u32 = 32;
    /// Error draws per recorded episode in the IoU protocol ([`iou_report_redrawn`]). A source
    /// draws its detection outcome once per episode, so with one draw the mean over 64 episodes
    /// has a standard error of 0.02 to 0.04 on Microwave, Switch and Cabinet; 48 draws bring it to
    /// about 0.01, the spread between recorded trajectories being small.
    pub const PROTOCOL_DRAWS: u32 = 48;
    /// The rollout seed of the calibration episodes (`cde_envs::record_rollouts`); the source is
    /// built from it as a run's is ([`mask_source_seed`](super::mask_source_seed)).
    pub const CALIBRATION_SEED: u64 = 2024;
    /// How close the fitted mean IoU comes to the paper's on the calibration set.
    pub const CALIBRATION_TOLERANCE: f64 = 0.002;

    /// The preset of task `task_id`.
    ///
    /// The profiles say what the paper's Grounded-SAM2 got wrong per task: on Knob it "segments
    /// the wrong mask or fails to identify it completely" (wrong neighbouring knob or nothing); on
    /// Microwave and Cabinet the handle is mostly taken with its door; Switch is small, so its
    /// errors are partly boundary errors; Lift's cube is found well, with loose or tight edges.
    pub fn for_task(task_id: &str) -> Result<VlmPreset> {
        let task = TaskSpec::get(task_id)?;
        // Tracking rates for whole episodes (280 steps): at severity 1 the track drifts by about
        // 3 px over an episode and is lost before its end in about half the episodes.
        let base = VlmErrorProfile {
            miss: 0.0,
            wrong_object: 0.0,
            oversegment: 0.0,
            boundary_px: 2.0,
            drift_px_per_frame: 0.2,
            track_loss_per_frame: 0.003,
            colour_tolerance: 30,
            region_max_area_ratio: 4.0,
        };
        // Severities: fitted by `cargo xtask iou --calibrate` on env rollouts (module docs).
        let (profile, severity) = match task.id {
            "microwave" => (
                VlmErrorProfile { miss: 0.2, wrong_object: 0.1, oversegment: 0.7, region_max_area_ratio: 30.0, ..base },
                0.7734,
            ),
            "knob" => (VlmErrorProfile { miss: 0.45, wrong_object: 0.55, region_max_area_ratio: 3.0, ..base }, 0.9844),
            // Wide boundary errors: the fitted severity is low, and the base's 2 px bound would
            // scale to under half a pixel there and round every boundary error to zero. On the
            // env's switch (about 19 x 19 pixels) a one-pixel error costs a quarter of the IoU.
            "switch" => (
                VlmErrorProfile {
                    miss: 0.25,
                    wrong_object: 0.15,
                    oversegment: 0.3,
                    boundary_px: 4.0,
                    region_max_area_ratio: 6.0,
                    ..base
                },
                0.1973,
            ),
            "cabinet" => (
                VlmErrorProfile { miss: 0.15, wrong_object: 0.3, oversegment: 0.55, region_max_area_ratio: 20.0, ..base },
                0.8672,
            ),
            // Boundary errors dominate: a one-pixel error costs the cube a quarter of its IoU, so
            // the paper's 0.910 leaves room for little else; detection errors, drift and track
            // loss are rare.
            _ => (
                VlmErrorProfile {
                    miss: 0.02,
                    wrong_object: 0.01,
                    oversegment: 0.01,
                    boundary_px: 1.5,
                    drift_px_per_frame: 0.02,
                    track_loss_per_frame: 0.0002,
                    ..base
                },
                0.4375,
            ),
        };
        let paper_iou = paper_vlm_iou(task.id).expect("every registered task is in the paper's IoU table");
        Ok(VlmPreset { task: task.id, profile, severity, paper_iou })
    }
}

/// Which region a concept's detection latched onto this episode.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Identity {
    Missed,
    Target,
    /// Target plus the region found from a point `direction` of the target.
    Oversegment,
    /// A region found from a point `direction` of the target, at `distance_scale` times its extent.
    WrongObject,
}

/// One concept's tracker state within an episode.
#[derive(Clone, Debug)]
struct Track {
    rng: ChaCha8Rng,
    identity: Identity,
    /// Erosion (< 0) or dilation (> 0) radius, pixels.
    boundary_radius: i32,
    /// Direction from the target to the wrong or adjacent region, radians.
    direction: f64,
    /// Distance of a wrong object's seed beyond the target's extent, in extents.
    distance_scale: f64,
    /// Seed of the wrong region relative to the target's centroid, fixed at the first detection.
    seed_offset: Option<(f64, f64)>,
    /// Where the wrong region's seed was last (held while the target is out of view).
    last_seed: Option<(f64, f64)>,
    /// The target's area when last seen, pixels (caps the wrong region while it is out of view).
    last_area: f64,
    drift: (f64, f64),
    lost: bool,
}

/// The VLM-like mask source (see the [module docs](self)).
#[derive(Clone, Debug)]
pub struct VlmLike {
    name: String,
    profile: VlmErrorProfile,
    severity: f64,
    effective: VlmErrorProfile,
    seed: u64,
    episode_seed: u64,
    tracks: Vec<Track>,
}

impl VlmLike {
    /// A source with `profile` scaled by `severity` (in `[0, 1]`); `name` goes into
    /// [`describe`](MaskSource::describe).
    pub fn new(name: impl Into<String>, profile: VlmErrorProfile, severity: f64, seed: u64) -> Result<VlmLike> {
        profile.validate()?;
        if !(0.0..=1.0).contains(&severity) {
            return Err(Error::MaskSource(format!("VLM severity {severity} is outside [0, 1]")));
        }
        let effective = profile.at_severity(severity);
        Ok(VlmLike { name: name.into(), profile, severity, effective, seed, episode_seed: 0, tracks: Vec::new() })
    }

    /// The source of a task's preset.
    pub fn from_preset(preset: &VlmPreset, seed: u64) -> VlmLike {
        VlmLike::new(preset.task, preset.profile, preset.severity, seed).expect("built-in presets are valid")
    }

    /// The error rates at severity 1.
    pub fn profile(&self) -> VlmErrorProfile {
        self.profile
    }

    /// The severity the profile is scaled by.
    pub fn severity(&self) -> f64 {
        self.severity
    }

    /// The error rates in effect (the profile scaled by the severity).
    pub fn effective_profile(&self) -> VlmErrorProfile {
        self.effective
    }

    fn new_track(&self, concept: usize) -> Track {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(mix_seed(self.seed, self.episode_seed), concept as u64));
        let p = &self.effective;
        // Four draws per episode, whatever the outcome, so every severity sees the same numbers.
        let outcome: f64 = rng.random();
        let boundary: f64 = rng.random();
        let direction = rng.random::<f64>() * std::f64::consts::TAU;
        let distance_scale = 0.5 + rng.random::<f64>();
        let identity = if outcome < p.miss {
            Identity::Missed
        } else if outcome < p.miss + p.wrong_object {
            Identity::WrongObject
        } else if outcome < p.miss + p.wrong_object + p.oversegment {
            Identity::Oversegment
        } else {
            Identity::Target
        };
        let boundary_radius = ((2.0 * boundary - 1.0) * p.boundary_px).round() as i32;
        Track {
            rng,
            identity,
            boundary_radius,
            direction,
            distance_scale,
            seed_offset: None,
            last_seed: None,
            last_area: 0.0,
            drift: (0.0, 0.0),
            lost: false,
        }
    }

    fn track_frame(effective: &VlmErrorProfile, track: &mut Track, rgb: &Image, truth: &Mask) -> Mask {
        let (width, height) = (truth.width(), truth.height());
        // Three draws per frame, whatever happens.
        let (n1, n2) = standard_normal_pair(&mut track.rng);
        let loss: f64 = track.rng.random();
        if track.lost || track.identity == Identity::Missed {
            return Mask::new(width, height);
        }
        if loss < effective.track_loss_per_frame {
            track.lost = true;
            return Mask::new(width, height);
        }
        track.drift.0 += effective.drift_px_per_frame * n1;
        track.drift.1 += effective.drift_px_per_frame * n2;
        let grid = Grid::from_mask(truth);
        let base = match (track.identity, grid.centroid()) {
            (Identity::WrongObject, None) => match track.last_seed {
                // The target is out of view; the tracker holds on to the wrong object.
                Some(seed) => {
                    let cap = region_cap(effective, track.last_area, &grid);
                    flood_fill(rgb, seed, effective.colour_tolerance, &grid, cap)
                }
                None => return Mask::new(width, height),
            },
            (_, None) => return Mask::new(width, height),
            (Identity::Target, Some(_)) => grid.clone(),
            (Identity::Oversegment, Some(centre)) => {
                let cap = region_cap(effective, grid.count() as f64, &grid);
                let region = match step_outside(&grid, centre, track.direction) {
                    Some(seed) => flood_fill(rgb, seed, effective.colour_tolerance, &grid, cap),
                    None => Grid::new(width, height),
                };
                grid.union(&region)
            }
            (Identity::WrongObject, Some(centre)) => {
                let offset = *track
                    .seed_offset
                    .get_or_insert_with(|| wrong_seed_offset(&grid, centre, track.direction, track.distance_scale));
                let seed = (centre.0 + offset.0, centre.1 + offset.1);
                let area = grid.count() as f64;
                (track.last_seed, track.last_area) = (Some(seed), area);
                let region =
                    flood_fill(rgb, seed, effective.colour_tolerance, &grid, region_cap(effective, area, &grid));
                if (region.count() as f64) < (area / 4.0).max(3.0) {
                    grid.shifted(offset.0.round() as i32, offset.1.round() as i32)
                } else {
                    region
                }
            }
            (Identity::Missed, Some(_)) => unreachable!("missed detections returned above"),
        };
        base.morphed(track.boundary_radius)
            .shifted(track.drift.0.round() as i32, track.drift.1.round() as i32)
            .to_mask()
    }
}

impl MaskSource for VlmLike {
    fn describe(&self) -> String {
        let p = &self.effective;
        format!(
            "vlm(preset={}, severity={:.3}, miss={:.3}, wrong_object={:.3}, oversegment={:.3}, boundary_px={:.2}, \
             drift_px_per_frame={:.2}, track_loss_per_frame={:.4})",
            self.name,
            self.severity,
            p.miss,
            p.wrong_object,
            p.oversegment,
            p.boundary_px,
            p.drift_px_per_frame,
            p.track_loss_per_frame
        )
    }

    fn reset(&mut self, episode_seed: u64) -> Result<()> {
        self.episode_seed = episode_seed;
        self.tracks.clear();
        Ok(())
    }

    fn masks(&mut self, rgb: &Image, ground_truth: &[Mask]) -> Result<Vec<Mask>> {
        check_frame(rgb, ground_truth)?;
        while self.tracks.len() < ground_truth.len() {
            let track = self.new_track(self.tracks.len());
            self.tracks.push(track);
        }
        if self.tracks.len() > ground_truth.len() {
            return Err(Error::MaskSource(format!(
                "VLM-like source tracks {} concepts but this frame has {} ground-truth masks",
                self.tracks.len(),
                ground_truth.len()
            )));
        }
        let effective = self.effective;
        Ok(self
            .tracks
            .iter_mut()
            .zip(ground_truth)
            .map(|(track, truth)| VlmLike::track_frame(&effective, track, rgb, truth))
            .collect())
    }
}

/// The result of [`calibrate_vlm_severity`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VlmCalibration {
    /// The fitted severity.
    pub severity: f64,
    /// Mean IoU (frames with the object in view) at that severity.
    pub mean_iou: f64,
    /// Its standard error over the recorded episodes
    /// ([`IouReport::standard_error_visible`](super::IouReport::standard_error_visible)).
    pub standard_error: f64,
    /// The target it was fitted to.
    pub target_iou: f64,
    /// Mean IoU at severity 0 and 1: the range the profile can reach on these episodes.
    pub range: (f64, f64),
    /// How many passes over the episodes the fit took.
    pub evaluations: usize,
}

/// Fits the severity of `profile` so that its mean IoU against ground truth (frames with the
/// object in view, see [`ConceptIou::mean_iou_visible`](super::ConceptIou::mean_iou_visible)) on
/// `episodes()` is `target_iou`, by bisection to within `tolerance` or 30 halvings.
///
/// Each evaluation is [`iou_report_redrawn`] with `draws` error draws per episode, the protocol
/// of `cargo xtask iou`. `episodes` is called once per evaluation and must yield the same
/// episodes each time (a `Vec`'s iterator, or a seeded
/// [`SyntheticEpisodes`](super::SyntheticEpisodes)); `seed` seeds the source (pass
/// [`mask_source_seed`](super::mask_source_seed) of a run seed to draw what a run's source built
/// from that seed draws). An unreachable target (outside the IoU at severities 0 and 1) is an error that
/// names the reachable range.
pub fn calibrate_vlm_severity<F, E>(
    profile: &VlmErrorProfile,
    target_iou: f64,
    tolerance: f64,
    seed: u64,
    draws: u32,
    episodes: F,
) -> Result<VlmCalibration>
where
    F: Fn() -> E,
    E: IntoIterator,
    E::Item: Borrow<RecordedEpisode>,
{
    profile.validate()?;
    let mut evaluations = 0;
    // (severity, mean IoU, its standard error)
    let mut measure = |severity: f64| -> Result<(f64, f64, f64)> {
        evaluations += 1;
        let mut source = VlmLike::new("calibration", *profile, severity, seed)?;
        let report = iou_report_redrawn(&mut source, episodes(), draws)?;
        Ok((severity, report.mean_iou_visible(), report.standard_error_visible()))
    };
    let (low, high) = (measure(0.0)?, measure(1.0)?);
    let (clean, worst) = (low.1, high.1);
    if clean.is_nan() {
        return Err(Error::MaskSource("calibration episodes have no frame with the object in view".to_owned()));
    }
    if !(worst - tolerance..=clean + tolerance).contains(&target_iou) {
        return Err(Error::MaskSource(format!(
            "target IoU {target_iou:.3} is outside what this profile reaches on these episodes \
             ({worst:.3} at severity 1 to {clean:.3} at severity 0); make the profile harsher or milder"
        )));
    }
    let (mut low, mut high) = (low, high);
    let mut best = if (clean - target_iou).abs() <= (worst - target_iou).abs() { low } else { high };
    for _ in 0..30 {
        if (best.1 - target_iou).abs() <= tolerance {
            break;
        }
        let middle = measure(0.5 * (low.0 + high.0))?;
        if (middle.1 - target_iou).abs() < (best.1 - target_iou).abs() {
            best = middle;
        }
        if middle.1 > target_iou { low = middle } else { high = middle }
    }
    Ok(VlmCalibration {
        severity: best.0,
        mean_iou: best.1,
        standard_error: best.2,
        target_iou,
        range: (clean, worst),
        evaluations,
    })
}

/// Two independent standard normal draws (Box-Muller), from exactly two uniforms.
fn standard_normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    let radius = (-2.0 * u1.ln()).sqrt();
    let angle = std::f64::consts::TAU * u2;
    (radius * angle.cos(), radius * angle.sin())
}

/// The largest region a flood fill may take: `ratio` target areas, at most a quarter of the image.
fn region_cap(profile: &VlmErrorProfile, target_area: f64, grid: &Grid) -> usize {
    let quarter = grid.cells.len() / 4;
    ((profile.region_max_area_ratio * target_area).ceil() as usize).clamp(1, quarter.max(1))
}

/// Where a wrong object's seed sits relative to the target's centroid: beyond the target's extent
/// along `direction` (turned in 45-degree steps until the point is inside the image and off the
/// target).
fn wrong_seed_offset(grid: &Grid, centre: (f64, f64), direction: f64, distance_scale: f64) -> (f64, f64) {
    let extent = grid.half_diagonal();
    let distance = extent * (1.0 + distance_scale) + 2.0;
    let mut offset = (distance * direction.cos(), distance * direction.sin());
    for turn in 0..8 {
        let angle = direction + f64::from(turn) * std::f64::consts::FRAC_PI_4;
        offset = (distance * angle.cos(), distance * angle.sin());
        let (x, y) = ((centre.0 + offset.0).round() as i64, (centre.1 + offset.1).round() as i64);
        if grid.contains(x, y) && !grid.get(x, y) {
            break;
        }
    }
    offset
}

/// The first pixel off the target walking from `centre` along `direction`, one step further out.
fn step_outside(grid: &Grid, centre: (f64, f64), direction: f64) -> Option<(f64, f64)> {
    let (dx, dy) = (direction.cos(), direction.sin());
    let limit = (grid.width + grid.height) as usize;
    (0..limit).map(|step| step as f64).find_map(|step| {
        let point = (centre.0 + dx * step, centre.1 + dy * step);
        let (x, y) = (point.0.round() as i64, point.1.round() as i64);
        if !grid.contains(x, y) {
            return Some(None);
        }
        (!grid.get(x, y)).then_some(Some((point.0 + dx, point.1 + dy)))
    })?
}

/// The 4-connected region of pixels whose colour is within `tolerance` of the seed pixel's in
/// every channel, outside `exclude`, grown breadth-first from `seed` up to `cap` pixels.
fn flood_fill(rgb: &Image, seed: (f64, f64), tolerance: u8, exclude: &Grid, cap: usize) -> Grid {
    let mut region = Grid::new(exclude.width, exclude.height);
    let (sx, sy) = (seed.0.round() as i64, seed.1.round() as i64);
    if !exclude.contains(sx, sy) || exclude.get(sx, sy) {
        return region;
    }
    let channels = (rgb.channels() as usize).min(3);
    let reference: Vec<u8> = rgb.pixel(sx as u32, sy as u32)[..channels].to_vec();
    let similar = |x: i64, y: i64| {
        rgb.pixel(x as u32, y as u32)[..channels].iter().zip(&reference).all(|(a, b)| a.abs_diff(*b) <= tolerance)
    };
    let mut queue = VecDeque::from([(sx, sy)]);
    region.set(sx, sy);
    let mut taken = 1;
    while let Some((x, y)) = queue.pop_front() {
        for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
            if taken >= cap {
                return region;
            }
            if exclude.contains(nx, ny) && !exclude.get(nx, ny) && !region.get(nx, ny) && similar(nx, ny) {
                region.set(nx, ny);
                taken += 1;
                queue.push_back((nx, ny));
            }
        }
    }
    region
}

/// An unpacked mask for pixel-wise work (morphology, shifts, flood fills).
#[derive(Clone, Debug, PartialEq)]
struct Grid {
    width: u32,
    height: u32,
    cells: Vec<bool>,
}

impl Grid {
    fn new(width: u32, height: u32) -> Grid {
        Grid { width, height, cells: vec![false; width as usize * height as usize] }
    }

    fn from_mask(mask: &Mask) -> Grid {
        Grid {
            width: mask.width(),
            height: mask.height(),
            cells: mask.to_bytes().into_iter().map(|b| b != 0).collect(),
        }
    }

    fn to_mask(&self) -> Mask {
        let bytes: Vec<u8> = self.cells.iter().map(|&c| u8::from(c)).collect();
        Mask::from_bytes(self.width, self.height, &bytes).expect("grid and mask sizes agree")
    }

    fn contains(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height)
    }

    fn get(&self, x: i64, y: i64) -> bool {
        self.contains(x, y) && self.cells[y as usize * self.width as usize + x as usize]
    }

    fn set(&mut self, x: i64, y: i64) {
        let index = y as usize * self.width as usize + x as usize;
        self.cells[index] = true;
    }

    fn count(&self) -> usize {
        self.cells.iter().filter(|&&c| c).count()
    }

    fn union(&self, other: &Grid) -> Grid {
        let cells = self.cells.iter().zip(&other.cells).map(|(&a, &b)| a || b).collect();
        Grid { cells, ..*self }
    }

    fn pixels(&self) -> impl Iterator<Item = (i64, i64)> + '_ {
        let width = self.width as usize;
        self.cells.iter().enumerate().filter(|(_, c)| **c).map(move |(i, _)| ((i % width) as i64, (i / width) as i64))
    }

    /// Mean pixel position, `None` when empty.
    fn centroid(&self) -> Option<(f64, f64)> {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (x, y) in self.pixels() {
            sx += x as f64;
            sy += y as f64;
            n += 1;
        }
        (n > 0).then(|| (sx / n as f64, sy / n as f64))
    }

    /// Half the diagonal of the bounding box, pixels (0 when empty).
    fn half_diagonal(&self) -> f64 {
        let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for (x, y) in self.pixels() {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        if x0 > x1 {
            return 0.0;
        }
        let (w, h) = ((x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64);
        0.5 * (w * w + h * h).sqrt()
    }

    fn shifted(&self, dx: i32, dy: i32) -> Grid {
        let mut out = Grid::new(self.width, self.height);
        for (x, y) in self.pixels() {
            let (nx, ny) = (x + i64::from(dx), y + i64::from(dy));
            if out.contains(nx, ny) {
                out.set(nx, ny);
            }
        }
        out
    }

    /// Dilated (`radius > 0`) or eroded (`radius < 0`) by `|radius|` 4-neighbour steps; pixels
    /// outside the image count as unset.
    fn morphed(self, radius: i32) -> Grid {
        let grow = radius > 0;
        let mut grid = self;
        for _ in 0..radius.unsigned_abs() {
            let mut next = grid.clone();
            for y in 0..i64::from(grid.height) {
                for x in 0..i64::from(grid.width) {
                    let neighbours = [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)];
                    let index = y as usize * grid.width as usize + x as usize;
                    next.cells[index] = if grow {
                        grid.cells[index] || neighbours.iter().any(|&(nx, ny)| grid.get(nx, ny))
                    } else {
                        grid.cells[index] && neighbours.iter().all(|&(nx, ny)| grid.get(nx, ny))
                    };
                }
            }
            grid = next;
        }
        grid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(size: u32, x0: u32, y0: u32, side: u32) -> Mask {
        Mask::from_fn(size, size, |x, y| x >= x0 && x < x0 + side && y >= y0 && y < y0 + side)
    }

    fn flat_image(size: u32, colour: [u8; 3]) -> Image {
        let data = (0..size * size).flat_map(|_| colour).collect();
        Image::from_raw(size, size, 3, data).unwrap()
    }

    const CLEAN: VlmErrorProfile = VlmErrorProfile {
        miss: 0.0,
        wrong_object: 0.0,
        oversegment: 0.0,
        boundary_px: 0.0,
        drift_px_per_frame: 0.0,
        track_loss_per_frame: 0.0,
        colour_tolerance: 20,
        region_max_area_ratio: 4.0,
    };

    #[test]
    fn severity_zero_is_ground_truth() {
        let preset = VlmPreset::for_task("knob").unwrap();
        let mut source = VlmLike::new("knob", preset.profile, 0.0, 3).unwrap();
        let rgb = flat_image(32, [10, 20, 30]);
        for episode in 0..20 {
            source.reset(episode).unwrap();
            for shift in 0..4 {
                let truth = vec![square(32, 4 + shift, 6, 5)];
                assert_eq!(source.masks(&rgb, &truth).unwrap(), truth);
            }
        }
    }

    #[test]
    fn a_missed_detection_stays_empty_all_episode() {
        let profile = VlmErrorProfile { miss: 1.0, ..CLEAN };
        let mut source = VlmLike::new("test", profile, 1.0, 3).unwrap();
        source.reset(1).unwrap();
        let rgb = flat_image(16, [0, 0, 0]);
        for _ in 0..5 {
            assert!(source.masks(&rgb, &[square(16, 2, 2, 6)]).unwrap()[0].is_empty());
        }
    }

    #[test]
    fn a_wrong_object_is_the_similar_coloured_neighbour() {
        // A 5x5 target with a 5x5 look-alike of another colour to its right, on a grey background.
        let size = 32;
        let mut rgb = flat_image(size, [128, 128, 128]);
        for y in 10..15 {
            for x in 10..15 {
                rgb.pixel_mut(x, y).copy_from_slice(&[200, 0, 0]);
            }
            for x in 18..23 {
                rgb.pixel_mut(x, y).copy_from_slice(&[0, 0, 200]);
            }
        }
        let truth = square(size, 10, 10, 5);
        let profile = VlmErrorProfile { wrong_object: 1.0, ..CLEAN };
        let mut source = VlmLike::new("test", profile, 1.0, 0).unwrap();
        let mut found_neighbour = false;
        for episode in 0..40 {
            source.reset(episode).unwrap();
            let given = source.masks(&rgb, std::slice::from_ref(&truth)).unwrap().remove(0);
            assert_eq!(given.intersection(&truth).count(), 0, "a wrong object never overlaps the target");
            assert!(!given.is_empty());
            found_neighbour |= given == square(size, 18, 10, 5);
        }
        assert!(found_neighbour, "some direction lands on the blue neighbour and segments exactly it");
    }

    #[test]
    fn oversegmentation_takes_the_host_part() {
        // A 3x9 handle on a 15x15 door of another colour.
        let size = 32;
        let mut rgb = flat_image(size, [128, 128, 128]);
        let door = Mask::from_fn(size, size, |x, y| (5..20).contains(&x) && (5..20).contains(&y));
        let handle = Mask::from_fn(size, size, |x, y| (16..19).contains(&x) && (8..17).contains(&y));
        for y in 0..size {
            for x in 0..size {
                let colour = if handle.get(x, y) {
                    [220, 220, 220]
                } else if door.get(x, y) {
                    [40, 40, 40]
                } else {
                    [128, 128, 128]
                };
                rgb.pixel_mut(x, y).copy_from_slice(&colour);
            }
        }
        let profile = VlmErrorProfile { oversegment: 1.0, region_max_area_ratio: 100.0, ..CLEAN };
        let mut source = VlmLike::new("test", profile, 1.0, 0).unwrap();
        let mut saw_door = false;
        for episode in 0..20 {
            source.reset(episode).unwrap();
            let given = source.masks(&rgb, std::slice::from_ref(&handle)).unwrap().remove(0);
            assert_eq!(given.intersection(&handle), handle, "the target is always inside");
            saw_door |= given == door;
        }
        assert!(saw_door, "seeds on the door side segment the whole door");
    }

    #[test]
    fn boundary_errors_erode_and_dilate() {
        let grid = Grid::from_mask(&square(16, 4, 4, 6));
        assert_eq!(grid.clone().morphed(-1).count(), 16);
        assert_eq!(grid.clone().morphed(1).count(), 36 + 24);
        assert_eq!(grid.clone().morphed(0), grid);
        assert_eq!(grid.shifted(-4, 0).count(), 36);
        assert_eq!(grid.shifted(-5, 0).count(), 30);
    }

    #[test]
    fn tracking_drift_accumulates_and_loss_is_permanent() {
        let profile = VlmErrorProfile { drift_px_per_frame: 1.5, ..CLEAN };
        let mut source = VlmLike::new("test", profile, 1.0, 8).unwrap();
        source.reset(0).unwrap();
        let rgb = flat_image(64, [0, 0, 0]);
        let truth = [square(64, 27, 27, 10)];
        let ious: Vec<f32> = (0..40).map(|_| source.masks(&rgb, &truth).unwrap()[0].iou(&truth[0])).collect();
        assert!(ious[..3].iter().sum::<f32>() > ious[37..].iter().sum::<f32>(), "{ious:?}");

        let profile = VlmErrorProfile { track_loss_per_frame: 0.2, ..CLEAN };
        let mut source = VlmLike::new("test", profile, 1.0, 8).unwrap();
        source.reset(0).unwrap();
        let empties: Vec<bool> = (0..60).map(|_| source.masks(&rgb, &truth).unwrap()[0].is_empty()).collect();
        let first_loss = empties.iter().position(|&e| e).expect("lost within 60 frames at 20%");
        assert!(empties[first_loss..].iter().all(|&e| e));
    }

    #[test]
    fn invalid_profiles_and_severities_are_refused() {
        let too_much = VlmErrorProfile { miss: 0.6, wrong_object: 0.6, ..CLEAN };
        assert!(VlmLike::new("x", too_much, 0.5, 0).unwrap_err().to_string().contains("exceeds 1"));
        assert!(VlmLike::new("x", CLEAN, 1.5, 0).is_err());
        assert!(VlmPreset::for_task("kettle").is_err());
    }
}
