//! `World`: the Rapier state of one env plus what the renderer needs to draw it.
//!
//! A task builds one template `World` and every reset clones it, so an episode always starts from
//! bit-identical physics state (the determinism the tests check) and no convex hull is rebuilt.

use cde_render::{Light, LightKind, Lighting, Texture};
use glam::{Affine3A, Quat, Vec3};
use rapier3d::prelude::*;

/// Collision groups: the robot touches the scene and the free objects; scene parts never touch each
/// other (kitchen geoms have `contype=0 conaffinity=1` [RPL-assets, GR-xml]); the free objects (the
/// Lift cube, the kitchen's kettle) touch both.
pub(crate) mod groups {
    use rapier3d::prelude::{Group, InteractionGroups, InteractionTestMode};

    const ROBOT: Group = Group::GROUP_1;
    const SCENE: Group = Group::GROUP_2;
    const CUBE: Group = Group::GROUP_3;

    /// Arm links, hand and fingers.
    pub const ROBOT_PARTS: InteractionGroups =
        InteractionGroups::new(ROBOT, SCENE.union(CUBE), InteractionTestMode::And);
    /// Fixed furniture and articulated kitchen parts.
    pub const SCENE_PARTS: InteractionGroups =
        InteractionGroups::new(SCENE, ROBOT.union(CUBE), InteractionTestMode::And);
    /// Free objects (the Lift cube, the kitchen's kettle).
    pub const FREE_OBJECTS: InteractionGroups =
        InteractionGroups::new(CUBE, ROBOT.union(SCENE), InteractionTestMode::And);
}

/// A primitive shape, in the shape's own frame. Capsules and cylinders run along local `+Y`
/// (Rapier's and the renderer's convention).
#[derive(Clone, Debug, PartialEq)]
pub enum Geometry {
    /// Box with half-extents (m).
    Cuboid {
        /// Half-extents (m).
        half_extents: Vec3,
    },
    /// Capsule along `+Y` (m).
    Capsule {
        /// Half-length of the segment (m).
        half_height: f32,
        /// Radius (m).
        radius: f32,
    },
    /// Cylinder along `+Y` (m).
    Cylinder {
        /// Half-height (m).
        half_height: f32,
        /// Radius (m).
        radius: f32,
    },
    /// The convex hull of points (m): at least 4, not all in one plane.
    ConvexHull {
        /// The points, in the shape's frame (m).
        points: Vec<Vec3>,
    },
}

impl Geometry {
    /// A box from half-extents.
    pub fn cuboid(hx: f32, hy: f32, hz: f32) -> Self {
        Geometry::Cuboid {
            half_extents: Vec3::new(hx, hy, hz),
        }
    }

    /// The Rapier collider shape of the same geometry.
    ///
    /// # Panics
    /// For a [`Geometry::ConvexHull`] of degenerate points (fewer than 4, or all in one plane):
    /// the scenes' hulls are constants of this crate.
    pub fn collider(&self) -> ColliderBuilder {
        match *self {
            Geometry::Cuboid { half_extents } => {
                ColliderBuilder::cuboid(half_extents.x, half_extents.y, half_extents.z)
            }
            Geometry::Capsule {
                half_height,
                radius,
            } => ColliderBuilder::capsule_y(half_height, radius),
            Geometry::Cylinder {
                half_height,
                radius,
            } => ColliderBuilder::cylinder(half_height, radius),
            Geometry::ConvexHull { ref points } => ColliderBuilder::convex_hull(points)
                .expect("a convex hull of at least 4 points not in one plane"),
        }
    }
}

/// Surface colour of a visual (linear RGB), its specular strength and its texture (drawn only
/// with `render_quality = "textured"`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Paint {
    /// Linear RGB in 0..1; with a texture, the texture image's mean colour.
    pub color: [f32; 3],
    /// Specular strength in 0..1.
    pub specular: f32,
    /// The procedural pattern standing in for the reference's texture image.
    pub texture: Texture,
}

impl Paint {
    /// A matte colour.
    pub const fn matte(r: f32, g: f32, b: f32) -> Self {
        Paint {
            color: [r, g, b],
            specular: 0.05,
            texture: Texture::None,
        }
    }

    /// A shiny colour.
    pub const fn glossy(r: f32, g: f32, b: f32) -> Self {
        Paint {
            color: [r, g, b],
            specular: 0.5,
            texture: Texture::None,
        }
    }

    /// The same paint with a texture.
    pub const fn with_texture(self, texture: Texture) -> Self {
        Paint {
            color: self.color,
            specular: self.specular,
            texture,
        }
    }
}

/// MuJoCo's lighting for a model with `lights`: its default headlight (`visual/headlight`: ambient
/// 0.1, diffuse 0.4, specular 0.5, shining along the camera's view; neither the kitchen nor
/// robosuite changes it) plus the model's lights, whose own ambient is 0 in both.
pub(crate) fn mujoco_lighting(lights: impl IntoIterator<Item = Light>) -> Lighting {
    let headlight = Light {
        kind: LightKind::Headlight,
        diffuse: [0.4; 3],
        specular: [0.5; 3],
    };
    Lighting {
        ambient: [0.1; 3],
        lights: std::iter::once(headlight).chain(lights).collect(),
    }
}

/// A MuJoCo directional light shining along `dir` (the MJCF attribute, away from the light).
pub(crate) fn mujoco_directional(dir: Vec3, diffuse: f32, specular: f32) -> Light {
    Light {
        kind: LightKind::Directional { direction: -dir },
        diffuse: [diffuse; 3],
        specular: [specular; 3],
    }
}

/// One drawable part: a geometry attached to a rigid body.
#[derive(Clone, Debug, PartialEq)]
pub struct Visual {
    /// The body it moves with.
    pub body: RigidBodyHandle,
    /// Pose of the geometry in the body frame.
    pub body_from_shape: Affine3A,
    /// Index into [`World::geometries`].
    pub geometry: usize,
    /// Uniform scale applied on top of the geometry (the Lift cube's random size).
    pub scale: f32,
    /// Colour.
    pub paint: Paint,
    /// Object id written to the id buffer (0 = background); concept masks select ids.
    pub object_id: u16,
}

/// Object ids written to the id buffer; concept masks select them. 0 is the background.
pub mod object_ids {
    /// The arm, hand and fingers.
    pub const ROBOT: u16 = 1;
    /// Floors, counters, cabinets, table: what no concept refers to.
    pub const FURNITURE: u16 = 2;
    /// Microwave shell, the stove body (oven, its window and handles), the knobs no task turns.
    pub const APPLIANCE: u16 = 3;
    /// Microwave door panel (body `microdoorroot`, without the handle).
    pub const MICROWAVE_DOOR: u16 = 4;
    /// Microwave door handle: the bar and its two standoffs.
    pub const MICROWAVE_HANDLE: u16 = 5;
    /// Knob 4, top burner.
    pub const KNOB_TOP: u16 = 6;
    /// Knob 2, bottom burner.
    pub const KNOB_BOTTOM: u16 = 7;
    /// Light-switch lever and its base plate.
    pub const LIGHT_SWITCH: u16 = 8;
    /// Slide-cabinet door panel (body `slidelink`, without the handle).
    pub const SLIDE_DOOR: u16 = 9;
    /// Slide-cabinet handle: the bar and its two standoffs.
    pub const SLIDE_HANDLE: u16 = 10;
    /// The Lift cube.
    pub const CUBE: u16 = 11;
    /// The kitchen's kettle (body `kettle` and its child `kettleroot` [GR-xml]): pot, handle, posts,
    /// spout, lid. No task's concept object; a mask source may ask for it.
    pub const KETTLE: u16 = 12;
    /// The stove's hood (body `hoodroot` [GR-xml oven_chain.xml]), whose front carries the knobs
    /// and the light switch. No task's concept object, like every id below.
    pub const STOVE_HOOD: u16 = 13;
    /// The four burners on the stove top (`Burner 1`..`4`: their plates and metal rims).
    pub const BURNERS: u16 = 14;
    /// The light block under the hood (body `lightblock_hinge`).
    pub const LIGHT_BLOCK: u16 = 15;
    /// The sink's basin, right of the stove (its walls and floor [GR-xml counters_chain.xml]).
    pub const SINK: u16 = 16;
    /// The faucet behind the sink.
    pub const FAUCET: u16 = 17;
    /// The back wall and the side wall with their white backsplashes [GR-xml backwall_chain.xml].
    pub const WALLS: u16 = 18;
}

/// The physics state of one env and its visuals.
pub struct World {
    pub(crate) bodies: RigidBodySet,
    pub(crate) colliders: ColliderSet,
    pub(crate) impulse_joints: ImpulseJointSet,
    pub(crate) multibody_joints: MultibodyJointSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd_solver: CCDSolver,
    soft_bodies: SoftBodySet,
    /// Scratch memory of the stepper only; a clone gets a fresh one.
    pipeline: PhysicsPipeline,
    pub(crate) integration: IntegrationParameters,
    gravity: Vec3,
    /// Distinct shapes; [`Visual::geometry`] indexes this list (one renderer mesh each).
    pub(crate) geometries: Vec<Geometry>,
    pub(crate) visuals: Vec<Visual>,
    /// The reference scene's lights, used with `render_quality = "textured"` (the flat look keeps
    /// [`Lighting::default`]).
    pub(crate) lighting: Lighting,
}

impl Clone for World {
    fn clone(&self) -> Self {
        World {
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            ccd_solver: self.ccd_solver.clone(),
            soft_bodies: self.soft_bodies.clone(),
            pipeline: PhysicsPipeline::new(),
            integration: self.integration,
            gravity: self.gravity,
            geometries: self.geometries.clone(),
            visuals: self.visuals.clone(),
            lighting: self.lighting.clone(),
        }
    }
}

/// Contacts between moving bodies: a 240 Hz spring at damping ratio 1 instead of Rapier's 30 Hz at
/// 10, which let Lift's fingers (20 N each) sink 10.3 mm into the 73 g cube of the scripted grasp
/// and then eject it at ~1 m/s (a training episode's cube flew off the table). Measured on that
/// grasp (`the_fingers_hold_the_cube_without_sinking_into_it`): 30 Hz/10 10.3 mm, 120 Hz/1
/// 3.2 mm, 240 Hz/1 2.45 mm, 1000 Hz/0.5 2.3 mm; robosuite's Lift in MuJoCo holds its cube
/// 0.45-0.92 mm deep (contact `dist`).
const CONTACT_SOFTNESS: SpringCoefficients<f32> = SpringCoefficients { natural_frequency: 240.0, damping_ratio: 1.0 };

impl World {
    /// An empty world with gravity along world `-z` (the kitchen and Lift are `z`-up).
    pub fn new(dt_s: f32, solver_iterations: usize) -> Self {
        let integration = IntegrationParameters {
            dt: dt_s,
            num_solver_iterations: solver_iterations,
            contact_softness: CONTACT_SOFTNESS,
            ..IntegrationParameters::default()
        };
        World {
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            ccd_solver: CCDSolver::new(),
            soft_bodies: SoftBodySet::new(),
            pipeline: PhysicsPipeline::new(),
            integration,
            gravity: Vec3::new(0.0, 0.0, -9.81),
            geometries: Vec::new(),
            visuals: Vec::new(),
            lighting: Lighting::default(),
        }
    }

    /// The deepest penetration (m, positive) among the contact points of two colliders, if their
    /// contact manifolds have any.
    #[cfg(test)]
    pub(crate) fn penetration(&self, a: ColliderHandle, b: ColliderHandle) -> Option<f32> {
        let pair = self.narrow_phase.contact_pair(a, b)?;
        pair.manifolds().iter().flat_map(|m| m.points.iter()).map(|p| -p.dist).reduce(f32::max)
    }

    /// Advances the physics by one step of `dt`.
    pub fn step(&mut self) {
        self.pipeline.step(
            self.gravity,
            &self.integration,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd_solver,
            &(),
            &(),
        );
    }

    /// True when any body pose or velocity went non-finite or Rapier quarantined something: the
    /// simulation has blown up and the episode must end.
    pub fn is_blown_up(&self) -> bool {
        if !self.pipeline.quarantine().bodies().is_empty()
            || !self.pipeline.quarantine().colliders().is_empty()
        {
            return true;
        }
        self.bodies.iter().any(|(_, rb)| {
            let pos = rb.position();
            !(pos.translation.is_finite()
                && pos.rotation.is_finite()
                && rb.linvel().is_finite()
                && rb.angvel().is_finite())
        })
    }

    /// Whether two colliders touch: the narrow phase of the last step holds an active contact
    /// between them.
    pub fn is_touching(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        self.narrow_phase
            .contact_pair(a, b)
            .is_some_and(|pair| pair.has_any_active_contact())
    }

    /// Inserts a body.
    pub fn add_body(&mut self, body: impl Into<RigidBody>) -> RigidBodyHandle {
        self.bodies.insert(body)
    }

    /// Registers a geometry (deduplicated) and returns its index.
    fn geometry_index(&mut self, geometry: &Geometry) -> usize {
        match self.geometries.iter().position(|g| g == geometry) {
            Some(i) => i,
            None => {
                self.geometries.push(geometry.clone());
                self.geometries.len() - 1
            }
        }
    }

    /// Adds a visual-only part.
    pub fn add_visual(
        &mut self,
        body: RigidBodyHandle,
        body_from_shape: Affine3A,
        geometry: &Geometry,
        paint: Paint,
        object_id: u16,
    ) {
        let geometry = self.geometry_index(geometry);
        self.visuals.push(Visual {
            body,
            body_from_shape,
            geometry,
            scale: 1.0,
            paint,
            object_id,
        });
    }

    /// Adds a part that both collides and is drawn; returns the collider.
    pub fn add_part(&mut self, body: RigidBodyHandle, part: Part) -> ColliderHandle {
        let (translation, rotation) = (part.position, part.rotation);
        let collider = part
            .geometry
            .collider()
            .position(Pose::from_parts(translation, rotation))
            .collision_groups(part.groups)
            .friction(part.friction)
            .density(0.0)
            .mass(part.mass_kg)
            .build();
        let handle = self
            .colliders
            .insert_with_parent(collider, body, &mut self.bodies);
        if let Some(paint) = part.paint {
            self.add_visual(
                body,
                Affine3A::from_rotation_translation(rotation, translation),
                &part.geometry,
                paint,
                part.object_id,
            );
        }
        handle
    }

    /// The body the first visual with `object_id` is drawn on (tests and the randomisation find
    /// the kettle by it).
    pub(crate) fn body_of(&self, object_id: u16) -> Option<RigidBodyHandle> {
        self.visuals.iter().find(|v| v.object_id == object_id).map(|v| v.body)
    }

    /// World pose of a body.
    pub fn body_pose(&self, body: RigidBodyHandle) -> Pose {
        *self.bodies[body].position()
    }
}

/// A collider plus its visual, attached to a body by [`World::add_part`].
#[derive(Clone, Debug)]
pub struct Part {
    /// Shape.
    pub geometry: Geometry,
    /// Position in the body frame (m).
    pub position: Vec3,
    /// Orientation in the body frame.
    pub rotation: Quat,
    /// Mass (kg); 0 for parts of fixed bodies.
    pub mass_kg: f32,
    /// Coulomb friction coefficient.
    pub friction: f32,
    /// Collision groups.
    pub groups: InteractionGroups,
    /// Drawn with this paint, or invisible (`None`).
    pub paint: Option<Paint>,
    /// Object id for the id buffer.
    pub object_id: u16,
}

impl Part {
    /// A scene part (furniture group, friction 1, massless, drawn).
    pub fn scene(geometry: Geometry, position: Vec3, paint: Paint, object_id: u16) -> Self {
        Part {
            geometry,
            position,
            rotation: Quat::IDENTITY,
            mass_kg: 0.0,
            friction: 1.0,
            groups: groups::SCENE_PARTS,
            paint: Some(paint),
            object_id,
        }
    }

    /// Sets the orientation in the body frame.
    pub fn rotated(mut self, rotation: Quat) -> Self {
        self.rotation = rotation;
        self
    }

    /// Sets the mass.
    pub fn with_mass(mut self, mass_kg: f32) -> Self {
        self.mass_kg = mass_kg;
        self
    }
}

/// Converts a Rapier pose to a glam affine transform.
pub fn pose_to_affine(pose: &Pose) -> Affine3A {
    Affine3A::from_rotation_translation(pose.rotation, pose.translation)
}
