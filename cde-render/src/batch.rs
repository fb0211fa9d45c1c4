//! Laying out a batch on the CPU: per-scene uniforms, per-instance data and index lists.
//!
//! The vertex shader pulls its vertices itself, so a whole scene is one indexed draw per
//! [`DrawKind`] it uses (mirrored or not, and the texture's pattern): each index is
//! `slot << vertex_bits | vertex`, naming an instance slot and a vertex of that instance's mesh.
//! A software rasterizer pays several microseconds per draw or instance however small; this way
//! it pays them once per draw kind of a scene. Instances entirely outside the view frustum are
//! left out (they could not cover a pixel). The layout of a scene depends on that scene alone, so
//! it draws the same wherever it sits in a batch.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};
use glam::{Mat3, Mat4, Vec3, Vec4};

use crate::error::{Error, Result};
use crate::mesh::{MeshCatalog, MeshInfo};
use crate::scene::{Camera, Instance, Light, LightKind, MAX_LIGHTS, Scene, Texture};

/// One light, as `LightUniform` in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LightRaw {
    /// xyz: unit direction towards a directional light (w = 0) or a spot's position (w = 1).
    position: [f32; 4],
    /// xyz: a spot's unit axis; w: the cosine of its cutoff.
    spot_direction: [f32; 4],
    /// rgb: diffuse colour; w: spot exponent.
    diffuse: [f32; 4],
    /// rgb: specular colour.
    specular: [f32; 4],
    /// xyz: constant, linear and quadratic attenuation.
    attenuation: [f32; 4],
}

impl LightRaw {
    /// A directional light of colour 0, whose terms are all finite.
    const OFF: Self = Self {
        position: [0.0, 0.0, 1.0, 0.0],
        spot_direction: [0.0, 0.0, 0.0, -2.0],
        diffuse: [0.0; 4],
        specular: [0.0; 4],
        attenuation: [1.0, 0.0, 0.0, 0.0],
    };
}

/// Per-scene uniforms, as `SceneUniform` in `scene.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct SceneUniform {
    clip_from_world: [[f32; 4]; 4],
    camera_position: [f32; 4],
    ambient: [f32; 4],
    vertex_bits: u32,
    _padding: [u32; 3],
    lights: [LightRaw; MAX_LIGHTS],
}

/// Per-instance data, as `InstanceData` in `scene.wgsl` (storage-buffer layout, 144 bytes).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct InstanceRaw {
    world_from_local: [[f32; 4]; 4],
    /// Inverse transpose of the linear part, columns padded to vec4.
    normal_from_local: [[f32; 4]; 3],
    material: [f32; 4],
    object_id: u32,
    /// Where the instance's mesh starts in the vertex buffer.
    first_vertex: u32,
    /// The texture's pattern code (`Texture::code`), 0 for none.
    texture: u32,
    /// The pattern's parameter (a tile size).
    texture_size: f32,
}

/// Distance (metres, after plane normalisation) by which a box must clear a frustum plane to be
/// culled: covers the difference between this CPU test and the GPU's clipping arithmetic.
const CULL_MARGIN: f32 = 1e-4;

/// Which pipeline draws an instance: the face to cull (mirrored transforms flip the winding) and
/// the texture's pattern, fixed per pipeline. lavapipe shades every side of a branch it cannot
/// prove uniform, so one fragment stage for all patterns would compute all five on every textured
/// pixel, and a texture branch would cost every untextured pixel as much.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct DrawKind {
    pub(crate) mirrored: bool,
    /// `Texture::code`'s pattern, 0 for none.
    pub(crate) texture: u32,
}

impl DrawKind {
    /// Every handedness with every pattern.
    pub(crate) const COUNT: usize = 2 * Texture::CODES as usize;

    /// The kind at `index`, in the order of a scene's draws.
    pub(crate) fn from_index(index: usize) -> Self {
        DrawKind {
            mirrored: index >= Texture::CODES as usize,
            texture: index as u32 % Texture::CODES,
        }
    }

    /// Where this kind's draw sits among a scene's: right-handed ones first, then by pattern.
    pub(crate) fn index(self) -> usize {
        usize::from(self.mirrored) * Texture::CODES as usize + self.texture as usize
    }
}

/// CPU-side buffers rebuilt each batch; kept between calls so a steady state allocates nothing.
#[derive(Default)]
pub(crate) struct Scratch {
    pub(crate) uniforms: Vec<u8>,
    pub(crate) instances: Vec<InstanceRaw>,
    pub(crate) indices: Vec<u32>,
    /// For each scene, its draws as ranges of `indices`, one per [`DrawKind`] in that order.
    pub(crate) draws: Vec<[Range<u32>; DrawKind::COUNT]>,
    /// One scene's visible instances as (draw kind, depth of the bounding box centre along the
    /// view direction, index in the scene), sorted into drawing order.
    order: Vec<(usize, f32, u32)>,
    /// Bytes between consecutive scenes' uniforms (the device's dynamic-offset alignment).
    uniform_stride: usize,
}

impl Scratch {
    /// Empty scratch space for uniforms `uniform_stride` bytes apart.
    pub(crate) fn new(uniform_stride: usize) -> Scratch {
        Scratch {
            uniform_stride,
            ..Scratch::default()
        }
    }

    /// Validates every scene and lays out uniforms, instances, indices and draws.
    pub(crate) fn prepare(
        &mut self,
        scenes: &[Scene],
        catalog: &MeshCatalog,
        aspect: f32,
    ) -> Result<()> {
        self.uniforms.clear();
        self.instances.clear();
        self.indices.clear();
        self.draws.clear();
        let vertex_bits = catalog.vertex_bits();
        for (scene_index, scene) in scenes.iter().enumerate() {
            if let Some(reason) = scene.camera.problem() {
                return Err(Error::InvalidCamera {
                    scene: scene_index,
                    reason,
                });
            }
            if let Some(reason) = scene.lighting.problem() {
                return Err(Error::InvalidLight {
                    scene: scene_index,
                    reason,
                });
            }
            let clip_from_world = scene.camera.clip_from_world(aspect);
            // The shader evaluates every slot: the unused ones hold a light of colour 0.
            let mut lights = [LightRaw::OFF; MAX_LIGHTS];
            for (raw, light) in lights.iter_mut().zip(&scene.lighting.lights) {
                *raw = light_raw(light, &scene.camera);
            }
            let uniform = SceneUniform {
                clip_from_world: clip_from_world.to_cols_array_2d(),
                camera_position: scene.camera.position().extend(1.0).to_array(),
                ambient: Vec3::from(scene.lighting.ambient).extend(0.0).to_array(),
                vertex_bits,
                _padding: [0; 3],
                lights,
            };
            let start = self.uniforms.len();
            self.uniforms
                .extend_from_slice(bytemuck::bytes_of(&uniform));
            self.uniforms.resize(start + self.uniform_stride, 0);

            let planes = frustum_planes(clip_from_world);
            let eye = scene.camera.position();
            let forward = scene
                .camera
                .world_from_camera
                .transform_vector3(Vec3::NEG_Z);
            self.order.clear();
            for (instance_index, instance) in scene.instances.iter().enumerate() {
                let mesh = validate(instance, catalog, scene_index, instance_index)?;
                if !is_outside(&planes, instance.world_from_local, mesh) {
                    let mirrored = Mat3::from_mat4(instance.world_from_local).determinant() < 0.0;
                    let texture = instance.material.texture.code().0;
                    let kind = DrawKind { mirrored, texture }.index();
                    let center = instance
                        .world_from_local
                        .transform_point3(mesh.bounds_center);
                    self.order
                        .push((kind, (center - eye).dot(forward), instance_index as u32));
                }
            }
            // Near to far, so that the depth test rejects hidden fragments before they are shaded
            // (the fragment stage is a software rasterizer's main cost). Ties keep scene order.
            self.order.sort_unstable_by(|a, b| {
                a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2))
            });

            // `order` holds the draws' instances one after the other.
            let mut draws: [Range<u32>; DrawKind::COUNT] = Default::default();
            for &(kind, _, instance_index) in &self.order {
                let instance = &scene.instances[instance_index as usize];
                let mesh = &catalog.meshes[instance.mesh.index() as usize];
                let slot = self.instances.len() as u64;
                let limit = 1u64 << (32 - vertex_bits);
                if slot >= limit {
                    return Err(Error::TooManyInstances {
                        visible: slot as usize + 1,
                        limit: limit as usize,
                    });
                }
                self.instances
                    .push(instance_raw(instance, mesh.first_vertex));
                let base = (slot as u32) << vertex_bits;
                let local =
                    &catalog.indices[mesh.first_index as usize..][..mesh.index_count as usize];
                let start = self.indices.len() as u32;
                self.indices
                    .extend(local.iter().map(|&vertex| base | vertex));
                let draw = &mut draws[kind];
                if Range::is_empty(draw) {
                    *draw = start..start;
                }
                draw.end = self.indices.len() as u32;
            }
            self.draws.push(draws);
        }
        Ok(())
    }
}

/// The instance's mesh, once the instance is known to be drawable.
fn validate<'a>(
    instance: &Instance,
    catalog: &'a MeshCatalog,
    scene: usize,
    index: usize,
) -> Result<&'a MeshInfo> {
    let mesh = catalog
        .meshes
        .get(instance.mesh.index() as usize)
        .ok_or(Error::UnknownMesh {
            scene,
            instance: index,
            mesh: instance.mesh.index(),
            uploaded: catalog.meshes.len() as u32,
        })?;
    if !instance.world_from_local.is_finite() {
        return Err(Error::NonFiniteTransform {
            scene,
            instance: index,
        });
    }
    let material = instance.material;
    if !material.color.iter().all(|c| c.is_finite()) || !material.specular.is_finite() {
        return Err(Error::NonFiniteMaterial {
            scene,
            instance: index,
        });
    }
    if let Some(reason) = material.texture.problem() {
        return Err(Error::InvalidTexture {
            scene,
            instance: index,
            reason,
        });
    }
    Ok(mesh)
}

/// The six planes of the clip volume (-w <= x, y <= w, 0 <= z <= w) in world space, as
/// (unit normal, offset) with the inside positive.
fn frustum_planes(clip_from_world: Mat4) -> [Vec4; 6] {
    let [x, y, z, w] = [0, 1, 2, 3].map(|row| clip_from_world.row(row));
    [w + x, w - x, w + y, w - y, z, w - z].map(|plane| plane / plane.truncate().length())
}

/// Whether the instance's mesh bounding box lies entirely outside one of the planes. The box is
/// transformed exactly (a parallelepiped: its reach along a normal is the sum over its three
/// half-axes), so no visible instance is ever culled.
fn is_outside(planes: &[Vec4; 6], world_from_local: Mat4, mesh: &MeshInfo) -> bool {
    let center = world_from_local.transform_point3(mesh.bounds_center);
    let half = mesh.bounds_half_extents;
    let axes = [
        world_from_local.x_axis.truncate() * half.x,
        world_from_local.y_axis.truncate() * half.y,
        world_from_local.z_axis.truncate() * half.z,
    ];
    planes.iter().any(|plane| {
        let normal = plane.truncate();
        let reach: f32 = axes.iter().map(|axis| normal.dot(*axis).abs()).sum();
        normal.dot(center) + plane.w < -(reach + CULL_MARGIN)
    })
}

fn instance_raw(instance: &Instance, first_vertex: u32) -> InstanceRaw {
    let world_from_local = instance.world_from_local;
    let linear = Mat3::from_mat4(world_from_local);
    // A collapsed transform (zero scale) covers no pixels; any finite normal matrix will do.
    let normal_from_local = if linear.determinant().abs() > f32::MIN_POSITIVE {
        linear.inverse().transpose()
    } else {
        Mat3::ZERO
    };
    let column = |v: Vec3| v.extend(0.0).to_array();
    let material = instance.material;
    let (texture, texture_size) = material.texture.code();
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
        object_id: u32::from(instance.object_id),
        first_vertex,
        texture,
        texture_size,
    }
}

/// A light as the shader reads it; a headlight becomes a directional light along the camera's
/// view.
fn light_raw(light: &Light, camera: &Camera) -> LightRaw {
    let rgb = |color: [f32; 3], w: f32| Vec3::from(color).extend(w).to_array();
    let directional = |towards: Vec3| LightRaw {
        position: towards.normalize().extend(0.0).to_array(),
        diffuse: rgb(light.diffuse, 0.0),
        specular: rgb(light.specular, 0.0),
        ..LightRaw::OFF
    };
    match light.kind {
        LightKind::Directional { direction } => directional(direction),
        // The camera looks along its -Z: the light comes from its +Z.
        LightKind::Headlight => directional(camera.world_from_camera.transform_vector3(Vec3::Z)),
        LightKind::Spot {
            position,
            direction,
            cutoff_deg,
            exponent,
            attenuation,
        } => LightRaw {
            position: position.extend(1.0).to_array(),
            spot_direction: direction
                .normalize()
                .extend(cutoff_deg.to_radians().cos())
                .to_array(),
            diffuse: rgb(light.diffuse, exponent),
            specular: rgb(light.specular, 0.0),
            attenuation: Vec3::from(attenuation).extend(0.0).to_array(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{MeshDesc, MeshId};
    use crate::scene::{Camera, Material};

    fn catalog() -> MeshCatalog {
        let mut catalog = MeshCatalog::default();
        catalog.add(
            MeshDesc::Cuboid {
                half_extents: Vec3::splat(0.5),
            }
            .tessellate()
            .unwrap(),
        );
        catalog.add(MeshDesc::Sphere { radius: 0.5 }.tessellate().unwrap());
        catalog
    }

    fn scene_with(instances: Vec<Instance>) -> Scene {
        Scene {
            instances,
            ..Scene::new(Camera::look_at(
                Vec3::new(0.0, 0.0, 3.0),
                Vec3::ZERO,
                Vec3::Y,
            ))
        }
    }

    fn kind(mirrored: bool, texture: u32) -> DrawKind {
        DrawKind { mirrored, texture }
    }

    #[test]
    fn draw_kinds_are_numbered_one_to_one() {
        for index in 0..DrawKind::COUNT {
            assert_eq!(DrawKind::from_index(index).index(), index);
        }
        assert_eq!(kind(true, Texture::CODES - 1).index(), DrawKind::COUNT - 1);
    }

    fn instance(mesh: u32, world_from_local: Mat4) -> Instance {
        Instance::new(
            MeshId::from_index(mesh),
            world_from_local,
            Material::default(),
            1,
        )
    }

    #[test]
    fn a_scene_is_one_draw_per_handedness_with_equally_deep_instances_in_scene_order() {
        let catalog = catalog();
        let at = |x: f32| Mat4::from_translation(Vec3::new(x, 0.0, 0.0));
        let mirror = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
        let scene = scene_with(vec![
            instance(1, at(0.0)),
            instance(0, at(1.0)),
            instance(0, mirror),
            instance(1, at(-1.0)),
        ]);
        let mut scratch = Scratch::new(256);
        scratch
            .prepare(&[scene.clone(), scene], &catalog, 1.0)
            .unwrap();
        let (cube, ball) = (catalog.meshes[0], catalog.meshes[1]);
        let per_scene = 2 * ball.index_count + 2 * cube.index_count;
        let right_handed = 2 * ball.index_count + cube.index_count;
        // Untextured: the right-handed draw, then the mirrored one; every other draw is empty.
        let draws = |ranges: [(DrawKind, Range<u32>); 2]| {
            let mut all: [Range<u32>; DrawKind::COUNT] = Default::default();
            for (kind, range) in ranges {
                all[kind.index()] = range;
            }
            all
        };
        let (flat, mirrored) = (kind(false, 0), kind(true, 0));
        assert_eq!(
            scratch.draws[0],
            draws([(flat, 0..right_handed), (mirrored, right_handed..per_scene)])
        );
        assert_eq!(
            scratch.draws[1],
            draws([
                (flat, per_scene..per_scene + right_handed),
                (mirrored, per_scene + right_handed..2 * per_scene)
            ])
        );
        assert_eq!(scratch.instances.len(), 8);
        assert_eq!(scratch.uniforms.len(), 512);
        // Slots follow the scene order, right-handed first; indices name (slot, mesh vertex).
        let bits = catalog.vertex_bits();
        let translations: Vec<f32> = scratch.instances[..4]
            .iter()
            .map(|i| i.world_from_local[3][0])
            .collect();
        assert_eq!(translations, [0.0, 1.0, -1.0, 0.0]);
        assert_eq!(scratch.instances[1].first_vertex, cube.first_vertex);
        assert_eq!(scratch.instances[0].first_vertex, ball.first_vertex);
        assert_eq!(scratch.indices[0] >> bits, 0);
        assert_eq!(scratch.indices[ball.index_count as usize] >> bits, 1);
        assert_eq!(
            scratch.indices[ball.index_count as usize] & ((1 << bits) - 1),
            catalog.indices[cube.first_index as usize]
        );
        assert_eq!(*scratch.indices.last().unwrap() >> bits, 7);
    }

    #[test]
    fn textured_instances_are_drawn_by_their_pattern_s_pipelines() {
        let catalog = catalog();
        let at = |x: f32| Mat4::from_translation(Vec3::new(x, 0.0, 0.0));
        let mirror = Mat4::from_scale(Vec3::new(-1.0, 1.0, 1.0));
        let textured = |mut instance: Instance| {
            instance.material.texture = Texture::Wood;
            instance
        };
        let scene = scene_with(vec![
            textured(instance(1, at(0.0))),
            instance(0, at(1.0)),
            textured(instance(0, mirror)),
        ]);
        let mut scratch = Scratch::new(256);
        scratch.prepare(&[scene], &catalog, 1.0).unwrap();
        let (cube, ball) = (catalog.meshes[0], catalog.meshes[1]);
        let (c, b) = (cube.index_count, ball.index_count);
        // Flat, then wood, then mirrored wood; together every index once.
        let wood = Texture::Wood.code().0;
        let mut expected: [Range<u32>; DrawKind::COUNT] = Default::default();
        expected[kind(false, 0).index()] = 0..c;
        expected[kind(false, wood).index()] = c..c + b;
        expected[kind(true, wood).index()] = c + b..2 * c + b;
        assert_eq!(scratch.draws[0], expected);
        assert_eq!(scratch.indices.len() as u32, 2 * c + b);
        let textures: Vec<u32> = scratch.instances.iter().map(|i| i.texture).collect();
        assert_eq!(textures, [0, wood, wood]);
    }

    #[test]
    fn nearer_instances_are_drawn_first() {
        let catalog = catalog();
        let at = |z: f32| Mat4::from_translation(Vec3::new(0.0, 0.0, z));
        // The camera sits at z = 3 looking down -Z.
        let scene = scene_with(vec![
            instance(0, at(0.0)),
            instance(0, at(1.0)),
            instance(0, at(-1.0)),
            instance(0, at(1.0)),
        ]);
        let mut scratch = Scratch::new(256);
        scratch.prepare(&[scene], &catalog, 1.0).unwrap();
        let order: Vec<f32> = scratch
            .instances
            .iter()
            .map(|i| i.world_from_local[3][2])
            .collect();
        assert_eq!(order, [1.0, 1.0, 0.0, -1.0]);
    }

    #[test]
    fn instances_outside_the_frustum_are_left_out_and_partly_visible_ones_kept() {
        let catalog = catalog();
        let at = |x: f32, z: f32| Mat4::from_translation(Vec3::new(x, 0.0, z));
        // The camera at z = 3 sees about +-1.24 m at z = 0 (fovy 45).
        let scene = scene_with(vec![
            instance(0, at(0.0, 0.0)),   // centre
            instance(0, at(0.0, 5.0)),   // behind the camera
            instance(0, at(9.0, 0.0)),   // far to the right
            instance(0, at(1.6, 0.0)),   // straddles the right edge
            instance(0, at(0.0, -20.0)), // beyond the far plane (10 m)
        ]);
        let mut scratch = Scratch::new(256);
        scratch.prepare(&[scene], &catalog, 1.0).unwrap();
        let kept: Vec<f32> = scratch
            .instances
            .iter()
            .map(|i| i.world_from_local[3][0])
            .collect();
        assert_eq!(kept, [0.0, 1.6]);
    }

    #[test]
    fn culling_uses_the_transformed_box_exactly() {
        let mesh = catalog().meshes[0];
        let planes = frustum_planes(
            Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y).clip_from_world(1.0),
        );
        // A long thin box far to the right, rotated so that its end reaches into view.
        let reaching = Mat4::from_scale_rotation_translation(
            Vec3::new(6.0, 0.1, 0.1),
            glam::Quat::from_rotation_z(0.3),
            Vec3::new(3.5, 0.5, 0.0),
        );
        assert!(!is_outside(&planes, reaching, &mesh));
        let shifted = Mat4::from_scale_rotation_translation(
            Vec3::new(6.0, 0.1, 0.1),
            glam::Quat::from_rotation_z(0.3),
            Vec3::new(8.0, 0.5, 0.0),
        );
        assert!(is_outside(&planes, shifted, &mesh));
    }

    #[test]
    fn scenes_are_validated_with_their_position_in_the_batch() {
        let catalog = catalog();
        let good = scene_with(vec![instance(0, Mat4::IDENTITY)]);
        let mut scratch = Scratch::new(256);
        let unknown = scene_with(vec![instance(3, Mat4::IDENTITY)]);
        match scratch.prepare(&[good.clone(), unknown], &catalog, 1.0) {
            Err(Error::UnknownMesh {
                scene: 1,
                instance: 0,
                mesh: 3,
                uploaded: 2,
            }) => {}
            other => panic!("expected UnknownMesh, got {other:?}"),
        }
        // Culled instances are validated too.
        let mut nan = scene_with(vec![instance(
            0,
            Mat4::from_translation(Vec3::new(0.0, 0.0, 50.0)),
        )]);
        nan.instances[0].material.specular = f32::NAN;
        assert!(matches!(
            scratch.prepare(&[nan], &catalog, 1.0),
            Err(Error::NonFiniteMaterial {
                scene: 0,
                instance: 0
            })
        ));
        let mut infinite = good.clone();
        infinite.instances[0].world_from_local.w_axis.x = f32::INFINITY;
        assert!(matches!(
            scratch.prepare(&[infinite], &catalog, 1.0),
            Err(Error::NonFiniteTransform {
                scene: 0,
                instance: 0
            })
        ));
        let mut blind = good;
        blind.camera.fovy_deg = 0.0;
        assert!(matches!(
            scratch.prepare(&[blind], &catalog, 1.0),
            Err(Error::InvalidCamera { scene: 0, .. })
        ));
    }
}
