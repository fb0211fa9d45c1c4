//! Franka Panda kinematics: forward kinematics, the tool-point Jacobian and a damped-least-squares
//! inverse kinematics solver, all in `f64` and independent of the physics engine.
//!
//! The chain is the standard Panda in modified Denavit-Hartenberg form (Craig), the same frames the
//! robosuite MJCF uses ([MDH], [RS14 robot.xml]). Link `i`'s frame sits on joint `i` with its `z` axis
//! the rotation axis, so the physics multibody (built in `franka.rs` from the same table) and this
//! module agree link by link; a unit test of the env checks that they do.

use glam::{DAffine3, DQuat, DVec3};

/// Number of arm joints (the two finger slides are not part of the chain).
pub const ARM_DOF: usize = 7;

/// `a_{i-1}` (m) of the modified DH table, joint 1..7 [MDH].
const DH_A_M: [f64; ARM_DOF] = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088];
/// `d_i` (m) of the modified DH table [MDH].
const DH_D_M: [f64; ARM_DOF] = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0];
/// `alpha_{i-1}` (rad) of the modified DH table [MDH].
const DH_ALPHA_RAD: [f64; ARM_DOF] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
];
/// Flange offset along link 7's `z` (m) [MDH, RPL-franka chain0].
pub const FLANGE_M: f64 = 0.107;
/// The hand is mounted on the flange turned -45 degrees about `z`, as on the real robot
/// (robosuite `right_hand` quat (0.924, 0, 0, -0.383)) [RS14 robot.xml].
pub const HAND_YAW_RAD: f64 = -std::f64::consts::FRAC_PI_4;

/// Lower joint limits (rad), standard Panda [MDH].
pub const JOINT_LOWER_RAD: [f64; ARM_DOF] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
/// Upper joint limits (rad), standard Panda [MDH].
pub const JOINT_UPPER_RAD: [f64; ARM_DOF] =
    [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits (rad/s) [MDH].
pub const JOINT_VELOCITY_MAX_RAD_S: [f64; ARM_DOF] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Joint torque limits (N m) [MDH].
pub const JOINT_TORQUE_MAX_NM: [f64; ARM_DOF] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// The transform from link `i-1` to link `i` at joint angle `q`: `Tx(a) Rx(alpha) Tz(d) Rz(q)`.
pub fn dh_parent_from_link(i: usize, q: f64) -> DAffine3 {
    dh_parent_from_joint_frame(i) * DAffine3::from_rotation_z(q)
}

/// The fixed part of [`dh_parent_from_link`]: where joint `i` sits in link `i-1`'s frame.
pub fn dh_parent_from_joint_frame(i: usize) -> DAffine3 {
    DAffine3::from_translation(DVec3::new(DH_A_M[i], 0.0, 0.0))
        * DAffine3::from_rotation_x(DH_ALPHA_RAD[i])
        * DAffine3::from_translation(DVec3::new(0.0, 0.0, DH_D_M[i]))
}

/// The hand frame in link 7's frame: flange offset, then the -45 degree mounting yaw.
pub fn link7_from_hand() -> DAffine3 {
    DAffine3::from_translation(DVec3::new(0.0, 0.0, FLANGE_M))
        * DAffine3::from_rotation_z(HAND_YAW_RAD)
}

/// Poses of every link, the hand and the tool point for one joint configuration.
#[derive(Clone, Debug)]
pub struct ForwardKinematics {
    /// World-from-link for links 1..7 (index 0 is link 1).
    pub links: [DAffine3; ARM_DOF],
    /// World-from-hand (flange plus mounting yaw).
    pub hand: DAffine3,
    /// Tool point (between the fingertips) in world coordinates.
    pub tcp: DVec3,
}

/// The Panda chain mounted at a base pose, with a tool point at `tcp_offset_m` along the hand's
/// approach axis (`z`).
#[derive(Clone, Debug)]
pub struct PandaKinematics {
    /// World-from-link-0.
    pub base: DAffine3,
    /// Tool point offset from the hand frame along its `z` axis (m).
    pub tcp_offset_m: f64,
}

impl PandaKinematics {
    /// Forward kinematics of all links.
    pub fn forward(&self, q: &[f64; ARM_DOF]) -> ForwardKinematics {
        let mut links = [DAffine3::IDENTITY; ARM_DOF];
        let mut pose = self.base;
        for i in 0..ARM_DOF {
            pose *= dh_parent_from_link(i, q[i]);
            links[i] = pose;
        }
        let hand = pose * link7_from_hand();
        let tcp = hand.transform_point3(DVec3::new(0.0, 0.0, self.tcp_offset_m));
        ForwardKinematics { links, hand, tcp }
    }

    /// Geometric Jacobian of the tool point: rows 0..3 linear velocity, 3..6 angular velocity,
    /// one column per joint.
    pub fn jacobian(&self, fk: &ForwardKinematics) -> [[f64; ARM_DOF]; 6] {
        let mut jac = [[0.0; ARM_DOF]; 6];
        for (i, link) in fk.links.iter().enumerate() {
            let axis = link.matrix3.z_axis;
            let origin = link.translation;
            let linear = axis.cross(fk.tcp - origin);
            for r in 0..3 {
                jac[r][i] = linear[r];
                jac[3 + r][i] = axis[r];
            }
        }
        jac
    }

    /// Damped-least-squares IK towards a tool-point position and a hand orientation.
    ///
    /// Starts from `seed`, keeps every iterate inside the joint limits (shrunk by
    /// `params.limit_margin_rad`), and pulls the redundant degree of freedom towards `rest` in the
    /// Jacobian's null space, so repeated solves along a path do not drift into odd postures.
    pub fn solve(
        &self,
        target_tcp: DVec3,
        target_hand_rotation: DQuat,
        seed: &[f64; ARM_DOF],
        rest: &[f64; ARM_DOF],
        params: &IkParams,
    ) -> IkSolution {
        let mut q = clamp_to_limits(seed, params.limit_margin_rad);
        let mut iterations = 0;
        let (mut position_error_m, mut rotation_error_rad);
        loop {
            let fk = self.forward(&q);
            let position_error = target_tcp - fk.tcp;
            let rotation_error =
                rotation_error_vector(target_hand_rotation, DQuat::from_mat3(&fk.hand.matrix3));
            position_error_m = position_error.length();
            rotation_error_rad = rotation_error.length();
            if iterations >= params.max_iterations
                || (position_error_m < params.tolerance_m
                    && rotation_error_rad < params.tolerance_rad)
            {
                break;
            }
            iterations += 1;

            let mut jac = self.jacobian(&fk);
            let w = params.orientation_weight_m_per_rad;
            for row in jac.iter_mut().skip(3) {
                for v in row.iter_mut() {
                    *v *= w;
                }
            }
            let error = [
                position_error.x,
                position_error.y,
                position_error.z,
                w * rotation_error.x,
                w * rotation_error.y,
                w * rotation_error.z,
            ];
            // A = J J^T + lambda^2 I (6x6, symmetric positive definite).
            let mut a = [[0.0; 6]; 6];
            for r in 0..6 {
                for c in 0..6 {
                    a[r][c] = (0..ARM_DOF).map(|k| jac[r][k] * jac[c][k]).sum();
                }
                a[r][r] += params.damping * params.damping;
            }
            let chol = Cholesky6::new(&a);
            let y = chol.solve(&error);
            let mut dq = [0.0; ARM_DOF];
            for (k, dqk) in dq.iter_mut().enumerate() {
                *dqk = (0..6).map(|r| jac[r][k] * y[r]).sum();
            }
            // Null-space pull towards the rest posture: (I - J^+ J) z with J^+ = J^T A^-1.
            if params.null_space_gain > 0.0 {
                let z: [f64; ARM_DOF] =
                    std::array::from_fn(|k| params.null_space_gain * (rest[k] - q[k]));
                let jz: [f64; 6] =
                    std::array::from_fn(|r| (0..ARM_DOF).map(|k| jac[r][k] * z[k]).sum());
                let ajz = chol.solve(&jz);
                for k in 0..ARM_DOF {
                    let projected: f64 = (0..6).map(|r| jac[r][k] * ajz[r]).sum();
                    dq[k] += z[k] - projected;
                }
            }
            let norm = dq.iter().map(|v| v * v).sum::<f64>().sqrt();
            let scale = if norm > params.max_step_rad {
                params.max_step_rad / norm
            } else {
                1.0
            };
            for k in 0..ARM_DOF {
                q[k] += scale * dq[k];
            }
            q = clamp_to_limits(&q, params.limit_margin_rad);
        }
        IkSolution {
            q,
            position_error_m,
            rotation_error_rad,
            iterations,
        }
    }
}

/// Knobs of [`PandaKinematics::solve`].
#[derive(Clone, Debug, PartialEq)]
pub struct IkParams {
    /// DLS damping `lambda` (m); larger is steadier near singularities but slower to converge.
    pub damping: f64,
    /// Metres of position error one radian of orientation error counts as.
    pub orientation_weight_m_per_rad: f64,
    /// Gain of the null-space pull towards the rest posture (per iteration).
    pub null_space_gain: f64,
    /// Largest joint-space step of one iteration (rad, Euclidean norm).
    pub max_step_rad: f64,
    /// Iterates stay this far inside the joint limits (rad).
    pub limit_margin_rad: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Converged when the tool point is this close (m) ...
    pub tolerance_m: f64,
    /// ... and the hand orientation this close (rad).
    pub tolerance_rad: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        IkParams {
            damping: 0.02,
            orientation_weight_m_per_rad: 0.5,
            null_space_gain: 0.05,
            max_step_rad: 0.3,
            limit_margin_rad: 0.01,
            max_iterations: 30,
            tolerance_m: 2e-4,
            tolerance_rad: 2e-3,
        }
    }
}

/// What [`PandaKinematics::solve`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct IkSolution {
    /// Joint angles (rad), inside the limits.
    pub q: [f64; ARM_DOF],
    /// Remaining tool-point error (m).
    pub position_error_m: f64,
    /// Remaining hand-orientation error (rad).
    pub rotation_error_rad: f64,
    /// Iterations used.
    pub iterations: usize,
}

/// Clamps every joint into its limits shrunk by `margin_rad`.
pub fn clamp_to_limits(q: &[f64; ARM_DOF], margin_rad: f64) -> [f64; ARM_DOF] {
    std::array::from_fn(|i| {
        q[i].clamp(
            JOINT_LOWER_RAD[i] + margin_rad,
            JOINT_UPPER_RAD[i] - margin_rad,
        )
    })
}

/// The rotation vector (axis times angle, world frame) that turns `current` into `target`.
pub fn rotation_error_vector(target: DQuat, current: DQuat) -> DVec3 {
    let mut delta = target * current.conjugate();
    if delta.w < 0.0 {
        delta = -delta;
    }
    let (axis, angle) = delta.normalize().to_axis_angle();
    if angle.is_finite() {
        axis * angle
    } else {
        DVec3::ZERO
    }
}

/// Cholesky factorisation of a 6x6 symmetric positive-definite matrix.
struct Cholesky6 {
    l: [[f64; 6]; 6],
}

impl Cholesky6 {
    fn new(a: &[[f64; 6]; 6]) -> Self {
        let mut l = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..=i {
                let sum = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
                if i == j {
                    // The DLS damping keeps the diagonal positive; the floor guards rounding only.
                    l[i][i] = sum.max(1e-12).sqrt();
                } else {
                    l[i][j] = sum / l[j][j];
                }
            }
        }
        Cholesky6 { l }
    }

    fn solve(&self, b: &[f64; 6]) -> [f64; 6] {
        let l = &self.l;
        let mut y = [0.0; 6];
        for i in 0..6 {
            let mut sum = b[i];
            for k in 0..i {
                sum -= l[i][k] * y[k];
            }
            y[i] = sum / l[i][i];
        }
        let mut x = [0.0; 6];
        for i in (0..6).rev() {
            let mut sum = y[i];
            for k in i + 1..6 {
                sum -= l[k][i] * x[k];
            }
            x[i] = sum / l[i][i];
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robosuite_base() -> PandaKinematics {
        PandaKinematics {
            base: DAffine3::from_translation(DVec3::new(-0.56, 0.0, 0.912)),
            tcp_offset_m: 0.097,
        }
    }

    #[test]
    fn zero_pose_stacks_the_links_vertically() {
        let kin = PandaKinematics {
            base: DAffine3::IDENTITY,
            tcp_offset_m: 0.0,
        };
        let fk = kin.forward(&[0.0; ARM_DOF]);
        // At q = 0 the Panda is an upright "L": 0.333 + 0.316 + 0.384 up, 0.088 forward, and the
        // flange points down (0.107).
        assert!((fk.links[6].translation - DVec3::new(0.088, 0.0, 1.033)).length() < 1e-9);
        assert!((fk.hand.translation - DVec3::new(0.088, 0.0, 0.926)).length() < 1e-9);
    }

    #[test]
    fn robosuite_init_pose_matches_the_spec() {
        // Derived [RS-panda, RS14 robot.xml]: init grip_site ~ (-0.103, 0, 1.011) for the robosuite init qpos.
        let q = [
            0.0,
            std::f64::consts::PI / 16.0,
            0.0,
            -std::f64::consts::FRAC_PI_2 - std::f64::consts::FRAC_PI_3,
            0.0,
            std::f64::consts::PI - 0.2,
            std::f64::consts::FRAC_PI_4,
        ];
        let fk = robosuite_base().forward(&q);
        let expected = DVec3::new(-0.103, 0.0, 1.011);
        assert!((fk.tcp - expected).length() < 5e-3, "tcp {:?}", fk.tcp);
        // The hand points down.
        assert!(fk.hand.matrix3.z_axis.z < -0.95);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let kin = robosuite_base();
        let q = [0.3, 0.2, -0.4, -2.0, 0.5, 2.0, 0.7];
        let fk = kin.forward(&q);
        let jac = kin.jacobian(&fk);
        let h = 1e-6;
        for k in 0..ARM_DOF {
            let mut qp = q;
            qp[k] += h;
            let dp = (kin.forward(&qp).tcp - fk.tcp) / h;
            for r in 0..3 {
                assert!((dp[r] - jac[r][k]).abs() < 1e-5, "joint {k} row {r}");
            }
        }
    }

    #[test]
    fn ik_reaches_a_reachable_pose_inside_the_limits() {
        let kin = robosuite_base();
        let q_goal = [0.2, 0.4, -0.1, -1.9, 0.1, 2.4, 0.6];
        let goal = kin.forward(&q_goal);
        let goal_rot = DQuat::from_mat3(&goal.hand.matrix3);
        let seed = [0.0, 0.2, 0.0, -2.1, 0.0, 2.9, 0.78];
        let params = IkParams {
            max_iterations: 200,
            ..IkParams::default()
        };
        let sol = kin.solve(goal.tcp, goal_rot, &seed, &seed, &params);
        assert!(sol.position_error_m < 1e-3, "{sol:?}");
        assert!(sol.rotation_error_rad < 1e-2, "{sol:?}");
        assert_eq!(sol.q, clamp_to_limits(&sol.q, 0.0));
    }

    #[test]
    fn rotation_error_is_axis_times_angle() {
        let target = DQuat::from_rotation_z(0.3);
        let err = rotation_error_vector(target, DQuat::IDENTITY);
        assert!((err - DVec3::new(0.0, 0.0, 0.3)).length() < 1e-12);
        assert_eq!(rotation_error_vector(target, target), DVec3::ZERO);
    }
}
