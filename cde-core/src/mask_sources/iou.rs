//! The IoU analysis: how far a mask source is from ground truth on recorded episodes, beside the
//! paper's Table (average IoU between GT and Grounded-SAM2 masks), with a standard error over
//! episodes (the frames of one episode share its error draw and are not independent).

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
///
/// With several error draws per recorded episode ([`iou_report_redrawn`]), `frames` and
/// `visible_frames` count every draw's pass over the frames.
#[derive(Clone, Debug, PartialEq)]
pub struct ConceptIou {
    /// Frames seen.
    pub frames: usize,
    /// Frames whose ground-truth mask has at least one pixel (the object is in view).
    pub visible_frames: usize,
    /// Mean IoU over the frames where the object is in view (pooled over episodes: each visible
    /// frame weighs the same): the number compared with the paper. IoU has no meaning on a frame
    /// with an empty ground truth (0 / 0 when the source agrees).
    pub mean_iou_visible: f64,
    /// Standard error of `mean_iou_visible` over recorded episodes, the independent unit (frames
    /// of one episode share its detection outcome, so they are not independent); see
    /// [`IouReport::standard_error_visible`].
    pub standard_error_visible: f64,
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

/// One recorded episode's share of [`IouReport::mean_iou_visible`], all concepts and draws
/// together.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeIou {
    /// (concept, frame) pairs with the object in view, summed over the episode's error draws.
    pub visible_frames: usize,
    /// Sum of the IoU over those pairs.
    pub iou_sum: f64,
}

/// The result of [`iou_report`]: the source, and one [`ConceptIou`] per concept.
#[derive(Clone, Debug, PartialEq)]
pub struct IouReport {
    /// The source's [`MaskSource::describe`].
    pub source: String,
    /// Recorded episodes seen.
    pub episodes: usize,
    /// Error draws per recorded episode (1 in [`iou_report`]: what an agent trained on the source
    /// sees).
    pub draws: u32,
    /// Statistics per concept, in concept order.
    pub concepts: Vec<ConceptIou>,
    /// Each recorded episode's visible frames and IoU sum, in order: the units of the standard
    /// errors.
    pub per_episode: Vec<EpisodeIou>,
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

    /// Standard error of [`mean_iou_visible`](IouReport::mean_iou_visible) over recorded
    /// episodes, the independent unit: the mean is a ratio of sums over episodes (IoU sum over
    /// visible frames), whose linearised (delta-method, or "cluster") variance is
    /// `m / (m - 1) * sum_i (s_i - mean * n_i)^2 / (sum_i n_i)^2` for `m` episodes with IoU sums
    /// `s_i` over `n_i` visible frames. NaN with fewer than two episodes or no visible frame.
    pub fn standard_error_visible(&self) -> f64 {
        ratio_standard_error(&self.per_episode)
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

/// The standard error of `sum(s_i) / sum(n_i)` over independent units `(n_i, s_i)` (see
/// [`IouReport::standard_error_visible`]).
fn ratio_standard_error(units: &[EpisodeIou]) -> f64 {
    let m = units.len();
    let visible: usize = units.iter().map(|u| u.visible_frames).sum();
    if m < 2 || visible == 0 {
        return f64::NAN;
    }
    let mean = units.iter().map(|u| u.iou_sum).sum::<f64>() / visible as f64;
    let squares: f64 = units.iter().map(|u| (u.iou_sum - mean * u.visible_frames as f64).powi(2)).sum();
    (m as f64 / (m - 1) as f64 * squares).sqrt() / visible as f64
}

#[derive(Default, Clone)]
struct Accumulator {
    per_episode: Vec<EpisodeIou>,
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
/// measures its masks against the recorded ground truth: one error draw per episode, as an agent
/// trained on the source sees them.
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
    iou_report_redrawn(source, episodes, 1)
}

/// [`iou_report`] with `draws` error draws per recorded episode: the source passes over each
/// episode's frames `draws` times, reset with the episode's seed and then with seeds mixed from
/// it and the draw number (1..), so it draws another detection outcome, boundary error, drift and
/// track loss each time.
///
/// A mask source never changes the recorded frames, so every draw is distributed as the single
/// draw an agent sees on that trajectory and the mean IoU has the same expectation as with one
/// draw; the extra draws only shrink the part of its variance that comes from the errors (the
/// part from the trajectories stays). The standard errors count recorded episodes, each with its
/// draws, as the independent units. `draws` must be at least 1.
pub fn iou_report_redrawn<E>(source: &mut dyn MaskSource, episodes: E, draws: u32) -> Result<IouReport>
where
    E: IntoIterator,
    E::Item: Borrow<RecordedEpisode>,
{
    if draws == 0 {
        return Err(Error::MaskSource("an IoU report needs at least one error draw per episode".to_owned()));
    }
    let mut accumulators: Option<Vec<Accumulator>> = None;
    let mut episode_count = 0;
    for episode in episodes {
        let episode = episode.borrow();
        episode_count += 1;
        if let Some(accumulators) = accumulators.as_mut() {
            for acc in accumulators {
                acc.per_episode.push(EpisodeIou::default());
            }
        }
        for draw in 0..draws {
            let seed = if draw == 0 { episode.seed } else { super::mix_seed(episode.seed, u64::from(draw)) };
            source.reset(seed)?;
            for (index, frame) in episode.frames.iter().enumerate() {
                let concepts = frame.ground_truth.len();
                let accumulators = accumulators.get_or_insert_with(|| {
                    let first = Accumulator { per_episode: vec![EpisodeIou::default()], ..Accumulator::default() };
                    vec![first; concepts]
                });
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
                        let unit = acc.per_episode.last_mut().expect("one unit per episode seen");
                        unit.visible_frames += 1;
                        unit.iou_sum += iou;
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
    }
    let accumulators = accumulators.unwrap_or_default();
    // Episodes before the first frame (all empty) have no unit yet; they add nothing to any sum.
    let mut per_episode = vec![EpisodeIou::default(); episode_count];
    for acc in &accumulators {
        let offset = episode_count - acc.per_episode.len();
        for (total, unit) in per_episode[offset..].iter_mut().zip(&acc.per_episode) {
            total.visible_frames += unit.visible_frames;
            total.iou_sum += unit.iou_sum;
        }
    }
    let ratio = |num: f64, den: usize| if den == 0 { f64::NAN } else { num / den as f64 };
    let concepts = accumulators
        .into_iter()
        .map(|acc| {
            let mut units = vec![EpisodeIou::default(); episode_count - acc.per_episode.len()];
            units.extend(&acc.per_episode);
            ConceptIou {
                frames: acc.frames,
                visible_frames: acc.visible_frames,
                mean_iou_visible: ratio(acc.iou_visible_sum, acc.visible_frames),
                standard_error_visible: ratio_standard_error(&units),
                mean_iou_all_frames: ratio(acc.iou_all_sum, acc.frames),
                mean_given_pixels: ratio(acc.given_pixels as f64, acc.frames),
                mean_truth_pixels: ratio(acc.truth_pixels as f64, acc.frames),
                gate_agreement: ratio(acc.gate_agreements as f64, acc.frames),
                given_visible_fraction: ratio(acc.given_visible as f64, acc.frames),
            }
        })
        .collect();
    Ok(IouReport { source: source.describe(), episodes: episode_count, draws, concepts, per_episode })
}

/// The paper's IoU table with our measured row beneath it, one column per task of
/// [`PAPER_VLM_IOU`]; `ours` pairs task ids with reports (missing tasks print `-`). Our IoU
/// carries its standard error over episodes (`±`, left out with fewer than two episodes).
///
/// ```text
/// metric                 microwave         knob       switch      cabinet         lift
/// IoU (paper)                0.228        0.007        0.657        0.170        0.910
/// IoU (ours) ± s.e.    0.231±0.012  0.007±0.001  0.651±0.011  0.168±0.010  0.911±0.004
/// episodes x draws          256x16       256x16  ...
/// ```
pub fn format_iou_table(ours: &[(&str, &IouReport)]) -> String {
    const WIDTH: usize = 13;
    let mut out = String::new();
    let find = |task: &str| ours.iter().find(|(id, _)| *id == task).map(|(_, report)| *report);
    let _ = write!(out, "{:<18}", "metric");
    for (task, _) in PAPER_VLM_IOU {
        let _ = write!(out, "{task:>WIDTH$}");
    }
    let _ = write!(out, "\n{:<18}", "IoU (paper)");
    for (_, iou) in PAPER_VLM_IOU {
        let _ = write!(out, "{iou:>WIDTH$.3}");
    }
    type Cell = fn(&str, &IouReport) -> String;
    let rows: [(&str, Cell); 6] = [
        ("IoU (ours) ± s.e.", |_, r| {
            let se = r.standard_error_visible();
            if se.is_nan() { format!("{:.3}", r.mean_iou_visible()) } else { format!("{:.3}±{se:.3}", r.mean_iou_visible()) }
        }),
        ("ours - paper", |task, r| {
            paper_vlm_iou(task).map_or_else(|| "-".to_owned(), |paper| format!("{:+.3}", r.mean_iou_visible() - paper))
        }),
        ("IoU all frames", |_, r| format!("{:.3}", r.mean_iou_all_frames())),
        ("episodes x draws", |_, r| format!("{}x{}", r.episodes, r.draws)),
        ("frames visible", |_, r| r.concepts.iter().map(|c| c.visible_frames).sum::<usize>().to_string()),
        ("gate agreement", |_, r| {
            let n = r.concepts.len().max(1) as f64;
            format!("{:.3}", r.concepts.iter().map(|c| c.gate_agreement).sum::<f64>() / n)
        }),
    ];
    for (label, cell) in rows {
        let _ = write!(out, "\n{label:<18}");
        for (task, _) in PAPER_VLM_IOU {
            let text = find(task).map(|report| cell(task, report)).unwrap_or_else(|| "-".to_owned());
            let _ = write!(out, "{text:>WIDTH$}");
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
        let ours = ["IoU", "(ours)", "±", "s.e.", "-", "1.000", "-", "-", "-"];
        assert_eq!(lines[2].split_whitespace().collect::<Vec<_>>(), ours, "one episode has no standard error");
        assert_eq!(lines[3].split_whitespace().collect::<Vec<_>>(), ["ours", "-", "paper", "-", "+0.993", "-", "-", "-"]);
        assert!(lines[5].contains("1x1"), "{table}");
        assert!(table.contains("knob: gt"));
        assert_eq!(paper_vlm_iou("switch"), Some(0.657));
        assert_eq!(paper_vlm_iou("kettle"), None);
    }

    #[test]
    fn the_standard_error_counts_episodes_not_frames() {
        // Ground truth alone scores 1 on every frame: no spread, whatever the frame counts.
        let episodes = vec![episode(1, &[true, true, false]), episode(2, &[true]), episode(3, &[false])];
        let report = iou_report(&mut GroundTruthMasks::new(), &episodes).unwrap();
        assert_eq!(report.per_episode.len(), 3);
        assert_eq!(report.per_episode[0], EpisodeIou { visible_frames: 2, iou_sum: 2.0 });
        assert_eq!(report.standard_error_visible(), 0.0);
        assert_eq!(report.concepts[0].standard_error_visible, 0.0);
        // Two episodes scoring 1 (two frames) and 0 (one frame): mean 2/3, and by the ratio
        // formula se^2 = 2 * ((2 - 4/3)^2 + (0 - 2/3)^2) / 3^2 = 16/81.
        let units = [EpisodeIou { visible_frames: 2, iou_sum: 2.0 }, EpisodeIou { visible_frames: 1, iou_sum: 0.0 }];
        assert!((ratio_standard_error(&units) - 4.0 / 9.0).abs() < 1e-12);
        assert!(ratio_standard_error(&units[..1]).is_nan());
    }

    #[test]
    fn redrawn_episodes_pool_their_draws_into_one_unit() {
        let episodes = vec![episode(1, &[true, false]), episode(2, &[true, true])];
        let mut source = SyntheticNoise::new(0.3, 5).unwrap();
        let report = iou_report_redrawn(&mut source, &episodes, 4).unwrap();
        assert_eq!((report.episodes, report.draws), (2, 4));
        assert_eq!((report.concepts[0].frames, report.concepts[0].visible_frames), (16, 12));
        assert_eq!(report.per_episode.iter().map(|u| u.visible_frames).collect::<Vec<_>>(), [4, 8]);
        // The first draw is the plain report's: the source is reset with the episode's seed.
        let plain = iou_report(&mut SyntheticNoise::new(0.3, 5).unwrap(), &episodes[..1]).unwrap();
        let first = iou_report_redrawn(&mut SyntheticNoise::new(0.3, 5).unwrap(), &episodes[..1], 1).unwrap();
        assert_eq!((plain.per_episode, plain.concepts[0].mean_iou_visible), (first.per_episode, first.concepts[0].mean_iou_visible));
        assert!(iou_report_redrawn(&mut source, &episodes, 0).is_err());
    }

    #[test]
    fn a_changing_concept_count_is_an_error() {
        let mut episodes = vec![episode(1, &[true])];
        episodes[0].frames.push(LabelledFrame { rgb: Image::new(16, 16, 3), ground_truth: vec![] });
        let err = iou_report(&mut GroundTruthMasks::new(), &episodes).unwrap_err();
        assert!(err.to_string().contains("has 0 ground-truth masks"), "{err}");
    }
}
