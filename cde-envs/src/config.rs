//! `EnvConfig`: every knob of a task env, with the source or the assumption behind each default.
//!
//! Fields left `None` take the task's default (kitchen and Lift differ in control rate, step size
//! and workspace), so one config file can serve all five tasks.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::randomize::RandomizeConfig;

/// Which kitchen burner knob the `knob` task turns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Burner {
    /// Knob 4, `top burner` (PSL/RAPS naming, planseqlearn `kitchen_custom_envs.py`): goal -0.92 rad
    /// [D4RL OBS_ELEMENT_GOALS].
    #[default]
    Top,
    /// Knob 2, `bottom burner` (the D4RL alternative): goal -0.88 rad.
    Bottom,
}

/// How the sparse task reward is paid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardMode {
    /// 1 on every step whose state passes the success test (PSL's d4rl kitchen fork,
    /// `d4rl/kitchen/kitchen_envs.py`).
    #[default]
    PerStep,
    /// 1 on the first successful step of the episode only (D4RL / Gymnasium one-shot bonus).
    Once,
}

/// Which reward the env pays: the paper's sparse success reward, or a dense one for checking a
/// training pipeline.
///
/// `dense` is a **pipeline-checking tool, never the paper's setting** (CDE trains on the sparse
/// reward): an agent that cannot learn a task from it has a bug in its plumbing, not in its
/// exploration. Both read the same privileged state as the scripted policies and the
/// [`ExplorationMeasures`](crate::ExplorationMeasures): `d`, the distance from the tool point to
/// the concept object's grasp point (m), and `progress` in `[0, 1]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shaping {
    /// The sparse success reward alone, paid as [`EnvConfig::reward`] says (the paper's setting).
    #[default]
    Sparse,
    /// The sparse reward `r_sparse` (as [`EnvConfig::reward`] pays it) with shaping terms, where
    /// `d` is the tool point's distance to the concept object's grasp point:
    ///
    /// - **kitchen** (microwave, knob, switch, cabinet): `r = r_sparse + 0.25 reach +
    ///   0.5 progress` with `reach = 1 - tanh(2 d)` (1 at the grasp point, 0.62 at 20 cm, 0.18
    ///   at 50 cm: the handle starts half a metre and more from the hand, where robosuite's
    ///   `tanh(10 d)` would pay nothing; measured in `cde_envs::reward`). A step outside the success band pays at most 0.75, less than a successful
    ///   step's 1, so success stays the best state; with `reward = "per_step"` a step in the band
    ///   pays 1.5 to 1.75.
    /// - **lift**: robosuite's staged reward with `reward_shaping=True` and `reward_scale=1`
    ///   [RS-lift `Lift.reward`]: `r = r_sparse` on a successful step, else
    ///   `r = (reach + 0.25 grasp) / 2.25` with `reach = 1 - tanh(10 d)` (robosuite's: 1 at the
    ///   cube, 0.24 at 10 cm, about 0 beyond 30 cm), where `d` is measured to the cube centre and `grasp`
    ///   is 1 while both fingers touch the cube (robosuite's `_check_grasp`). The lifting stage is
    ///   the success itself: 2.25 unscaled, 1 after the scale 1/2.25, so with the default
    ///   `reward = "per_step"` this is robosuite's shaped reward exactly.
    Dense,
}

/// An axis-aligned box in world coordinates (m) that clamps the end-effector target.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBox {
    /// Lower corner (m).
    pub min_m: [f32; 3],
    /// Upper corner (m).
    pub max_m: [f32; 3],
}

impl WorkspaceBox {
    /// Clamps a point into the box.
    pub fn clamp(&self, p: glam::Vec3) -> glam::Vec3 {
        p.clamp(glam::Vec3::from(self.min_m), glam::Vec3::from(self.max_m))
    }

    /// Whether the point lies inside (boundary included).
    pub fn contains(&self, p: glam::Vec3) -> bool {
        (0..3).all(|i| p[i] >= self.min_m[i] && p[i] <= self.max_m[i])
    }
}

/// How the wrist camera's frames are shaded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderQuality {
    /// The reference scene's lights (MuJoCo's headlight and the model's lights: the kitchen's
    /// three directional lights, robosuite's one light; the kitchen hood's spot light is left
    /// out, see docs/mujoco_check.md)
    /// and procedural textures standing in for its texture images (metal, marble, wood, floor
    /// tiles, ceramic).
    #[default]
    Textured,
    /// One fixed light and flat colours: the look of CDE-rs before textures, for
    /// comparing with earlier runs. It renders at about the same cost (within the timing noise).
    Flat,
}

/// Parses the config's spelling (`"textured"`, `"flat"`), e.g. for a command-line flag.
impl std::str::FromStr for RenderQuality {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        use serde::de::{IntoDeserializer, value::Error as DeError};
        Self::deserialize(s.into_deserializer())
            .map_err(|e: DeError| format!("{s:?} is not a render quality: {e}"))
    }
}

/// The wrist camera (robosuite/PSL `eye_in_hand` [RS14 robot.xml, PSL's kitchen `chain0.xml`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Frame width (px); must match the renderer's.
    pub width: u32,
    /// Frame height (px); must match the renderer's.
    pub height: u32,
    /// Vertical field of view (degrees); 75 as in `eye_in_hand`.
    pub fovy_deg: f32,
    /// Near clip plane (m); small, so the fingers stay in view.
    pub near_m: f32,
    /// Far clip plane (m).
    pub far_m: f32,
    /// Camera position in the hand frame (m): 5 cm along the hand's `x`, as `eye_in_hand`.
    pub offset_in_hand_m: [f32; 3],
    /// Lights and textures of the reference scene, or the flat look.
    pub render_quality: RenderQuality,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 84,
            height: 84,
            fovy_deg: 75.0,
            near_m: 0.01,
            far_m: 4.0,
            offset_in_hand_m: [0.05, 0.0, 0.0],
            render_quality: RenderQuality::default(),
        }
    }
}

/// How the Panda's fingers are drawn; their collision shape is the pad box either way.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum FingerVisual {
    /// The collision pad itself: a 2.1 x 1.3 x 5.2 cm box per finger.
    Pad,
    /// The convex hull of the Panda finger's collision mesh (`collision/finger.stl`, 18
    /// vertices), scaled per axis of the finger frame: `x` across the finger, `y` its thickness
    /// (away from the gripping face), `z` its length. FrankaKitchen-v1 draws the finger meshes at
    /// `1.75 1.0 1.75` [GR-xml franka_assets/assets.xml, `finger_viz`]: fingers 3.7 cm wide and
    /// 9.4 cm long, which hide much of what lies just ahead of the hand. Painted the arm's white,
    /// as there.
    Mesh {
        /// Per-axis scale of the mesh, each in (0, 4].
        scale: [f32; 3],
    },
}

impl FingerVisual {
    /// FrankaKitchen-v1's fingers (the kitchen tasks' default).
    pub const KITCHEN: FingerVisual = FingerVisual::Mesh {
        scale: [1.75, 1.0, 1.75],
    };
}

/// Joint servo and gripper settings of the Panda.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Natural frequency of the arm joint position servos (rad/s). The servos are Rapier's
    /// acceleration-based implicit PD motors, critically damped; 30 rad/s settles in ~0.1 s.
    /// ASSUMPTION: the kitchen's MuJoCo servos (kp 870 with joint damping 100) are tuned for joint
    /// velocity control and lag far behind an end-effector controller.
    pub servo_frequency_rad_s: f32,
    /// Largest force one finger motor applies (N); 20 N as robosuite's Panda gripper.
    pub finger_force_n: f32,
    /// Largest joint-target change per control step is `velocity_limit_scale` times the Panda's
    /// joint velocity limit times the control period.
    pub velocity_limit_scale: f32,
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            servo_frequency_rad_s: 30.0,
            finger_force_n: 20.0,
            velocity_limit_scale: 1.0,
        }
    }
}

/// Every setting of a task env. Deserialises from TOML/JSON with unknown fields refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Agent step (control period, s). `None`: kitchen 0.08 (frame_skip 40 x 2 ms [RPL-env,
    /// GR-franka]), Lift 0.05 (robosuite control_freq 20 [RS14 base.py]).
    pub control_period_s: Option<f32>,
    /// Physics steps per control period. `None`: 8 for the kitchen, 5 for Lift, i.e. a 10 ms
    /// physics step. Each physics step runs `solver_iterations` Rapier substeps.
    pub physics_substeps: Option<u32>,
    /// Rapier `num_solver_iterations` (TGS-soft substeps inside one physics step). 2, measured:
    /// Rapier rebuilds the arm's multibody mass matrix on every substep, which is most of the
    /// step's cost; 2 substeps of 5 ms keep every scripted solve and the Lift grasp, at 4 the
    /// physics is 1.8x slower for no gain in the tests.
    pub solver_iterations: usize,
    /// Largest end-effector displacement per step (m) for an action component of 1. `None`:
    /// kitchen 0.03 (ASSUMPTION: the kitchen sources' per-step speed is unknown), Lift 0.03
    /// (robosuite's OSC_POSITION moves 0.05 [RS14 osc_position.json]; measured: at 0.05 the
    /// scripted Lift grasp loses the cube on 1 of 20 seeds, see `LIFT_MAX_DISPLACEMENT_M` in
    /// `tasks/lift.rs`).
    pub max_displacement_m: Option<f32>,
    /// The end-effector target is kept this close to the measured end-effector (m), so a blocked
    /// arm does not wind up a target far away. `None`: twice `max_displacement_m`.
    pub target_leash_m: Option<f32>,
    /// Box the end-effector target is clamped to. `None`: kitchen PSL box (-0.9, 0, 1.5) ..
    /// (0.7, 1.5, 3.25) (PSL's d4rl fork, `kitchen_multitask_v0.py`); Lift (-0.35, -0.35, 0.81) ..
    /// (0.35, 0.35, 1.25) (ASSUMPTION: the table top plus 45 cm of headroom).
    pub workspace: Option<WorkspaceBox>,
    /// Reward payment (per step in success, or once).
    pub reward: RewardMode,
    /// `"sparse"` (default, the paper's) or `"dense"` (a pipeline check only, never the paper's
    /// setting): see [`Shaping`] for the formulas and their scale.
    pub shaping: Shaping,
    /// End the episode (`terminated`) on the first successful step. PSL: no early termination.
    pub terminate_on_success: bool,
    /// Steps per episode before `truncated`. `None`: the task's (kitchen 280, Lift 250).
    pub episode_steps: Option<u32>,
    /// Which burner the `knob` task turns.
    pub knob: Burner,
    /// Wrist camera.
    pub camera: CameraConfig,
    /// Render a frame per observation. Without rendering, observations carry black frames and
    /// empty masks of the camera size (for state-only tests and benchmarks).
    pub render: bool,
    /// Standard deviation of the Gaussian noise on the initial arm joint angles (rad); robosuite's
    /// default 0.02 [RS-panda]. ASSUMPTION for the kitchen, which resets deterministically in the
    /// references [RPL-env, GR-kitchen]: the same noise, so that seeds differ.
    pub joint_noise_rad: f32,
    /// The reset hand orientation, pitched down about world `x` from the kitchen's init_qpos
    /// orientation (degrees) at the same tool point; the controller then holds it. `None`: 35 for
    /// the microwave, 0 otherwise. ASSUMPTION: with the init orientation held, the microwave handle
    /// (0.8 m left-forward of the base, at base height) is out of the Panda's reach; pitched 35
    /// degrees down it is reachable along the whole opening arc.
    pub reset_pitch_deg: Option<f32>,
    /// Arm servos and gripper.
    pub arm: ArmConfig,
    /// How the fingers are drawn (collision is unchanged). `None`: the reference's look,
    /// [`FingerVisual::KITCHEN`] in the kitchen tasks (FrankaKitchen-v1's 1.75-scaled finger
    /// meshes) and [`FingerVisual::Pad`] in Lift (robosuite draws its own, unscaled gripper).
    /// In TOML: `finger_visual = "pad"` or `finger_visual = { mesh = { scale = [1.75, 1.0, 1.75] } }`.
    /// Runs made before this field existed drew the pads in every task.
    pub finger_visual: Option<FingerVisual>,
    /// Visual domain randomisation (colours, tiled-texture scale, lights, wrist camera pose, the
    /// kettle's place), drawn per episode from the reset seed; off by default (the paper's
    /// setting), which leaves every frame as without it. See [`RandomizeConfig`] for the ranges.
    pub randomize: RandomizeConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            control_period_s: None,
            physics_substeps: None,
            solver_iterations: 2,
            max_displacement_m: None,
            target_leash_m: None,
            workspace: None,
            reward: RewardMode::PerStep,
            shaping: Shaping::Sparse,
            terminate_on_success: false,
            episode_steps: None,
            knob: Burner::Top,
            camera: CameraConfig::default(),
            render: true,
            joint_noise_rad: 0.02,
            reset_pitch_deg: None,
            arm: ArmConfig::default(),
            finger_visual: None,
            randomize: RandomizeConfig::default(),
        }
    }
}

/// Task-dependent defaults, filled in where the config says `None`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TaskDefaults {
    pub control_period_s: f32,
    pub physics_substeps: u32,
    pub max_displacement_m: f32,
    pub workspace: WorkspaceBox,
    pub episode_steps: u32,
    pub reset_pitch_deg: f32,
    pub finger_visual: FingerVisual,
}

/// The config with every `None` resolved for one task, checked.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct ResolvedConfig {
    pub control_period_s: f32,
    pub physics_substeps: u32,
    pub solver_iterations: usize,
    pub max_displacement_m: f32,
    pub target_leash_m: f32,
    pub workspace: WorkspaceBox,
    pub reward: RewardMode,
    pub shaping: Shaping,
    pub terminate_on_success: bool,
    pub episode_steps: u32,
    pub knob: Burner,
    pub camera: CameraConfig,
    pub render: bool,
    pub joint_noise_rad: f32,
    pub reset_pitch_deg: f32,
    pub arm: ArmConfig,
    pub finger_visual: FingerVisual,
    pub randomize: RandomizeConfig,
}

impl ResolvedConfig {
    /// Physics step (s).
    pub fn physics_dt_s(&self) -> f32 {
        self.control_period_s / self.physics_substeps as f32
    }
}

impl EnvConfig {
    /// A config without rendering (state-only envs for tests and physics benchmarks).
    pub fn without_render() -> Self {
        EnvConfig {
            render: false,
            ..EnvConfig::default()
        }
    }

    pub(crate) fn resolve(&self, defaults: &TaskDefaults) -> Result<ResolvedConfig> {
        let max_displacement_m = self
            .max_displacement_m
            .unwrap_or(defaults.max_displacement_m);
        let resolved = ResolvedConfig {
            control_period_s: self.control_period_s.unwrap_or(defaults.control_period_s),
            physics_substeps: self.physics_substeps.unwrap_or(defaults.physics_substeps),
            solver_iterations: self.solver_iterations,
            max_displacement_m,
            target_leash_m: self.target_leash_m.unwrap_or(2.0 * max_displacement_m),
            workspace: self.workspace.unwrap_or(defaults.workspace),
            reward: self.reward,
            shaping: self.shaping,
            terminate_on_success: self.terminate_on_success,
            episode_steps: self.episode_steps.unwrap_or(defaults.episode_steps),
            knob: self.knob,
            camera: self.camera,
            render: self.render,
            joint_noise_rad: self.joint_noise_rad,
            reset_pitch_deg: self.reset_pitch_deg.unwrap_or(defaults.reset_pitch_deg),
            arm: self.arm,
            finger_visual: self.finger_visual.unwrap_or(defaults.finger_visual),
            randomize: self.randomize,
        };
        resolved.check()?;
        Ok(resolved)
    }
}

fn positive(field: &'static str, value: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::Config {
            field,
            message: format!("must be a positive number, got {value}"),
        })
    }
}

impl ResolvedConfig {
    fn check(&self) -> Result<()> {
        positive("control_period_s", self.control_period_s)?;
        if self.physics_substeps == 0 || self.physics_substeps > 1000 {
            return Err(Error::Config {
                field: "physics_substeps",
                message: format!("must be in 1..=1000, got {}", self.physics_substeps),
            });
        }
        if self.solver_iterations == 0 || self.solver_iterations > 64 {
            return Err(Error::Config {
                field: "solver_iterations",
                message: format!("must be in 1..=64, got {}", self.solver_iterations),
            });
        }
        positive("max_displacement_m", self.max_displacement_m)?;
        positive("target_leash_m", self.target_leash_m)?;
        if self.target_leash_m < self.max_displacement_m {
            return Err(Error::Config {
                field: "target_leash_m",
                message: format!(
                    "must be at least max_displacement_m ({}), got {}",
                    self.max_displacement_m, self.target_leash_m
                ),
            });
        }
        let ws = &self.workspace;
        if (0..3).any(|i| {
            !(ws.min_m[i].is_finite() && ws.max_m[i].is_finite() && ws.min_m[i] < ws.max_m[i])
        }) {
            return Err(Error::Config {
                field: "workspace",
                message: format!(
                    "min_m must be below max_m on every axis, got {:?} .. {:?}",
                    ws.min_m, ws.max_m
                ),
            });
        }
        if self.episode_steps == 0 {
            return Err(Error::Config {
                field: "episode_steps",
                message: "must be at least 1".into(),
            });
        }
        if self.camera.width == 0 || self.camera.height == 0 {
            return Err(Error::Config {
                field: "camera",
                message: format!(
                    "width and height must be positive, got {}x{}",
                    self.camera.width, self.camera.height
                ),
            });
        }
        if !(self.camera.fovy_deg > 1.0 && self.camera.fovy_deg < 179.0) {
            return Err(Error::Config {
                field: "camera.fovy_deg",
                message: format!("must be in (1, 179) degrees, got {}", self.camera.fovy_deg),
            });
        }
        positive("camera.near_m", self.camera.near_m)?;
        if self.camera.far_m.is_nan() || self.camera.far_m <= self.camera.near_m {
            return Err(Error::Config {
                field: "camera.far_m",
                message: format!(
                    "must exceed near_m ({}), got {}",
                    self.camera.near_m, self.camera.far_m
                ),
            });
        }
        if !(self.joint_noise_rad.is_finite()
            && self.joint_noise_rad >= 0.0
            && self.joint_noise_rad < 0.5)
        {
            return Err(Error::Config {
                field: "joint_noise_rad",
                message: format!("must be in [0, 0.5) rad, got {}", self.joint_noise_rad),
            });
        }
        if !(self.reset_pitch_deg.is_finite() && self.reset_pitch_deg.abs() <= 60.0) {
            return Err(Error::Config {
                field: "reset_pitch_deg",
                message: format!("must be within +-60 degrees, got {}", self.reset_pitch_deg),
            });
        }
        positive("arm.servo_frequency_rad_s", self.arm.servo_frequency_rad_s)?;
        positive("arm.finger_force_n", self.arm.finger_force_n)?;
        positive("arm.velocity_limit_scale", self.arm.velocity_limit_scale)?;
        if let FingerVisual::Mesh { scale } = self.finger_visual
            && !scale.iter().all(|s| s.is_finite() && *s > 0.0 && *s <= 4.0)
        {
            return Err(Error::Config {
                field: "finger_visual.mesh.scale",
                message: format!("each axis must be in (0, 4], got {scale:?}"),
            });
        }
        self.randomize.check()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_quality_parses_the_config_spelling() {
        assert_eq!("flat".parse::<RenderQuality>(), Ok(RenderQuality::Flat));
        assert_eq!(
            "textured".parse::<RenderQuality>(),
            Ok(RenderQuality::Textured)
        );
        let err = "shiny".parse::<RenderQuality>().unwrap_err();
        assert!(err.contains("shiny") && err.contains("textured"), "{err}");
    }

    fn kitchen_defaults() -> TaskDefaults {
        TaskDefaults {
            control_period_s: 0.08,
            physics_substeps: 8,
            max_displacement_m: 0.03,
            workspace: WorkspaceBox {
                min_m: [-0.9, 0.0, 1.5],
                max_m: [0.7, 1.5, 3.25],
            },
            episode_steps: 280,
            reset_pitch_deg: 0.0,
            finger_visual: FingerVisual::KITCHEN,
        }
    }

    #[test]
    fn none_fields_take_the_task_defaults() {
        let resolved = EnvConfig::default().resolve(&kitchen_defaults()).unwrap();
        assert_eq!(resolved.control_period_s, 0.08);
        assert_eq!(resolved.target_leash_m, 0.06);
        assert!((resolved.physics_dt_s() - 0.01).abs() < 1e-7);
        assert_eq!(resolved.episode_steps, 280);
    }

    #[test]
    fn bad_values_name_their_field() {
        let cfg = EnvConfig {
            physics_substeps: Some(0),
            ..EnvConfig::default()
        };
        let err = cfg.resolve(&kitchen_defaults()).unwrap_err().to_string();
        assert!(err.contains("`physics_substeps`"), "{err}");
        let cfg = EnvConfig {
            workspace: Some(WorkspaceBox {
                min_m: [0.0, 0.0, 1.0],
                max_m: [1.0, 1.0, 0.5],
            }),
            ..EnvConfig::default()
        };
        let err = cfg.resolve(&kitchen_defaults()).unwrap_err().to_string();
        assert!(err.contains("`workspace`"), "{err}");
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err =
            serde_json::from_str::<EnvConfig>(r#"{"render": false, "substeps": 3}"#).unwrap_err();
        assert!(
            err.to_string().contains("unknown field `substeps`"),
            "{err}"
        );
        let cfg: EnvConfig =
            serde_json::from_str(r#"{"knob": "bottom", "reward": "once"}"#).unwrap();
        assert_eq!(cfg.knob, Burner::Bottom);
        assert_eq!(cfg.reward, RewardMode::Once);
    }

    #[test]
    fn shaping_reads_sparse_or_dense_and_names_the_choices_otherwise() {
        assert_eq!(EnvConfig::default().shaping, Shaping::Sparse);
        let cfg: EnvConfig = serde_json::from_str(r#"{"shaping": "dense"}"#).unwrap();
        assert_eq!(cfg.shaping, Shaping::Dense);
        let resolved = cfg.resolve(&kitchen_defaults()).unwrap();
        assert_eq!(resolved.shaping, Shaping::Dense);
        let err = serde_json::from_str::<EnvConfig>(r#"{"shaping": "shaped"}"#)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown variant `shaped`") && err.contains("`sparse` or `dense`"),
            "{err}"
        );
    }
}
