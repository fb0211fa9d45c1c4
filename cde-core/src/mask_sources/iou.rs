//! The IoU analysis: how far a mask source is from ground truth on recorded episodes, beside the
//! paper's Table (average IoU between GT and Grounded-SAM2 masks).

use std::borrow::Borrow;
use std::fmt::Write as _;

use crate::env::Observation;
use crate::error::{Error, Result};
use crate::image::Image;
use crate::mask::Mask;
use crate::mask_source::MaskSource;

/// The paper's Table "Average IoU between GT mask and VLM-generated mask", per task id.
pub const PAPER_VLM_IOU: [(&str, f64); 5] =
    [("microwave", 0.228), ("knob", 0.007), ("switch", 0.657), ("cabinet", 0.170), ("lift", 0.910)];

/// The paper's visibility threshold eps ("e.g. 20" active pixels), used for the gate statistics.
pub const PAPER_VISIBILITY_THRESHOLD_PX: u32 = 20;

/// The paper's average VLM IoU for `task_id`, if the paper reports one.
pub fn paper_vlm_iou(task_id: &str) -> Option<f64> {
    PAPER_VLM_IOU.iter().find(|(id, _)| *id == task_id).map(|&(_, iou)| iou)
}

/// One recorded frame: the RGB image and the ground-truth mask of each concept.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelledFrame {
    /// The camera frame.
    pub rgb: Image,
    /// The exact mask of each concept, in concept order.
    pub ground_truth: Vec<Mask>,
}

impl From<&Observation> for LabelledFrame {
    fn from(observation: &Observation) -> Self {
        LabelledFrame { rgb: observation.rgb.clone(), ground_truth: observation.masks.clone() }
    }
}

/// The frames of one episode, with the seed handed to [`MaskSource::reset`] before the first.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedEpisode {
    /// The episode seed (the env's reset seed, or any fixed number).
    pub seed: u64,
    /// The frames, in order.
    pub frames: Vec<LabelledFrame>,
}

/// IoU statistics of one concept.
#[derive(Clone, Debug, PartialEq)]
pub struct ConceptIou {
    /// Frames seen.
    pub frames: usize,
    /// Frames whose ground-truth mask has at least one pixel (the object is in view).
    pub visible_frames: usize,
    /// Mean IoU over the frames where the object is in view: the number compared with the paper.
    /// IoU has no meaning on a frame with an empty ground truth (0 / 0 when the source agrees).
    pub mean_iou_visible: f64,
    /// Mean IoU over all frames, counting an empty mask on an empty ground truth as 1
    /// ([`Mask::iou`]'s convention), for comparison.
    pub mean_iou_all_frames: f64,
    /// Mean set pixels per frame in the given masks.
    pub mean_given_pixels: f64,
    /// Mean set pixels per frame in the ground truth.
    pub mean_truth_pixels: f64,
    /// Fraction of frames where the visibility gate at [`PAPER_VISIBILITY_THRESHOLD_PX`] gives the
    /// same answer on the given mask as on the ground truth.
    pub gate_agreement: f64,
    /// Fraction of frames the gate opens on the given mask.
    pub given_visible_fraction: f64,
}

/// The result of [`iou_report`]: the source, and one [`ConceptIou`] per concept.
#[derive(Clone, Debug, PartialEq)]
pub struct IouReport {
    /// The source's [`MaskSource::describe`].
    pub source: String,
    /// Episodes seen.
    pub episodes: usize,
    /// Statistics per concept, in concept order.
    pub concepts: Vec<ConceptIou>,
}

impl IouReport {
    /// Mean IoU over all (concept, frame) pairs with a visible object: the paper's number.
    pub fn mean_iou_visible(&self) -> f64 {
        let visible: usize = self.concepts.iter().map(|c| c.visible_frames).sum();
        if visible == 0 {
            return f64::NAN;
        }
        self.concepts.iter().map(|c| c.mean_iou_visible * c.visible_frames as f64).sum::<f64>() / visible as f64
    }

    /// Mean IoU over all (concept, frame) pairs, empty-on-empty counted as 1.
    pub fn mean_iou_all_frames(&self) -> f64 {
        let frames: usize = self.concepts.iter().map(|c| c.frames).sum();
        if frames == 0 {
            return f64::NAN;
        }
        self.concepts.iter().map(|c| c.mean_iou_all_frames * c.frames as f64).sum::<f64>() / frames as f64
    }
}

#[derive(Default, Clone)]
struct Accumulator {
    frames: usize,
    visible_frames: usize,
    iou_visible_sum: f64,
    iou_all_sum: f64,
    given_pixels: u64,
    truth_pixels: u64,
    gate_agreements: usize,
    given_visible: usize,
}

/// Runs `source` over `episodes` (calling [`MaskSource::reset`] with each episode's seed) and
/// measures its masks against the recorded ground truth.
///
/// `episodes` may be a slice or vector of [`RecordedEpisode`]s, or an iterator that generates
/// them one at a time (e.g. [`SyntheticEpisodes`](super::SyntheticEpisodes)), so a long
/// evaluation never holds every frame in memory. The number of concepts is fixed by the first
/// frame; a frame with another count is an error.
pub fn iou_report<E>(source: &mut dyn MaskSource, episodes: E) -> Result<IouReport>
where
    E: IntoIterator,
    E::Item: Borrow<RecordedEpisode>,
{
    let mut accumulators: Option<Vec<Accumulator>> = None;
    let mut episode_count = 0;
    for episode in episodes {
        let episode = episode.borrow();
        episode_count += 1;
        source.reset(episode.seed)?;
        for (index, frame) in episode.frames.iter().enumerate() {
            let concepts = frame.ground_truth.len();
            let accumulators = accumulators.get_or_insert_with(|| vec![Accumulator::default(); concepts]);
            if accumulators.len() != concepts {
                return Err(Error::MaskSource(format!(
                    "episode {episode_count} frame {index} has {concepts} ground-truth masks, earlier frames had {}",
                    accumulators.len()
                )));
            }
            let given = source.masks(&frame.rgb, &frame.ground_truth)?;
            if given.len() != concepts {
                return Err(Error::MaskSource(format!(
                    "`{}` returned {} masks for {concepts} concepts",
                    source.describe(),
                    given.len()
                )));
            }
            for ((acc, given), truth) in accumulators.iter_mut().zip(&given).zip(&frame.ground_truth) {
                if (given.width(), given.height()) != (truth.width(), truth.height()) {
                    return Err(Error::SizeMismatch {
                        left_width: truth.width(),
                        left_height: truth.height(),
                        right_width: given.width(),
                        right_height: given.height(),
                    });
                }
                let iou = f64::from(given.iou(truth));
                let (given_count, truth_count) = (given.count(), truth.count());
                acc.frames += 1;
                acc.iou_all_sum += iou;
                if truth_count > 0 {
                    acc.visible_frames += 1;
                    acc.iou_visible_sum += iou;
                }
                acc.given_pixels += u64::from(given_count);
                acc.truth_pixels += u64::from(truth_count);
                let given_open = given_count >= PAPER_VISIBILITY_THRESHOLD_PX;
                let truth_open = truth_count >= PAPER_VISIBILITY_THRESHOLD_PX;
                acc.gate_agreements += usize::from(given_open == truth_open);
                acc.given_visible += usize::from(given_open);
            }
        }
    }
    let ratio = |num: f64, den: usize| if den == 0 { f64::NAN } else { num / den as f64 };
    let concepts = accumulators
        .unwrap_or_default()
        .into_iter()
        .map(|acc| ConceptIou {
            frames: acc.frames,
            visible_frames: acc.visible_frames,
            mean_iou_visible: ratio(acc.iou_visible_sum, acc.visible_frames),
            mean_iou_all_frames: ratio(acc.iou_all_sum, acc.frames),
            mean_given_pixels: ratio(acc.given_pixels as f64, acc.frames),
            mean_truth_pixels: ratio(acc.truth_pixels as f64, acc.frames),
            gate_agreement: ratio(acc.gate_agreements as f64, acc.frames),
            given_visible_fraction: ratio(acc.given_visible as f64, acc.frames),
        })
        .collect();
    Ok(IouReport { source: source.describe(), episodes: episode_count, concepts })
}

/// The paper's IoU table with our measured row beneath it, one column per task of
/// [`PAPER_VLM_IOU`]; `ours` pairs task ids with reports (missing tasks print `-`).
///
/// ```text
/// metric            microwave     knob   switch  cabinet     lift
/// IoU (paper)           0.228    0.007    0.657    0.170    0.910
/// IoU (ours)            0.231    0.012    0.644    0.181    0.902
/// frames visible         9120     9987    ...
/// ```
pub fn format_iou_table(ours: &[(&str, &IouReport)]) -> String {
    let mut out = String::new();
    let find = |task: &str| ours.iter().find(|(id, _)| *id == task).map(|(_, report)| *report);
    let _ = write!(out, "{:<18}", "metric");
    for (task, _) in PAPER_VLM_IOU {
        let _ = write!(out, "{task:>10}");
    }
    let _ = write!(out, "\n{:<18}", "IoU (paper)");
    for (_, iou) in PAPER_VLM_IOU {
        let _ = write!(out, "{iou:>10.3}");
    }
    type Cell = fn(&IouReport) -> String;
    let rows: [(&str, Cell); 4] = [
        ("IoU (ours)", |r| format!("{:.3}", r.mean_iou_visible())),
        ("IoU all frames", |r| format!("{:.3}", r.mean_iou_all_frames())),
        ("frames visible", |r| r.concepts.iter().map(|c| c.visible_frames).sum::<usize>().to_string()),
        ("gate agreement", |r| {
            let n = r.concepts.len().max(1) as f64;
            format!("{:.3}", r.concepts.iter().map(|c| c.gate_agreement).sum::<f64>() / n)
        }),
    ];
    for (label, cell) in rows {
        let _ = write!(out, "\n{label:<18}");
        for (task, _) in PAPER_VLM_IOU {
            let text = find(task).map(cell).unwrap_or_else(|| "-".to_owned());
            let _ = write!(out, "{text:>10}");
        }
    }
    out.push('\n');
    for (task, report) in ours {
        let _ = writeln!(out, "{task}: {}", report.source);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mask_sources::{GroundTruthMasks, SyntheticNoise};

    fn episode(seed: u64, visible: &[bool]) -> RecordedEpisode {
        let frames = visible
            .iter()
            .map(|&on| LabelledFrame {
                rgb: Image::new(16, 16, 3),
                ground_truth: vec![Mask::from_fn(16, 16, |x, y| on && x < 6 && y < 6)],
            })
            .collect();
        RecordedEpisode { seed, frames }
    }

    #[test]
    fn ground_truth_scores_one_everywhere() {
        let episodes = vec![episode(1, &[true, false, true]), episode(2, &[true])];
        let report = iou_report(&mut GroundTruthMasks::new(), &episodes).unwrap();
        assert_eq!(report.episodes, 2);
        let concept = &report.concepts[0];
        assert_eq!((concept.frames, concept.visible_frames), (4, 3));
        assert_eq!((concept.mean_iou_visible, concept.mean_iou_all_frames), (1.0, 1.0));
        assert_eq!(concept.mean_truth_pixels, 27.0);
        assert_eq!(concept.gate_agreement, 1.0);
    }

    #[test]
    fn inverted_masks_score_zero_and_saturate_the_gate() {
        let episodes = [episode(1, &[true, false])];
        let mut source = SyntheticNoise::new(1.0, 0).unwrap();
        let report = iou_report(&mut source, episodes.iter()).unwrap();
        let concept = &report.concepts[0];
        assert_eq!(concept.mean_iou_visible, 0.0);
        assert_eq!(concept.mean_iou_all_frames, 0.0);
        assert_eq!(concept.given_visible_fraction, 1.0);
        assert_eq!(concept.gate_agreement, 0.5);
    }

    #[test]
    fn the_table_puts_ours_under_the_paper() {
        let episodes = vec![episode(1, &[true])];
        let report = iou_report(&mut GroundTruthMasks::new(), &episodes).unwrap();
        let table = format_iou_table(&[("knob", &report)]);
        let lines: Vec<&str> = table.lines().collect();
        assert!(lines[0].starts_with("metric") && lines[0].contains("microwave"));
        assert!(lines[1].contains("0.007") && lines[1].contains("0.910"));
        assert_eq!(lines[2].split_whitespace().collect::<Vec<_>>(), ["IoU", "(ours)", "-", "1.000", "-", "-", "-"]);
        assert!(table.contains("knob: gt"));
        assert_eq!(paper_vlm_iou("switch"), Some(0.657));
        assert_eq!(paper_vlm_iou("kettle"), None);
    }

    #[test]
    fn a_changing_concept_count_is_an_error() {
        let mut episodes = vec![episode(1, &[true])];
        episodes[0].frames.push(LabelledFrame { rgb: Image::new(16, 16, 3), ground_truth: vec![] });
        let err = iou_report(&mut GroundTruthMasks::new(), &episodes).unwrap_err();
        assert!(err.to_string().contains("has 0 ground-truth masks"), "{err}");
    }
}
