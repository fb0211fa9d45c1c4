//! The env contract, with Gymnasium's semantics: `terminated` (a true end, no bootstrapping) is
//! kept apart from `truncated` (the time limit, bootstrap as usual).

use crate::action::Action;
use crate::error::Result;
use crate::image::Image;
use crate::mask::Mask;

/// What the agent's side sees after a reset or a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The wrist-camera frame, `84 x 84 x 3` for the CDE tasks.
    pub rgb: Image,
    /// The ground-truth mask of each concept object, in the order of [`Env::concepts`]. A
    /// [`MaskSource`](crate::MaskSource) turns these into the masks the agent is given.
    pub masks: Vec<Mask>,
    /// End-effector position in world coordinates (m), logged for exploration heatmaps.
    pub ee_pos: [f32; 3],
    /// Whether the task's success test holds in this state.
    pub success: bool,
}

/// Side information of a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepInfo {
    /// The task's success test holds after this step.
    pub success: bool,
    /// The physics state went non-finite; the episode was ended (`truncated`) instead of panicking.
    pub physics_blowup: bool,
}

/// The result of [`Env::step`].
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the action.
    pub obs: Observation,
    /// Extrinsic (task) reward of this step.
    pub reward: f32,
    /// The episode reached a terminal state: the value target must not bootstrap past it.
    pub terminated: bool,
    /// The episode was cut (time limit, physics blow-up): bootstrap as usual.
    pub truncated: bool,
    /// Side information.
    pub info: StepInfo,
}

impl Step {
    /// The episode is over, for either reason; the caller resets the env.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One environment. Implementations validate every action with [`Action::validate`] before use.
pub trait Env: Send {
    /// Number of action components.
    fn action_dim(&self) -> usize;
    /// Concept object names, one ground-truth mask each in every [`Observation`].
    fn concepts(&self) -> &[String];
    /// Starts an episode; the same seed gives the same initial state.
    fn reset(&mut self, seed: u64) -> Result<Observation>;
    /// Advances one agent step (all physics substeps and the action repeat).
    fn step(&mut self, action: &Action) -> Result<Step>;
}

/// Several envs of the same task stepped together (in parallel, rendered in one batch).
///
/// There is no automatic reset: when a [`Step`] is done, the caller calls [`VecEnv::reset_one`],
/// so the final observation of every episode is seen and stored.
pub trait VecEnv: Send {
    /// Number of envs.
    fn num_envs(&self) -> usize;
    /// Number of action components of each env.
    fn action_dim(&self) -> usize;
    /// Concept object names, shared by all envs.
    fn concepts(&self) -> &[String];
    /// Resets every env; `seeds.len()` must equal [`VecEnv::num_envs`].
    fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Observation>>;
    /// Resets env `index` alone.
    fn reset_one(&mut self, index: usize, seed: u64) -> Result<Observation>;
    /// Steps every env with its action; `actions.len()` must equal [`VecEnv::num_envs`].
    fn step(&mut self, actions: &[Action]) -> Result<Vec<Step>>;
}
