//! Observations and steps packed into the contiguous, row-major buffers numpy wraps without a
//! per-pixel loop on either side.

use cde_core::{Observation, Step};

/// The observations of `num_envs` envs, as flat buffers in numpy's C order.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsArrays {
    /// Number of envs packed (1 for a single env).
    pub num_envs: usize,
    /// Frame height (px).
    pub height: usize,
    /// Frame width (px).
    pub width: usize,
    /// Concept masks per env.
    pub num_concepts: usize,
    /// Wrist images, `[num_envs, height, width, 3]` u8, row 0 at the top.
    pub rgb: Vec<u8>,
    /// Ground-truth concept masks, `[num_envs, num_concepts, height, width]`, 0 or 1.
    pub masks: Vec<u8>,
    /// End-effector positions (m, world), `[num_envs, 3]`.
    pub ee_pos: Vec<f32>,
    /// The success test holds, `[num_envs]`.
    pub success: Vec<bool>,
}

impl ObsArrays {
    /// Packs the observations of envs of one task (same frame size and concepts).
    ///
    /// # Panics
    ///
    /// If `observations` is empty or its frames or mask counts differ: envs of one task never
    /// produce that.
    pub fn pack<'a>(observations: impl IntoIterator<Item = &'a Observation>) -> ObsArrays {
        let mut observations = observations.into_iter().peekable();
        let first = observations
            .peek()
            .expect("at least one observation to pack");
        let (width, height) = (first.rgb.width() as usize, first.rgb.height() as usize);
        let num_concepts = first.masks.len();
        let mut arrays = ObsArrays {
            num_envs: 0,
            height,
            width,
            num_concepts,
            rgb: Vec::new(),
            masks: Vec::new(),
            ee_pos: Vec::new(),
            success: Vec::new(),
        };
        for obs in observations {
            assert!(
                obs.rgb.width() as usize == width
                    && obs.rgb.height() as usize == height
                    && obs.rgb.channels() == 3,
                "envs of one task draw {width}x{height}x3 frames, got {:?}",
                obs.rgb
            );
            assert_eq!(
                obs.masks.len(),
                num_concepts,
                "envs of one task have the same concepts"
            );
            arrays.rgb.extend_from_slice(obs.rgb.as_bytes());
            for mask in &obs.masks {
                mask.write_bytes(&mut arrays.masks);
            }
            arrays.ee_pos.extend_from_slice(&obs.ee_pos);
            arrays.success.push(obs.success);
            arrays.num_envs += 1;
        }
        arrays
    }

    /// Shape of [`ObsArrays::rgb`].
    pub fn rgb_shape(&self) -> [usize; 4] {
        [self.num_envs, self.height, self.width, 3]
    }

    /// Shape of [`ObsArrays::masks`].
    pub fn masks_shape(&self) -> [usize; 4] {
        [self.num_envs, self.num_concepts, self.height, self.width]
    }
}

/// What `num_envs` envs returned from one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepArrays {
    /// The observations after the step (after the reset, for an env that was autoreset).
    pub obs: ObsArrays,
    /// Task reward per env.
    pub reward: Vec<f32>,
    /// A true terminal state (no bootstrapping), per env.
    pub terminated: Vec<bool>,
    /// The episode was cut (time limit, physics blow-up), per env.
    pub truncated: Vec<bool>,
    /// The physics state went non-finite (the episode is truncated), per env.
    pub physics_blowup: Vec<bool>,
}

impl StepArrays {
    /// Packs the steps of envs of one task (see [`ObsArrays::pack`]).
    pub fn pack(steps: &[Step]) -> StepArrays {
        StepArrays {
            obs: ObsArrays::pack(steps.iter().map(|s| &s.obs)),
            reward: steps.iter().map(|s| s.reward).collect(),
            terminated: steps.iter().map(|s| s.terminated).collect(),
            truncated: steps.iter().map(|s| s.truncated).collect(),
            physics_blowup: steps.iter().map(|s| s.info.physics_blowup).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cde_core::{Image, Mask};

    fn observation(tag: u8) -> Observation {
        let data = (0..4 * 2 * 3)
            .map(|i| tag.wrapping_mul(50).wrapping_add(i as u8))
            .collect();
        Observation {
            rgb: Image::from_raw(4, 2, 3, data).unwrap(),
            masks: vec![
                Mask::from_fn(4, 2, |x, y| x == u32::from(tag) && y == 1),
                Mask::new(4, 2),
            ],
            ee_pos: [f32::from(tag), 0.5, -1.0],
            success: tag == 1,
        }
    }

    #[test]
    fn packing_keeps_numpy_c_order() {
        let (a, b) = (observation(0), observation(1));
        let arrays = ObsArrays::pack([&a, &b]);
        assert_eq!(arrays.rgb_shape(), [2, 2, 4, 3]);
        assert_eq!(arrays.masks_shape(), [2, 2, 2, 4]);
        // rgb[1, y, x, c] is image b's pixel (x, y), channel c.
        let (y, x, c) = (1usize, 2usize, 1usize);
        assert_eq!(
            arrays.rgb[((2 + y) * 4 + x) * 3 + c],
            b.rgb.pixel(x as u32, y as u32)[c]
        );
        // masks[env, concept, y, x]: env e's first mask has only pixel (e, 1) set.
        let set: Vec<usize> = arrays
            .masks
            .iter()
            .enumerate()
            .filter(|(_, v)| **v == 1)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(set, [4, 2 * 8 + 4 + 1]);
        assert_eq!(arrays.ee_pos, [0.0, 0.5, -1.0, 1.0, 0.5, -1.0]);
        assert_eq!(arrays.success, [false, true]);
    }
}
