//! Renders a small table-top scene with every primitive and writes, for eyeballing:
//! `rgb.png` (84x84), `rgb_supersampled.png` (84x84, 2x supersampling), `ids.png` (each object id
//! in its own colour, background black) and `mask_cube.png` (the red cube's mask).
//!
//! `cargo run --release -p cde-render --example snapshot -- [OUT_DIR]` (default: `./snapshot`).

use std::f32::consts::FRAC_PI_2;
use std::path::PathBuf;

use cde_render::{
    Camera, Instance, Light, LightKind, Lighting, Material, MeshDesc, Renderer, RendererBuilder,
    Scene, Texture,
};
use glam::{Mat4, Quat, Vec3};

// Object ids, as an env would assign them.
const CUBE: u16 = 1;
const BALL: u16 = 2;
const CAPSULE: u16 = 3;
const CAN: u16 = 4;
const ROCK: u16 = 5;
const TABLE: u16 = 6;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    cde_render::set_runtime_dir_if_unset();
    tracing_subscriber::fmt().with_env_filter("info").init();
    let out_dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("snapshot"));
    std::fs::create_dir_all(&out_dir)?;

    let plain = RendererBuilder::new().max_batch(1).build()?;
    let supersampled = RendererBuilder::new().max_batch(1).supersample(2).build()?;
    println!("adapter: {}", plain.adapter_info());

    let frame = plain.render(&table_scene(&plain)?)?;
    let smooth = supersampled.render(&table_scene(&supersampled)?)?;
    frame.rgb.save_png(out_dir.join("rgb.png"))?;
    smooth.rgb.save_png(out_dir.join("rgb_supersampled.png"))?;
    frame.id_image().save_png(out_dir.join("ids.png"))?;
    frame
        .mask_of(&[CUBE])
        .save_png(out_dir.join("mask_cube.png"))?;
    for (name, id) in [
        ("cube", CUBE),
        ("ball", BALL),
        ("capsule", CAPSULE),
        ("can", CAN),
        ("rock", ROCK),
        ("table", TABLE),
    ] {
        println!(
            "{name:>8} (id {id}): {:4} pixels",
            frame.mask_of(&[id]).count()
        );
    }
    println!(
        "wrote {}/{{rgb,rgb_supersampled,ids,mask_cube}}.png",
        out_dir.display()
    );
    Ok(())
}

/// A z-up world: floor, table, five objects on it, a camera above the front edge looking down.
fn table_scene(renderer: &Renderer) -> cde_render::Result<Scene> {
    let unit_cube = renderer.upload_mesh(&MeshDesc::Cuboid {
        half_extents: Vec3::splat(0.5),
    })?;
    let ball = renderer.upload_mesh(&MeshDesc::Sphere { radius: 0.05 })?;
    let capsule = renderer.upload_mesh(&MeshDesc::Capsule {
        half_height: 0.06,
        radius: 0.025,
    })?;
    let can = renderer.upload_mesh(&MeshDesc::Cylinder {
        half_height: 0.06,
        radius: 0.035,
    })?;
    let rock = renderer.upload_mesh(&MeshDesc::ConvexHull {
        points: vec![
            Vec3::new(0.05, 0.0, 0.0),
            Vec3::new(-0.03, 0.04, 0.0),
            Vec3::new(-0.03, -0.04, 0.0),
            Vec3::new(0.0, 0.0, 0.07),
            Vec3::new(0.01, 0.01, -0.01),
        ],
    })?;

    let boxed = |center: Vec3, size: Vec3| {
        Mat4::from_scale_rotation_translation(size, Quat::IDENTITY, center)
    };
    let mut scene = Scene::new(
        Camera::look_at(
            Vec3::new(0.0, -0.55, 1.25),
            Vec3::new(0.0, 0.0, 0.8),
            Vec3::Z,
        )
        .with_fovy_deg(60.0),
    );
    scene.lighting = Lighting {
        ambient: [0.25; 3],
        lights: vec![
            Light::directional(Vec3::new(0.4, -0.6, 1.0), [0.6; 3]),
            Light {
                kind: LightKind::Headlight,
                diffuse: [0.2; 3],
                specular: [0.3; 3],
            },
        ],
    };
    let wood = Material {
        color: [0.55, 0.4, 0.25],
        specular: 0.05,
        texture: Texture::Wood,
    };
    scene.instances = vec![
        // Floor and table legs carry id 0: never masked.
        Instance::new(
            unit_cube,
            boxed(Vec3::new(0.0, 0.0, -0.01), Vec3::new(4.0, 4.0, 0.02)),
            Material::diffuse([0.35, 0.35, 0.38]).with_texture(Texture::Tiles { size_m: 0.3 }),
            0,
        ),
        Instance::new(
            unit_cube,
            boxed(Vec3::new(0.0, 0.0, 0.77), Vec3::new(0.8, 0.6, 0.06)),
            wood,
            TABLE,
        ),
        Instance::new(
            unit_cube,
            boxed(Vec3::new(-0.35, -0.25, 0.37), Vec3::new(0.05, 0.05, 0.74)),
            wood,
            0,
        ),
        Instance::new(
            unit_cube,
            boxed(Vec3::new(0.35, -0.25, 0.37), Vec3::new(0.05, 0.05, 0.74)),
            wood,
            0,
        ),
        Instance::new(
            unit_cube,
            Mat4::from_scale_rotation_translation(
                Vec3::splat(0.08),
                Quat::from_rotation_z(0.5),
                Vec3::new(-0.12, 0.02, 0.84),
            ),
            Material {
                color: [0.85, 0.15, 0.12],
                specular: 0.2,
                texture: Texture::None,
            },
            CUBE,
        ),
        Instance::new(
            ball,
            Mat4::from_translation(Vec3::new(0.12, 0.08, 0.85)),
            Material {
                color: [0.15, 0.7, 0.2],
                specular: 0.5,
                texture: Texture::None,
            },
            BALL,
        ),
        Instance::new(
            capsule,
            Mat4::from_rotation_translation(
                Quat::from_rotation_z(1.2) * Quat::from_rotation_x(FRAC_PI_2),
                Vec3::new(0.05, -0.12, 0.825),
            ),
            Material {
                color: [0.2, 0.3, 0.85],
                specular: 0.3,
                texture: Texture::None,
            },
            CAPSULE,
        ),
        Instance::new(
            can,
            Mat4::from_rotation_translation(
                Quat::from_rotation_x(FRAC_PI_2),
                Vec3::new(0.25, -0.05, 0.86),
            ),
            Material {
                color: [0.9, 0.8, 0.1],
                specular: 0.6,
                texture: Texture::Metal,
            },
            CAN,
        ),
        Instance::new(
            rock,
            Mat4::from_translation(Vec3::new(-0.25, -0.1, 0.81)),
            Material::diffuse([0.6, 0.3, 0.7]),
            ROCK,
        ),
    ];
    Ok(scene)
}
