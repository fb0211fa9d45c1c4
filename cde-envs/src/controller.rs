//! End-effector position control, the paper's controller.
//!
//! An action `(dx, dy, dz, gripper)` in `[-1, 1]^4` moves a Cartesian target by at most
//! `max_displacement_m` per axis, clamps it to the workspace box and keeps it within
//! `target_leash_m` of the measured tool point; the hand orientation is held at the reset
//! orientation (as robosuite's `OSC_POSITION`). Damped-least-squares IK turns the target into joint
//! angles, which the joint position servos track; the servo targets are ramped linearly across the
//! physics substeps of one control period with the matching feed-forward velocity. The gripper
//! maps `-1` to open (4 cm per finger) and `+1` to closed, linearly in between.

use glam::{DQuat, Vec3};

use crate::config::{ResolvedConfig, WorkspaceBox};
use crate::franka::{FINGER_MAX_M, Franka};
use crate::kinematics::{ARM_DOF, IkParams, JOINT_VELOCITY_MAX_RAD_S};
use crate::world::World;

/// Joint-space plan of one control period.
#[derive(Clone, Debug)]
pub(crate) struct JointPlan {
    from: [f64; ARM_DOF],
    to: [f64; ARM_DOF],
    velocity: [f64; ARM_DOF],
    pub finger_m: f32,
}

impl JointPlan {
    /// Servo target after `k + 1` of `n` substeps.
    pub fn at(&self, k: u32, n: u32) -> [f64; ARM_DOF] {
        let alpha = f64::from(k + 1) / f64::from(n);
        std::array::from_fn(|i| self.from[i] + alpha * (self.to[i] - self.from[i]))
    }

    /// Feed-forward joint velocity.
    pub fn velocity(&self) -> &[f64; ARM_DOF] {
        &self.velocity
    }
}

/// The controller state of one episode.
#[derive(Clone, Debug)]
pub(crate) struct EeController {
    max_displacement_m: f32,
    target_leash_m: f32,
    workspace: WorkspaceBox,
    control_period_s: f64,
    velocity_limit_scale: f64,
    ik: IkParams,
    hold_rotation: DQuat,
    rest_q: [f64; ARM_DOF],
    q_command: [f64; ARM_DOF],
    target: Vec3,
}

impl EeController {
    /// A controller at rest at the arm's current posture.
    pub fn new(cfg: &ResolvedConfig, franka: &Franka, world: &World) -> Self {
        let mut controller = EeController {
            max_displacement_m: cfg.max_displacement_m,
            target_leash_m: cfg.target_leash_m,
            workspace: cfg.workspace,
            control_period_s: f64::from(cfg.control_period_s),
            velocity_limit_scale: f64::from(cfg.arm.velocity_limit_scale),
            ik: IkParams {
                max_iterations: 12,
                ..IkParams::default()
            },
            hold_rotation: DQuat::IDENTITY,
            rest_q: [0.0; ARM_DOF],
            q_command: [0.0; ARM_DOF],
            target: Vec3::ZERO,
        };
        controller.reset(franka, world);
        controller
    }

    /// Re-anchors on the arm's current state: target = tool point, held orientation = hand
    /// orientation, rest posture = current joints.
    pub fn reset(&mut self, franka: &Franka, world: &World) {
        let q = franka.joint_positions(world);
        let fk = franka.kinematics.forward(&q);
        self.hold_rotation = DQuat::from_mat3(&fk.hand.matrix3);
        self.rest_q = q;
        self.q_command = q;
        self.target = fk.tcp.as_vec3();
    }

    /// The current Cartesian target (m).
    pub fn target(&self) -> Vec3 {
        self.target
    }

    /// Turns an action (already validated, any finite values) into a joint plan.
    pub fn plan(&mut self, action: &[f32], franka: &Franka, world: &World) -> JointPlan {
        let a: [f32; 4] = std::array::from_fn(|i| action[i].clamp(-1.0, 1.0));
        let tcp = franka
            .kinematics
            .forward(&franka.joint_positions(world))
            .tcp
            .as_vec3();

        let delta = Vec3::new(a[0], a[1], a[2]) * self.max_displacement_m;
        let mut target = self.workspace.clamp(self.target + delta);
        let lead = target - tcp;
        if lead.length() > self.target_leash_m {
            target = tcp + lead * (self.target_leash_m / lead.length());
        }
        self.target = target;

        let solution = franka.kinematics.solve(
            target.as_dvec3(),
            self.hold_rotation,
            &self.q_command,
            &self.rest_q,
            &self.ik,
        );
        let from = self.q_command;
        let mut to = solution.q;
        for i in 0..ARM_DOF {
            let max_step =
                JOINT_VELOCITY_MAX_RAD_S[i] * self.velocity_limit_scale * self.control_period_s;
            to[i] = from[i] + (to[i] - from[i]).clamp(-max_step, max_step);
        }
        self.q_command = to;
        let velocity = std::array::from_fn(|i| (to[i] - from[i]) / self.control_period_s);
        let finger_m = FINGER_MAX_M * 0.5 * (1.0 - a[3]);
        JointPlan {
            from,
            to,
            velocity,
            finger_m,
        }
    }
}
