//! Exploration measures and the dense reward built from them.
//!
//! Both read the privileged state the scripted policies read: the tool point, the concept object's
//! grasp point and the task coordinate. The dense reward ([`Shaping::Dense`]) is a tool for
//! checking a training pipeline, never the paper's setting; the measures are for logging how far
//! an agent's exploration got, which shows in the curves long before any success does.
//!
//! [`Shaping::Dense`]: crate::Shaping::Dense

use glam::Vec3;

/// Where the task stands at one step, from ground truth, for logging exploration per step
/// ([`TaskEnv::measures`](crate::TaskEnv::measures), [`BatchEnv::measures`](crate::BatchEnv::measures)).
///
/// Never part of an observation: the agent does not see these numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExplorationMeasures {
    /// Distance from the tool point (between the fingertips) to the concept object's grasp point
    /// (m): the microwave or cabinet handle's centre, the knob's grip-bar centre, the switch
    /// lever's end, the cube's centre (`PrivilegedState::tcp_m` to `grasp_point_m`).
    pub object_distance_m: f32,
    /// How far the task coordinate has moved from its reset value towards success, in `[0, 1]`:
    /// 0 at the reset pose, 1 at the **success threshold** (the edge of the success band nearest
    /// the reset pose, not the band's centre, the goal), linear in the coordinate in between and
    /// clamped. Kitchen: the joint (`PrivilegedState::object_q`) from 0 to the band's edge
    /// (microwave -0.45 rad, top knob -0.62 rad, bottom knob -0.58 rad, switch -0.39 rad,
    /// cabinet 0.07 m; each found from the success test itself). So a value of 1 means the state
    /// is in the band, except for a microwave door opened past the band's far edge (-1.05 rad),
    /// which also reads 1. Lift: the cube centre's height above its resting height on the table
    /// (table top + half-size), over the 4 cm success height minus that half-size; the reset
    /// state drops the cube from 1 cm and reads about 0.5 until it lands, within the first step.
    pub progress: f32,
}

impl ExplorationMeasures {
    /// The measures of a tool point, a grasp point and a progress value.
    pub(crate) fn new(tcp_m: Vec3, grasp_point_m: Vec3, progress: f32) -> Self {
        ExplorationMeasures {
            object_distance_m: (grasp_point_m - tcp_m).length(),
            progress,
        }
    }

    /// What a blown-up episode reads (its state is not trusted): an infinite distance and no
    /// progress.
    pub(crate) const BLOWN_UP: ExplorationMeasures = ExplorationMeasures {
        object_distance_m: f32::INFINITY,
        progress: 0.0,
    };
}

/// The reaching term `1 - tanh(10 d)` of robosuite's Lift [RS-lift], shared by every task: 1 at
/// the grasp point, falling to 0.24 at 10 cm and about 0 beyond 30 cm.
pub(crate) fn reaching(distance_m: f32) -> f32 {
    1.0 - (REACH_TANH_SCALE_PER_M * distance_m).tanh()
}

/// The `10` in `tanh(10 d)` (1/m) [RS-lift].
const REACH_TANH_SCALE_PER_M: f32 = 10.0;

/// The kitchen's reaching term `1 - tanh(2 d)`: 1 at the grasp point, 0.62 at 20 cm, 0.18 at
/// 50 cm, 0.07 at 1 m. Not robosuite's `tanh(10 d)`, which is built for a cube a few cm under the
/// hand: measured on Microwave (run `ladder__microwave__rgb__dense__0`, uniform random actions), the tool
/// point stays 0.48 m or more from the handle (episode minimum) and 0.66 m on average, where
/// `1 - tanh(10 d)` pays about 1e-4 per step, a return of 7e-4 per episode: no signal to learn
/// from. [ASSUMPTION, ours] scale 2/m, so the term has a slope over the whole workspace.
pub(crate) fn kitchen_reaching(distance_m: f32) -> f32 {
    1.0 - (KITCHEN_REACH_TANH_SCALE_PER_M * distance_m).tanh()
}

/// The `2` in the kitchen's `tanh(2 d)` (1/m).
const KITCHEN_REACH_TANH_SCALE_PER_M: f32 = 2.0;
/// Kitchen dense-reward weights (ASSUMPTION, ours): reaching at most 0.25, progress at most 0.5,
/// so an unsuccessful step pays at most 0.75, below a successful step's sparse 1.
pub(crate) const KITCHEN_REACH_WEIGHT: f32 = 0.25;
pub(crate) const KITCHEN_PROGRESS_WEIGHT: f32 = 0.5;
/// robosuite Lift's grasping bonus, its unscaled success reward, and its `reward_scale`
/// normalisation `reward_scale / 2.25` with `reward_scale = 1` [RS-lift].
pub(crate) const LIFT_GRASP_BONUS: f32 = 0.25;
pub(crate) const LIFT_SUCCESS_UNSCALED: f32 = 2.25;

/// The kitchen's dense reward: `sparse + 0.25 (1 - tanh(2 d)) + 0.5 progress`.
pub(crate) fn kitchen_dense(sparse: f32, measures: &ExplorationMeasures) -> f32 {
    sparse
        + KITCHEN_REACH_WEIGHT * kitchen_reaching(measures.object_distance_m)
        + KITCHEN_PROGRESS_WEIGHT * measures.progress
}

/// robosuite Lift's staged reward (`reward_shaping=True`, `reward_scale=1`): the sparse reward on
/// a successful step, else `(1 - tanh(10 d) + 0.25 grasp) / 2.25`.
pub(crate) fn lift_dense(
    sparse: f32,
    success: bool,
    measures: &ExplorationMeasures,
    is_grasping: bool,
) -> f32 {
    if success {
        sparse
    } else {
        let grasp = if is_grasping { LIFT_GRASP_BONUS } else { 0.0 };
        (reaching(measures.object_distance_m) + grasp) / LIFT_SUCCESS_UNSCALED
    }
}

/// Progress of a coordinate from `start` to `threshold`, clamped to `[0, 1]`.
pub(crate) fn progress_between(value: f32, start: f32, threshold: f32) -> f32 {
    let span = threshold - start;
    if !value.is_finite() || span == 0.0 {
        return 0.0;
    }
    ((value - start) / span).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(distance_m: f32, progress: f32) -> ExplorationMeasures {
        ExplorationMeasures {
            object_distance_m: distance_m,
            progress,
        }
    }

    #[test]
    fn the_reaching_term_is_maximal_at_the_object_and_falls_with_distance() {
        assert_eq!(reaching(0.0), 1.0);
        let mut last = reaching(0.0);
        for k in 1..=60 {
            let r = reaching(0.01 * k as f32);
            assert!(r < last && r >= 0.0, "reaching({}) = {r}", 0.01 * k as f32);
            last = r;
        }
        assert!((reaching(0.1) - (1.0 - 1f32.tanh())).abs() < 1e-6);
        assert!(reaching(0.5) < 1e-3);
        // The kitchen's wider term still has a slope half a metre and more away.
        assert_eq!(kitchen_reaching(0.0), 1.0);
        assert!((kitchen_reaching(0.5) - (1.0 - 1f32.tanh())).abs() < 1e-6);
        assert!(kitchen_reaching(0.6) - kitchen_reaching(0.7) > 0.02);
        // Through the measures: a tool point on the grasp point reaches 1.
        let on = ExplorationMeasures::new(Vec3::new(0.1, 0.2, 0.3), Vec3::new(0.1, 0.2, 0.3), 0.0);
        assert_eq!(on.object_distance_m, 0.0);
        assert_eq!(kitchen_dense(0.0, &on), KITCHEN_REACH_WEIGHT);
        assert!(kitchen_dense(0.0, &at(0.02, 0.0)) < kitchen_dense(0.0, &on));
        assert!(lift_dense(0.0, false, &at(0.02, 0.0), false) < lift_dense(0.0, false, &on, false));
    }

    #[test]
    fn kitchen_dense_reward_keeps_success_the_best_state() {
        // Best unsuccessful step (at the handle, progress 1 without success: the microwave past
        // the band) against the worst successful one (far from the handle).
        let best_unsuccessful = kitchen_dense(0.0, &at(0.0, 1.0));
        assert_eq!(best_unsuccessful, 0.75);
        let worst_successful = kitchen_dense(1.0, &at(10.0, 1.0));
        assert!(worst_successful >= 1.5 - 1e-6, "{worst_successful}");
        // Progress pays linearly.
        let half = kitchen_dense(0.0, &at(10.0, 0.5));
        assert!((half - 0.25).abs() < 1e-6, "{half}");
    }

    #[test]
    fn lift_dense_reward_is_robosuites_staged_reward() {
        // Success: the sparse reward (2.25 scaled by 1/2.25), whatever the shaping terms.
        assert_eq!(lift_dense(1.0, true, &at(0.0, 1.0), true), 1.0);
        assert_eq!(lift_dense(0.0, true, &at(0.0, 1.0), true), 0.0);
        // Reaching alone, at the cube: 1 / 2.25; grasping adds 0.25 / 2.25.
        let reach = lift_dense(0.0, false, &at(0.0, 0.0), false);
        assert!((reach - 1.0 / 2.25).abs() < 1e-6);
        let grasp = lift_dense(0.0, false, &at(0.0, 0.0), true);
        assert!((grasp - 1.25 / 2.25).abs() < 1e-6);
        assert!(grasp < 1.0, "an unsuccessful step pays less than success");
        // At 10 cm: (1 - tanh(1)) / 2.25.
        let far = lift_dense(0.0, false, &at(0.1, 0.0), false);
        assert!((far - (1.0 - 1f32.tanh()) / 2.25).abs() < 1e-6);
    }

    #[test]
    fn progress_is_linear_clamped_and_sign_agnostic() {
        assert_eq!(progress_between(0.0, 0.0, -0.45), 0.0);
        assert!((progress_between(-0.225, 0.0, -0.45) - 0.5).abs() < 1e-6);
        assert_eq!(progress_between(-0.45, 0.0, -0.45), 1.0);
        assert_eq!(progress_between(-1.5, 0.0, -0.45), 1.0);
        assert_eq!(progress_between(0.1, 0.0, -0.45), 0.0);
        assert_eq!(progress_between(0.035, 0.0, 0.07), 0.5);
        assert_eq!(progress_between(f32::NAN, 0.0, 0.07), 0.0);
    }
}
