//! A small pixel task of the tests' own: move a red dot onto a green target disk, seen from
//! above in a tiny RGB frame. The target is the task's one concept; its mask is what the CDE
//! variants reconstruct. Reward is minus the distance, so a random policy scores far below one
//! that heads for the target.

use cde_core::{Image, Mask};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Distance the dot moves per step at |action| = 1 (the arena spans [-1, 1]).
const STEP_SIZE: f32 = 0.3;

/// The dot-to-target task.
pub struct DotEnv {
    size: usize,
    horizon: u32,
    dot: [f32; 2],
    target: [f32; 2],
    t: u32,
    rng: ChaCha8Rng,
}

/// What a step returns.
pub struct Transition {
    pub frame: Image,
    pub mask: Mask,
    pub reward: f32,
    pub done: bool,
}

impl DotEnv {
    pub const ACTION_DIM: usize = 2;

    pub fn new(size: usize, horizon: u32, seed: u64) -> DotEnv {
        DotEnv { size, horizon, dot: [0.0; 2], target: [0.0; 2], t: 0, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// A new episode: dot and target at random places at least 0.6 apart.
    pub fn reset(&mut self) -> (Image, Mask) {
        loop {
            self.dot = [self.rng.random_range(-0.9..0.9), self.rng.random_range(-0.9..0.9)];
            self.target = [self.rng.random_range(-0.8..0.8), self.rng.random_range(-0.8..0.8)];
            if self.distance() > 0.6 {
                break;
            }
        }
        self.t = 0;
        self.render()
    }

    pub fn step(&mut self, action: &[f32]) -> Transition {
        for (p, a) in self.dot.iter_mut().zip(action) {
            *p = (*p + STEP_SIZE * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        self.t += 1;
        let (frame, mask) = self.render();
        Transition { frame, mask, reward: -self.distance(), done: self.t >= self.horizon }
    }

    fn distance(&self) -> f32 {
        ((self.dot[0] - self.target[0]).powi(2) + (self.dot[1] - self.target[1]).powi(2)).sqrt()
    }

    fn to_pixels(&self, p: [f32; 2]) -> (f32, f32) {
        let scale = (self.size - 1) as f32 / 2.0;
        ((p[0] + 1.0) * scale, (p[1] + 1.0) * scale)
    }

    fn render(&self) -> (Image, Mask) {
        let s = self.size as u32;
        let radius = self.size as f32 / 8.0;
        let (tx, ty) = self.to_pixels(self.target);
        let (dx, dy) = self.to_pixels(self.dot);
        let on_target = |x: u32, y: u32| (x as f32 - tx).powi(2) + (y as f32 - ty).powi(2) <= radius * radius;
        let mut image = Image::new(s, s, 3);
        for y in 0..s {
            for x in 0..s {
                let colour = if (x as f32 - dx).abs() <= 1.5 && (y as f32 - dy).abs() <= 1.5 {
                    [230, 40, 40]
                } else if on_target(x, y) {
                    [40, 200, 60]
                } else {
                    [50, 50, 60]
                };
                image.pixel_mut(x, y).copy_from_slice(&colour);
            }
        }
        (image, Mask::from_fn(s, s, on_target))
    }
}
