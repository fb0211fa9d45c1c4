//! Laying out a batch on the CPU: per-scene uniforms, per-instance data and the draw list.
//!
//! Each scene's instances are grouped by (handedness, mesh) in an order that depends on that scene
//! alone, so a scene produces the same draws wherever it sits in a batch.

use bytemuck::{Pod, Zeroable};
use glam::{Mat3, Mat4};

use crate::error::{Error, Result};
use crate::scene::{Material, Scene};

/// Per-scene uniforms, as `SceneUniform` in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct SceneUniform {
    clip_from_world: [[f32; 4]; 4],
    camera_position: [f32; 4],
    light_direction: [f32; 4],
    light_color_ambient: [f32; 4],
}

/// Per-instance vertex data, locations 2..=10 in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct InstanceRaw {
    world_from_local: [[f32; 4]; 4],
    /// Inverse transpose of the linear part, columns padded to vec4.
    normal_from_local: [[f32; 4]; 3],
    material: [f32; 4],
    object_id: u32,
    _padding: [u32; 3],
}

/// One draw call: all instances of one mesh in one scene with the same handedness.
#[derive(Clone, Debug)]
pub(crate) struct Draw {
    pub(crate) mesh: u32,
    pub(crate) mirrored: bool,
    pub(crate) instances: std::ops::Range<u32>,
}

/// CPU-side buffers rebuilt each batch; kept between calls so a steady state allocates nothing.
#[derive(Default)]
pub(crate) struct Scratch {
    pub(crate) uniforms: Vec<u8>,
    pub(crate) instances: Vec<InstanceRaw>,
    pub(crate) draws: Vec<Draw>,
    /// For each scene, its range in `draws`.
    pub(crate) scene_draws: Vec<std::ops::Range<usize>>,
    /// Sort keys of one scene's instances: (mirrored, mesh, index in the scene).
    order: Vec<(bool, u32, u32)>,
    /// Bytes between consecutive scenes' uniforms (the device's dynamic-offset alignment).
    uniform_stride: usize,
}

impl Scratch {
    /// Empty scratch space for uniforms `uniform_stride` bytes apart.
    pub(crate) fn new(uniform_stride: usize) -> Scratch {
        Scratch { uniform_stride, ..Scratch::default() }
    }

    /// Validates every scene and lays out uniforms, instances and draws. Each scene's instances
    /// are grouped by mesh in a fixed order that depends on that scene alone.
    pub(crate) fn prepare(&mut self, scenes: &[Scene], mesh_count: u32, aspect: f32) -> Result<()> {
        self.uniforms.clear();
        self.instances.clear();
        self.draws.clear();
        self.scene_draws.clear();
        for (scene_index, scene) in scenes.iter().enumerate() {
            if let Some(reason) = scene.camera.problem() {
                return Err(Error::InvalidCamera {
                    scene: scene_index,
                    reason,
                });
            }
            if let Some(reason) = scene.light.problem() {
                return Err(Error::InvalidLight {
                    scene: scene_index,
                    reason,
                });
            }
            let uniform = SceneUniform {
                clip_from_world: scene.camera.clip_from_world(aspect).to_cols_array_2d(),
                camera_position: scene.camera.position().extend(1.0).to_array(),
                light_direction: scene.light.direction.normalize().extend(0.0).to_array(),
                light_color_ambient: [
                    scene.light.color[0],
                    scene.light.color[1],
                    scene.light.color[2],
                    scene.light.ambient,
                ],
            };
            let start = self.uniforms.len();
            self.uniforms
                .extend_from_slice(bytemuck::bytes_of(&uniform));
            self.uniforms.resize(start + self.uniform_stride, 0);

            self.order.clear();
            for (instance_index, instance) in scene.instances.iter().enumerate() {
                let mesh = instance.mesh.index();
                if mesh >= mesh_count {
                    return Err(Error::UnknownMesh {
                        scene: scene_index,
                        instance: instance_index,
                        mesh,
                        uploaded: mesh_count,
                    });
                }
                if !instance.world_from_local.is_finite() {
                    return Err(Error::NonFiniteTransform {
                        scene: scene_index,
                        instance: instance_index,
                    });
                }
                let material = instance.material;
                if !material.color.iter().all(|c| c.is_finite()) || !material.specular.is_finite() {
                    return Err(Error::NonFiniteMaterial {
                        scene: scene_index,
                        instance: instance_index,
                    });
                }
                let mirrored = Mat3::from_mat4(instance.world_from_local).determinant() < 0.0;
                self.order.push((mirrored, mesh, instance_index as u32));
            }
            self.order.sort_unstable();

            let first_draw = self.draws.len();
            for &(mirrored, mesh, instance_index) in &self.order {
                let instance = &scene.instances[instance_index as usize];
                let slot = self.instances.len() as u32;
                self.instances.push(instance_raw(
                    instance.world_from_local,
                    instance.material,
                    instance.object_id,
                ));
                match self.draws[first_draw..].last_mut() {
                    Some(draw) if draw.mesh == mesh && draw.mirrored == mirrored => {
                        draw.instances.end = slot + 1
                    }
                    _ => self.draws.push(Draw {
                        mesh,
                        mirrored,
                        instances: slot..slot + 1,
                    }),
                }
            }
            self.scene_draws.push(first_draw..self.draws.len());
        }
        Ok(())
    }
}

fn instance_raw(world_from_local: Mat4, material: Material, object_id: u16) -> InstanceRaw {
    let linear = Mat3::from_mat4(world_from_local);
    // A collapsed transform (zero scale) covers no pixels; any finite normal matrix will do.
    let normal_from_local = if linear.determinant().abs() > f32::MIN_POSITIVE {
        linear.inverse().transpose()
    } else {
        Mat3::ZERO
    };
    let column = |v: glam::Vec3| v.extend(0.0).to_array();
    InstanceRaw {
        world_from_local: world_from_local.to_cols_array_2d(),
        normal_from_local: [
            column(normal_from_local.x_axis),
            column(normal_from_local.y_axis),
            column(normal_from_local.z_axis),
        ],
        material: [
            material.color[0],
            material.color[1],
            material.color[2],
            material.specular,
        ],
        object_id: u32::from(object_id),
        _padding: [0; 3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::MeshId;
    use crate::scene::{Camera, Instance, Material, Scene};
    use glam::{Mat4, Vec3};

    fn scene_with(instances: Vec<Instance>) -> Scene {
        let mut scene = Scene::new(Camera::look_at(
            Vec3::new(0.0, 0.0, 3.0),
            Vec3::ZERO,
            Vec3::Y,
        ));
        scene.instances = instances;
        scene
    }

    #[test]
    fn instances_are_grouped_by_handedness_then_mesh_in_a_fixed_order() {
        let at = |x: f32| Mat4::from_translation(Vec3::new(x, 0.0, 0.0));
        let mirror = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
        let instance = |mesh, transform| {
            Instance::new(MeshId::from_index(mesh), transform, Material::default(), 1)
        };
        let scene = scene_with(vec![
            instance(1, at(0.0)),
            instance(0, at(1.0)),
            instance(1, mirror),
            instance(1, at(2.0)),
        ]);
        let mut scratch = Scratch::new(256);
        scratch.prepare(&[scene.clone(), scene], 2, 1.0).unwrap();
        let summary: Vec<(u32, bool, std::ops::Range<u32>)> = scratch
            .draws
            .iter()
            .map(|d| (d.mesh, d.mirrored, d.instances.clone()))
            .collect();
        assert_eq!(
            summary,
            vec![
                (0, false, 0..1),
                (1, false, 1..3),
                (1, true, 3..4),
                (0, false, 4..5),
                (1, false, 5..7),
                (1, true, 7..8)
            ]
        );
        assert_eq!(scratch.scene_draws, vec![0..3, 3..6]);
        assert_eq!(scratch.uniforms.len(), 512);
        // Instance order within a mesh group follows the scene's order.
        assert_eq!(scratch.instances[1].world_from_local[3][0], 0.0);
        assert_eq!(scratch.instances[2].world_from_local[3][0], 2.0);
    }

    #[test]
    fn scenes_are_validated_with_their_position_in_the_batch() {
        let good = scene_with(vec![Instance::new(
            MeshId::from_index(0),
            Mat4::IDENTITY,
            Material::default(),
            1,
        )]);
        let mut scratch = Scratch::new(256);
        let unknown = scene_with(vec![Instance::new(
            MeshId::from_index(3),
            Mat4::IDENTITY,
            Material::default(),
            1,
        )]);
        match scratch.prepare(&[good.clone(), unknown], 1, 1.0) {
            Err(Error::UnknownMesh {
                scene: 1,
                instance: 0,
                mesh: 3,
                uploaded: 1,
            }) => {}
            other => panic!("expected UnknownMesh, got {other:?}"),
        }
        let mut nan = good.clone();
        nan.instances[0].world_from_local.w_axis.x = f32::NAN;
        assert!(matches!(
            scratch.prepare(&[nan], 1, 1.0),
            Err(Error::NonFiniteTransform {
                scene: 0,
                instance: 0
            })
        ));
        let mut blind = good;
        blind.camera.fovy_deg = 0.0;
        assert!(matches!(
            scratch.prepare(&[blind], 1, 1.0),
            Err(Error::InvalidCamera { scene: 0, .. })
        ));
    }
}
