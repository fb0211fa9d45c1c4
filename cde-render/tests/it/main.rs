//! Integration tests of cde-render on a real adapter (lavapipe in CI). They never skip: a machine
//! without an adapter fails them with the error that says what to install.

mod batch;
mod camera;
mod errors;
mod ids;
mod lighting;
mod projection;
mod shader_flow;
mod shading;
mod texture;

use std::sync::OnceLock;

use cde_render::{Camera, Instance, Material, MeshDesc, MeshId, Renderer, RendererBuilder, Scene};
use glam::{Mat4, Vec3};

/// Image size of the test renderers: the wrist camera's.
pub const SIZE: u32 = 84;

/// One renderer per process (software drivers leak per device), with the meshes the tests use.
pub struct Fixture {
    pub renderer: Renderer,
    /// Cube with half extents 0.5 (a unit box).
    pub unit_cube: MeshId,
    pub sphere: MeshId,
    pub capsule: MeshId,
    pub cylinder: MeshId,
    pub hull: MeshId,
}

impl Fixture {
    fn build(builder: RendererBuilder) -> Fixture {
        let renderer = builder
            .build()
            .unwrap_or_else(|error| panic!("cannot build the renderer: {error}"));
        let upload = |desc: MeshDesc| renderer.upload_mesh(&desc).expect("test meshes are valid");
        let unit_cube = upload(MeshDesc::Cuboid {
            half_extents: Vec3::splat(0.5),
        });
        let sphere = upload(MeshDesc::Sphere { radius: 0.5 });
        let capsule = upload(MeshDesc::Capsule {
            half_height: 0.3,
            radius: 0.2,
        });
        let cylinder = upload(MeshDesc::Cylinder {
            half_height: 0.4,
            radius: 0.3,
        });
        let hull = upload(MeshDesc::ConvexHull {
            points: vec![
                Vec3::new(0.5, 0.0, 0.0),
                Vec3::new(-0.3, 0.4, 0.1),
                Vec3::new(-0.3, -0.4, 0.1),
                Vec3::new(0.0, 0.0, 0.6),
                Vec3::new(0.0, 0.1, -0.4),
            ],
        });
        Fixture {
            renderer,
            unit_cube,
            sphere,
            capsule,
            cylinder,
            hull,
        }
    }

    pub fn meshes(&self) -> [MeshId; 5] {
        [
            self.unit_cube,
            self.sphere,
            self.capsule,
            self.cylinder,
            self.hull,
        ]
    }
}

/// The shared 84x84 renderer without supersampling.
pub fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| Fixture::build(RendererBuilder::new().size(SIZE, SIZE).max_batch(64)))
}

/// The shared 84x84 renderer with 2x supersampling.
pub fn supersampled_fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        Fixture::build(
            RendererBuilder::new()
                .size(SIZE, SIZE)
                .max_batch(8)
                .supersample(2),
        )
    })
}

/// A camera on +Z looking at the origin, image up = world +Y.
pub fn front_camera(distance: f32) -> Camera {
    Camera::look_at(Vec3::new(0.0, 0.0, distance), Vec3::ZERO, Vec3::Y)
}

pub fn scene(camera: Camera, instances: Vec<Instance>) -> Scene {
    Scene {
        instances,
        ..Scene::new(camera)
    }
}

pub fn instance(mesh: MeshId, world_from_local: Mat4, color: [f32; 3], object_id: u16) -> Instance {
    Instance::new(mesh, world_from_local, Material::diffuse(color), object_id)
}

/// Inclusive pixel bounds (x0, y0, x1, y1) of a mask's set pixels, or None when empty.
pub fn bounds(mask: &cde_core::Mask) -> Option<(u32, u32, u32, u32)> {
    let mut found: Option<(u32, u32, u32, u32)> = None;
    for y in 0..mask.height() {
        for x in 0..mask.width() {
            if mask.get(x, y) {
                found = Some(match found {
                    None => (x, y, x, y),
                    Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
                });
            }
        }
    }
    found
}

/// Mean pixel position (x, y) of a mask.
pub fn centroid(mask: &cde_core::Mask) -> (f32, f32) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for y in 0..mask.height() {
        for x in 0..mask.width() {
            if mask.get(x, y) {
                sx += x as f32 + 0.5;
                sy += y as f32 + 0.5;
                n += 1.0;
            }
        }
    }
    assert!(n > 0.0, "centroid of an empty mask");
    (sx / n, sy / n)
}
