//! What envs fill each step: instances of uploaded meshes, a camera and a light.

use glam::{Affine3A, Mat4, Vec2, Vec3, Vec4};

use crate::mesh::MeshId;

/// How a surface reflects light: a diffuse colour plus a small Blinn-Phong highlight in the
/// light's colour. Lighting is evaluated at the vertices and interpolated (Gouraud shading, like
/// the fixed-function OpenGL MuJoCo renders with).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse colour, each channel 0..1: the pixel value of a surface facing a light of colour
    /// 1 - ambient, before the highlight. Written to the image as is, without a gamma curve (as
    /// MuJoCo's `rgba`), so colours can be copied from MJCF files.
    pub color: [f32; 3],
    /// Weight of the specular highlight, 0 (matte) to 1 (glossy); ~0.1 for painted surfaces.
    pub specular: f32,
}

impl Material {
    /// A material with the given diffuse colour and a faint highlight (`specular` 0.1).
    pub fn diffuse(color: [f32; 3]) -> Material {
        Material {
            color,
            specular: 0.1,
        }
    }
}

impl Default for Material {
    /// Light grey, faint highlight.
    fn default() -> Self {
        Material::diffuse([0.7, 0.7, 0.7])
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

/// A directional light (the sun: parallel rays) plus uniform ambient light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Direction from the scene *towards* the light, world frame; need not be unit length.
    pub direction: Vec3,
    /// Colour and strength of the directional light, each channel 0..1.
    pub color: [f32; 3],
    /// Strength of the ambient light, 0..1: what a surface facing away from the light still gets.
    pub ambient: f32,
}

impl Default for Light {
    /// Light from above and slightly in front for a z-up world (Rapier's and MuJoCo's), strong
    /// enough that the faces of a box differ in shade: colour 0.7, ambient 0.3.
    fn default() -> Self {
        Light {
            direction: Vec3::new(0.3, -0.5, 1.0),
            color: [0.7, 0.7, 0.7],
            ambient: 0.3,
        }
    }
}

impl Light {
    /// Why this light cannot be used, if it cannot.
    pub(crate) fn problem(&self) -> Option<String> {
        if !self.direction.is_finite() || self.direction.length_squared() < 1e-12 {
            return Some(format!(
                "direction {} must be finite and non-zero",
                self.direction
            ));
        }
        if !self.color.iter().all(|c| c.is_finite()) || !self.ambient.is_finite() {
            return Some("color and ambient must be finite".into());
        }
        None
    }
}

/// Everything needed to draw one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The objects, drawn with depth testing; order only matters for exactly coplanar surfaces.
    pub instances: Vec<Instance>,
    /// The viewpoint.
    pub camera: Camera,
    /// The lighting.
    pub light: Light,
}

impl Scene {
    /// An empty scene seen from `camera`, with the default light.
    pub fn new(camera: Camera) -> Scene {
        Scene {
            instances: Vec::new(),
            camera,
            light: Light::default(),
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
        let light = Light {
            direction: Vec3::ZERO,
            ..Light::default()
        };
        assert!(light.problem().unwrap().contains("direction"));
        assert!(Light::default().problem().is_none());
    }
}
