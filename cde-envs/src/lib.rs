//! The five CDE tasks on Rapier: Franka Kitchen's microwave, knob, light switch and slide cabinet,
//! and robosuite's Lift, with a Franka Panda under end-effector position control and a wrist
//! camera drawn by `cde-render`.
//!
//! `cde-envs` owns the physics scenes (built from the numbers of public sources, listed under
//! Sources below), the arm model and its controller, reset distributions, sparse success tests,
//! scene snapshots for the renderer and the scripted reference policies. It never trains anything
//! and never decides which masks an agent is given: observations carry the ground-truth masks, and
//! a [`cde_core::MaskSource`] downstream degrades them.
//!
//! Principal types: [`TaskEnv`] (one env, a [`cde_core::Env`]), built by [`make_env`];
//! [`BatchEnv`] (a [`cde_core::VecEnv`] stepping N envs on rayon and rendering them in one batch),
//! built by [`make_vec_env`]; [`EnvConfig`] (every knob, serde); [`PrivilegedState`] and
//! [`ScriptedPolicy`] (ground truth and the reference solves, [`scripted_policy`]);
//! [`ExplorationMeasures`] (per step, from the same ground truth: the hand's distance to the
//! concept object and the task's progress towards success, for logging exploration).
//!
//! # Model choices
//!
//! - **Arm**: one reduced-coordinate multibody rooted at a fixed base: 7 revolute joints with the
//!   Panda's limits and modified-DH offsets, 2 prismatic fingers (0-4 cm each), capsule and box
//!   colliders following the links. Link gravity is off (the real Panda compensates gravity).
//! - **Controller**: `(dx, dy, dz, gripper)` in `[-1, 1]^4`; the Cartesian target moves by up to
//!   `max_displacement_m` (3 cm) per step, is clamped to the workspace box and leashed to the hand;
//!   the hand orientation is held at the reset orientation; damped-least-squares IK (with a
//!   null-space pull to the reset posture) gives joint targets that implicit PD servos track,
//!   ramped over the physics substeps. Gripper -1 open, +1 closed. Lift keeps 3 cm rather than
//!   robosuite's 5 cm, measured: at 5 cm the scripted grasp loses the cube on 1 of 20 seeds.
//! - **Timing**: kitchen 0.08 s per step (12.5 Hz, the kitchen's 40 x 2 ms), Lift 0.05 s (20 Hz,
//!   robosuite); both as physics steps of 10 ms (8 and 5 per step), each with 2 Rapier solver
//!   substeps (5 ms). Measured choice: every scripted solve and the Lift grasp hold at this rate,
//!   and the multibody mass matrix Rapier rebuilds per substep is most of a step's cost.
//! - **Articulated kitchen parts** are 1-DoF multibodies, because Rapier's multibody joints carry
//!   MuJoCo's per-DoF damping, frictionloss and armature.
//!
//! # Assumptions (each a config field)
//!
//! The kitchen resets with the same 0.02 rad joint noise as robosuite (`joint_noise_rad`; the
//! references reset deterministically); the microwave task starts with the hand pitched 35
//! degrees down (`reset_pitch_deg`), because with the kitchen's init orientation held the handle
//! is out of reach; the knob task turns the top burner (`knob`); reward is 1 per successful step
//! (`reward`) and nothing else (`shaping`; `"dense"` adds reaching and progress terms, a
//! pipeline check, never the paper's setting); no early termination (`terminate_on_success`);
//! Lift episodes last 250 steps (`episode_steps`). Scene details the sources leave open (fixed, not config): the knobs and
//! the light switch sit on a stove front at `y = 0.69` m reaching z 2.40 m; a knob's grip bar is
//! vertical at angle 0; knobs 1 and 3, the hinge-cabinet doors are fixed; the microwave door and
//! the slide door weigh 1 kg; the kettle is a free body at its `init_qpos` pose (no task's
//! object); the burner/light display followers are left out; the STL meshes are replaced by the
//! collision primitives.
//! The concept masks follow the concept names of `cde_core::TaskSpec`: the microwave and cabinet
//! masks cover the handle (bar and standoffs) only, not the whole door body a SEAR-style body mask
//! (sear-rl/sear-rl) would (`TaskEnv::concept_object_ids` lists the ids behind each mask).
//!
//! ## What a reset randomises
//!
//! `reset(seed)` seeds one ChaCha8 generator with `seed` and redraws everything below from a clone
//! of the task's template world; nothing else is random (no observation noise: the masks are
//! degraded downstream). References: FrankaKitchen-v1 = [GR-franka] `reset_model`, `_get_obs` and
//! [GR-kitchen] `init_qpos`, `_get_obs`; Lift = [RS-lift] `_load_model`, `_reset_internal`, with
//! robosuite's `robots/robot.py` (`Robot.reset`), `utils/placement_samplers.py`
//! (`UniformRandomSampler`) and `utils/mjcf_utils.py` (`get_size`).
//!
//! | Task | CDE-rs | Reference |
//! |---|---|---|
//! | Microwave, Knob, Switch, Cabinet | Arm joints 1-7: the reset posture + N(0, `joint_noise_rad` = 0.02 rad) each, then clamped 0.01 rad inside the limits. Fixed: fingers (3.7 cm each), every kitchen joint (0), the kettle (its `init_qpos` pose). The reset posture is the kitchen `init_qpos` (knob, switch, cabinet) or its 35-degree pitched IK solve (microwave, `reset_pitch_deg`). | No reset randomness: qpos = the fixed `init_qpos` (kitchen joints within 7 mrad of 0, the kettle at its pose), qvel = 0. Only per-step observation noise, uniform: +-`robot_noise_ratio` (0.01) x `pos_noise_amp` (0.1, `franka_config.xml`) = +-0.001 rad on the 9 robot joints, +-`object_noise_ratio` (0.0005) x amp (0.0005 to 0.1) on the object joints; it also feeds the joint-velocity controller. D4RL's `kitchen_multitask_v0.py`: the same fixed reset, `robot_noise_ratio` 0.1; PSL's d4rl fork: 0. |
//! | Lift | Arm joints: robosuite's `init_qpos` + N(0, 0.02 rad) each, clamped as above. Cube: one half-size U[0.020, 0.022) m for all three axes; centre x, y each U[-0.03, 0.03) m about the table centre; yaw U[0, 2 pi); centre 1 cm above its resting height (it drops). Fixed: fingers open, 4 cm each. | `initialization_noise="default"` = `{"magnitude": 0.02, "type": "gaussian"}`: N(0, 0.02 rad) on the 7 arm joints, unclamped; gripper at its `init_qpos` (2.08 cm each finger). `BoxObject(size_min=[0.020]*3, size_max=[0.022]*3)`: each half-extent drawn on its own (a box, not always a cube), redrawn per reset (`hard_reset=True`). `UniformRandomSampler(x_range=[-0.03, 0.03], y_range=[-0.03, 0.03], rotation=None` (yaw U[0, 2 pi)), `ensure_object_boundary_in_range=False, reference_pos=table_offset, z_offset=0.01)`. |
//!
//! So Lift matches robosuite up to the cube's one half-size (robosuite's three differ by up to
//! 2 mm), the clamp (not reached at 0.02 rad) and the fingers' fixed opening. The kitchen tasks
//! are stochastic where the reference is not, but barely, which matters for evaluation: seeds
//! differ only in the arm jitter, about 1.5 cm median (3.2 cm at the 95th percentile) at the tool
//! point and 2.5 degrees at the hand (derived from the DH table, not measured in the env), with
//! the hand held at the jittered orientation all episode, every object starting in the same
//! place, and for knob, switch and cabinet joint 2's noise one-sided, because its reset value
//! sits on the clamp (the XML value lies past the standard limit).
//!
//! # Sources
//!
//! The bracket tags in this crate's docs name public files:
//!
//! - `RPL-env`, `RPL-assets`, `RPL-franka`: google-research/relay-policy-learning,
//!   `adept_envs/adept_envs/franka/kitchen_multitask_v0.py`,
//!   `adept_models/kitchen/assets/*_chain.xml`, `third_party/franka/assets/chain0.xml`.
//! - `GR-xml`, `GR-kitchen`, `GR-franka`: Farama-Foundation/Gymnasium-Robotics,
//!   `gymnasium_robotics/envs/assets/kitchen_franka/` (XML), `envs/franka_kitchen/kitchen_env.py`
//!   and `franka_env.py`.
//! - `D4RL`: Farama-Foundation/D4RL `d4rl/kitchen/kitchen_envs.py` (`OBS_ELEMENT_GOALS`,
//!   `BONUS_THRESH`). PSL's d4rl fork (mihdalal/d4rl, branch `psl_release`, RAPS lineage) has the
//!   same file, and its end-effector mode and wrist camera in `kitchen_multitask_v0.py` and
//!   `chain0.xml`.
//! - PSL: mihdalal/planseqlearn (`kitchen_dm_env.py`, `kitchen_custom_envs.py`, `cfgs/task/*.yaml`).
//! - `RS-lift`, `RS-panda`: ARISE-Initiative/robosuite `environments/manipulation/lift.py`,
//!   `models/robots/manipulators/panda_robot.py`; `RS14`: robosuite v1.4.0 (PSL's fork
//!   mihdalal/robosuite, branch `psl_release`), e.g. `models/assets/robots/panda/robot.xml`.
//! - `MDH`: the Panda's modified-DH table and limits (frankaemika.github.io/docs/control_parameters.html).
//!
//! # Example
//!
//! ```
//! use cde_core::{Action, Env};
//! use cde_envs::{EnvConfig, make_env, scripted_policy};
//!
//! let mut env = make_env("switch", &EnvConfig::without_render(), None)?;
//! let mut policy = scripted_policy("switch")?; // or env.scripted_policy(), which follows the config
//! env.reset(7)?;
//! let mut solved = false;
//! for _ in 0..120 {
//!     let action = policy.act(&env.privileged())?;
//!     solved |= env.step(&action)?.info.success;
//! }
//! assert!(solved);
//! // A NaN action never reaches the physics.
//! assert!(env.step(&Action::new(vec![f32::NAN, 0.0, 0.0, 0.0])).is_err());
//! # Ok::<(), cde_core::Error>(())
//! ```

mod config;
mod controller;
mod env;
mod error;
mod franka;
mod kinematics;
mod kitchen;
mod policy;
mod randomize;
mod reward;
mod rollouts;
mod snapshot;
mod tasks;
mod vec_env;
mod world;

pub use config::{
    ArmConfig, Burner, CameraConfig, EnvConfig, FingerVisual, RenderQuality, RewardMode, Shaping,
    WorkspaceBox,
};
pub use env::{TaskEnv, finger_visual_of, make_env, scripted_policy};
pub use error::{Error, Result};
pub use kinematics::{ForwardKinematics, IkParams, IkSolution, PandaKinematics};
pub use policy::{PrivilegedState, ScriptedPolicy};
pub use randomize::{APPEARANCE_STREAM, RandomizeConfig};
pub use reward::ExplorationMeasures;
pub use rollouts::{Rollouts, record_rollouts, record_rollouts_with, rollouts_with};
pub use snapshot::wrist_camera_pose;
pub use vec_env::{BatchEnv, make_vec_env};
pub use world::object_ids;
