//! Visual domain randomisation (`randomize`): per-episode jitter of what the wrist camera sees,
//! for training policies that survive a real camera.
//!
//! At each reset with [`RandomizeConfig::enabled`], one [`Appearance`] is drawn from the episode
//! seed and held for the whole episode: a colour per material (hue, saturation and value), a
//! scale for tiled textures, a direction and strength per light, a fixed offset of the wrist
//! camera in its own frame (a mount that is slightly off), and, in the kitchen, where the kettle
//! stands on the stove top. It changes the scene the renderer draws, never an object id, so the
//! concept masks cover the same objects. The draw comes from its own ChaCha8 stream of the reset
//! seed ([`APPEARANCE_STREAM`]), so the physics stream (arm joint noise, the Lift cube) is the
//! same with randomisation on or off, and off changes nothing at all.

use cde_render::{LightKind, Scene, Texture};
use glam::{Affine3A, Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::world::{Visual, World, object_ids};

/// The ChaCha8 stream of the reset seed that draws the appearance; the physics draws from stream
/// 0, so a randomised episode starts in the same physical state as the plain one of its seed
/// (the kettle aside, which randomisation moves).
pub const APPEARANCE_STREAM: u64 = 0x0dd5_ca1e;

/// Per-episode visual domain randomisation, off by default (the paper's setting). Each range
/// `[lo, hi]` is sampled uniformly once per episode; a jitter `j` is sampled in `[-j, j]`. Set a
/// range to `[1, 1]` or a jitter to 0 to leave that part alone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizeConfig {
    /// Draw a new appearance at every reset. `false` (default): frames are those of an env
    /// without this setting, bit for bit.
    pub enabled: bool,
    /// Hue shift of each material (degrees, +- this; 0 ..= 180). Default 10: a red stays red.
    /// Materials are the distinct (object id, paint) pairs of the scene, so all visuals of one
    /// part change together.
    pub hue_jitter_deg: f32,
    /// Factor on each material's HSV saturation, `[lo, hi]` (>= 0). Default [0.7, 1.3].
    pub saturation_scale: [f32; 2],
    /// Factor on each material's HSV value (brightness), `[lo, hi]` (>= 0; colours are clamped to
    /// 1). Default [0.75, 1.25].
    pub value_scale: [f32; 2],
    /// Factor on the tile size of tiled textures (the floors), one per episode, `[lo, hi]` (> 0).
    /// Default [0.6, 1.6]. The other textures have no scale in the renderer and are unchanged.
    pub texture_scale: [f32; 2],
    /// Rotation of each directional or spot light's direction about a random axis (degrees, +-
    /// this; 0 ..= 90). Default 20. The headlight follows the camera and is not turned.
    pub light_jitter_deg: f32,
    /// Factor on each light's diffuse and specular colour and, drawn once more, on the ambient
    /// light, `[lo, hi]` (>= 0). Default [0.7, 1.3].
    pub light_intensity_scale: [f32; 2],
    /// Offset of the wrist camera along each axis of its own frame (mm, +- this; 0 ..= 50),
    /// fixed for the episode. Default 5.
    pub camera_jitter_mm: f32,
    /// Rotation of the wrist camera about a random axis of its own frame (degrees, +- this;
    /// 0 ..= 30), fixed for the episode. Default 2.
    pub camera_jitter_deg: f32,
    /// Offset of the kettle (the kitchen's free distractor) along world `x` and `y` on the stove
    /// top (mm, +- this; 0 ..= 60: the pot's footprint stays on the stove top). Default 30. The
    /// body itself moves (it collides where it is drawn), also in envs that do not render. Lift
    /// has no distractor; its cube placement is the task's own.
    pub kettle_offset_mm: f32,
}

impl Default for RandomizeConfig {
    fn default() -> Self {
        RandomizeConfig {
            enabled: false,
            hue_jitter_deg: 10.0,
            saturation_scale: [0.7, 1.3],
            value_scale: [0.75, 1.25],
            texture_scale: [0.6, 1.6],
            light_jitter_deg: 20.0,
            light_intensity_scale: [0.7, 1.3],
            camera_jitter_mm: 5.0,
            camera_jitter_deg: 2.0,
            kettle_offset_mm: 30.0,
        }
    }
}

fn jitter(field: &'static str, value: f32, max: f32, unit: &str) -> Result<()> {
    if value.is_finite() && (0.0..=max).contains(&value) {
        Ok(())
    } else {
        Err(Error::Config {
            field,
            message: format!("must be >= 0 and <= {max} {unit}, got {value}"),
        })
    }
}

fn range(field: &'static str, [lo, hi]: [f32; 2], positive: bool) -> Result<()> {
    let low_ok = if positive { lo > 0.0 } else { lo >= 0.0 };
    if lo.is_finite() && hi.is_finite() && low_ok && lo <= hi {
        Ok(())
    } else {
        let bound = if positive { "> 0" } else { ">= 0" };
        Err(Error::Config {
            field,
            message: format!("must be [lo, hi] with {bound} lo <= hi, got [{lo}, {hi}]"),
        })
    }
}

impl RandomizeConfig {
    /// Checks every range, enabled or not; the error names the field.
    pub(crate) fn check(&self) -> Result<()> {
        jitter(
            "randomize.hue_jitter_deg",
            self.hue_jitter_deg,
            180.0,
            "degrees",
        )?;
        range("randomize.saturation_scale", self.saturation_scale, false)?;
        range("randomize.value_scale", self.value_scale, false)?;
        range("randomize.texture_scale", self.texture_scale, true)?;
        jitter(
            "randomize.light_jitter_deg",
            self.light_jitter_deg,
            90.0,
            "degrees",
        )?;
        range(
            "randomize.light_intensity_scale",
            self.light_intensity_scale,
            false,
        )?;
        jitter(
            "randomize.camera_jitter_mm",
            self.camera_jitter_mm,
            50.0,
            "mm",
        )?;
        jitter(
            "randomize.camera_jitter_deg",
            self.camera_jitter_deg,
            30.0,
            "degrees",
        )?;
        jitter(
            "randomize.kettle_offset_mm",
            self.kettle_offset_mm,
            60.0,
            "mm",
        )?;
        Ok(())
    }
}

/// One episode's draw: what the renderer's scene changes to, per visual and per light.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Appearance {
    /// The jittered colour of each visual, in `World::visuals` order (one instance each).
    colors: Vec<[f32; 3]>,
    /// Factor on tiled textures' tile size.
    texture_scale: f32,
    /// Per scene light: the rotation of its direction and the factor on its colours.
    lights: Vec<(Quat, f32)>,
    /// Factor on the ambient light.
    ambient_scale: f32,
    /// The camera's offset in its own frame.
    camera_from_jittered: Affine3A,
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f32; 2]) -> f32 {
    if lo < hi {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

fn symmetric(rng: &mut ChaCha8Rng, j: f32) -> f32 {
    if j > 0.0 {
        rng.random_range(-j..j)
    } else {
        0.0
    }
}

/// A uniformly random unit vector.
fn unit_vector(rng: &mut ChaCha8Rng) -> Vec3 {
    let z: f32 = rng.random_range(-1.0..1.0);
    let phi: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A rotation about a random axis by an angle in `[-max_deg, max_deg]`.
fn small_rotation(rng: &mut ChaCha8Rng, max_deg: f32) -> Quat {
    let axis = unit_vector(rng);
    Quat::from_axis_angle(axis, symmetric(rng, max_deg).to_radians())
}

/// The reset seed's appearance generator (stream [`APPEARANCE_STREAM`]).
pub(crate) fn appearance_rng(seed: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(APPEARANCE_STREAM);
    rng
}

/// Moves the kettle, if the world has one, by up to `kettle_offset_mm` along world `x` and `y`.
pub(crate) fn place_distractors(world: &mut World, cfg: &RandomizeConfig, rng: &mut ChaCha8Rng) {
    let (dx, dy) = (
        symmetric(rng, cfg.kettle_offset_mm),
        symmetric(rng, cfg.kettle_offset_mm),
    );
    if let Some(body) = world.body_of(object_ids::KETTLE) {
        let mut pose = world.body_pose(body);
        pose.translation += Vec3::new(dx, dy, 0.0) * 1e-3;
        world.bodies[body].set_position(pose, true);
    }
}

/// Draws an episode's appearance for a world's visuals and lights.
pub(crate) fn draw(
    cfg: &RandomizeConfig,
    visuals: &[Visual],
    lights: usize,
    rng: &mut ChaCha8Rng,
) -> Appearance {
    // One draw per material: the distinct (object id, paint) pairs, in order of first use.
    let mut materials: Vec<(u16, [u32; 3], [f32; 3])> = Vec::new();
    let colors = visuals
        .iter()
        .map(|v| {
            let key = (v.object_id, v.paint.color.map(f32::to_bits));
            if let Some(&(_, _, c)) = materials.iter().find(|m| (m.0, m.1) == key) {
                return c;
            }
            let (h, s, value) = rgb_to_hsv(v.paint.color);
            let h = (h + symmetric(rng, cfg.hue_jitter_deg)).rem_euclid(360.0);
            let s = (s * uniform(rng, cfg.saturation_scale)).clamp(0.0, 1.0);
            let value = (value * uniform(rng, cfg.value_scale)).clamp(0.0, 1.0);
            let c = hsv_to_rgb(h, s, value);
            materials.push((key.0, key.1, c));
            c
        })
        .collect();
    let texture_scale = uniform(rng, cfg.texture_scale);
    let lights = (0..lights)
        .map(|_| {
            let turn = small_rotation(rng, cfg.light_jitter_deg);
            (turn, uniform(rng, cfg.light_intensity_scale))
        })
        .collect();
    let ambient_scale = uniform(rng, cfg.light_intensity_scale);
    let offset_m = Vec3::new(
        symmetric(rng, cfg.camera_jitter_mm),
        symmetric(rng, cfg.camera_jitter_mm),
        symmetric(rng, cfg.camera_jitter_mm),
    ) * 1e-3;
    let turn = small_rotation(rng, cfg.camera_jitter_deg);
    Appearance {
        colors,
        texture_scale,
        lights,
        ambient_scale,
        camera_from_jittered: Affine3A::from_rotation_translation(turn, offset_m),
    }
}

impl Appearance {
    /// Applies the draw to a scene built from the world it was drawn for (one instance per
    /// visual, in order). Object ids are left alone.
    pub(crate) fn apply(&self, scene: &mut Scene) {
        debug_assert_eq!(scene.instances.len(), self.colors.len());
        for (instance, color) in scene.instances.iter_mut().zip(&self.colors) {
            instance.material.color = *color;
            if let Texture::Tiles { size_m } = instance.material.texture {
                instance.material.texture = Texture::Tiles {
                    size_m: size_m * self.texture_scale,
                };
            }
        }
        // One draw per world light, in order; the flat look's single default light takes the
        // first one's.
        for (light, (turn, scale)) in scene.lighting.lights.iter_mut().zip(&self.lights) {
            match &mut light.kind {
                LightKind::Directional { direction } => *direction = *turn * *direction,
                LightKind::Spot { direction, .. } => *direction = *turn * *direction,
                LightKind::Headlight => {}
            }
            light.diffuse = light.diffuse.map(|c| (c * scale).clamp(0.0, 1.0));
            light.specular = light.specular.map(|c| (c * scale).clamp(0.0, 1.0));
        }
        let ambient = self.ambient_scale;
        scene.lighting.ambient = scene
            .lighting
            .ambient
            .map(|c| (c * ambient).clamp(0.0, 1.0));
        scene.camera.world_from_camera = scene.camera.world_from_camera * self.camera_from_jittered;
    }
}

/// Hue (degrees), saturation and value of a colour in 0..1.
fn rgb_to_hsv([r, g, b]: [f32; 3]) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let h = if delta <= 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / delta + 2.0)
    } else {
        60.0 * ((r - g) / delta + 4.0)
    };
    let s = if max > 0.0 { delta / max } else { 0.0 };
    (h, s, max)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [f32; 3] {
    let c = v * s;
    let hp = (h / 60.0).rem_euclid(6.0);
    let x = c * (1.0 - (hp.rem_euclid(2.0) - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_round_trips() {
        for c in [
            [0.9, 0.2, 0.1],
            [0.1, 0.8, 0.3],
            [0.2, 0.3, 0.7],
            [0.5, 0.5, 0.5],
            [0.0; 3],
        ] {
            let (h, s, v) = rgb_to_hsv(c);
            let back = hsv_to_rgb(h, s, v);
            for i in 0..3 {
                assert!((back[i] - c[i]).abs() < 1e-5, "{c:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn the_appearance_stream_is_not_the_physics_stream() {
        let mut physics = ChaCha8Rng::seed_from_u64(3);
        let mut appearance = appearance_rng(3);
        assert_ne!(physics.random::<u64>(), appearance.random::<u64>());
        assert_eq!(
            appearance_rng(3).random::<u64>(),
            appearance_rng(3).random::<u64>()
        );
    }

    #[test]
    fn bad_ranges_name_their_field() {
        let bad = RandomizeConfig {
            camera_jitter_mm: -1.0,
            ..RandomizeConfig::default()
        };
        let err = bad.check().unwrap_err().to_string();
        assert!(
            err.contains("`randomize.camera_jitter_mm`") && err.contains(">= 0"),
            "{err}"
        );
        let bad = RandomizeConfig {
            value_scale: [1.2, 0.8],
            ..RandomizeConfig::default()
        };
        let err = bad.check().unwrap_err().to_string();
        assert!(err.contains("`randomize.value_scale`"), "{err}");
        assert!(RandomizeConfig::default().check().is_ok());
    }
}
