//! The Franka Panda in Rapier: one reduced-coordinate multibody rooted at a fixed base, seven
//! revolute joints with the real limits and link offsets, two prismatic fingers (0-4 cm each),
//! capsule/box collision shapes that follow the arm's volume, and the same primitives as visuals
//! (the fingers drawn as the Panda's finger mesh, at the kitchen's 1.75 scale there: [`FingerVisual`]).
//!
//! Why a multibody: joints cannot drift apart under contact (doors and knobs push back on the
//! hand), larger physics steps stay stable, and Rapier's own guide recommends reduced coordinates
//! for robots. The base is a fixed body (a kinematic multibody root cannot be driven: rapier3d
//! 0.36 `multibody.rs`, `update_rigid_bodies_internal`). Gravity is switched off on the arm's
//! links, as the real Panda's controller compensates gravity; payloads (the cube) still weigh on
//! the servos.

use glam::{Affine3A, DAffine3, DQuat, DVec3, Quat, Vec3};
use rapier3d::prelude::*;

use crate::config::{ArmConfig, FingerVisual};
use crate::kinematics::{
    ARM_DOF, JOINT_LOWER_RAD, JOINT_TORQUE_MAX_NM, JOINT_UPPER_RAD, PandaKinematics,
    dh_parent_from_joint_frame, link7_from_hand,
};
use crate::world::{Geometry, Paint, Part, World, groups, object_ids};

/// Finger slide range (m, each finger) [RPL-franka chain0, RS14 panda_gripper.xml].
pub const FINGER_MAX_M: f32 = 0.04;
/// Finger joints sit this far along the hand's `z` from the hand frame (m) (Panda hand geometry).
const FINGER_BASE_M: f32 = 0.0584;
/// Finger box half-extents (m): 2.1 cm wide, 1.3 cm thick, 5.2 cm long.
const FINGER_HALF_M: Vec3 = Vec3::new(0.0105, 0.0065, 0.026);
/// The Panda finger's collision mesh (`collision/finger.stl`, 18 vertices, unscaled) in the
/// left finger's frame (m): `x` across the finger, `y` away from the gripping face, `z` along it
/// [GR-xml franka_assets/meshes, as MuJoCo 3.3.7 compiles it]. The right finger is the same
/// turned half a turn about `z` (its geom quat `0 0 0 1`).
const FINGER_MESH_M: [[f32; 3]; 18] = [
    [0.01036, 0.02640, 0.00015],
    [0.01045, 0.00258, 0.00015],
    [-0.01039, 0.00253, 0.00013],
    [-0.01048, 0.01610, 0.01899],
    [-0.01040, 0.02631, 0.00017],
    [-0.01039, 0.02522, 0.01919],
    [-0.00873, -0.00002, 0.03616],
    [0.01040, 0.02525, 0.01904],
    [0.00584, 0.01427, 0.05380],
    [0.00862, 0.01399, 0.05133],
    [0.01049, 0.01510, 0.01844],
    [0.00869, -0.00013, 0.05017],
    [-0.00862, -0.00006, 0.05095],
    [-0.00548, -0.00009, 0.05372],
    [-0.00528, 0.01429, 0.05385],
    [-0.00778, 0.01422, 0.05237],
    [-0.00884, 0.01392, 0.05059],
    [0.00614, -0.00002, 0.05358],
];
/// Finger pad friction (robosuite pads use 2).
const FINGER_FRICTION: f32 = 2.0;
/// Link masses (kg), link 0..7, then hand [RPL-franka].
const LINK_MASS_KG: [f32; 8] = [2.91, 2.71, 2.73, 2.04, 2.08, 3.00, 1.32, 0.2];
const HAND_MASS_KG: f32 = 0.82;
const FINGER_MASS_KG: f32 = 0.1;
/// Passive joint damping (N m s/rad): robosuite's 0.1 (j1-5) / 0.01 (j6-7) [RS14 robot.xml].
const JOINT_DAMPING: [f32; ARM_DOF] = [0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01];
/// Reflected rotor inertia per joint (kg m^2); small values steady the light wrist links.
const JOINT_ARMATURE: [f32; ARM_DOF] = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05];
/// Finger damping and armature (robosuite: damping 100 is for its MuJoCo servo; ours is a PD
/// motor, so a light passive damping suffices).
const FINGER_DAMPING: f32 = 1.0;
const FINGER_ARMATURE: f32 = 0.01;

const WHITE: Paint = Paint::glossy(0.92, 0.92, 0.92);
const GREY: Paint = Paint::matte(0.25, 0.25, 0.27);
/// The pads' paint; the kitchen's finger meshes are the arm's white (`panda_viz`, rgba 0.95 0.99
/// 0.92, as the hand) [GR-xml franka_assets/assets.xml].
const FINGER_PAINT: Paint = Paint::matte(0.15, 0.15, 0.16);

/// A capsule segment `(from, to, radius)` in a link's frame.
type Segment = ([f32; 3], [f32; 3], f32);

/// Collision and visual volume of links 1..7, as capsules in each link's DH frame. The Panda's
/// links are round housings around each joint axis joined by tubes; these segments follow that
/// shape to about a centimetre.
const LINK_SEGMENTS: [&[Segment]; ARM_DOF] = [
    // Link 1: the shoulder column and the joint-2 housing (joint 2 turns about link 1's y).
    &[
        ([0.0, 0.0, -0.19], [0.0, 0.0, -0.05], 0.06),
        ([0.0, -0.07, 0.0], [0.0, 0.07, 0.0], 0.06),
    ],
    // Link 2: the joint-2 housing and the upper arm towards link 3 (along -y).
    &[
        ([0.0, 0.0, -0.06], [0.0, 0.0, 0.06], 0.06),
        ([0.0, -0.06, 0.0], [0.0, -0.20, 0.0], 0.06),
    ],
    // Link 3: the upper arm's end and the elbow offset.
    &[
        ([0.0, 0.0, -0.12], [0.0, 0.0, -0.02], 0.06),
        ([0.0, 0.0, 0.0], [0.0825, 0.0, 0.0], 0.055),
    ],
    // Link 4: the elbow housing and the start of the forearm.
    &[
        ([0.0, 0.0, -0.06], [0.0, 0.0, 0.06], 0.06),
        ([0.0, 0.0, 0.0], [-0.0825, 0.08, 0.0], 0.055),
    ],
    // Link 5: the forearm (its z axis runs from the elbow to the wrist).
    &[
        ([0.0, 0.0, -0.30], [0.0, 0.0, -0.06], 0.05),
        ([0.0, -0.05, -0.02], [0.0, 0.05, -0.02], 0.05),
    ],
    // Link 6: the wrist housing and the offset to link 7.
    &[
        ([0.0, 0.0, -0.05], [0.0, 0.0, 0.05], 0.055),
        ([0.0, 0.0, 0.0], [0.088, 0.0, 0.0], 0.045),
    ],
    // Link 7: the flange.
    &[([0.0, 0.0, -0.03], [0.0, 0.0, 0.08], 0.045)],
];

/// The rotation that takes a joint's `x` axis (Rapier's free axis) onto `axis`.
fn align_x_to(axis: Vec3) -> Quat {
    Quat::from_rotation_arc(Vec3::X, axis.normalize())
}

/// A capsule from `a` to `b` as a (geometry, position, rotation) triple.
pub(crate) fn capsule_between(a: Vec3, b: Vec3, radius: f32) -> (Geometry, Vec3, Quat) {
    let d = b - a;
    let rotation = Quat::from_rotation_arc(Vec3::Y, d.normalize());
    (
        Geometry::Capsule {
            half_height: 0.5 * d.length(),
            radius,
        },
        0.5 * (a + b),
        rotation,
    )
}

fn to_f32_pose(t: &DAffine3) -> Pose {
    let rotation = DQuat::from_mat3(&t.matrix3).as_quat().normalize();
    Pose::from_parts(t.translation.as_vec3(), rotation)
}

/// One joint of a multibody, addressed by handle; reads and drives its single coordinate.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Joint1 {
    pub handle: MultibodyJointHandle,
    pub axis: JointAxis,
}

impl Joint1 {
    /// Coordinate index inside `MultibodyJoint::coords` (linear axes first, then angular).
    fn coord_index(&self) -> usize {
        self.axis as usize
    }

    /// Current coordinate (rad or m).
    pub fn position(&self, world: &World) -> f32 {
        let (mb, link) = world
            .multibody_joints
            .get(self.handle)
            .expect("joint handles of a built world stay valid");
        mb.link(link).expect("link of a valid joint").joint.coords()[self.coord_index()]
    }

    /// Passive dynamics of the degree of freedom (MuJoCo's damping, frictionloss, armature).
    pub fn set_dynamics(&self, world: &mut World, damping: f32, friction: f32, armature: f32) {
        let (mb, link) = world
            .multibody_joints
            .get_mut(self.handle)
            .expect("joint handles of a built world stay valid");
        let dof = mb.link(link).expect("link of a valid joint").assembly_id();
        mb.damping_mut()[dof] = damping;
        mb.frictions_mut()[dof] = friction;
        mb.armature_mut()[dof] = armature;
    }

    /// Drives the coordinate towards `target` with an implicit PD motor.
    pub fn set_motor(
        &self,
        world: &mut World,
        target: f32,
        target_velocity: f32,
        stiffness: f32,
        damping: f32,
    ) {
        let (mb, link) = world
            .multibody_joints
            .get_mut(self.handle)
            .expect("joint handles of a built world stay valid");
        let data = &mut mb.link_mut(link).expect("link of a valid joint").joint.data;
        data.set_motor(self.axis, target, target_velocity, stiffness, damping);
    }

    /// Motor model and force cap.
    pub fn configure_motor(&self, world: &mut World, model: MotorModel, max_force: f32) {
        let (mb, link) = world
            .multibody_joints
            .get_mut(self.handle)
            .expect("joint handles of a built world stay valid");
        let data = &mut mb.link_mut(link).expect("link of a valid joint").joint.data;
        data.set_motor_model(self.axis, model);
        data.set_motor_max_force(self.axis, max_force);
    }
}

/// Sets the coordinates of several joints of one multibody at once, zeroes its velocities, and
/// moves the bodies there.
pub(crate) fn set_joint_positions(world: &mut World, joints: &[Joint1], values: &[f32]) {
    assert_eq!(joints.len(), values.len(), "one value per joint");
    let Some(first) = joints.first() else { return };
    let links: Vec<usize> = joints
        .iter()
        .map(|j| {
            world
                .multibody_joints
                .get(j.handle)
                .expect("joint handles of a built world stay valid")
                .1
        })
        .collect();
    let World {
        bodies,
        multibody_joints,
        ..
    } = world;
    let (mb, _) = multibody_joints
        .get_mut(first.handle)
        .expect("joint handles of a built world stay valid");
    let mut displacement = vec![0.0; mb.ndofs()];
    for ((joint, value), link) in joints.iter().zip(values).zip(&links) {
        let l = mb.link(*link).expect("link of a valid joint");
        displacement[l.assembly_id()] = value - l.joint.coords()[joint.coord_index()];
    }
    mb.apply_displacements(&displacement);
    mb.generalized_velocity_mut().fill(0.0);
    mb.forward_kinematics(bodies, true);
    mb.update_rigid_bodies(bodies, true);
    for link in mb.links() {
        if let Some(rb) = bodies.get_mut(link.rigid_body_handle()) {
            rb.set_linvel(Vec3::ZERO, true);
            rb.set_angvel(Vec3::ZERO, true);
        }
    }
}

/// A 1-DoF articulation (door, knob, switch, drawer): a fixed anchor body and a moving body
/// joined by a multibody joint whose coordinate 0 is the pose the moving body was built at.
pub(crate) fn articulate(
    world: &mut World,
    anchor: RigidBodyHandle,
    moving: RigidBodyHandle,
    axis_in_anchor: Vec3,
    kind: JointKind,
    limits: [f32; 2],
) -> Joint1 {
    let locked = match kind {
        JointKind::Revolute => JointAxesMask::LOCKED_REVOLUTE_AXES,
        JointKind::Prismatic => JointAxesMask::LOCKED_PRISMATIC_AXES,
    };
    let axis = match kind {
        JointKind::Revolute => JointAxis::AngX,
        JointKind::Prismatic => JointAxis::LinX,
    };
    // Both frames are the anchor's frame at coordinate 0, turned so that x is the axis.
    let anchor_pose = world.body_pose(anchor);
    let moving_pose = world.body_pose(moving);
    let frame1 = Pose::from_rotation(align_x_to(axis_in_anchor));
    let frame2 = moving_pose.inverse() * anchor_pose * frame1;
    let joint = GenericJointBuilder::new(locked)
        .local_frame1(frame1)
        .local_frame2(frame2)
        .limits(axis, limits)
        .build();
    let handle = world
        .multibody_joints
        .insert(anchor, moving, joint, true)
        .expect("a moving body joins one articulation only");
    Joint1 { handle, axis }
}

/// Revolute or prismatic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum JointKind {
    Revolute,
    Prismatic,
}

/// The built Panda: its bodies and joints inside a [`World`].
#[derive(Clone, Debug)]
pub struct Franka {
    /// Kinematics of the same chain, for the controller and the camera.
    pub kinematics: PandaKinematics,
    pub(crate) links: [RigidBodyHandle; ARM_DOF],
    pub(crate) joints: [Joint1; ARM_DOF],
    pub(crate) finger_joints: [Joint1; 2],
    /// The fingers' pad colliders, `+y` finger first (for grasp tests).
    pub(crate) finger_colliders: [ColliderHandle; 2],
    servo_stiffness: f32,
    servo_damping: f32,
    finger_force_n: f32,
}

impl Franka {
    /// Builds the arm with link 0 at `base` and puts it at `q` with the fingers at `finger_m`,
    /// the fingers drawn as `finger_visual` says.
    pub fn build(
        world: &mut World,
        base: DAffine3,
        tcp_offset_m: f64,
        arm: &ArmConfig,
        finger_visual: FingerVisual,
        q: &[f64; ARM_DOF],
        finger_m: f32,
    ) -> Franka {
        let kinematics = PandaKinematics { base, tcp_offset_m };
        let zero = kinematics.forward(&[0.0; ARM_DOF]);

        let base_body = world.add_body(RigidBodyBuilder::fixed().pose(to_f32_pose(&base)));
        let base_geometry = Geometry::Cylinder {
            half_height: 0.07,
            radius: 0.09,
        };
        world.add_visual(
            base_body,
            Affine3A::from_rotation_translation(
                Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
                Vec3::new(-0.04, 0.0, 0.07),
            ),
            &base_geometry,
            WHITE,
            object_ids::ROBOT,
        );

        let mut links = [base_body; ARM_DOF];
        let mut joints = Vec::with_capacity(ARM_DOF);
        let mut parent = base_body;
        for i in 0..ARM_DOF {
            let body = world.add_body(
                RigidBodyBuilder::dynamic()
                    .pose(to_f32_pose(&zero.links[i]))
                    .gravity_scale(0.0)
                    .can_sleep(false),
            );
            let segments = LINK_SEGMENTS[i];
            for (k, &(a, b, r)) in segments.iter().enumerate() {
                let (geometry, position, rotation) =
                    capsule_between(Vec3::from(a), Vec3::from(b), r);
                let paint = if k == 0 { WHITE } else { GREY };
                world.add_part(
                    body,
                    Part {
                        geometry,
                        position,
                        rotation,
                        mass_kg: LINK_MASS_KG[i + 1] / segments.len() as f32,
                        friction: 1.0,
                        groups: groups::ROBOT_PARTS,
                        paint: Some(paint),
                        object_id: object_ids::ROBOT,
                    },
                );
            }
            let frame1 = to_f32_pose(&dh_parent_from_joint_frame(i))
                * Pose::from_rotation(align_x_to(Vec3::Z));
            let frame2 = Pose::from_rotation(align_x_to(Vec3::Z));
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .limits(
                    JointAxis::AngX,
                    [JOINT_LOWER_RAD[i] as f32, JOINT_UPPER_RAD[i] as f32],
                )
                .build();
            let handle = world
                .multibody_joints
                .insert(parent, body, joint, true)
                .expect("the arm is a tree");
            joints.push(Joint1 {
                handle,
                axis: JointAxis::AngX,
            });
            links[i] = body;
            parent = body;
        }
        let link7 = links[ARM_DOF - 1];

        // The hand rides on link 7: a 20 cm wide housing and, narrower, the finger guides.
        let hand = link7_from_hand();
        let hand_rot = DQuat::from_mat3(&hand.matrix3).as_quat();
        let hand_pos = hand.translation.as_vec3();
        for (half, centre_z, share) in [
            (Vec3::new(0.03, 0.1, 0.0175), 0.0175, 0.8),
            (Vec3::new(0.012, 0.085, 0.0117), 0.0467, 0.2),
        ] {
            world.add_part(
                link7,
                Part {
                    geometry: Geometry::Cuboid { half_extents: half },
                    position: hand_pos + hand_rot * Vec3::new(0.0, 0.0, centre_z),
                    rotation: hand_rot,
                    mass_kg: share * HAND_MASS_KG,
                    friction: 1.0,
                    groups: groups::ROBOT_PARTS,
                    paint: Some(WHITE),
                    object_id: object_ids::ROBOT,
                },
            );
        }

        // Fingers: slides along the hand's +y and -y; coordinate 0 = closed, 0.04 = open.
        let zero_link7 = zero.links[ARM_DOF - 1];
        let mut finger_joints = Vec::with_capacity(2);
        let mut finger_colliders = Vec::with_capacity(2);
        for side in [1.0f32, -1.0] {
            let finger_frame_in_link7 =
                hand * DAffine3::from_translation(DVec3::new(0.0, 0.0, FINGER_BASE_M as f64));
            let finger_world = zero_link7 * finger_frame_in_link7;
            let body = world.add_body(
                RigidBodyBuilder::dynamic()
                    .pose(to_f32_pose(&finger_world))
                    .gravity_scale(0.0)
                    .can_sleep(false),
            );
            let pad = world.add_part(
                body,
                Part {
                    geometry: Geometry::Cuboid {
                        half_extents: FINGER_HALF_M,
                    },
                    position: Vec3::new(0.0, side * FINGER_HALF_M.y, FINGER_HALF_M.z),
                    rotation: Quat::IDENTITY,
                    mass_kg: FINGER_MASS_KG,
                    friction: FINGER_FRICTION,
                    groups: groups::ROBOT_PARTS,
                    paint: (finger_visual == FingerVisual::Pad).then_some(FINGER_PAINT),
                    object_id: object_ids::ROBOT,
                },
            );
            if let FingerVisual::Mesh { scale } = finger_visual {
                let (scale, turn) = (Vec3::from(scale), Vec3::new(side, side, 1.0));
                let points = FINGER_MESH_M
                    .iter()
                    .map(|p| Vec3::from(*p) * scale * turn)
                    .collect();
                world.add_visual(
                    body,
                    Affine3A::IDENTITY,
                    &Geometry::ConvexHull { points },
                    WHITE,
                    object_ids::ROBOT,
                );
            }
            let slide = align_x_to(Vec3::new(0.0, side, 0.0));
            let frame1 = to_f32_pose(&finger_frame_in_link7) * Pose::from_rotation(slide);
            let frame2 = Pose::from_rotation(slide);
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .limits(JointAxis::LinX, [0.0, FINGER_MAX_M])
                .build();
            let handle = world
                .multibody_joints
                .insert(link7, body, joint, true)
                .expect("the arm is a tree");
            finger_joints.push(Joint1 {
                handle,
                axis: JointAxis::LinX,
            });
            finger_colliders.push(pad);
        }

        let omega = arm.servo_frequency_rad_s;
        let franka = Franka {
            kinematics,
            links,
            joints: joints.try_into().expect("seven arm joints"),
            finger_joints: finger_joints.try_into().expect("two finger joints"),
            finger_colliders: finger_colliders.try_into().expect("two finger colliders"),
            servo_stiffness: omega * omega,
            servo_damping: 2.0 * omega,
            finger_force_n: arm.finger_force_n,
        };
        {
            let (_, left) = world
                .multibody_joints
                .get(franka.finger_joints[0].handle)
                .expect("just built");
            let (mb, right) = world
                .multibody_joints
                .get_mut(franka.finger_joints[1].handle)
                .expect("just built");
            mb.set_self_contacts_enabled(false);
            // The fingers mirror each other (MuJoCo's finger equality constraint): without it two
            // equal, independent finger forces leave the pair free to drift sideways together
            // and a held object slides out.
            mb.add_dof_coupling(MultibodyDofCoupling {
                link1: left,
                dof1: 0,
                axis1: JointAxis::LinX as usize,
                link2: right,
                dof2: 0,
                axis2: JointAxis::LinX as usize,
                coeff: 1.0,
                offset: 0.0,
            });
        }
        for (i, joint) in franka.joints.iter().enumerate() {
            joint.set_dynamics(world, JOINT_DAMPING[i], 0.0, JOINT_ARMATURE[i]);
            joint.configure_motor(
                world,
                MotorModel::AccelerationBased,
                JOINT_TORQUE_MAX_NM[i] as f32,
            );
        }
        for joint in &franka.finger_joints {
            joint.set_dynamics(world, FINGER_DAMPING, 0.0, FINGER_ARMATURE);
            joint.configure_motor(world, MotorModel::ForceBased, arm.finger_force_n);
        }
        franka.set_configuration(world, q, finger_m);
        franka.hold(world, q, finger_m);
        franka
    }

    /// Teleports the arm to `q` (fingers at `finger_m` each), at rest.
    pub fn set_configuration(&self, world: &mut World, q: &[f64; ARM_DOF], finger_m: f32) {
        let mut joints = self.joints.to_vec();
        joints.extend_from_slice(&self.finger_joints);
        let mut values: Vec<f32> = q.iter().map(|&v| v as f32).collect();
        values.extend_from_slice(&[finger_m, finger_m]);
        set_joint_positions(world, &joints, &values);
    }

    /// Servo targets equal to the given posture, zero velocity.
    pub fn hold(&self, world: &mut World, q: &[f64; ARM_DOF], finger_m: f32) {
        self.set_arm_targets(world, q, &[0.0; ARM_DOF]);
        self.set_finger_target(world, finger_m);
    }

    /// Joint servo targets and feed-forward velocities.
    pub fn set_arm_targets(&self, world: &mut World, q: &[f64; ARM_DOF], qd: &[f64; ARM_DOF]) {
        for (i, joint) in self.joints.iter().enumerate() {
            joint.set_motor(
                world,
                q[i] as f32,
                qd[i] as f32,
                self.servo_stiffness,
                self.servo_damping,
            );
        }
    }

    /// Finger target (m, each finger; 0 closed, [`FINGER_MAX_M`] open). The force cap makes the
    /// squeeze on an object at most `finger_force_n` per finger.
    pub fn set_finger_target(&self, world: &mut World, finger_m: f32) {
        // A stiff spring: the force cap, not the gain, sets the squeeze.
        let stiffness = 50.0 * self.finger_force_n / FINGER_MAX_M;
        for joint in &self.finger_joints {
            joint.set_motor(world, finger_m, 0.0, stiffness, 0.1 * stiffness.sqrt());
        }
    }

    /// Measured arm joint angles.
    pub fn joint_positions(&self, world: &World) -> [f64; ARM_DOF] {
        std::array::from_fn(|i| self.joints[i].position(world) as f64)
    }

    /// Measured finger openings (m each).
    pub fn finger_positions(&self, world: &World) -> [f32; 2] {
        [
            self.finger_joints[0].position(world),
            self.finger_joints[1].position(world),
        ]
    }

    /// World pose of link 7 as simulated (for cross-checking the kinematics).
    pub fn link7_pose(&self, world: &World) -> Pose {
        world.body_pose(self.links[ARM_DOF - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_between_spans_the_segment() {
        let (geometry, position, rotation) =
            capsule_between(Vec3::ZERO, Vec3::new(0.0, 0.0, 0.2), 0.05);
        assert_eq!(
            geometry,
            Geometry::Capsule {
                half_height: 0.1,
                radius: 0.05
            }
        );
        assert!((position - Vec3::new(0.0, 0.0, 0.1)).length() < 1e-6);
        assert!((rotation * Vec3::Y - Vec3::Z).length() < 1e-6);
    }
}
