//! What envs fill each step: instances of uploaded meshes, a camera and the lights.

use glam::{Affine3A, Mat4, Vec2, Vec3, Vec4};

use crate::mesh::MeshId;

/// How a surface reflects light: a diffuse colour, optionally patterned by a procedural
/// [`Texture`], plus a small Blinn-Phong highlight in the lights' specular colour. Lighting is
/// evaluated at the vertices and interpolated (Gouraud shading, like the fixed-function OpenGL
/// MuJoCo renders with); the texture is evaluated per pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse colour, each channel 0..1: the pixel value of a surface facing a light of colour
    /// 1 - ambient, before the highlight. Written to the image as is, without a gamma curve (as
    /// MuJoCo's `rgba`), so colours can be copied from MJCF files. With a texture, the texture's
    /// mean colour.
    pub color: [f32; 3],
    /// Weight of the specular highlight, 0 (matte) to 1 (glossy); ~0.1 for painted surfaces.
    pub specular: f32,
    /// The pattern on the colour; [`Texture::None`] for a flat colour.
    pub texture: Texture,
}

impl Material {
    /// A flat material with the given diffuse colour and a faint highlight (`specular` 0.1).
    pub fn diffuse(color: [f32; 3]) -> Material {
        Material {
            color,
            specular: 0.1,
            texture: Texture::None,
        }
    }

    /// The same material with a texture.
    pub fn with_texture(self, texture: Texture) -> Material {
        Material { texture, ..self }
    }
}

impl Default for Material {
    /// Light grey, faint highlight, no texture.
    fn default() -> Self {
        Material::diffuse([0.7, 0.7, 0.7])
    }
}

/// A procedural pattern that scales a material's colour per pixel around 1 (so the colour stays
/// the pattern's mean), computed in the shader from the surface point in the instance's own frame
/// in metres: it moves with the object and is not stretched when a unit mesh is scaled to size.
/// Modelled on the textures of MuJoCo's kitchen and robosuite's table (metal1.png, marble1.png,
/// wood1.png, white_marble_tile2.png, ceramic.png): low-contrast noise, grain and grout lines.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Texture {
    /// A flat colour.
    #[default]
    None,
    /// Fine low-contrast mottling (+-3 %), as brushed or cast metal.
    Metal,
    /// Soft clouds (+-5 %) with faint darker veins, as polished marble.
    Marble,
    /// Growth-ring grain around an axis along the instance's local `y` (+-6 %), as wood.
    Wood,
    /// Near-uniform glaze with faint speckle (+-2 %), as ceramic.
    Ceramic,
    /// Square tiles of `size_m` in the instance's local `xy` plane, each a shade apart, with dark
    /// grout lines between them, as a tiled floor.
    Tiles {
        /// Tile edge length (m), > 0.
        size_m: f32,
    },
}

impl Texture {
    /// How many pattern codes there are (`code().0` is below this; 0 is none).
    pub(crate) const CODES: u32 = 6;

    /// The shader's code for the pattern and its parameter.
    pub(crate) fn code(self) -> (u32, f32) {
        match self {
            Texture::None => (0, 0.0),
            Texture::Metal => (1, 0.0),
            Texture::Marble => (2, 0.0),
            Texture::Wood => (3, 0.0),
            Texture::Ceramic => (4, 0.0),
            Texture::Tiles { size_m } => (5, size_m),
        }
    }

    /// Why this texture cannot be used, if it cannot.
    pub(crate) fn problem(self) -> Option<String> {
        match self {
            Texture::Tiles { size_m } if !(size_m > 0.0 && size_m.is_finite()) => Some(format!(
                "tile size_m is {size_m}; it must be finite and > 0"
            )),
            _ => None,
        }
    }
}

/// One drawn object: a mesh placed in the world, with its material and segmentation id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instance {
    /// The mesh, as returned by `Renderer::upload_mesh`.
    pub mesh: MeshId,
    /// Local-to-world transform; may scale, also non-uniformly and mirrored (a unit cube scaled
    /// by a box's size is the cheapest box).
    pub world_from_local: Mat4,
    /// Colour and highlight.
    pub material: Material,
    /// The id written to the id target for this instance's pixels. 0 is the background's id: use
    /// it for geometry that never needs a mask (walls, floor).
    pub object_id: u16,
}

impl Instance {
    /// An instance of `mesh` at `world_from_local`.
    pub fn new(
        mesh: MeshId,
        world_from_local: Mat4,
        material: Material,
        object_id: u16,
    ) -> Instance {
        Instance {
            mesh,
            world_from_local,
            material,
            object_id,
        }
    }
}

/// A pinhole camera.
///
/// Convention (OpenGL's): in its own frame the camera sits at the origin and looks along **-Z**;
/// **+X is the image's right** and **+Y the image's up**. Images come back with row 0 at the top,
/// so a point with larger camera-frame Y lands in a smaller row. Pixel (x, y) covers
/// `[x, x+1) x [y, y+1)` with its sample at the centre `(x + 0.5, y + 0.5)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// The camera's pose: camera frame to world frame (rotation and translation only).
    pub world_from_camera: Affine3A,
    /// Vertical field of view in degrees, in (0, 180); the horizontal one follows from the aspect.
    pub fovy_deg: f32,
    /// Distance to the near clip plane in metres (> 0): closer geometry is cut away.
    pub near: f32,
    /// Distance to the far clip plane in metres (> near).
    pub far: f32,
}

impl Camera {
    /// MuJoCo's default camera field of view.
    pub const DEFAULT_FOVY_DEG: f32 = 45.0;
    /// Default near plane: 1 cm, close enough for a wrist camera next to the gripper.
    pub const DEFAULT_NEAR: f32 = 0.01;
    /// Default far plane: 10 m, beyond any table-top scene.
    pub const DEFAULT_FAR: f32 = 10.0;

    /// A camera at `eye` looking at `target`, rolled so that `up` (world frame) points up in the
    /// image, with the default field of view and clip planes. `up` must not be parallel to the
    /// viewing direction.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Camera {
        let back = (eye - target).normalize();
        let right = up.cross(back).normalize();
        let camera_up = back.cross(right);
        Camera {
            world_from_camera: Affine3A::from_cols(
                right.into(),
                camera_up.into(),
                back.into(),
                eye.into(),
            ),
            fovy_deg: Camera::DEFAULT_FOVY_DEG,
            near: Camera::DEFAULT_NEAR,
            far: Camera::DEFAULT_FAR,
        }
    }

    /// The same camera with another vertical field of view.
    pub fn with_fovy_deg(self, fovy_deg: f32) -> Camera {
        Camera { fovy_deg, ..self }
    }

    /// The same camera with other clip planes.
    pub fn with_clip(self, near: f32, far: f32) -> Camera {
        Camera { near, far, ..self }
    }

    /// The camera's position in the world.
    pub fn position(&self) -> Vec3 {
        self.world_from_camera.translation.into()
    }

    /// World to clip space for an image of `width / height` = `aspect`, with reversed depth
    /// (near plane at depth 1, far plane at 0: float depth keeps its precision far away).
    pub fn clip_from_world(&self, aspect: f32) -> Mat4 {
        let focal = 1.0 / (0.5 * self.fovy_deg.to_radians()).tan();
        let depth_scale = self.near / (self.far - self.near);
        let clip_from_camera = Mat4::from_cols(
            Vec4::new(focal / aspect, 0.0, 0.0, 0.0),
            Vec4::new(0.0, focal, 0.0, 0.0),
            Vec4::new(0.0, 0.0, depth_scale, -1.0),
            Vec4::new(0.0, 0.0, self.far * depth_scale, 0.0),
        );
        clip_from_camera * Mat4::from(self.world_from_camera.inverse())
    }

    /// Where a world point lands in a `width` x `height` image, in pixels from the top-left
    /// corner (x right, y down; pixel centres at +0.5), or `None` behind the camera. Points
    /// outside the image give coordinates outside `[0, width] x [0, height]`.
    pub fn project(&self, world_point: Vec3, width: u32, height: u32) -> Option<Vec2> {
        let clip = self.clip_from_world(width as f32 / height as f32) * world_point.extend(1.0);
        if clip.w <= 0.0 {
            return None;
        }
        let ndc = Vec2::new(clip.x, clip.y) / clip.w;
        Some(Vec2::new(
            (ndc.x + 1.0) * 0.5 * width as f32,
            (1.0 - ndc.y) * 0.5 * height as f32,
        ))
    }

    /// Why this camera cannot be used, if it cannot.
    pub(crate) fn problem(&self) -> Option<String> {
        if !(self.fovy_deg > 0.0 && self.fovy_deg < 180.0) {
            return Some(format!(
                "fovy_deg is {}; it must lie in (0, 180)",
                self.fovy_deg
            ));
        }
        if !(self.near > 0.0
            && self.near.is_finite()
            && self.far > self.near
            && self.far.is_finite())
        {
            return Some(format!(
                "clip planes near = {}, far = {}; they need 0 < near < far, both finite",
                self.near, self.far
            ));
        }
        let pose = Mat4::from(self.world_from_camera);
        if !pose.is_finite() {
            return Some("world_from_camera has a non-finite entry".into());
        }
        if pose.determinant().abs() < 1e-12 {
            return Some("world_from_camera is singular (zero scale or collapsed axes)".into());
        }
        None
    }
}

/// How many lights a scene may have (MuJoCo's kitchen needs five: its three directional lights,
/// the hood's spot light and the camera's headlight).
pub const MAX_LIGHTS: usize = 6;

/// Where a light is and how its light spreads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    /// Parallel rays (the sun) arriving from `direction`: the direction from the scene *towards*
    /// the light, world frame; need not be unit length.
    Directional {
        /// Towards the light.
        direction: Vec3,
    },
    /// A directional light shining along the camera's view (MuJoCo's `headlight`): surfaces facing
    /// the camera are the brightest.
    Headlight,
    /// A point light with a cone (OpenGL's and MuJoCo's spot light): intensity times
    /// `cos(angle)^exponent` inside `cutoff_deg` of its axis, 0 outside, divided by
    /// `attenuation[0] + attenuation[1] d + attenuation[2] d^2` at distance `d`.
    Spot {
        /// Where the light is (world frame, m).
        position: Vec3,
        /// The cone's axis, pointing away from the light; need not be unit length.
        direction: Vec3,
        /// Half-angle of the cone in degrees, in (0, 90].
        cutoff_deg: f32,
        /// Falloff towards the cone's edge; 0 for a uniform cone.
        exponent: f32,
        /// Constant, linear and quadratic attenuation; non-negative, not all 0.
        attenuation: [f32; 3],
    },
}

/// One light: its kind and the colours it adds to diffuse and specular reflection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Where it is and how it spreads.
    pub kind: LightKind,
    /// Diffuse colour and strength, each channel 0..1 (MuJoCo's `diffuse`).
    pub diffuse: [f32; 3],
    /// Colour and strength of its highlights, each channel 0..1 (MuJoCo's `specular`); a
    /// material's `specular` weight scales it.
    pub specular: [f32; 3],
}

impl Light {
    /// A directional light from `direction` whose diffuse and specular colours are both `color`.
    pub fn directional(direction: Vec3, color: [f32; 3]) -> Light {
        Light {
            kind: LightKind::Directional { direction },
            diffuse: color,
            specular: color,
        }
    }

    /// Why this light cannot be used, if it cannot.
    fn problem(&self) -> Option<String> {
        let unit = |v: Vec3| v.is_finite() && v.length_squared() >= 1e-12;
        if !self
            .diffuse
            .iter()
            .chain(&self.specular)
            .all(|c| c.is_finite())
        {
            return Some("diffuse and specular colours must be finite".into());
        }
        match self.kind {
            LightKind::Directional { direction } if !unit(direction) => {
                Some(format!("direction {direction} must be finite and non-zero"))
            }
            LightKind::Spot {
                position,
                direction,
                cutoff_deg,
                exponent,
                attenuation,
            } => {
                if !position.is_finite() || !unit(direction) {
                    Some(format!(
                        "spot at {position} along {direction}: the position must be finite and \
                         the direction finite and non-zero"
                    ))
                } else if !(cutoff_deg > 0.0 && cutoff_deg <= 90.0) {
                    Some(format!(
                        "spot cutoff_deg is {cutoff_deg}; it must lie in (0, 90]"
                    ))
                } else if !(exponent >= 0.0 && exponent.is_finite()) {
                    Some(format!(
                        "spot exponent is {exponent}; it must be finite and >= 0"
                    ))
                } else if !attenuation.iter().all(|a| *a >= 0.0 && a.is_finite())
                    || attenuation.iter().sum::<f32>() <= 0.0
                {
                    Some(format!(
                        "spot attenuation is {attenuation:?}; it needs finite terms >= 0, not all 0"
                    ))
                } else {
                    None
                }
            }
            _ => None,
        }
    }
}

/// A scene's lights: uniform ambient light plus up to [`MAX_LIGHTS`] lights, each evaluated at
/// the vertices (Gouraud shading, as MuJoCo's fixed-function OpenGL does):
/// `colour = albedo * L + specular weight * sum specular_i f_i max(n.h_i, 0)^32` with
/// `L = ambient + sum diffuse_i f_i max(n.l_i, 0)` and `f_i` a spot light's cone and
/// attenuation (1 otherwise). On a textured material `L` is clamped to 1 first and the texture's
/// pattern scales `albedo`, as OpenGL's texture modulation does in MuJoCo (measured: robosuite's
/// ceramic table, mean colour 0.975, renders at level 249 under 1.17 of light).
#[derive(Clone, Debug, PartialEq)]
pub struct Lighting {
    /// Ambient light, each channel 0..1: what a surface facing away from every light still gets.
    pub ambient: [f32; 3],
    /// The lights, at most [`MAX_LIGHTS`].
    pub lights: Vec<Light>,
}

impl Default for Lighting {
    /// One directional light from above and slightly in front for a z-up world (Rapier's and
    /// MuJoCo's), strong enough that the faces of a box differ in shade: colour 0.7, ambient 0.3.
    fn default() -> Self {
        Lighting {
            ambient: [0.3; 3],
            lights: vec![Light::directional(Vec3::new(0.3, -0.5, 1.0), [0.7; 3])],
        }
    }
}

impl Lighting {
    /// Why this lighting cannot be used, if it cannot.
    pub(crate) fn problem(&self) -> Option<String> {
        if !self.ambient.iter().all(|c| c.is_finite()) {
            return Some("ambient must be finite".into());
        }
        if self.lights.len() > MAX_LIGHTS {
            return Some(format!(
                "{} lights; a scene may have at most {MAX_LIGHTS}",
                self.lights.len()
            ));
        }
        self.lights.iter().enumerate().find_map(|(index, light)| {
            light
                .problem()
                .map(|reason| format!("light {index}: {reason}"))
        })
    }
}

/// Everything needed to draw one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The objects, drawn with depth testing; order only matters for exactly coplanar surfaces.
    pub instances: Vec<Instance>,
    /// The viewpoint.
    pub camera: Camera,
    /// The lights.
    pub lighting: Lighting,
}

impl Scene {
    /// An empty scene seen from `camera`, with the default lighting.
    pub fn new(camera: Camera) -> Scene {
        Scene {
            instances: Vec::new(),
            camera,
            lighting: Lighting::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_minus_z_at_the_target_with_up_up() {
        let camera = Camera::look_at(Vec3::new(1.0, 2.0, 3.0), Vec3::new(1.0, 2.0, 0.0), Vec3::Y);
        let forward = camera.world_from_camera.transform_vector3(Vec3::NEG_Z);
        let up = camera.world_from_camera.transform_vector3(Vec3::Y);
        assert!((forward - Vec3::NEG_Z).length() < 1e-6);
        assert!((up - Vec3::Y).length() < 1e-6);
        assert_eq!(camera.position(), Vec3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn projection_puts_right_on_the_right_and_up_at_the_top() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::NEG_Z, Vec3::Y);
        let center = camera.project(Vec3::new(0.0, 0.0, -2.0), 84, 84).unwrap();
        assert!((center - Vec2::splat(42.0)).length() < 1e-4, "{center}");
        let right = camera.project(Vec3::new(0.5, 0.0, -2.0), 84, 84).unwrap();
        assert!(right.x > 42.0 && (right.y - 42.0).abs() < 1e-4, "{right}");
        let up = camera.project(Vec3::new(0.0, 0.5, -2.0), 84, 84).unwrap();
        assert!(up.y < 42.0 && (up.x - 42.0).abs() < 1e-4, "{up}");
        assert!(camera.project(Vec3::new(0.0, 0.0, 2.0), 84, 84).is_none());
    }

    #[test]
    fn the_image_edge_is_half_the_field_of_view_away() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::NEG_Z, Vec3::Y).with_fovy_deg(90.0);
        // tan(45 deg) = 1: a point at height d, distance d is on the top edge.
        let top = camera.project(Vec3::new(0.0, 3.0, -3.0), 84, 84).unwrap();
        assert!(top.y.abs() < 1e-4, "{top}");
    }

    #[test]
    fn depth_is_reversed_between_the_clip_planes() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::NEG_Z, Vec3::Y).with_clip(0.1, 5.0);
        let clip_from_world = camera.clip_from_world(1.0);
        let depth = |distance: f32| {
            let clip = clip_from_world * Vec4::new(0.0, 0.0, -distance, 1.0);
            clip.z / clip.w
        };
        assert!((depth(0.1) - 1.0).abs() < 1e-6);
        assert!(depth(5.0).abs() < 1e-6);
        assert!(depth(1.0) > depth(2.0));
    }

    #[test]
    fn bad_cameras_and_lights_are_explained() {
        let camera = Camera::look_at(Vec3::ZERO, Vec3::NEG_Z, Vec3::Y);
        assert!(camera.problem().is_none());
        assert!(
            camera
                .with_fovy_deg(180.0)
                .problem()
                .unwrap()
                .contains("fovy_deg")
        );
        assert!(
            camera
                .with_clip(0.0, 1.0)
                .problem()
                .unwrap()
                .contains("near")
        );
        assert!(
            camera
                .with_clip(1.0, 0.5)
                .problem()
                .unwrap()
                .contains("near")
        );
        let mut lighting = Lighting::default();
        assert!(lighting.problem().is_none());
        lighting.lights[0].kind = LightKind::Directional {
            direction: Vec3::ZERO,
        };
        assert!(lighting.problem().unwrap().contains("light 0: direction"));
        let spot = |cutoff_deg: f32, attenuation: [f32; 3]| Light {
            kind: LightKind::Spot {
                position: Vec3::Z,
                direction: Vec3::NEG_Z,
                cutoff_deg,
                exponent: 25.0,
                attenuation,
            },
            diffuse: [0.7; 3],
            specular: [0.3; 3],
        };
        let lights = |lights: Vec<Light>| Lighting {
            ambient: [0.1; 3],
            lights,
        };
        assert!(lights(vec![spot(75.0, [0.05; 3])]).problem().is_none());
        assert!(
            lights(vec![spot(120.0, [0.05; 3])])
                .problem()
                .unwrap()
                .contains("cutoff_deg")
        );
        assert!(
            lights(vec![spot(75.0, [0.0; 3])])
                .problem()
                .unwrap()
                .contains("attenuation")
        );
        let too_many = lights(vec![Light::directional(Vec3::Z, [0.1; 3]); MAX_LIGHTS + 1]);
        assert!(too_many.problem().unwrap().contains("at most"));
        assert!(
            Texture::Tiles { size_m: 0.0 }
                .problem()
                .unwrap()
                .contains("size_m")
        );
        assert!(Texture::Tiles { size_m: 0.1 }.problem().is_none());
    }
}
