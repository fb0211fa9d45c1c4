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

/// DrQ-v2's `ActionRepeatWrapper`: applies `action` to `env` `repeat` times (at least once),
/// summing the rewards and stopping early when the episode ends. The result carries the last
/// step's observation and end flags; `info.success` holds if the success test held after any of
/// the repeats, `info.physics_blowup` if any repeat blew up. `repeat = 1` is exactly one
/// [`Env::step`].
///
/// # Errors
/// Whatever [`Env::step`] returns; no further repeat is taken after an error.
pub fn step_repeated<E: Env + ?Sized>(env: &mut E, action: &Action, repeat: u32) -> Result<Step> {
    let mut step = env.step(action)?;
    for _ in 1..repeat {
        if step.done() {
            break;
        }
        let next = env.step(action)?;
        let reward = step.reward + next.reward;
        let info = StepInfo {
            success: step.info.success || next.info.success,
            physics_blowup: step.info.physics_blowup || next.info.physics_blowup,
        };
        step = Step { reward, info, ..next };
    }
    Ok(step)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts its steps; reward = the step's number; ends (terminated) after `length` steps and
    /// reports success on step 2 only.
    struct Counter {
        steps: u32,
        length: u32,
        concepts: Vec<String>,
    }

    impl Env for Counter {
        fn action_dim(&self) -> usize {
            1
        }
        fn concepts(&self) -> &[String] {
            &self.concepts
        }
        fn reset(&mut self, _seed: u64) -> Result<Observation> {
            self.steps = 0;
            Ok(self.observation())
        }
        fn step(&mut self, _action: &Action) -> Result<Step> {
            self.steps += 1;
            Ok(Step {
                obs: self.observation(),
                reward: self.steps as f32,
                terminated: self.steps == self.length,
                truncated: false,
                info: StepInfo { success: self.steps == 2, physics_blowup: false },
            })
        }
    }

    impl Counter {
        fn observation(&self) -> Observation {
            Observation { rgb: Image::new(1, 1, 3), masks: Vec::new(), ee_pos: [self.steps as f32, 0.0, 0.0], success: false }
        }
    }

    #[test]
    fn repeats_sum_rewards_and_stop_at_the_episode_end() {
        let mut env = Counter { steps: 0, length: 5, concepts: Vec::new() };
        env.reset(0).unwrap();
        let action = Action::new(vec![0.0]);
        let step = step_repeated(&mut env, &action, 1).unwrap();
        assert_eq!((env.steps, step.reward), (1, 1.0));
        // Two env steps per agent step: steps 2 and 3, success held after the first of them.
        let step = step_repeated(&mut env, &action, 2).unwrap();
        assert_eq!((env.steps, step.reward, step.info.success), (3, 5.0, true));
        assert_eq!(step.obs.ee_pos[0], 3.0, "the last repeat's observation");
        // Four asked, two left: the episode's end stops the repeats.
        let step = step_repeated(&mut env, &action, 4).unwrap();
        assert_eq!((env.steps, step.reward, step.terminated, step.info.success), (5, 9.0, true, false));
    }
}
