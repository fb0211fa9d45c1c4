//! The Franka Kitchen scene shared by the microwave, knob, switch and cabinet tasks.
//!
//! Positions, joint ranges and joint dynamics follow the Gymnasium-Robotics / relay-policy-learning
//! kitchen XML [GR-xml, RPL-assets] (world `z` up, robot base at (0, 0, 1.8) turned +90 degrees so
//! that the robot looks along world `+y` at the appliances). The STL visual meshes are replaced by
//! the primitives of the collision model. Kitchen parts collide with the robot but never with each
//! other (`contype=0 conaffinity=1`).
//!
//! ASSUMPTIONS (not in the sources, chosen here): the two knobs no task turns (1 and 3, 12.3 cm
//! right of knobs 2 and 4 as in the XML) are fixed; a knob's grip bar is vertical at angle 0; the
//! hinge cabinet doors are fixed. The stove is the XML's oven (the body the kettle stands on, its
//! four burners) with open space up to the hood, whose front carries the knobs and the light switch
//! (see [`HOOD_BOX_M`]). The kettle is a free body on the XML's front-left burner, built from the
//! primitives of its collision geoms (see [`KETTLE_INIT_M`]).

use glam::{DAffine3, DVec3, Quat, Vec3};
use rapier3d::prelude::*;

use crate::franka::{Joint1, JointKind, articulate};
use cde_render::{Lighting, Texture};

use crate::world::{
    Geometry, Paint, Part, World, groups, mujoco_directional, mujoco_lighting, object_ids,
};

/// Robot base (link 0) in the world [GR-xml]: on a pedestal, turned +90 degrees about `z`.
pub const ROBOT_BASE_M: [f64; 3] = [0.0, 0.0, 1.8];
/// Robot base yaw (rad) [GR-xml `euler 0 0 1.57`].
pub const ROBOT_BASE_YAW_RAD: f64 = 1.57;
/// Kitchen `init_qpos` of the arm in the kitchen chain's joint convention [RPL-env, GR-kitchen].
pub const KITCHEN_INIT_QPOS: [f64; 7] = [0.148, -1.768, 1.844, -2.477, 0.260, 0.713, 1.595];
/// Kitchen finger opening at init (m, each; the XML's 0.048/0.037 exceed the 0.04 range and are
/// clamped) [RPL-env].
pub const KITCHEN_INIT_FINGER_M: f32 = 0.037;
/// Tool point of the kitchen: site `end_effector` at link 7 + 0.210 m, i.e. 0.103 m past the hand.
pub const KITCHEN_TCP_OFFSET_M: f64 = 0.210 - crate::kinematics::FLANGE_M;

/// The kitchen `init_qpos` in the standard Panda convention used by [`crate::kinematics`]: the
/// kitchen chain's joint-6 zero is 90 degrees off and its link 7 is turned +45 degrees, which puts
/// the same hand pose at `q6 + pi/2`, `q7 + pi/4` (derived [RPL-franka chain0]). Joint 2 is clamped into
/// the standard limit (the XML value lies 5 mrad past it).
pub fn kitchen_init_q_standard() -> [f64; 7] {
    let mut q = KITCHEN_INIT_QPOS;
    q[5] += std::f64::consts::FRAC_PI_2;
    q[6] += std::f64::consts::FRAC_PI_4;
    crate::kinematics::clamp_to_limits(&q, 0.01)
}

/// World-from-link-0 of the kitchen robot.
pub fn robot_base() -> DAffine3 {
    DAffine3::from_translation(DVec3::from(ROBOT_BASE_M))
        * DAffine3::from_rotation_z(ROBOT_BASE_YAW_RAD)
}

// ---- Microwave [RPL-assets microwave_chain, GR-xml] ----
/// Door hinge (world, m).
pub const MICROWAVE_HINGE_M: [f32; 3] = [-1.128, 0.455, 1.792];
/// Microwave yaw (rad): the door's closed plane is turned 0.3 rad about `z`.
pub const MICROWAVE_YAW_RAD: f32 = 0.3;
/// Door range (rad): negative opens towards the robot.
pub const MICROWAVE_RANGE_RAD: [f32; 2] = [-2.094, 0.0];
/// Handle centre in the door frame (m).
pub const MICROWAVE_HANDLE_IN_DOOR_M: [f32; 3] = [0.475, -0.108, 0.0];
const MICROWAVE_DAMPING: f32 = 2.0;
const MICROWAVE_FRICTION: f32 = 2.0;
const MICROWAVE_ARMATURE: f32 = 0.01;
const MICROWAVE_DOOR_MASS_KG: f32 = 1.0;

// ---- Knobs [RPL-assets oven_chain, GR-xml] ----
/// Knob body centres on the stove front (world, m): knob 4 (top burner) and knob 2 (bottom).
pub const KNOB_TOP_M: [f32; 3] = [-0.256, 0.678, 2.340];
/// Knob 2 (bottom burner).
pub const KNOB_BOTTOM_M: [f32; 3] = [-0.256, 0.678, 2.226];
/// Knob range (rad), about world `-y`.
pub const KNOB_RANGE_RAD: [f32; 2] = [-1.57, 0.0];
/// Grip bar half-extents in the knob frame (knob `z` = world `-y`, bar along knob `y` = world `z`).
pub const KNOB_BAR_HALF_M: [f32; 3] = [0.014, 0.048, 0.018];
/// Grip bar centre along the knob's `z` (m).
pub const KNOB_BAR_Z_M: f32 = 0.038;
/// Disc (cylinder along the knob's `z`): radius, half-height, centre along the knob's `z` (m).
const KNOB_DISC_M: [f32; 3] = [0.05, 0.008, 0.013];
/// Red marker at the bar's upper end (visual only, as in the XML: a cylinder along the knob's `z`
/// at knob `(0, 0.048, 0.037)`, radius 0.014, half-height 0.018).
const KNOB_MARKER_IN_KNOB_M: [f32; 3] = [0.0, 0.048, 0.037];
const KNOB_MARKER_M: [f32; 2] = [0.014, 0.018];
const KNOB_DAMPING: f32 = 2.0;
const KNOB_ARMATURE: f32 = 0.001;
const KNOB_MASS_KG: f32 = 0.01;
/// Horizontal spacing to knobs 1 and 3 (m): the XML's knobs 1/3 sit at x -0.148, knobs 2/4 at
/// -0.271 in `ovenroot`.
const KNOB_COLUMN_SPACING_M: f32 = 0.123;

// ---- Light switch [RPL-assets, GR-xml] ----
/// Vertical pivot of the lever (world, m).
pub const SWITCH_PIVOT_M: [f32; 3] = [-0.400, 0.691, 2.28];
/// Lever collision capsule centre from the pivot (m) (the XML's `oven_collision` capsule).
pub const SWITCH_LEVER_CENTRE_M: [f32; 3] = [0.026, -0.065, 0.0];
/// Lever capsule axis (unit, pointing away from the pivot); from `euler -1.57 -0.4 0`.
pub const SWITCH_LEVER_AXIS: [f32; 3] = [0.3894, -0.9211, 0.0];
/// Lever collision capsule half-length and radius (m).
pub const SWITCH_LEVER_HALF_M: f32 = 0.03;
/// Lever collision capsule radius (m).
pub const SWITCH_LEVER_RADIUS_M: f32 = 0.021;
/// The drawn lever: the XML's visual capsule, centre from the pivot, half-length, radius (m)
/// (`pos="0.0252 -0.06 0" size="0.02 0.035"`, same axis).
const SWITCH_LEVER_VISUAL_CENTRE_M: [f32; 3] = [0.0252, -0.06, 0.0];
const SWITCH_LEVER_VISUAL_HALF_M: f32 = 0.035;
const SWITCH_LEVER_VISUAL_RADIUS_M: f32 = 0.02;
/// The base plate (visual only, as the XML's `lightswitchbase` mesh, a 16-sided disc with a dished
/// face): a cylinder along world `y`, radius, and its front and back `y` from the pivot (m); the
/// compiled mesh spans x/z +-0.0417 about the pivot and y 0.6625..0.6784 (pivot y 0.6907).
const SWITCH_BASE_RADIUS_M: f32 = 0.0417;
const SWITCH_BASE_Y_M: [f32; 2] = [-0.0282, -0.0123];
/// Lever range (rad) about `z`.
pub const SWITCH_RANGE_RAD: [f32; 2] = [-0.7, 0.0];
const SWITCH_DAMPING: f32 = 2.0;
const SWITCH_FRICTION: f32 = 1.0;
const SWITCH_ARMATURE: f32 = 0.001;
const SWITCH_MASS_KG: f32 = 0.05;

// ---- Slide cabinet [RPL-assets slidecabinet, GR-xml] ----
/// The cabinet the door slides on: body `slide` (at desk + (0.4, 0.3, 2.6)), its five boxes in the
/// world (bottom, the solid block on the right the door slides over, top, left side, back), drawn
/// in `M_slide_blue` and colliding as their `slide_collision` copies (the back's copy is 1 cm
/// narrower each side; here it collides as drawn). The shelf between them, x -0.148..0.298, is open
/// behind the door: opening the door shows it.
const SLIDE_CABINET_M: [([f32; 3], [f32; 3]); 5] = [
    ([-0.148, 0.75, 2.40], [0.298, 1.35, 2.44]),
    ([0.298, 0.75, 2.40], [0.75, 1.35, 2.80]),
    ([-0.148, 0.75, 2.76], [0.298, 1.35, 2.80]),
    ([-0.148, 0.75, 2.44], [-0.104, 1.35, 2.76]),
    ([-0.11, 1.302, 2.44], [0.31, 1.35, 2.76]),
];
/// Sliding door body (world, m).
pub const SLIDE_DOOR_M: [f32; 3] = [0.075, 0.730, 2.60];
/// Door panel half-extents (m).
pub const SLIDE_DOOR_HALF_M: [f32; 3] = [0.225, 0.03, 0.195];
/// Handle (vertical cylinder) centre in the door frame (m).
pub const SLIDE_HANDLE_IN_DOOR_M: [f32; 3] = [-0.183, -0.123, 0.0];
/// Handle radius and half-length (m).
pub const SLIDE_HANDLE_RADIUS_M: f32 = 0.022;
const SLIDE_HANDLE_HALF_M: f32 = 0.159;
/// Slide range along world `+x` (m).
pub const SLIDE_RANGE_M: [f32; 2] = [0.0, 0.44];
const SLIDE_DAMPING: f32 = 2.0;
const SLIDE_FRICTION: f32 = 2.0;
const SLIDE_ARMATURE: f32 = 0.01;
const SLIDE_DOOR_MASS_KG: f32 = 1.0;

// ---- Stove, burners, hood and light block [GR-xml oven_chain.xml, oven_asset.xml] ----
// World coordinates: body `desk` at (-0.1, 0.75, 0), `ovenroot` at desk + (0.115, -0.2921, 0.9834),
// `hoodroot` at desk + (0.1, 0.188, 2.33).
/// The oven's `oven_collision` box in `ovenroot` (pos (-0.017, 0.28, -0.175), size (0.5, 0.625,
/// 0.81)), in the world: the stove body from the floor to the stove top, which the kettle stands on.
const OVEN_BOX_M: ([f32; 3], [f32; 3]) = ([-0.502, 0.1129, -0.0016], [0.498, 1.3629, 1.6184]);
/// Top of the stove (m): the top of [`OVEN_BOX_M`] (the `oventop` mesh reaches z 1.6182).
pub const STOVE_TOP_COUNTER_Z_M: f32 = 1.6184;
/// The drawn stove body: the XML's `oven_metal` boxes (front panels at y 0.1159..0.1479 in front of
/// the body box, which reaches y 1.355), up to the `oventop` mesh (z 1.5626), drawn black above.
const OVEN_BODY_M: ([f32; 3], [f32; 3]) = ([-0.502, 0.1159, 0.0034], [0.498, 1.355, 1.5626]);
/// The oven window: the `oven_black` box at `ovenroot` (-0.011, -0.327, -0.05), size (0.35, 0.016,
/// 0.22), 1 mm in front of the front panels.
const OVEN_WINDOW_M: ([f32; 3], [f32; 3]) = ([-0.346, 0.1149, 0.7134], [0.354, 0.1469, 1.1534]);
/// The two oven-door handle bars (`oven_black` cylinders along x, radius 0.022, half-length 0.28,
/// at y 0.0679) at these heights, each on two standoffs (radius 0.018, half-length 0.03, centre y
/// 0.0979) at x -0.2 and 0.199. They collide, as the XML's `oven_collision` copies do.
const OVEN_HANDLE_Z_M: [f32; 2] = [1.2374, 0.3014];
const OVEN_HANDLE_BAR_M: [f32; 4] = [0.0, 0.0679, 0.022, 0.28];
const OVEN_HANDLE_STANDOFF_M: [f32; 5] = [-0.2, 0.199, 0.0979, 0.018, 0.03];
/// Burner centres (x, y) in the world: bodies `Burner 1`..`Burner 4`. Their `burnerplate` meshes
/// (black, radius 0.118, top z 1.6133) and `stoverim` meshes (metal rings, radius 0.135, top z
/// 1.6172, within 4 mm of these centres) sit in holes of the `oventop` mesh; the red `oven_burner`
/// cylinders under the plates are left out.
const BURNER_XY_M: [[f32; 2]; 4] = [
    [0.221, 0.3389],
    [-0.225, 0.3389],
    [0.219, 0.7799],
    [-0.222, 0.7799],
];
/// Burner plate and rim radii (m).
const BURNER_PLATE_RADIUS_M: f32 = 0.118;
const BURNER_RIM_RADIUS_M: f32 = 0.135;
/// The hood's `oven_collision` box (hoodroot pos (0, 0.073, -0.046), size (0.502, 0.336, 0.12)):
/// x -0.502..0.502, y 0.675..1.347, z 2.164..2.404. Its front face carries the knobs and the light
/// switch; between the stove top and the hood is open space.
pub const HOOD_BOX_M: ([f32; 3], [f32; 3]) = ([-0.502, 0.675, 2.164], [0.502, 1.347, 2.404]);
/// The drawn hood (mesh `hood`, x -0.5..0.5, y 0.675..1.346, z 2.167..2.403): a box open below
/// between x -0.384..0.384 and y 0.733..1.346, where the light block closes it. Its hollow is drawn
/// as a flat ceiling on the block (the mesh's ceiling slopes up to the back, hidden by the block).
const HOOD_DRAWN_M: ([f32; 3], [f32; 3]) = ([-0.5, 0.675, 2.167], [0.5, 1.346, 2.403]);
const HOOD_OPENING_M: [f32; 2] = [0.384, 0.733];
/// The light block: body `lightblock_hinge` (hoodroot + (-0.0044, -0.3, -0.1361)), its box at
/// (-0.008, 0.4, -0.01), size (0.4, 0.3, 0.015), material `oven_block`; visual only (class `oven`,
/// contype 0, conaffinity 0). Drawn at its reset pose: the XML couples its slide joint to the light
/// switch (`light_joint` = 14 x `light_switch`, range -0.05..0), so it rises up to 5 cm into the
/// hood when the switch turns; that motion is left out.
pub const LIGHT_BLOCK_M: ([f32; 3], [f32; 3]) = ([-0.4124, 0.738, 2.1689], [0.3876, 1.338, 2.1989]);
/// Material `oven_black` (rgba .15 .15 .15, reflectance .2), `oven_block` (rgba .1 .1 .1) and
/// `oven_metal` (rgba 1 with texture metal1.png, whose mean colour is (0.523, 0.516, 0.512),
/// reflectance 1): the stove body and rims, the knobs, the light switch.
const OVEN_BLACK: Paint = Paint::matte(0.15, 0.15, 0.15);
const OVEN_BLOCK: Paint = Paint::matte(0.1, 0.1, 0.1);
const OVEN_METAL: Paint = Paint::glossy(0.523, 0.516, 0.512).with_texture(Texture::Metal);

// ---- Kettle [GR-xml body `kettle`, kettle_chain.xml, kettle_asset.xml; GR-kitchen init_qpos] ----
/// Kettle reset position (world, m): the free joint's `init_qpos[23..26]` of `kitchen_env.py`
/// (the body's XML `pos` is (-0.269, 0.35, 1.626); the reset drops it 1 mm onto the stove top, as
/// MuJoCo's 1 mm contact margin holds it). Its box bottom is the body origin.
pub const KETTLE_INIT_M: [f32; 3] = [-0.269_397, 0.350_383, 1.619_447];
/// Kettle reset yaw (rad) about world `z`: from `init_qpos[26..30]` = (1.00619, 0.00406, -0.00662,
/// -0.00027), normalised. Its 0.88 degree tilt is left out (MuJoCo settles it upright within 1 s,
/// to quaternion (1, 0, 0.0001, -0.0003), measured): the kettle starts flat on the stove top.
pub const KETTLE_INIT_YAW_RAD: f32 = -0.000_533;
/// Collision box of the pot (half-extents, m), centred `KETTLE_BOX_HALF_M[2]` above the body
/// origin (`kettle_collision` box `size 0.122 0.122 0.058`, `pos 0 0 0.058`, mass 0.8).
pub const KETTLE_BOX_HALF_M: [f32; 3] = [0.122, 0.122, 0.058];
/// Kettle mass (kg): the XML's five collision geoms, 0.8 + 4 x 0.02 (MuJoCo's body mass 0.88).
pub const KETTLE_MASS_KG: f32 = 0.88;
/// Handle bar: capsule along the body's `x` at height 0.259, radius 0.032, half-length 0.1.
const KETTLE_HANDLE_Z_M: f32 = 0.259;
const KETTLE_HANDLE_M: [f32; 2] = [0.032, 0.1];
/// Handle posts: vertical capsules at `x = +-0.092`; collision radius 0.023, half-length 0.06,
/// centre z 0.18; drawn radius 0.02, half-length 0.07, centre z 0.186 (the XML's -0.092 post is
/// drawn at 0.185).
const KETTLE_POST_X_M: f32 = 0.092;
/// Spout: cylinder radius 0.031, half-length 0.05 at (-0.126, 0, 0.07), turned 2.25 rad about `y`.
const KETTLE_SPOUT_M: [f32; 2] = [0.031, 0.05];
const KETTLE_SPOUT_AT_M: [f32; 3] = [-0.126, 0.0, 0.07];
const KETTLE_SPOUT_PITCH_RAD: f32 = 2.25;
/// Friction of the kettle's geoms (MuJoCo's default 1; `condim 4` adds torsional friction, which
/// Rapier has not).
const KETTLE_FRICTION: f32 = 1.0;
/// Material `kettle_white` (rgba .9 .9 .9, reflectance 1) and `kettle_wood` (rgba 1 with texture
/// wood1.png, whose mean colour is (0.68, 0.47, 0.32)).
const KETTLE_WHITE: Paint = Paint::glossy(0.9, 0.9, 0.9);
const KETTLE_WOOD: Paint = Paint::glossy(0.68, 0.47, 0.32).with_texture(Texture::Wood);

// ---- Counters, sink and faucet [GR-xml counters_chain.xml, counters_asset.xml] ----
// World coordinates: body `counters` sits at `desk` (-0.1, 0.75, 0).
/// The left counter (along the side wall, under the microwave): the `counter_collision` base box
/// (pos (-0.86, -0.5, 0.78), size (0.46, 1.07, 0.777)) and the marble top box (pos (-0.855, -0.508,
/// 1.57), size (0.463, 1.08, 0.03)), both drawn and colliding.
const LEFT_COUNTER_BASE_M: ([f32; 3], [f32; 3]) = ([-1.42, -0.82, 0.003], [-0.5, 1.32, 1.557]);
const LEFT_COUNTER_TOP_M: ([f32; 3], [f32; 3]) = ([-1.418, -0.838, 1.54], [-0.492, 1.322, 1.6]);
/// The sink cabinet right of the stove: the base collision box (pos (0.907, -0.045, 0.71), size
/// (0.304, 0.606, 0.71)), whose top (z 1.42) the basin stands on; drawn blue as the `cabinetbase`
/// mesh is.
const SINK_CABINET_M: ([f32; 3], [f32; 3]) = ([0.503, 0.099, 0.0], [1.111, 1.311, 1.42]);
/// The marble rims around the basin hole (x 0.6..1.008, y 0.172..0.985): the four counter-top
/// collision boxes at z 1.57 (size z 0.03), drawn as the `countertop` mesh is.
const SINK_RIMS_M: [([f32; 3], [f32; 3]); 4] = [
    ([1.008, 0.094, 1.54], [1.11, 1.316, 1.6]),
    ([0.498, 0.094, 1.54], [0.6, 1.316, 1.6]),
    ([0.6, 0.985, 1.54], [1.008, 1.315, 1.6]),
    ([0.6, 0.094, 1.54], [1.008, 0.172, 1.6]),
];
/// The basin: the four collision walls at z 1.47 (size z 0.076) under the rims, drawn as the metal
/// `faucet` mesh (the sink bowl, z 1.407..1.615) is, and its floor on the cabinet (drawn only, 1 mm
/// above the cabinet's top; the bowl's bottom is at z 1.407).
const SINK_WALLS_M: [([f32; 3], [f32; 3]); 4] = [
    ([1.008, 0.1, 1.394], [1.108, 1.32, 1.546]),
    ([0.502, 0.1, 1.394], [0.602, 1.32, 1.546]),
    ([0.6, 0.985, 1.394], [1.008, 1.317, 1.546]),
    ([0.598, 0.105, 1.394], [1.01, 0.173, 1.546]),
];
const SINK_FLOOR_M: ([f32; 3], [f32; 3]) = ([0.602, 0.173, 1.407], [1.008, 0.985, 1.421]);
/// The sink cabinet's two drawer handles (metal cylinders along x at y 0.055, radius 0.022,
/// half-length 0.28, centre x 0.809) at these heights, each on two standoffs along y (radius
/// 0.018, half-length 0.03, centre y 0.085) at x 0.61 and 1.008; they collide as in the XML.
const DRAWER_HANDLE_Z_M: [f32; 2] = [1.39, 1.14];
/// The faucet: the XML's eight primitives (all drawn and colliding), in the world, each
/// `(kind, centre, axis, radius, half-length)`: a spout tip, the spout down from the arch, the
/// arch, the riser, its foot, and the tap (two cylinders and the lever).
#[rustfmt::skip]
const FAUCET: [(FaucetPart, [f32; 3], Axis, f32, f32); 8] = [
    (FaucetPart::Cylinder, [0.8, 0.835, 1.83], Axis::Z, 0.035, 0.05),
    (FaucetPart::Capsule, [0.8, 0.835, 1.92], Axis::Z, 0.025, 0.08),
    (FaucetPart::Capsule, [0.8, 0.95, 2.0], Axis::Y, 0.025, 0.11),
    (FaucetPart::Capsule, [0.8, 1.067, 1.8], Axis::Z, 0.025, 0.2),
    (FaucetPart::Cylinder, [0.8, 1.067, 1.67], Axis::Z, 0.032, 0.07),
    (FaucetPart::Cylinder, [0.847, 1.068, 1.68], Axis::X, 0.029, 0.03),
    (FaucetPart::Cylinder, [0.89, 1.068, 1.68], Axis::X, 0.035, 0.013),
    (FaucetPart::Capsule, [0.89, 1.01, 1.68], Axis::Y, 0.01, 0.03),
];
/// Material `counter_blue` (rgba .46 .5 .6, reflectance 1), `counter_marble` (texture
/// marble1.png, mean colour (0.812, 0.815, 0.813), reflectance .2) and `counter_metal` (rgba 1
/// with texture metal1.png, reflectance .5).
const COUNTER_BLUE: Paint = Paint::glossy(0.46, 0.5, 0.6);
const COUNTER_MARBLE: Paint = Paint::matte(0.812, 0.815, 0.813).with_texture(Texture::Marble);
const COUNTER_METAL: Paint = Paint::glossy(0.523, 0.516, 0.512).with_texture(Texture::Metal);

#[derive(Clone, Copy)]
enum FaucetPart {
    Cylinder,
    Capsule,
}

#[derive(Clone, Copy)]
enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    /// The rotation that turns the renderer's and Rapier's `+Y` axis onto this world axis.
    fn from_y(self) -> Quat {
        match self {
            Axis::X => Quat::from_rotation_z(-std::f32::consts::FRAC_PI_2),
            Axis::Y => Quat::IDENTITY,
            Axis::Z => Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
        }
    }
}

// ---- Walls [GR-xml backwall_chain.xml, backwall_asset.xml] ----
/// The back wall (body `wallroot` at desk + (0.059, 0.584, 1.587), box pos (-0.11, 0.06, 0.6),
/// size (1.26, 0.07, 0.6)) and the side wall (`wall2`, turned 1.57 about z, at desk + (-1.305,
/// -0.546, 1.587), box pos (0.044, 0.06, 0.6), size (1.079, 0.07, 0.6)), in the world: both stand
/// on the counters (z 1.587..2.787, nothing above them), material `wall_blue`. They collide.
const BACK_WALL_M: ([f32; 3], [f32; 3]) = ([-1.411, 1.324, 1.587], [1.109, 1.464, 2.787]);
const SIDE_WALL_M: ([f32; 3], [f32; 3]) = ([-1.535, -0.831, 1.587], [-1.395, 1.327, 2.787]);
/// Their white backsplashes (`wall_white` boxes at z 0.145 in the wall frames, size z 0.145, 1 cm
/// thicker than the walls on each side), colliding too.
const BACK_SPLASH_M: ([f32; 3], [f32; 3]) = ([-1.411, 1.314, 1.587], [1.109, 1.474, 1.877]);
const SIDE_SPLASH_M: ([f32; 3], [f32; 3]) = ([-1.545, -0.831, 1.587], [-1.385, 1.327, 1.877]);
/// Material `wall_blue` (rgba .66 .7 .8) and `wall_white` (rgba 1 1 1), no reflectance.
const WALL_BLUE: Paint = Paint::matte(0.66, 0.7, 0.8);
const WALL_WHITE: Paint = Paint::matte(1.0, 1.0, 1.0);

// ---- Upper cabinets and the rest (ASSUMPTIONS where the sources give no number) ----
/// Where the upper cabinets end at the back (inside the back wall, whose front is y 1.324).
const WALL_Y_M: f32 = 1.33;

/// The floor: material `MatPlane` (texture white_marble_tile2.png, mean colour (0.659, 0.662,
/// 0.661), 2 x 2 tiles per image, `texrepeat 4` per metre: 12.5 cm tiles) [GR-xml basic_scene.xml].
const FLOOR: Paint =
    Paint::matte(0.659, 0.662, 0.661).with_texture(Texture::Tiles { size_m: 0.125 });
/// The robot's pedestal (no material in the XML: MuJoCo's default grey).
const STEEL: Paint = Paint::glossy(0.62, 0.63, 0.65);
/// The knobs' red marker (geom rgba 1 0 0).
const KNOB_MARKER_PAINT: Paint = Paint::glossy(0.80, 0.05, 0.05);
/// The microwave's body and door (`micro_black`, rgba .2 .2 .2, reflectance 1; the door's
/// `micro_window` is a see-through .4 grey over the dark inside) and its handle (`micro_metal`,
/// texture metal1.png) [GR-xml microwave_asset.xml].
const MICRO_BLACK: Paint = Paint::glossy(0.2, 0.2, 0.2);
const MICRO_METAL: Paint = Paint::glossy(0.523, 0.516, 0.512).with_texture(Texture::Metal);
/// The slide and hinge cabinets (`M_slide_blue`, `M_hinge_blue`, rgba .46 .5 .6, reflectance .7)
/// and their handles (`M_slide_metal`, `M_hinge_metal`, texture metal1.png)
/// [GR-xml slidecabinet_asset.xml, hingecabinet_asset.xml].
const CABINET_BLUE: Paint = Paint::glossy(0.46, 0.5, 0.6);
const CABINET_METAL: Paint = Paint::glossy(0.523, 0.516, 0.512).with_texture(Texture::Metal);

/// The articulated parts of a built kitchen.
#[derive(Clone, Debug)]
pub struct Kitchen {
    /// Microwave door hinge (rad, 0 closed, negative open).
    pub microwave: Joint1,
    /// Microwave door body.
    pub microwave_door: RigidBodyHandle,
    /// Knob 4 (top burner).
    pub knob_top: Joint1,
    /// Knob 4 body.
    pub knob_top_body: RigidBodyHandle,
    /// Knob 2 (bottom burner).
    pub knob_bottom: Joint1,
    /// Knob 2 body.
    pub knob_bottom_body: RigidBodyHandle,
    /// Light switch lever (rad, 0 off, negative on).
    pub switch: Joint1,
    /// Lever body.
    pub switch_body: RigidBodyHandle,
    /// Slide cabinet door (m along world `+x`).
    pub slide: Joint1,
    /// Slide door body.
    pub slide_body: RigidBodyHandle,
}

fn fixed_at(world: &mut World, position: Vec3, rotation: Quat) -> RigidBodyHandle {
    world.add_body(RigidBodyBuilder::fixed().pose(Pose::from_parts(position, rotation)))
}

fn moving_at(world: &mut World, position: Vec3, rotation: Quat) -> RigidBodyHandle {
    world.add_body(
        RigidBodyBuilder::dynamic()
            .pose(Pose::from_parts(position, rotation))
            .can_sleep(true),
    )
}

/// A box given by its corners, as a scene part of the furniture.
fn slab(lo: [f32; 3], hi: [f32; 3], paint: Paint, object_id: u16) -> Part {
    let (lo, hi) = (Vec3::from(lo), Vec3::from(hi));
    let half = 0.5 * (hi - lo);
    Part::scene(
        Geometry::cuboid(half.x, half.y, half.z),
        0.5 * (lo + hi),
        paint,
        object_id,
    )
}

/// A capsule part between two points of a body frame.
fn rod(a: Vec3, b: Vec3, radius: f32, paint: Paint, object_id: u16) -> Part {
    let (geometry, position, rotation) = crate::franka::capsule_between(a, b, radius);
    Part::scene(geometry, position, paint, object_id).rotated(rotation)
}

/// The kitchen's lights as MuJoCo draws FrankaKitchen-v1 (read from the compiled model, MuJoCo
/// 3.3.7): the headlight and three directional lights, diffuse and specular 0.3, shining along
/// (1, 1, -1), (-1, 1, -1) and (0, -1, -1) [GR-xml basic_scene.xml].
///
/// The model's fourth light, the hood's spot `ovenlight` (at (-0.1, 0.95, 2.25), inside the hood
/// [GR-xml oven_chain.xml]), is left out: MuJoCo casts shadows from it, and the hood and the light
/// block around it shadow everything the wrist camera sees. Measured on a microwave frame: that
/// light alone renders the frame all black with shadows on, and up to level 202 on the stove with
/// shadows off; cde-render draws no shadows, so with it the stove top would glow. The directional
/// lights' shadows are left out too.
pub fn kitchen_lighting() -> Lighting {
    mujoco_lighting([
        mujoco_directional(Vec3::new(1.0, 1.0, -1.0), 0.3, 0.3),
        mujoco_directional(Vec3::new(-1.0, 1.0, -1.0), 0.3, 0.3),
        mujoco_directional(Vec3::new(0.0, -1.0, -1.0), 0.3, 0.3),
    ])
}

/// Builds the fixed furniture and the articulated parts into `world`, lit by
/// [`kitchen_lighting`].
pub fn build_kitchen(world: &mut World) -> Kitchen {
    world.lighting = kitchen_lighting();
    // ---- Fixed geometry ----
    let room = fixed_at(world, Vec3::ZERO, Quat::IDENTITY);
    let furniture = object_ids::FURNITURE;
    let floor_geometry = Geometry::cuboid(2.5, 2.5, 0.01);
    world.add_visual(
        room,
        glam::Affine3A::from_translation(Vec3::new(-0.2, 0.5, -0.01)),
        &floor_geometry,
        FLOOR,
        furniture,
    );
    let pedestal = Geometry::Cylinder {
        half_height: 0.9,
        radius: 0.12,
    };
    world.add_visual(
        room,
        glam::Affine3A::from_rotation_translation(
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            Vec3::new(0.0, 0.0, 0.9),
        ),
        &pedestal,
        STEEL,
        furniture,
    );
    build_counters(world, room);
    build_walls(world, room);
    // Stove, burners and hood: the knobs and the light switch sit on the hood's front.
    build_stove(world, room);
    // Upper cabinets: the slide cabinet's shelf and block (right) and the hinge cabinet with
    // fixed doors (left).
    for corners in SLIDE_CABINET_M {
        world.add_part(room, slab_of(corners, CABINET_BLUE, furniture));
    }
    world.add_part(
        room,
        slab(
            [-1.0, 0.745, 2.40],
            [-0.20, WALL_Y_M, 2.80],
            CABINET_BLUE,
            furniture,
        ),
    );
    for hinge_x in [-0.984f32, -0.224] {
        let centre_x = if hinge_x < -0.5 {
            hinge_x + 0.193
        } else {
            hinge_x - 0.193
        };
        world.add_part(
            room,
            slab(
                [centre_x - 0.19, 0.68, 2.40],
                [centre_x + 0.19, 0.74, 2.80],
                CABINET_BLUE,
                furniture,
            ),
        );
        let handle_x = if hinge_x < -0.5 { -0.683 } else { -0.526 };
        world.add_part(
            room,
            rod(
                Vec3::new(handle_x, 0.60, 2.46),
                Vec3::new(handle_x, 0.60, 2.74),
                0.022,
                CABINET_METAL,
                furniture,
            ),
        );
    }

    // ---- Microwave ----
    let mw_rot = Quat::from_rotation_z(MICROWAVE_YAW_RAD);
    let hinge = Vec3::from(MICROWAVE_HINGE_M);
    let shell = fixed_at(world, hinge, mw_rot);
    let appliance = object_ids::APPLIANCE;
    // Shell in the hinge frame: cavity x 0..0.52 behind the door (+y), control panel x 0.52..0.69.
    world.add_part(
        shell,
        slab(
            [0.0, 0.0, 0.165],
            [0.69, 0.44, 0.185],
            MICRO_BLACK,
            appliance,
        ),
    );
    world.add_part(
        shell,
        slab(
            [0.0, 0.0, -0.185],
            [0.69, 0.44, -0.165],
            MICRO_BLACK,
            appliance,
        ),
    );
    world.add_part(
        shell,
        slab(
            [0.0, 0.0, -0.165],
            [0.02, 0.44, 0.165],
            MICRO_BLACK,
            appliance,
        ),
    );
    world.add_part(
        shell,
        slab(
            [0.0, 0.42, -0.165],
            [0.69, 0.44, 0.165],
            MICRO_BLACK,
            appliance,
        ),
    );
    world.add_part(
        shell,
        slab(
            [0.52, 0.0, -0.165],
            [0.69, 0.42, 0.165],
            MICRO_BLACK,
            appliance,
        ),
    );
    let door = moving_at(world, hinge, mw_rot);
    world.add_part(
        door,
        slab(
            [0.0, -0.05, -0.185],
            [0.518, -0.002, 0.185],
            MICRO_BLACK,
            object_ids::MICROWAVE_DOOR,
        )
        .with_mass(0.8 * MICROWAVE_DOOR_MASS_KG),
    );
    let handle_id = object_ids::MICROWAVE_HANDLE;
    let h = Vec3::from(MICROWAVE_HANDLE_IN_DOOR_M);
    let handle_mass = 0.2 * MICROWAVE_DOOR_MASS_KG / 3.0;
    world.add_part(
        door,
        rod(
            h - Vec3::new(0.0, 0.0, 0.13),
            h + Vec3::new(0.0, 0.0, 0.13),
            0.02,
            MICRO_METAL,
            handle_id,
        )
        .with_mass(handle_mass),
    );
    for z in [-0.1f32, 0.1] {
        world.add_part(
            door,
            rod(
                Vec3::new(h.x, -0.05, z),
                Vec3::new(h.x, h.y, z),
                0.015,
                MICRO_METAL,
                handle_id,
            )
            .with_mass(handle_mass),
        );
    }
    let microwave = articulate(
        world,
        shell,
        door,
        Vec3::Z,
        JointKind::Revolute,
        MICROWAVE_RANGE_RAD,
    );
    microwave.set_dynamics(
        world,
        MICROWAVE_DAMPING,
        MICROWAVE_FRICTION,
        MICROWAVE_ARMATURE,
    );

    // ---- Knobs: knob frame z = world -y (towards the robot), y = world +z ----
    let knob_rot = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let knob_at = |world: &mut World, centre: Vec3, object_id: u16, articulated: bool| {
        let anchor = fixed_at(world, centre, knob_rot);
        let body = if articulated {
            moving_at(world, centre, knob_rot)
        } else {
            anchor
        };
        let bar = Vec3::from(KNOB_BAR_HALF_M);
        let mass = if articulated { 0.5 * KNOB_MASS_KG } else { 0.0 };
        world.add_part(
            body,
            Part::scene(
                Geometry::Cuboid { half_extents: bar },
                Vec3::new(0.0, 0.0, KNOB_BAR_Z_M),
                OVEN_METAL,
                object_id,
            )
            .with_mass(mass),
        );
        // Disc: a cylinder along the knob's z (the renderer's and Rapier's cylinders run along y).
        world.add_part(
            body,
            Part::scene(
                Geometry::Cylinder {
                    half_height: KNOB_DISC_M[1],
                    radius: KNOB_DISC_M[0],
                },
                Vec3::new(0.0, 0.0, KNOB_DISC_M[2]),
                OVEN_METAL,
                object_id,
            )
            .rotated(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2))
            .with_mass(mass),
        );
        world.add_visual(
            body,
            glam::Affine3A::from_rotation_translation(
                Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
                Vec3::from(KNOB_MARKER_IN_KNOB_M),
            ),
            &Geometry::Cylinder {
                half_height: KNOB_MARKER_M[1],
                radius: KNOB_MARKER_M[0],
            },
            KNOB_MARKER_PAINT,
            object_id,
        );
        (anchor, body)
    };
    let top = Vec3::from(KNOB_TOP_M);
    let bottom = Vec3::from(KNOB_BOTTOM_M);
    let (top_anchor, knob_top_body) = knob_at(world, top, object_ids::KNOB_TOP, true);
    let (bottom_anchor, knob_bottom_body) = knob_at(world, bottom, object_ids::KNOB_BOTTOM, true);
    knob_at(
        world,
        top + Vec3::X * KNOB_COLUMN_SPACING_M,
        appliance,
        false,
    );
    knob_at(
        world,
        bottom + Vec3::X * KNOB_COLUMN_SPACING_M,
        appliance,
        false,
    );
    let knob_top = articulate(
        world,
        top_anchor,
        knob_top_body,
        Vec3::Z,
        JointKind::Revolute,
        KNOB_RANGE_RAD,
    );
    let knob_bottom = articulate(
        world,
        bottom_anchor,
        knob_bottom_body,
        Vec3::Z,
        JointKind::Revolute,
        KNOB_RANGE_RAD,
    );
    for knob in [knob_top, knob_bottom] {
        knob.set_dynamics(world, KNOB_DAMPING, 0.0, KNOB_ARMATURE);
    }

    // ---- Light switch ----
    let pivot = Vec3::from(SWITCH_PIVOT_M);
    let switch_anchor = fixed_at(world, pivot, Quat::IDENTITY);
    // The base disc is drawn only: in the XML it is a visual mesh (contype 0) and the hood's
    // collision box stops at the hood face.
    let [base_front, base_back] = SWITCH_BASE_Y_M;
    world.add_visual(
        switch_anchor,
        glam::Affine3A::from_translation(Vec3::new(0.0, 0.5 * (base_front + base_back), 0.0)),
        &Geometry::Cylinder {
            half_height: 0.5 * (base_back - base_front),
            radius: SWITCH_BASE_RADIUS_M,
        },
        OVEN_METAL,
        object_ids::LIGHT_SWITCH,
    );
    let switch_body = moving_at(world, pivot, Quat::IDENTITY);
    let centre = Vec3::from(SWITCH_LEVER_CENTRE_M);
    let axis = Vec3::from(SWITCH_LEVER_AXIS);
    // The lever collides as the XML's collision capsule and is drawn as its visual capsule.
    collide(
        world,
        switch_body,
        rod(
            centre - axis * SWITCH_LEVER_HALF_M,
            centre + axis * SWITCH_LEVER_HALF_M,
            SWITCH_LEVER_RADIUS_M,
            OVEN_METAL,
            object_ids::LIGHT_SWITCH,
        )
        .with_mass(SWITCH_MASS_KG),
    );
    let visual_centre = Vec3::from(SWITCH_LEVER_VISUAL_CENTRE_M);
    let (lever_geometry, lever_position, lever_rotation) = crate::franka::capsule_between(
        visual_centre - axis * SWITCH_LEVER_VISUAL_HALF_M,
        visual_centre + axis * SWITCH_LEVER_VISUAL_HALF_M,
        SWITCH_LEVER_VISUAL_RADIUS_M,
    );
    world.add_visual(
        switch_body,
        glam::Affine3A::from_rotation_translation(lever_rotation, lever_position),
        &lever_geometry,
        OVEN_METAL,
        object_ids::LIGHT_SWITCH,
    );
    // A hub at the pivot that only adds mass (hidden behind the base disc; not in the XML).
    collide(
        world,
        switch_body,
        Part::scene(
            Geometry::Cylinder {
                half_height: 0.02,
                radius: 0.015,
            },
            Vec3::ZERO,
            OVEN_METAL,
            object_ids::LIGHT_SWITCH,
        )
        .with_mass(0.2 * SWITCH_MASS_KG),
    );
    let switch = articulate(
        world,
        switch_anchor,
        switch_body,
        Vec3::Z,
        JointKind::Revolute,
        SWITCH_RANGE_RAD,
    );
    switch.set_dynamics(world, SWITCH_DAMPING, SWITCH_FRICTION, SWITCH_ARMATURE);

    // ---- Slide cabinet door ----
    let slide_at = Vec3::from(SLIDE_DOOR_M);
    let slide_anchor = fixed_at(world, slide_at, Quat::IDENTITY);
    let slide_body = moving_at(world, slide_at, Quat::IDENTITY);
    let half = Vec3::from(SLIDE_DOOR_HALF_M);
    world.add_part(
        slide_body,
        Part::scene(
            Geometry::Cuboid { half_extents: half },
            Vec3::ZERO,
            CABINET_BLUE,
            object_ids::SLIDE_DOOR,
        )
        .with_mass(0.8 * SLIDE_DOOR_MASS_KG),
    );
    let slide_id = object_ids::SLIDE_HANDLE;
    let hc = Vec3::from(SLIDE_HANDLE_IN_DOOR_M);
    world.add_part(
        slide_body,
        Part::scene(
            Geometry::Cylinder {
                half_height: SLIDE_HANDLE_HALF_M,
                radius: SLIDE_HANDLE_RADIUS_M,
            },
            hc,
            CABINET_METAL,
            slide_id,
        )
        .rotated(Quat::from_rotation_x(std::f32::consts::FRAC_PI_2))
        .with_mass(0.1 * SLIDE_DOOR_MASS_KG),
    );
    for z in [-0.12f32, 0.12] {
        world.add_part(
            slide_body,
            rod(
                Vec3::new(hc.x, -half.y, z),
                Vec3::new(hc.x, hc.y, z),
                0.012,
                CABINET_METAL,
                slide_id,
            )
            .with_mass(0.05 * SLIDE_DOOR_MASS_KG),
        );
    }
    let slide = articulate(
        world,
        slide_anchor,
        slide_body,
        Vec3::X,
        JointKind::Prismatic,
        SLIDE_RANGE_M,
    );
    slide.set_dynamics(world, SLIDE_DAMPING, SLIDE_FRICTION, SLIDE_ARMATURE);

    // The kettle is no task's object; tests find its body by its object id.
    build_kettle(world);

    Kitchen {
        microwave,
        microwave_door: door,
        knob_top,
        knob_top_body,
        knob_bottom,
        knob_bottom_body,
        switch,
        switch_body,
        slide,
        slide_body,
    }
}

/// A box given by its corners (see [`slab`]) as a tuple.
fn slab_of(corners: ([f32; 3], [f32; 3]), paint: Paint, object_id: u16) -> Part {
    slab(corners.0, corners.1, paint, object_id)
}

/// Adds a part as a collider only, undrawn (a collision geom of the XML drawn by other parts,
/// or none): the twin of [`draw`].
fn collide(world: &mut World, body: RigidBodyHandle, part: Part) {
    world.add_part(
        body,
        Part {
            paint: None,
            ..part
        },
    );
}

/// Draws a part without a collider (a visual-only geom of the XML).
fn draw(world: &mut World, body: RigidBodyHandle, part: Part) {
    if let Some(paint) = part.paint {
        world.add_visual(
            body,
            glam::Affine3A::from_rotation_translation(part.rotation, part.position),
            &part.geometry,
            paint,
            part.object_id,
        );
    }
}

/// A cylinder along world `z` from `z0` to `z1`, drawn only (on a body without rotation).
fn add_disc(
    world: &mut World,
    body: RigidBodyHandle,
    xy: [f32; 2],
    radius: f32,
    z: [f32; 2],
    paint: Paint,
    id: u16,
) {
    world.add_visual(
        body,
        glam::Affine3A::from_rotation_translation(
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            Vec3::new(xy[0], xy[1], 0.5 * (z[0] + z[1])),
        ),
        &Geometry::Cylinder {
            half_height: 0.5 * (z[1] - z[0]),
            radius,
        },
        paint,
        id,
    );
}

/// The counters of [GR-xml] `counters_chain.xml` on the fixed body `room`: the left counter, the
/// sink cabinet with its drawer handles, the basin (object id `SINK`) and the faucet (`FAUCET`).
fn build_counters(world: &mut World, room: RigidBodyHandle) {
    let furniture = object_ids::FURNITURE;
    world.add_part(room, slab_of(LEFT_COUNTER_BASE_M, COUNTER_BLUE, furniture));
    world.add_part(room, slab_of(LEFT_COUNTER_TOP_M, COUNTER_MARBLE, furniture));
    world.add_part(room, slab_of(SINK_CABINET_M, COUNTER_BLUE, furniture));
    for rim in SINK_RIMS_M {
        world.add_part(room, slab_of(rim, COUNTER_MARBLE, furniture));
    }
    for wall in SINK_WALLS_M {
        world.add_part(room, slab_of(wall, COUNTER_METAL, object_ids::SINK));
    }
    draw(
        world,
        room,
        slab_of(SINK_FLOOR_M, COUNTER_METAL, object_ids::SINK),
    );
    for z in DRAWER_HANDLE_Z_M {
        world.add_part(
            room,
            Part::scene(
                Geometry::Cylinder {
                    half_height: 0.28,
                    radius: 0.022,
                },
                Vec3::new(0.809, 0.055, z),
                COUNTER_METAL,
                furniture,
            )
            .rotated(Axis::X.from_y()),
        );
        for x in [0.61, 1.008] {
            world.add_part(
                room,
                Part::scene(
                    Geometry::Cylinder {
                        half_height: 0.03,
                        radius: 0.018,
                    },
                    Vec3::new(x, 0.085, z),
                    COUNTER_METAL,
                    furniture,
                ),
            );
        }
    }
    for (kind, centre, axis, radius, half_height) in FAUCET {
        let geometry = match kind {
            FaucetPart::Cylinder => Geometry::Cylinder {
                half_height,
                radius,
            },
            FaucetPart::Capsule => Geometry::Capsule {
                half_height,
                radius,
            },
        };
        world.add_part(
            room,
            Part::scene(
                geometry,
                Vec3::from(centre),
                COUNTER_METAL,
                object_ids::FAUCET,
            )
            .rotated(axis.from_y()),
        );
    }
}

/// The back and side walls of [GR-xml] `backwall_chain.xml` with their backsplashes (object id
/// `WALLS`).
fn build_walls(world: &mut World, room: RigidBodyHandle) {
    let walls = object_ids::WALLS;
    for (wall, splash) in [(BACK_WALL_M, BACK_SPLASH_M), (SIDE_WALL_M, SIDE_SPLASH_M)] {
        // The wall collides whole but is drawn above its backsplash only (the splash, thicker on
        // both sides, hides the rest), so the renderer does not draw those pixels twice.
        collide(world, room, slab_of(wall, WALL_BLUE, walls));
        let (lo, hi) = wall;
        draw(
            world,
            room,
            slab([lo[0], lo[1], splash.1[2]], hi, WALL_BLUE, walls),
        );
        world.add_part(room, slab_of(splash, WALL_WHITE, walls));
    }
}

/// The stove of [GR-xml] `oven_chain.xml` on the fixed body `room` (world frame): the oven body
/// the kettle stands on, its window and door handles, the four burners, the hood (whose front
/// carries the knobs and the switch) and the light block under it. Between the stove top and the
/// hood is open space, as in the XML.
fn build_stove(world: &mut World, room: RigidBodyHandle) {
    let appliance = object_ids::APPLIANCE;
    // Oven: collides as its collision box, drawn as the metal body with the black top.
    collide(world, room, slab_of(OVEN_BOX_M, OVEN_METAL, appliance));
    let (body_lo, body_hi) = OVEN_BODY_M;
    draw(world, room, slab_of(OVEN_BODY_M, OVEN_METAL, appliance));
    draw(
        world,
        room,
        slab(
            [body_lo[0], body_lo[1], body_hi[2]],
            [body_hi[0], body_hi[1], STOVE_TOP_COUNTER_Z_M],
            OVEN_BLACK,
            appliance,
        ),
    );
    draw(world, room, slab_of(OVEN_WINDOW_M, OVEN_BLACK, appliance));
    let [bar_x, bar_y, bar_r, bar_half] = OVEN_HANDLE_BAR_M;
    let [left_x, right_x, standoff_y, standoff_r, standoff_half] = OVEN_HANDLE_STANDOFF_M;
    for z in OVEN_HANDLE_Z_M {
        world.add_part(
            room,
            Part::scene(
                Geometry::Cylinder {
                    half_height: bar_half,
                    radius: bar_r,
                },
                Vec3::new(bar_x, bar_y, z),
                OVEN_BLACK,
                appliance,
            )
            .rotated(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2)),
        );
        for x in [left_x, right_x] {
            world.add_part(
                room,
                Part::scene(
                    Geometry::Cylinder {
                        half_height: standoff_half,
                        radius: standoff_r,
                    },
                    Vec3::new(x, standoff_y, z),
                    OVEN_BLACK,
                    appliance,
                ),
            );
        }
    }
    // Burners: a metal rim ring around a black plate, drawn as 1 mm discs on the stove top (thin,
    // so that their sides cost the renderer next to nothing).
    let top = STOVE_TOP_COUNTER_Z_M;
    for xy in BURNER_XY_M {
        add_disc(
            world,
            room,
            xy,
            BURNER_RIM_RADIUS_M,
            [top, top + 0.001],
            OVEN_METAL,
            object_ids::BURNERS,
        );
        add_disc(
            world,
            room,
            xy,
            BURNER_PLATE_RADIUS_M,
            [top + 0.001, top + 0.002],
            OVEN_BLACK,
            object_ids::BURNERS,
        );
    }
    // Hood: collides as its collision box; drawn as a box open below, closed by the light block.
    let hood = object_ids::STOVE_HOOD;
    collide(world, room, slab_of(HOOD_BOX_M, OVEN_BLACK, hood));
    let ([x0, y0, z0], [x1, y1, z1]) = HOOD_DRAWN_M;
    let [opening_x, opening_y] = HOOD_OPENING_M;
    let ceiling = LIGHT_BLOCK_M.1[2];
    let hood_visuals = [
        ([x0, y0, ceiling], [x1, y1, z1]),
        ([x0, y0, z0], [x1, opening_y, ceiling]),
        ([x0, opening_y, z0], [-opening_x, y1, ceiling]),
        ([opening_x, opening_y, z0], [x1, y1, ceiling]),
    ];
    for corners in hood_visuals {
        draw(world, room, slab_of(corners, OVEN_BLACK, hood));
    }
    draw(
        world,
        room,
        slab_of(LIGHT_BLOCK_M, OVEN_BLOCK, object_ids::LIGHT_BLOCK),
    );
}

/// The kettle standing on its burner at its reset pose.
///
/// The kettle collides as the XML's five `kettle_collision` geoms (box, handle bar, two posts,
/// spout) in the free-object group, so it touches the scene (the stove top it stands on, the
/// counter, the microwave, ...) and the robot. It is drawn as the primitives of the XML's visual
/// geoms; the pot's mesh (`kettle.stl`: a rounded box 0.25 m square and 0.115 m high, a lid boss of
/// radius 0.03 to 0.13 m, a spout out to x -0.174) is drawn as the collision box, a lid boss and
/// the collision spout.
fn build_kettle(world: &mut World) -> RigidBodyHandle {
    let body = world.add_body(
        RigidBodyBuilder::dynamic()
            .pose(Pose::from_parts(
                Vec3::from(KETTLE_INIT_M),
                Quat::from_rotation_z(KETTLE_INIT_YAW_RAD),
            ))
            .can_sleep(true),
    );
    let id = object_ids::KETTLE;
    let free = |part: Part| Part {
        groups: groups::FREE_OBJECTS,
        friction: KETTLE_FRICTION,
        ..part
    };
    let light = 0.02;
    let half = Vec3::from(KETTLE_BOX_HALF_M);
    // Pot: collides as the XML's box and is drawn as it.
    world.add_part(
        body,
        free(Part::scene(
            Geometry::Cuboid { half_extents: half },
            Vec3::new(0.0, 0.0, half.z),
            KETTLE_WHITE,
            id,
        ))
        .with_mass(KETTLE_MASS_KG - 4.0 * light),
    );
    // Handle bar (collision and the drawn wood grip coincide) and the white rod inside it.
    let hz = KETTLE_HANDLE_Z_M;
    let [handle_r, handle_half] = KETTLE_HANDLE_M;
    world.add_part(
        body,
        free(rod(
            Vec3::new(-handle_half, 0.0, hz),
            Vec3::new(handle_half, 0.0, hz),
            handle_r,
            KETTLE_WOOD,
            id,
        ))
        .with_mass(light),
    );
    let (geometry, position, rotation) =
        crate::franka::capsule_between(Vec3::new(-0.115, 0.0, hz), Vec3::new(0.115, 0.0, hz), 0.02);
    world.add_visual(
        body,
        glam::Affine3A::from_rotation_translation(rotation, position),
        &geometry,
        KETTLE_WHITE,
        id,
    );
    for x in [-KETTLE_POST_X_M, KETTLE_POST_X_M] {
        // Collision post (invisible) ...
        collide(
            world,
            body,
            free(rod(
                Vec3::new(x, 0.0, 0.18 - 0.06),
                Vec3::new(x, 0.0, 0.18 + 0.06),
                0.023,
                KETTLE_WHITE,
                id,
            ))
            .with_mass(light),
        );
        // ... drawn as the XML's white post and its wood collar.
        for (z, r, h, paint) in [
            (0.186, 0.02, 0.07, KETTLE_WHITE),
            (0.22, 0.022, 0.015, KETTLE_WOOD),
        ] {
            let (geometry, position, rotation) = crate::franka::capsule_between(
                Vec3::new(x, 0.0, z - h),
                Vec3::new(x, 0.0, z + h),
                r,
            );
            world.add_visual(
                body,
                glam::Affine3A::from_rotation_translation(rotation, position),
                &geometry,
                paint,
                id,
            );
        }
    }
    // Spout: the XML's collision cylinder (axis = R_y(2.25) z), drawn as it.
    let spout_axis = Vec3::new(
        KETTLE_SPOUT_PITCH_RAD.sin(),
        0.0,
        KETTLE_SPOUT_PITCH_RAD.cos(),
    );
    let [spout_r, spout_half] = KETTLE_SPOUT_M;
    world.add_part(
        body,
        free(Part::scene(
            Geometry::Cylinder {
                half_height: spout_half,
                radius: spout_r,
            },
            Vec3::from(KETTLE_SPOUT_AT_M),
            KETTLE_WHITE,
            id,
        ))
        .rotated(Quat::from_rotation_arc(Vec3::Y, spout_axis))
        .with_mass(light),
    );
    // Lid boss (mesh: radius 0.03 from z 0.116 to 0.13) and the wood knob (sphere r 0.011 at 0.13).
    world.add_visual(
        body,
        glam::Affine3A::from_rotation_translation(
            Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            Vec3::new(0.0, 0.0, 0.123),
        ),
        &Geometry::Cylinder {
            half_height: 0.007,
            radius: 0.03,
        },
        KETTLE_WHITE,
        id,
    );
    world.add_visual(
        body,
        glam::Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.13)),
        // A sphere as a capsule with a 0.1 mm segment (the renderer needs a positive half-length).
        &Geometry::Capsule {
            half_height: 0.0001,
            radius: 0.011,
        },
        KETTLE_WOOD,
        id,
    );
    body
}

/// World position of the microwave handle at door angle `q` (rad).
pub fn microwave_handle_at(q: f32) -> Vec3 {
    Vec3::from(MICROWAVE_HINGE_M)
        + Quat::from_rotation_z(MICROWAVE_YAW_RAD + q) * Vec3::from(MICROWAVE_HANDLE_IN_DOOR_M)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance along `dir` from `origin` to the nearest scene collider of a built kitchen.
    fn first_hit(world: &World, origin: Vec3, dir: Vec3) -> Option<f32> {
        let ray = Ray::new(origin, dir);
        world
            .colliders
            .iter()
            .filter(|(_, c)| c.collision_groups() == groups::SCENE_PARTS)
            .filter_map(|(_, c)| c.shape().cast_ray(c.position(), &ray, 10.0, true))
            .reduce(f32::min)
    }

    #[test]
    fn the_stove_is_open_between_its_top_and_the_hood() {
        let mut world = World::new(0.002, 4);
        build_kitchen(&mut world);
        let top = STOVE_TOP_COUNTER_Z_M;
        let hood_bottom = HOOD_BOX_M.0[2];
        // Above the stove's middle and the back burners 4 and 3 (burners 1 and 2 are in front of
        // the hood).
        for [x, y] in [[0.0, 0.9], BURNER_XY_M[3], BURNER_XY_M[2]] {
            let at = Vec3::new(x, y, 1.9);
            let down = first_hit(&world, at, -Vec3::Z).expect("the stove top is below");
            let up = first_hit(&world, at, Vec3::Z).expect("the hood is above");
            assert!(
                (at.z - down - top).abs() < 1e-4,
                "({x}, {y}): stove top at {}",
                at.z - down
            );
            assert!(
                (at.z + up - hood_bottom).abs() < 1e-4,
                "({x}, {y}): hood at {}",
                at.z + up
            );
        }
        // Between them nothing stands from the stove's front to the back wall's face.
        let ahead = first_hit(&world, Vec3::new(0.0, 0.2, 1.9), Vec3::Y).expect("the back wall");
        assert!(
            (0.2 + ahead - BACK_WALL_M.0[1]).abs() < 1e-4,
            "back wall at y {}",
            0.2 + ahead
        );
    }

    #[test]
    fn the_slide_cabinet_is_an_open_shelf_behind_its_door() {
        let mut world = World::new(0.002, 4);
        let kitchen = build_kitchen(&mut world);
        // Fixed furniture only: through where the closed door stands, a ray meets the shelf's back.
        let fixed: Vec<_> = world
            .colliders
            .iter()
            .filter(|(_, c)| c.parent().is_some_and(|b| b != kitchen.slide_body))
            .map(|(h, _)| h)
            .collect();
        let ray = Ray::new(Vec3::new(0.1, 0.5, 2.6), Vec3::Y);
        let hit = fixed
            .iter()
            .filter_map(|&h| {
                let c = &world.colliders[h];
                c.shape().cast_ray(c.position(), &ray, 10.0, true)
            })
            .reduce(f32::min)
            .expect("the shelf's back");
        assert!(
            (0.5 + hit - SLIDE_CABINET_M[4].0[1]).abs() < 1e-4,
            "shelf back at y {}",
            0.5 + hit
        );
    }

    #[test]
    fn the_knobs_and_the_switch_sit_on_the_hood_front() {
        let (lo, hi) = HOOD_BOX_M;
        for knob in [KNOB_TOP_M, KNOB_BOTTOM_M] {
            let disc_back_y = knob[1] - (KNOB_DISC_M[2] - KNOB_DISC_M[1]);
            assert!(
                disc_back_y <= lo[1] && lo[1] - disc_back_y < 0.003,
                "disc back at y {disc_back_y}"
            );
            assert!(lo[2] < knob[2] && knob[2] < hi[2]);
        }
        // The switch base's back face is 3 mm into the hood, as the XML's mesh is.
        let base_back_y = SWITCH_PIVOT_M[1] + SWITCH_BASE_Y_M[1];
        assert!((base_back_y - 0.6784).abs() < 5e-4 && base_back_y > lo[1]);
        assert!(lo[2] < SWITCH_PIVOT_M[2] && SWITCH_PIVOT_M[2] < hi[2]);
    }
}
