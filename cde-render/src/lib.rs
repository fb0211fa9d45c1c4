//! cde-render: a headless wgpu rasterizer for the wrist camera, with per-pixel object ids.
//!
//! It owns turning a [`Scene`] (instances of primitive meshes, a pinhole [`Camera`], [`Lighting`])
//! into a [`Frame`]: an RGB [`cde_core::Image`] and, in the same pass, the object id of every
//! pixel, from which [`Frame::mask_of`] gives ground-truth [`cde_core::Mask`]s. Many scenes render
//! in one submission with [`Renderer::render_batch`], byte-identical to rendering them one by one.
//! It never opens a window or surface, knows nothing of physics or tasks (envs fill scenes), and
//! picks a GPU when there is one, else Mesa's lavapipe (Vulkan on the CPU).
//!
//! Principal types: [`RendererBuilder`] → [`Renderer`] (one per process, `Send + Sync`);
//! [`MeshDesc`] uploaded once → [`MeshId`]; per step, a [`Scene`] of [`Instance`]s whose
//! transforms change; out come [`Frame`]s.
//!
//! ```
//! use cde_render::{Camera, Instance, Material, MeshDesc, RendererBuilder, Scene};
//! use glam::{Mat4, Vec3};
//!
//! let renderer = RendererBuilder::new().size(84, 84).max_batch(4).build()?;
//! let cube = renderer.upload_mesh(&MeshDesc::Cuboid { half_extents: Vec3::splat(0.5) })?;
//!
//! // Camera convention: looks along its local -Z, local +X is image right, +Y image up.
//! let mut scene = Scene::new(Camera::look_at(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, Vec3::Y));
//! scene.instances.push(Instance::new(cube, Mat4::IDENTITY, Material::diffuse([0.8, 0.2, 0.2]), 7));
//!
//! let frame = renderer.render(&scene)?;
//! assert_eq!(frame.id_at(42, 42), 7); // the cube covers the centre
//! assert_eq!(frame.id_at(0, 0), 0); // background in the corner
//! assert!(frame.mask_of(&[7]).count() > 100);
//! # Ok::<(), cde_render::Error>(())
//! ```
#![deny(missing_docs)]

mod batch;
mod error;
mod frame;
mod gpu;
mod mesh;
mod renderer;
mod runtime_dir;
mod scene;

pub use error::{Error, Result};
pub use frame::Frame;
pub use mesh::{MeshDesc, MeshId};
pub use renderer::{Renderer, RendererBuilder};
pub use runtime_dir::set_runtime_dir_if_unset;
pub use scene::{
    Camera, Instance, Light, LightKind, Lighting, MAX_LIGHTS, Material, Scene, Texture,
};
pub use {glam, wgpu};
