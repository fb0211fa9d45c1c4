//! A batch renders exactly what single renders do, byte for byte, and the renderer can be shared.

use cde_render::{Camera, Instance, Light, LightKind, Lighting, Material, Scene, Texture};
use glam::{Mat4, Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Fixture, fixture, supersampled_fixture};

/// A random clutter of 8..24 objects (all mesh kinds, rotated, non-uniformly scaled, some
/// mirrored, overlapping, a third of them textured), seen by a random camera from 1.5..4 m, under
/// random lights (directional, a headlight, a spot).
fn random_scene(fixture: &Fixture, rng: &mut ChaCha8Rng) -> Scene {
    let meshes = fixture.meshes();
    let count = rng.random_range(8..24);
    let instances = (0..count)
        .map(|index| {
            let mut scale = Vec3::new(
                rng.random_range(0.2..1.0),
                rng.random_range(0.2..1.0),
                rng.random_range(0.2..1.0),
            );
            if rng.random_bool(0.15) {
                scale.x = -scale.x;
            }
            let rotation = Quat::from_euler(
                glam::EulerRot::XYZ,
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let position = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            Instance {
                mesh: meshes[rng.random_range(0..meshes.len())],
                world_from_local: Mat4::from_scale_rotation_translation(scale, rotation, position),
                material: Material {
                    color: [rng.random(), rng.random(), rng.random()],
                    specular: rng.random_range(0.0..0.8),
                    texture: match rng.random_range(0..9) {
                        0 => Texture::Metal,
                        1 => Texture::Marble,
                        2 => Texture::Wood,
                        3 => Texture::Ceramic,
                        4 => Texture::Tiles {
                            size_m: rng.random_range(0.05..0.3),
                        },
                        _ => Texture::None,
                    },
                },
                object_id: index as u16 + 1,
            }
        })
        .collect();
    let direction = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )
    .normalize();
    let eye = direction * rng.random_range(1.5..4.0);
    let up = if direction.z.abs() > 0.9 {
        Vec3::X
    } else {
        Vec3::Z
    };
    let camera = Camera::look_at(eye, Vec3::ZERO, up).with_fovy_deg(rng.random_range(35.0..80.0));
    let mut lights = vec![Light::directional(
        Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.2..1.0),
        ),
        [rng.random_range(0.4..0.8); 3],
    )];
    if rng.random_bool(0.5) {
        lights.push(Light {
            kind: LightKind::Headlight,
            diffuse: [0.3; 3],
            specular: [0.4; 3],
        });
    }
    if rng.random_bool(0.5) {
        lights.push(Light {
            kind: LightKind::Spot {
                position: eye * 0.8 + Vec3::new(0.3, -0.2, 0.5),
                direction: -eye,
                cutoff_deg: rng.random_range(20.0..90.0),
                exponent: rng.random_range(0.0..30.0),
                attenuation: [0.5, 0.1, 0.05],
            },
            diffuse: [0.6, 0.55, 0.5],
            specular: [0.3; 3],
        });
    }
    Scene {
        instances,
        camera,
        lighting: Lighting {
            ambient: [rng.random_range(0.1..0.4); 3],
            lights,
        },
    }
}

fn random_scenes(fixture: &Fixture, count: usize, seed: u64) -> Vec<Scene> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| random_scene(fixture, &mut rng))
        .collect()
}

#[test]
fn a_batch_of_64_equals_64_single_renders_byte_for_byte() {
    let fixture = fixture();
    let scenes = random_scenes(fixture, 64, 7);
    let batch = fixture.renderer.render_batch(&scenes).unwrap();
    assert_eq!(batch.len(), 64);
    for (index, (scene, batched)) in scenes.iter().zip(&batch).enumerate() {
        let single = fixture.renderer.render(scene).unwrap();
        let distinct_ids = {
            let mut ids = single.ids.clone();
            ids.sort_unstable();
            ids.dedup();
            ids.len()
        };
        assert!(
            distinct_ids >= 3,
            "scene {index} shows too little to be a meaningful comparison"
        );
        assert!(
            single.rgb.as_bytes() == batched.rgb.as_bytes(),
            "scene {index}: batched RGB differs from the single render"
        );
        assert!(
            single.ids == batched.ids,
            "scene {index}: batched ids differ from the single render"
        );
    }
    // A batch holds different scenes, not one repeated.
    assert_ne!(batch[0].rgb.as_bytes(), batch[1].rgb.as_bytes());
}

#[test]
fn batch_position_does_not_change_a_scene() {
    let fixture = fixture();
    let mut scenes = random_scenes(fixture, 16, 11);
    let forward = fixture.renderer.render_batch(&scenes).unwrap();
    scenes.reverse();
    let mut backward = fixture.renderer.render_batch(&scenes).unwrap();
    backward.reverse();
    assert!(forward == backward);
}

#[test]
fn supersampled_batches_equal_single_renders_too() {
    let fixture = supersampled_fixture();
    let scenes = random_scenes(fixture, 8, 5);
    let batch = fixture.renderer.render_batch(&scenes).unwrap();
    for (scene, batched) in scenes.iter().zip(&batch) {
        assert!(fixture.renderer.render(scene).unwrap() == *batched);
    }
}

#[test]
fn threads_sharing_one_renderer_get_the_same_frames() {
    let fixture = fixture();
    let scenes = random_scenes(fixture, 8, 3);
    let expected = fixture.renderer.render_batch(&scenes).unwrap();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..4)
            .map(|_| {
                scope.spawn(|| {
                    scenes
                        .iter()
                        .map(|scene| fixture.renderer.render(scene).unwrap())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for worker in workers {
            assert!(worker.join().unwrap() == expected);
        }
    });
}
