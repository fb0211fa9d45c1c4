//! Synthetic wrist-camera episodes: a target part on its host with look-alike neighbours, filmed
//! by a camera that pans and approaches. Used to test mask sources inside cde-core, which has no
//! envs; the VLM-like presets themselves are fitted on env rollouts (`cargo xtask iou
//! --calibrate`), which [`iou_report`](super::iou_report) and
//! [`calibrate_vlm_severity`](super::calibrate_vlm_severity) take the same way.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::image::Image;
use crate::mask::Mask;
use crate::task::TaskSpec;

use super::iou::{LabelledFrame, RecordedEpisode};
use super::mix_seed;

/// The outline of a [`ScenePart`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PartShape {
    /// An axis-aligned rectangle.
    Rectangle,
    /// An axis-aligned ellipse inscribed in the part's box.
    Ellipse,
}

/// One flat-coloured object of a [`SyntheticScene`], placed relative to the target's centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScenePart {
    /// Centre relative to the target's centre, in pixels at zoom 1 (x right, y down).
    pub offset_px: [f32; 2],
    /// Width and height in pixels at zoom 1.
    pub size_px: [f32; 2],
    /// Fill colour (RGB).
    pub colour: [u8; 3],
    /// Outline.
    pub shape: PartShape,
}

impl ScenePart {
    /// A rectangle centred `offset_px` from the target, `size_px` wide and high.
    pub const fn rectangle(offset_px: [f32; 2], size_px: [f32; 2], colour: [u8; 3]) -> ScenePart {
        ScenePart { offset_px, size_px, colour, shape: PartShape::Rectangle }
    }

    /// An ellipse centred `offset_px` from the target, inscribed in a `size_px` box.
    pub const fn ellipse(offset_px: [f32; 2], size_px: [f32; 2], colour: [u8; 3]) -> ScenePart {
        ScenePart { offset_px, size_px, colour, shape: PartShape::Ellipse }
    }

    fn covers(&self, x: f32, y: f32, centre: [f32; 2], zoom: f32) -> bool {
        let cx = centre[0] + zoom * self.offset_px[0];
        let cy = centre[1] + zoom * self.offset_px[1];
        let (hw, hh) = (0.5 * zoom * self.size_px[0], 0.5 * zoom * self.size_px[1]);
        let (dx, dy) = ((x - cx) / hw, (y - cy) / hh);
        match self.shape {
            PartShape::Rectangle => dx.abs() <= 1.0 && dy.abs() <= 1.0,
            PartShape::Ellipse => dx * dx + dy * dy <= 1.0,
        }
    }
}

/// A synthetic stand-in for one task's wrist-camera view, sized after the kitchen geometry
/// (Gymnasium-Robotics kitchen XML seen from PSL's `eye_in_hand` camera, fovy 75; derived) at the
/// initial 0.5-0.7 m camera distance (84 px span about 0.9 m there, so ~90 px per metre).
///
/// Motion per episode: the target starts within 20 px of the image centre, drifts at a constant
/// random velocity (up to `max_pan_px_per_frame`) and the camera approaches (zoom grows by up to
/// `max_zoom_per_frame` per frame), so some episodes carry the target partly or wholly out of view.
/// Two gripper fingers, fixed in the image as on a wrist camera, occlude the bottom corners.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticScene {
    /// Which task this scene imitates (a [`TaskSpec`] id, or any label).
    pub name: String,
    /// Image width and height in pixels.
    pub image_px: u32,
    /// Background colour.
    pub background: [u8; 3],
    /// Larger parts behind the target (the door a handle sits on, the stove panel, the table).
    pub hosts: Vec<ScenePart>,
    /// Look-alike objects near the target (the other knobs, the hinge-door handles).
    pub neighbours: Vec<ScenePart>,
    /// The concept object; its visible pixels are the ground-truth mask.
    pub target: ScenePart,
    /// Amplitude of the uniform per-pixel colour noise, standing in for shading.
    pub pixel_noise: u8,
    /// Largest pan speed of the target across the image, pixels per frame.
    pub max_pan_px_per_frame: f32,
    /// Largest zoom growth per frame (the camera approaching).
    pub max_zoom_per_frame: f32,
}

const GRIPPER: [u8; 3] = [45, 45, 50];
const SILVER: [u8; 3] = [196, 198, 204];

impl SyntheticScene {
    /// The scene imitating task `task_id` (`microwave`, `knob`, `switch`, `cabinet`, `lift`).
    pub fn for_task(task_id: &str) -> Result<SyntheticScene> {
        let task = TaskSpec::get(task_id)?;
        let (background, hosts, neighbours, target) = match task.id {
            // A silver vertical handle (~2 x 18 cm) on the right edge of the dark door panel.
            "microwave" => (
                [150, 148, 140],
                vec![ScenePart::rectangle([-20.0, 0.0], [42.0, 32.0], [58, 58, 64])],
                vec![ScenePart::rectangle([-20.0, 20.0], [46.0, 6.0], [90, 90, 96])],
                ScenePart::rectangle([0.0, 0.0], [3.0, 17.0], SILVER),
            ),
            // A black knob (~10 cm disc) among four on the light stove panel.
            "knob" => (
                [120, 110, 100],
                vec![ScenePart::rectangle([5.0, 5.0], [52.0, 24.0], [182, 182, 176])],
                vec![
                    ScenePart::ellipse([11.0, 0.0], [8.0, 8.0], [36, 34, 34]),
                    ScenePart::ellipse([0.0, 10.0], [8.0, 8.0], [36, 34, 34]),
                    ScenePart::ellipse([11.0, 10.0], [8.0, 8.0], [36, 34, 34]),
                ],
                ScenePart::ellipse([0.0, 0.0], [8.0, 8.0], [30, 30, 30]),
            ),
            // A dark lever (~8 cm) on a white wall plate, a light block below it.
            "switch" => (
                [165, 160, 150],
                vec![ScenePart::rectangle([0.0, 1.0], [14.0, 18.0], [222, 222, 216])],
                vec![ScenePart::rectangle([0.0, 16.0], [10.0, 5.0], [80, 78, 74])],
                ScenePart::rectangle([0.0, 0.0], [4.0, 10.0], [70, 70, 70]),
            ),
            // A silver vertical handle (~4 x 30 cm) on the wooden slide door, hinge handles beside.
            "cabinet" => (
                [200, 196, 188],
                vec![ScenePart::rectangle([14.0, 0.0], [38.0, 34.0], [150, 110, 70])],
                vec![
                    ScenePart::rectangle([-24.0, 0.0], [4.0, 28.0], SILVER),
                    ScenePart::rectangle([-34.0, 0.0], [4.0, 28.0], SILVER),
                ],
                ScenePart::rectangle([0.0, 0.0], [4.0, 28.0], SILVER),
            ),
            // A red ~4 cm cube on the table, seen from closer above.
            _ => (
                [90, 90, 96],
                vec![ScenePart::rectangle([0.0, 6.0], [90.0, 60.0], [140, 104, 64])],
                vec![],
                ScenePart::rectangle([0.0, 0.0], [12.0, 12.0], [200, 40, 40]),
            ),
        };
        Ok(SyntheticScene {
            name: task.id.to_owned(),
            image_px: 84,
            background,
            hosts,
            neighbours,
            target,
            pixel_noise: 4,
            max_pan_px_per_frame: 3.0,
            max_zoom_per_frame: 0.02,
        })
    }

    /// Renders one frame with the target centred at `centre` (pixels) and zoom `zoom`; `noise`
    /// draws the per-pixel colour noise. Returns the RGB image and the target's visible mask.
    pub fn render(&self, centre: [f32; 2], zoom: f32, noise: &mut impl Rng) -> (Image, Mask) {
        let size = self.image_px;
        let mut rgb = Image::new(size, size, 3);
        let mut truth = Mask::new(size, size);
        let finger = ScenePart::rectangle([0.0, 0.0], [12.0, 16.0], GRIPPER);
        let fingers = [[10.0, size as f32 - 6.0], [size as f32 - 10.0, size as f32 - 6.0]];
        for y in 0..size {
            for x in 0..size {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let mut colour = self.background;
                let mut is_target = false;
                for part in self.hosts.iter().chain(&self.neighbours) {
                    if part.covers(px, py, centre, zoom) {
                        colour = part.colour;
                    }
                }
                if self.target.covers(px, py, centre, zoom) {
                    colour = self.target.colour;
                    is_target = true;
                }
                if fingers.iter().any(|&at| finger.covers(px, py, at, 1.0)) {
                    colour = GRIPPER;
                    is_target = false;
                }
                let amplitude = i16::from(self.pixel_noise);
                let pixel = rgb.pixel_mut(x, y);
                for (out, &value) in pixel.iter_mut().zip(&colour) {
                    let jitter = if amplitude == 0 { 0 } else { noise.random_range(-amplitude..=amplitude) };
                    *out = (i16::from(value) + jitter).clamp(0, 255) as u8;
                }
                if is_target {
                    truth.set(x, y, true);
                }
            }
        }
        (rgb, truth)
    }

    /// One episode of `frames` frames, fixed by `seed`.
    pub fn episode(&self, frames: usize, seed: u64) -> RecordedEpisode {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let middle = self.image_px as f32 / 2.0;
        let mut centre = [middle + rng.random_range(-20.0..20.0), middle + rng.random_range(-20.0..20.0)];
        let heading = rng.random_range(0.0..std::f32::consts::TAU);
        let speed = rng.random_range(0.0..self.max_pan_px_per_frame);
        let velocity = [speed * heading.cos(), speed * heading.sin()];
        let mut zoom = rng.random_range(0.85..1.15);
        let zoom_rate = rng.random_range(0.0..self.max_zoom_per_frame);
        let frames = (0..frames)
            .map(|_| {
                let (rgb, truth) = self.render(centre, zoom, &mut rng);
                centre[0] += velocity[0];
                centre[1] += velocity[1];
                zoom *= 1.0 + zoom_rate;
                LabelledFrame { rgb, ground_truth: vec![truth] }
            })
            .collect();
        RecordedEpisode { seed, frames }
    }
}

/// An iterator of `episodes` synthetic episodes of one scene, generated one at a time (so a long
/// calibration never holds them all); episode `i` has seed `mix(seed, i)` and is reproducible.
#[derive(Clone, Debug)]
pub struct SyntheticEpisodes {
    scene: SyntheticScene,
    episodes: usize,
    frames_per_episode: usize,
    seed: u64,
    next: usize,
}

impl SyntheticEpisodes {
    /// `episodes` episodes of `frames_per_episode` frames of `scene`.
    pub fn new(scene: SyntheticScene, episodes: usize, frames_per_episode: usize, seed: u64) -> Self {
        SyntheticEpisodes { scene, episodes, frames_per_episode, seed, next: 0 }
    }
}

impl Iterator for SyntheticEpisodes {
    type Item = RecordedEpisode;

    fn next(&mut self) -> Option<RecordedEpisode> {
        if self.next == self.episodes {
            return None;
        }
        let seed = mix_seed(self.seed, self.next as u64);
        self.next += 1;
        Some(self.scene.episode(self.frames_per_episode, seed))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.episodes - self.next;
        (left, Some(left))
    }
}

impl ExactSizeIterator for SyntheticEpisodes {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_has_a_scene_whose_target_is_mostly_in_view() {
        for task in TaskSpec::all() {
            let scene = SyntheticScene::for_task(task.id).unwrap();
            let area = scene.target.size_px[0] * scene.target.size_px[1];
            let episodes: Vec<_> = SyntheticEpisodes::new(scene, 20, 10, 5).collect();
            let frames: Vec<&LabelledFrame> = episodes.iter().flat_map(|e| &e.frames).collect();
            let visible = frames.iter().filter(|f| !f.ground_truth[0].is_empty()).count();
            assert!(visible * 10 >= frames.len() * 7, "{}: {visible} of {} visible", task.id, frames.len());
            let pixels: u32 = frames.iter().map(|f| f.ground_truth[0].count()).sum();
            let mean = pixels as f32 / visible as f32;
            assert!(mean > 0.3 * area && mean < 2.5 * area, "{}: mean {mean} px for a {area} px part", task.id);
        }
    }

    #[test]
    fn episodes_are_reproducible() {
        let scene = SyntheticScene::for_task("knob").unwrap();
        let a: Vec<_> = SyntheticEpisodes::new(scene.clone(), 2, 3, 9).collect();
        let b: Vec<_> = SyntheticEpisodes::new(scene.clone(), 2, 3, 9).collect();
        assert_eq!(a, b);
        assert_ne!(a[0], a[1]);
        assert_ne!(a, SyntheticEpisodes::new(scene, 2, 3, 10).collect::<Vec<_>>());
    }

    #[test]
    fn the_mask_marks_the_target_colour_and_the_gripper_occludes() {
        let scene = SyntheticScene { pixel_noise: 0, ..SyntheticScene::for_task("lift").unwrap() };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (rgb, truth) = scene.render([42.0, 42.0], 1.0, &mut rng);
        assert_eq!(truth.count(), 144);
        assert!(truth.get(42, 42) && rgb.pixel(42, 42) == [200, 40, 40]);
        let (_, low) = scene.render([10.0, 80.0], 1.0, &mut rng);
        assert!(low.is_empty(), "the target behind the left finger is not visible");
    }
}
