//! Scene snapshots: what the renderer draws for one frame (every visual's world transform, the
//! wrist camera) built from a [`World`], and the meshes behind them.

use std::sync::Arc;

use cde_render::{
    Camera, Instance, Lighting, Material, MeshDesc, MeshId, Renderer, Scene, Texture,
};
use glam::{Affine3A, Mat3A, Mat4, Vec3};

use crate::config::{CameraConfig, RenderQuality};
use crate::error::Result;
use crate::franka::Franka;
use crate::kinematics::link7_from_hand;
use crate::world::{Geometry, World, pose_to_affine};

/// Renderer meshes for a world's geometries: boxes and cylinders share one unit mesh each
/// and are scaled per instance; every distinct capsule has its own mesh (scaling would squash its
/// caps).
#[derive(Clone, Debug)]
pub(crate) struct MeshTable {
    /// Per geometry index: the mesh and the scale that turns it into the geometry.
    entries: Vec<(MeshId, Vec3)>,
}

impl MeshTable {
    /// Uploads what `geometries` need.
    pub fn upload(renderer: &Renderer, geometries: &[Geometry]) -> Result<MeshTable> {
        let mut unit: [Option<MeshId>; 2] = [None; 2];
        let mut unit_mesh = |slot: usize, desc: MeshDesc| -> Result<MeshId> {
            if let Some(id) = unit[slot] {
                return Ok(id);
            }
            let id = renderer.upload_mesh(&desc)?;
            unit[slot] = Some(id);
            Ok(id)
        };
        let mut entries = Vec::with_capacity(geometries.len());
        for geometry in geometries {
            let entry = match geometry {
                Geometry::Cuboid { half_extents } => (
                    unit_mesh(
                        0,
                        MeshDesc::Cuboid {
                            half_extents: Vec3::ONE,
                        },
                    )?,
                    *half_extents,
                ),
                Geometry::Cylinder {
                    half_height,
                    radius,
                } => (
                    unit_mesh(
                        1,
                        MeshDesc::Cylinder {
                            half_height: 1.0,
                            radius: 1.0,
                        },
                    )?,
                    Vec3::new(*radius, *half_height, *radius),
                ),
                Geometry::Capsule {
                    half_height,
                    radius,
                } => (
                    renderer.upload_mesh(&MeshDesc::Capsule {
                        half_height: *half_height,
                        radius: *radius,
                    })?,
                    Vec3::ONE,
                ),
                Geometry::ConvexHull { points } => (
                    renderer.upload_mesh(&MeshDesc::ConvexHull {
                        points: points.clone(),
                    })?,
                    Vec3::ONE,
                ),
            };
            entries.push(entry);
        }
        Ok(MeshTable { entries })
    }
}

/// The wrist camera's pose: `eye_in_hand` sits `offset_in_hand_m` from the hand frame and looks
/// along the hand's approach axis (`+z`), image right = hand `+y`, image up = hand `+x`
/// (MuJoCo quat (0, 0.707, 0.707, 0) in the hand body [RS14 robot.xml, PSL's kitchen `chain0.xml`]).
pub fn wrist_camera_pose(link7: &Affine3A, camera: &CameraConfig) -> Affine3A {
    let hand = *link7 * link7_from_hand().as_affine3a_f32();
    let camera_in_hand = Affine3A::from_mat3_translation(
        glam::Mat3::from_cols(Vec3::Y, Vec3::X, Vec3::NEG_Z),
        Vec3::from(camera.offset_in_hand_m),
    );
    hand * camera_in_hand
}

trait AsF32 {
    fn as_affine3a_f32(&self) -> Affine3A;
}

impl AsF32 for glam::DAffine3 {
    fn as_affine3a_f32(&self) -> Affine3A {
        Affine3A {
            matrix3: Mat3A::from(self.matrix3.as_mat3()),
            translation: self.translation.as_vec3a(),
        }
    }
}

/// The renderer camera for a world's wrist camera.
pub(crate) fn wrist_camera(world: &World, franka: &Franka, cfg: &CameraConfig) -> Camera {
    let link7 = pose_to_affine(&franka.link7_pose(world));
    Camera {
        world_from_camera: wrist_camera_pose(&link7, cfg),
        fovy_deg: cfg.fovy_deg,
        near: cfg.near_m,
        far: cfg.far_m,
    }
}

/// One frame's scene of a world: with `Textured`, the world's lights and its paints' textures;
/// with `Flat`, the default light and flat colours.
pub(crate) fn scene(
    world: &World,
    meshes: &MeshTable,
    camera: Camera,
    quality: RenderQuality,
) -> Scene {
    let textured = quality == RenderQuality::Textured;
    let mut instances = Vec::with_capacity(world.visuals.len());
    for visual in &world.visuals {
        let body = pose_to_affine(&world.body_pose(visual.body));
        let (mesh, scale) = meshes.entries[visual.geometry];
        let local = Affine3A::from_scale(scale * visual.scale);
        let world_from_local = Mat4::from(body * visual.body_from_shape * local);
        let material = Material {
            color: visual.paint.color,
            specular: visual.paint.specular,
            texture: if textured {
                visual.paint.texture
            } else {
                Texture::None
            },
        };
        instances.push(Instance::new(
            mesh,
            world_from_local,
            material,
            visual.object_id,
        ));
    }
    Scene {
        instances,
        camera,
        lighting: if textured {
            world.lighting.clone()
        } else {
            Lighting::default()
        },
    }
}

/// A renderer plus the meshes of one task's world, shared by the envs of a batch.
#[derive(Clone)]
pub(crate) struct RenderContext {
    pub renderer: Arc<Renderer>,
    pub meshes: Arc<MeshTable>,
}
