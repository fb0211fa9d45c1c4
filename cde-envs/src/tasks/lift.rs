//! Lift (robosuite): grasp the cube on the table and raise its centre above 0.84 m, 4 cm above the
//! table top [RS-lift _check_success]. Table top at 0.8 m; cube half-size U[0.020, 0.022] m, placed within +-3 cm
//! of the table centre with a uniform random yaw, 1 cm above the top (it drops on reset).
//!
//! Scripted solve: above the cube with the gripper open, down to the cube's centre, close, lift
//! 25 cm and hold.

use cde_core::{Action, Result, TaskSpec};
use glam::{Affine3A, Quat, Vec3};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{ObjectState, Task, TaskObject, TaskWorld, base_pose, perturb_arm, uniform};
use crate::config::{FingerVisual, ResolvedConfig, TaskDefaults, WorkspaceBox};
use crate::franka::{FINGER_MAX_M, Franka};
use crate::policy::{CLOSED, Leg, OPEN, PrivilegedState, ScriptedPolicy, hold};
use crate::reward::{self, ExplorationMeasures};
use crate::world::{
    Geometry, Paint, Part, Visual, World, groups, mujoco_directional, mujoco_lighting, object_ids,
};
use cde_render::{Lighting, Texture};

/// Table top height (m) [RS-lift table_offset].
pub(crate) const LIFT_TABLE_TOP_Z_M: f32 = 0.80;
/// Table half-size (m): 0.8 x 0.8 x 0.05 [RS-lift].
const TABLE_HALF_M: [f32; 3] = [0.4, 0.4, 0.025];
/// Robot base: 0.56 m behind the table centre, link 0 at 0.912 m [RS-panda, derived].
const BASE_M: [f64; 3] = [-0.56, 0.0, 0.912];
/// robosuite Panda init_qpos [RS-panda].
const INIT_Q: [f64; 7] = [
    0.0,
    std::f64::consts::PI / 16.0,
    0.0,
    -std::f64::consts::FRAC_PI_2 - std::f64::consts::FRAC_PI_3,
    0.0,
    std::f64::consts::PI - 0.2,
    std::f64::consts::FRAC_PI_4,
];
/// `grip_site` 0.097 m past the hand frame [RS14 panda_gripper.xml].
const TCP_OFFSET_M: f64 = 0.097;
/// Cube half-size range (m) and placement half-range (m) [RS-lift, placement sampler].
const CUBE_HALF_RANGE_M: [f32; 2] = [0.020, 0.022];
const CUBE_PLACEMENT_M: f32 = 0.03;
const CUBE_DROP_M: f32 = 0.01;
/// Cube density (kg/m^3) and friction [RS14 BoxObject].
const CUBE_DENSITY: f32 = 1000.0;
const CUBE_FRICTION: f32 = 1.0;
/// Success: cube centre above the table top by this much (m) [RS-lift _check_success].
const SUCCESS_LIFT_M: f32 = 0.04;
/// Largest target displacement per step (m): 0.03, not robosuite OSC_POSITION's 0.05 m per
/// policy step [RS14 osc_position.json], measured (10 ms physics steps, 2 solver substeps,
/// scripted solve on seeds 0-19): at 0.03 every seed grasps, lifts and still holds the cube at
/// the end of the episode (first success at step 18-27, mean 21.9); at 0.05, on seed 6 the hand
/// swings 2 cm sideways past its pre-grasp point and the closing fingers then squeeze the cube
/// out sideways (the episode's one "successful" step is the cube tumbling past 0.84 m), so only
/// 19 of 20 hold it, and the solve is no faster (first success at step 13-26, mean 22.3). A
/// slower final approach in the scripted policy might allow 0.05; not tried.
const LIFT_MAX_DISPLACEMENT_M: f32 = 0.03;

/// The table top: material `table_ceramic` (texture ceramic.png, mean colour (0.975, 0.973, 0.955),
/// specular 0.2) [RS-lift table_arena.xml].
const TABLE_PAINT: Paint = Paint {
    color: [0.975, 0.973, 0.955],
    specular: 0.2,
    texture: Texture::Ceramic,
};
/// The table legs: `table_legs_metal` (steel-brushed.png, mean 0.714).
const LEG_PAINT: Paint = Paint::glossy(0.714, 0.714, 0.714).with_texture(Texture::Metal);
/// The cube: `cube_redwood_mat` (red-wood.png, mean (0.721, 0.235, 0.279), specular 0.4)
/// [RS14 BoxObject in Lift].
const CUBE_PAINT: Paint = Paint {
    color: [0.721, 0.235, 0.279],
    specular: 0.4,
    texture: Texture::Wood,
};
/// The floor: `floorplane` (light-gray-floor-tile.png, mean (0.766, 0.729, 0.695), planks a
/// quarter of the image, `texrepeat 2` per metre: 12.5 cm).
const FLOOR_PAINT: Paint =
    Paint::matte(0.766, 0.729, 0.695).with_texture(Texture::Tiles { size_m: 0.125 });
/// robosuite's arena walls, visual only: (centre, MuJoCo quaternion (w, x, y, z), half-size) of
/// `wall_leftcorner_visual`, `wall_rightcorner_visual`, `wall_left_visual`, `wall_right_visual`
/// and `wall_rear_visual`, material `walls_mat` (light-gray-plaster.png, mean (0.873, 0.857,
/// 0.831)) [RS14 table_arena.xml].
#[rustfmt::skip]
const WALLS: [([f32; 3], [f32; 4], [f32; 3]); 5] = [
    ([-1.25, 2.25, 1.5], [0.653_281_5, 0.653_281_5, 0.270_598_1, 0.270_598_1], [1.06, 1.5, 0.01]),
    ([-1.25, -2.25, 1.5], [0.653_281_5, 0.653_281_5, -0.270_598_1, -0.270_598_1], [1.06, 1.5, 0.01]),
    ([1.25, 3.0, 1.5], [0.7071, 0.7071, 0.0, 0.0], [1.75, 1.5, 0.01]),
    ([1.25, -3.0, 1.5], [0.7071, -0.7071, 0.0, 0.0], [1.75, 1.5, 0.01]),
    ([-2.0, 0.0, 1.5], [0.5, 0.5, 0.5, 0.5], [1.5, 1.5, 0.01]),
];
const WALL_PAINT: Paint = Paint {
    color: [0.873, 0.857, 0.831],
    specular: 0.1,
    texture: Texture::Ceramic,
};
/// robosuite's one light, directional along (-0.192, -0.192, -0.962), diffuse 0.7, specular 0.3
/// [RS14 table_arena.xml], plus MuJoCo's headlight.
fn lift_lighting() -> Lighting {
    mujoco_lighting([mujoco_directional(
        Vec3::new(-0.192, -0.192, -0.962),
        0.7,
        0.3,
    )])
}

pub(crate) struct Lift;

impl Task for Lift {
    fn spec(&self) -> &'static TaskSpec {
        TaskSpec::get("lift").expect("registered in cde-core")
    }

    fn defaults(&self) -> TaskDefaults {
        TaskDefaults {
            control_period_s: 0.05,
            physics_substeps: 5,
            max_displacement_m: LIFT_MAX_DISPLACEMENT_M,
            workspace: WorkspaceBox {
                min_m: [-0.35, -0.35, 0.81],
                max_m: [0.35, 0.35, 1.25],
            },
            episode_steps: self.spec().episode_steps,
            reset_pitch_deg: 0.0,
            finger_visual: FingerVisual::Pad,
        }
    }

    fn build(&self, cfg: &ResolvedConfig) -> TaskWorld {
        let mut world = World::new(cfg.physics_dt_s(), cfg.solver_iterations);
        world.lighting = lift_lighting();
        let room = world.add_body(RigidBodyBuilder::fixed());
        // The floor collides: a cube pushed or dropped off the table lands on it (as on
        // robosuite's arena floor) instead of falling for the rest of the episode.
        // robosuite's floor plane reaches 3 m from the table centre.
        world.add_part(
            room,
            Part::scene(
                Geometry::cuboid(3.0, 3.0, 0.01),
                Vec3::new(0.0, 0.0, -0.01),
                FLOOR_PAINT,
                object_ids::FURNITURE,
            ),
        );
        for (centre, [w, x, y, z], [hx, hy, hz]) in WALLS {
            world.add_visual(
                room,
                Affine3A::from_rotation_translation(
                    Quat::from_xyzw(x, y, z, w).normalize(),
                    Vec3::from(centre),
                ),
                &Geometry::cuboid(hx, hy, hz),
                WALL_PAINT,
                object_ids::FURNITURE,
            );
        }
        let [hx, hy, hz] = TABLE_HALF_M;
        world.add_part(
            room,
            Part::scene(
                Geometry::cuboid(hx, hy, hz),
                Vec3::new(0.0, 0.0, LIFT_TABLE_TOP_Z_M - hz),
                TABLE_PAINT,
                object_ids::FURNITURE,
            ),
        );
        let leg = Geometry::cuboid(0.02, 0.02, 0.5 * (LIFT_TABLE_TOP_Z_M - 2.0 * hz));
        for (x, y) in [(-0.35, -0.35), (-0.35, 0.35), (0.35, -0.35), (0.35, 0.35)] {
            world.add_visual(
                room,
                Affine3A::from_translation(Vec3::new(x, y, 0.5 * (LIFT_TABLE_TOP_Z_M - 2.0 * hz))),
                &leg,
                LEG_PAINT,
                object_ids::FURNITURE,
            );
        }
        let mount = Geometry::Cylinder {
            half_height: 0.5 * BASE_M[2] as f32,
            radius: 0.13,
        };
        world.add_visual(
            room,
            Affine3A::from_rotation_translation(
                Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
                Vec3::new(BASE_M[0] as f32, 0.0, 0.5 * BASE_M[2] as f32),
            ),
            &mount,
            Paint::matte(0.2, 0.2, 0.22),
            object_ids::FURNITURE,
        );

        // The cube: unit geometry scaled per episode.
        let half = CUBE_HALF_RANGE_M[0];
        let body = world.add_body(
            RigidBodyBuilder::dynamic()
                .translation(Vec3::new(0.0, 0.0, LIFT_TABLE_TOP_Z_M + half))
                .can_sleep(false),
        );
        let collider = ColliderBuilder::cuboid(half, half, half)
            .density(CUBE_DENSITY)
            .friction(CUBE_FRICTION)
            .collision_groups(groups::FREE_OBJECTS)
            .build();
        let collider = world
            .colliders
            .insert_with_parent(collider, body, &mut world.bodies);
        world.add_visual(
            body,
            Affine3A::IDENTITY,
            &Geometry::cuboid(1.0, 1.0, 1.0),
            CUBE_PAINT,
            object_ids::CUBE,
        );
        let visual = world.visuals.len() - 1;
        world.visuals[visual].scale = half;

        let franka = Franka::build(
            &mut world,
            base_pose(BASE_M, 0.0),
            TCP_OFFSET_M,
            &cfg.arm,
            cfg.finger_visual,
            &INIT_Q,
            FINGER_MAX_M,
        );
        TaskWorld {
            world,
            franka,
            object: TaskObject::Cube {
                body,
                collider,
                visual,
                half_size_m: half,
            },
            reset_q: INIT_Q,
            reset_finger_m: FINGER_MAX_M,
        }
    }

    fn randomize(&self, tw: &mut TaskWorld, rng: &mut ChaCha8Rng, cfg: &ResolvedConfig) {
        perturb_arm(tw, rng, cfg.joint_noise_rad);
        let half = uniform(rng, CUBE_HALF_RANGE_M[0], CUBE_HALF_RANGE_M[1]);
        let x = uniform(rng, -CUBE_PLACEMENT_M, CUBE_PLACEMENT_M);
        let y = uniform(rng, -CUBE_PLACEMENT_M, CUBE_PLACEMENT_M);
        let yaw = uniform(rng, 0.0, std::f32::consts::TAU);
        let TaskObject::Cube {
            body,
            collider,
            visual,
            half_size_m,
        } = &mut tw.object
        else {
            unreachable!("the Lift task object is the cube")
        };
        *half_size_m = half;
        let World {
            bodies,
            colliders,
            visuals,
            ..
        } = &mut tw.world;
        let c = &mut colliders[*collider];
        c.set_shape(SharedShape::cuboid(half, half, half));
        c.set_density(CUBE_DENSITY);
        let rb = &mut bodies[*body];
        rb.set_position(
            Pose::from_parts(
                Vec3::new(x, y, LIFT_TABLE_TOP_Z_M + half + CUBE_DROP_M),
                Quat::from_rotation_z(yaw),
            ),
            true,
        );
        rb.set_linvel(Vec3::ZERO, true);
        rb.set_angvel(Vec3::ZERO, true);
        let v: &mut Visual = &mut visuals[*visual];
        v.scale = half;
    }

    fn is_success(&self, object: &ObjectState) -> bool {
        object.q > LIFT_TABLE_TOP_Z_M + SUCCESS_LIFT_M
    }

    /// The cube centre from resting on the table (table top + half-size) to the success height.
    fn progress(&self, object: &ObjectState) -> f32 {
        reward::progress_between(
            object.q,
            LIFT_TABLE_TOP_Z_M + object.size_m,
            LIFT_TABLE_TOP_Z_M + SUCCESS_LIFT_M,
        )
    }

    fn dense_reward(
        &self,
        sparse: f32,
        success: bool,
        measures: &ExplorationMeasures,
        tw: &TaskWorld,
    ) -> f32 {
        reward::lift_dense(sparse, success, measures, is_grasping(tw))
    }

    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        vec![vec![object_ids::CUBE]]
    }

    fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        Box::new(LiftPolicy::default())
    }
}

/// robosuite's `_check_grasp` for the Panda gripper: both finger pads touch the cube.
fn is_grasping(tw: &TaskWorld) -> bool {
    let TaskObject::Cube { collider, .. } = &tw.object else {
        unreachable!("the Lift task object is the cube")
    };
    tw.franka
        .finger_colliders
        .iter()
        .all(|&pad| tw.world.is_touching(pad, *collider))
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
enum Phase {
    #[default]
    Above,
    Descend,
    Close,
    Raise,
    Hold,
}

#[derive(Debug, Default)]
struct LiftPolicy {
    phase: Phase,
    timer: u32,
    raise_goal: Vec3,
}

impl ScriptedPolicy for LiftPolicy {
    fn reset(&mut self) {
        *self = LiftPolicy::default();
    }

    fn act(&mut self, s: &PrivilegedState) -> Result<Action> {
        self.timer += 1;
        let cube = s.grasp_point_m;
        let action = match self.phase {
            Phase::Above => {
                let (action, arrived) = Leg {
                    goal: cube + Vec3::new(0.0, 0.0, 0.08),
                    gripper: OPEN,
                    tolerance_m: 0.01,
                }
                .drive(s);
                if arrived {
                    self.phase = Phase::Descend;
                }
                action
            }
            Phase::Descend => {
                let (action, arrived) = Leg {
                    goal: cube,
                    gripper: OPEN,
                    tolerance_m: 0.006,
                }
                .drive(s);
                if arrived || self.timer > 80 {
                    self.phase = Phase::Close;
                    self.timer = 0;
                }
                action
            }
            Phase::Close => {
                if self.timer >= 8 {
                    self.phase = Phase::Raise;
                    self.raise_goal = s.tcp_m + Vec3::new(0.0, 0.0, 0.25);
                }
                hold(CLOSED)
            }
            Phase::Raise => {
                let (action, arrived) = Leg {
                    goal: self.raise_goal,
                    gripper: CLOSED,
                    tolerance_m: 0.01,
                }
                .drive(s);
                if arrived {
                    self.phase = Phase::Hold;
                }
                action
            }
            Phase::Hold => hold(CLOSED),
        };
        Ok(action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::EnvConfig;

    #[test]
    fn a_cube_off_the_table_lands_on_the_floor() {
        let cfg = EnvConfig::default().resolve(&Lift.defaults()).unwrap();
        let mut tw = Lift.build(&cfg);
        let TaskObject::Cube { body, half_size_m, .. } = tw.object else { unreachable!("the Lift object is the cube") };
        // Beside the table (its top is 0.8 m up), half a metre above the floor.
        tw.world.bodies[body].set_translation(Vec3::new(0.75, 0.0, 0.5), true);
        for _ in 0..300 {
            tw.world.step();
        }
        let z = tw.world.bodies[body].translation().z;
        assert!((z - half_size_m).abs() < 0.005, "the cube rests on the floor at z = {half_size_m}, got {z}");
    }
}
