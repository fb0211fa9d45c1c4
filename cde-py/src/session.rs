//! The envs behind the Python classes, as plain Rust: one [`EnvSession`] per `gymnasium.Env`, one
//! [`VecSession`] per vector env, each with its task's scripted policy for debugging.

use std::sync::Arc;

use cde_core::{Action, Env, Observation, Step, StepInfo, VecEnv};
use cde_envs::{
    BatchEnv, EnvConfig, PrivilegedState, ScriptedPolicy, TaskEnv, make_env, make_vec_env,
};
use cde_render::Renderer;

use crate::arrays::{ObsArrays, StepArrays};
use crate::error::{Error, Result};
use crate::renderer::shared_renderer;

fn renderer_for(cfg: &EnvConfig, batch: usize) -> Result<Option<Arc<Renderer>>> {
    if cfg.render {
        Ok(Some(shared_renderer(
            cfg.camera.width,
            cfg.camera.height,
            batch,
        )?))
    } else {
        Ok(None)
    }
}

/// One task env with its scripted reference policy.
pub struct EnvSession {
    env: TaskEnv,
    policy: Box<dyn ScriptedPolicy>,
    renderer: Option<Arc<Renderer>>,
    image_size: (u32, u32),
}

impl EnvSession {
    /// Builds the env of `task_id` (`microwave`, `knob`, `switch`, `cabinet`, `lift`) with the
    /// process's shared renderer of the camera's size.
    ///
    /// # Errors
    ///
    /// An unknown task, a config value out of range, or no graphics adapter.
    pub fn new(task_id: &str, cfg: &EnvConfig) -> Result<EnvSession> {
        let renderer = renderer_for(cfg, 1)?;
        let env = make_env(task_id, cfg, renderer.clone())?;
        let policy = env.scripted_policy();
        Ok(EnvSession {
            env,
            policy,
            renderer,
            image_size: (cfg.camera.height, cfg.camera.width),
        })
    }

    /// Frame `(height, width)` in pixels.
    pub fn image_size(&self) -> (u32, u32) {
        self.image_size
    }

    /// The env (read-only): spec, concepts, episode length, privileged state.
    pub fn env(&self) -> &TaskEnv {
        &self.env
    }

    /// Starts an episode from `seed` (the scripted policy starts over too).
    pub fn reset(&mut self, seed: u64) -> Result<ObsArrays> {
        let obs = self.env.reset(seed)?;
        self.policy.reset();
        Ok(ObsArrays::pack([&obs]))
    }

    /// Advances one step; a wrong length or a non-finite component is an error.
    pub fn step(&mut self, action: &[f32]) -> Result<StepArrays> {
        let step = self.env.step(&Action::new(action.to_vec()))?;
        Ok(StepArrays::pack(std::slice::from_ref(&step)))
    }

    /// The scripted reference policy's action for the current state (it reads privileged state the
    /// agent never sees; for tests and demonstrations).
    pub fn scripted_action(&mut self) -> Result<Vec<f32>> {
        Ok(self.policy.act(&self.env.privileged())?.as_slice().to_vec())
    }

    /// The current state drawn again: the RGB frame and the object id of every pixel
    /// (`[height, width]`, row 0 at the top), or `None` without rendering. For checking masks.
    pub fn id_frame(&self) -> Result<Option<(Vec<u8>, Vec<u16>)>> {
        let (Some(renderer), Some(scene)) = (&self.renderer, self.env.scene()) else {
            return Ok(None);
        };
        let frame = renderer.render(&scene)?;
        let ids = (0..frame.height())
            .flat_map(|y| (0..frame.width()).map(move |x| (x, y)))
            .map(|(x, y)| frame.id_at(x, y))
            .collect();
        Ok(Some((frame.rgb.into_raw(), ids)))
    }
}

/// N envs of one task behind cde-envs' [`BatchEnv`] (physics in parallel, one render batch), with
/// Gymnasium's autoreset done here so that a step stays one batch.
pub struct VecSession {
    env: BatchEnv,
    policies: Vec<Box<dyn ScriptedPolicy>>,
    last: Vec<Option<Observation>>,
    image_size: (u32, u32),
}

impl VecSession {
    /// Builds `num_envs` envs of `task_id` sharing the process's renderer.
    ///
    /// # Errors
    ///
    /// As [`EnvSession::new`], and `num_envs` of 0 or above 256 (one render batch).
    pub fn new(task_id: &str, cfg: &EnvConfig, num_envs: usize) -> Result<VecSession> {
        let renderer = renderer_for(cfg, num_envs)?;
        let env = make_vec_env(task_id, cfg, num_envs, renderer)?;
        let policies = (0..num_envs)
            .map(|i| Ok(env.env(i)?.scripted_policy()))
            .collect::<Result<_>>()?;
        Ok(VecSession {
            env,
            policies,
            last: vec![None; num_envs],
            image_size: (cfg.camera.height, cfg.camera.width),
        })
    }

    /// Frame `(height, width)` in pixels.
    pub fn image_size(&self) -> (u32, u32) {
        self.image_size
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// Env `index` (read-only).
    pub fn env(&self, index: usize) -> Result<&TaskEnv> {
        Ok(self.env.env(index)?)
    }

    /// Ground truth of env `index`.
    pub fn privileged(&self, index: usize) -> Result<PrivilegedState> {
        Ok(self.env.privileged(index)?)
    }

    /// Resets the envs whose seed is given and returns every env's observation (the current one
    /// for the others). When every env gets a seed, all are drawn in one batch.
    ///
    /// # Errors
    ///
    /// A seed list of the wrong length, or an env left out that was never reset.
    pub fn reset(&mut self, seeds: &[Option<u64>]) -> Result<ObsArrays> {
        self.check_seeds(seeds)?;
        if let Some(index) =
            (0..seeds.len()).find(|&i| seeds[i].is_none() && self.last[i].is_none())
        {
            return Err(Error::NeverReset { index });
        }
        if let Some(all) = seeds.iter().copied().collect::<Option<Vec<u64>>>() {
            let observations = self.env.reset(&all)?;
            for (i, obs) in observations.into_iter().enumerate() {
                self.policies[i].reset();
                self.last[i] = Some(obs);
            }
        } else {
            for (i, seed) in seeds.iter().enumerate() {
                if let Some(seed) = *seed {
                    self.reset_one(i, seed)?;
                }
            }
        }
        Ok(self.current())
    }

    /// Steps every env with its row of `actions` (`[num_envs * action_dim]`, row-major), except the
    /// envs given a reset seed, which are reset instead and ignore their action (Gymnasium's
    /// next-step autoreset: reward 0, not terminated, not truncated, the reset observation).
    ///
    /// # Errors
    ///
    /// Actions or seeds of the wrong length; a non-finite component of an env that is stepped
    /// ([`Error::InEnv`] names the env, its message the component).
    pub fn step(&mut self, actions: &[f32], reset_seeds: &[Option<u64>]) -> Result<StepArrays> {
        let (num_envs, action_dim) = (self.env.num_envs(), self.env.action_dim());
        if actions.len() != num_envs * action_dim {
            return Err(Error::ActionBatch {
                num_envs,
                action_dim,
                got: actions.len(),
            });
        }
        self.check_seeds(reset_seeds)?;
        if reset_seeds.iter().all(Option::is_some) {
            let obs = self.reset(reset_seeds)?;
            return Ok(StepArrays {
                reward: vec![0.0; num_envs],
                terminated: vec![false; num_envs],
                truncated: vec![false; num_envs],
                physics_blowup: vec![false; num_envs],
                obs,
            });
        }
        let mut batch = Vec::with_capacity(num_envs);
        for (i, row) in actions.chunks_exact(action_dim).enumerate() {
            let action = if reset_seeds[i].is_some() {
                // Stepped and then reset: what it does is never seen.
                Action::new(vec![0.0; action_dim])
            } else {
                let action = Action::new(row.to_vec());
                action
                    .validate(action_dim)
                    .map_err(|source| Error::InEnv { index: i, source })?;
                action
            };
            batch.push(action);
        }
        let mut steps = self.env.step(&batch)?;
        for (i, seed) in reset_seeds.iter().enumerate() {
            if let Some(seed) = *seed {
                let obs = self.reset_one(i, seed)?;
                steps[i] = Step {
                    obs,
                    reward: 0.0,
                    terminated: false,
                    truncated: false,
                    info: StepInfo::default(),
                };
            }
        }
        let arrays = StepArrays::pack(&steps);
        for (last, step) in self.last.iter_mut().zip(steps) {
            *last = Some(step.obs);
        }
        Ok(arrays)
    }

    /// Every env's scripted action for its current state, `[num_envs * action_dim]`.
    pub fn scripted_actions(&mut self) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(self.env.num_envs() * self.env.action_dim());
        for (i, policy) in self.policies.iter_mut().enumerate() {
            out.extend_from_slice(policy.act(&self.env.privileged(i)?)?.as_slice());
        }
        Ok(out)
    }

    fn reset_one(&mut self, index: usize, seed: u64) -> Result<Observation> {
        let obs = self.env.reset_one(index, seed)?;
        self.policies[index].reset();
        self.last[index] = Some(obs.clone());
        Ok(obs)
    }

    fn current(&self) -> ObsArrays {
        ObsArrays::pack(
            self.last
                .iter()
                .map(|o| o.as_ref().expect("every env was reset")),
        )
    }

    fn check_seeds(&self, seeds: &[Option<u64>]) -> Result<()> {
        if seeds.len() != self.env.num_envs() {
            return Err(Error::SeedCount {
                num_envs: self.env.num_envs(),
                got: seeds.len(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn actions(step: usize, num_envs: usize) -> Vec<f32> {
        (0..num_envs * 4)
            .map(|i| ((step * 7 + i * 3) % 11) as f32 / 5.0 - 1.0)
            .collect()
    }

    fn task_env(cfg: &EnvConfig) -> TaskEnv {
        make_env("switch", cfg, renderer_for(cfg, 1).unwrap()).unwrap()
    }

    #[test]
    fn a_session_gives_what_its_task_env_gives() {
        let cfg = EnvConfig::default();
        let mut session = EnvSession::new("switch", &cfg).unwrap();
        let mut env = task_env(&cfg);
        assert_eq!(
            session.reset(3).unwrap(),
            ObsArrays::pack([&env.reset(3).unwrap()])
        );
        for t in 0..4 {
            let action = actions(t, 1);
            let step = env.step(&Action::new(action.clone())).unwrap();
            assert_eq!(session.step(&action).unwrap(), StepArrays::pack(&[step]));
        }
        let (rgb, ids) = session.id_frame().unwrap().expect("a rendering env");
        assert_eq!(ids.len(), 84 * 84);
        assert_eq!(rgb.len(), 84 * 84 * 3);
    }

    #[test]
    fn autoreset_resets_only_the_envs_given_a_seed() {
        let cfg = EnvConfig {
            episode_steps: Some(2),
            ..EnvConfig::default()
        };
        let mut session = VecSession::new("switch", &cfg, 2).unwrap();
        let mut singles = [task_env(&cfg), task_env(&cfg)];
        let first = session.reset(&[Some(5), Some(6)]).unwrap();
        let expected: Vec<_> = singles
            .iter_mut()
            .zip([5, 6])
            .map(|(e, s)| e.reset(s).unwrap())
            .collect();
        assert_eq!(first, ObsArrays::pack(&expected));
        // Env 0 is reset (its NaN action is never used), env 1 steps on.
        let mut batch = actions(0, 2);
        batch[2] = f32::NAN;
        let step = session.step(&batch, &[Some(8), None]).unwrap();
        let reset = singles[0].reset(8).unwrap();
        let stepped = singles[1].step(&Action::new(batch[4..].to_vec())).unwrap();
        let expected = StepArrays {
            obs: ObsArrays::pack([&reset, &stepped.obs]),
            reward: vec![0.0, stepped.reward],
            terminated: vec![false, stepped.terminated],
            truncated: vec![false, stepped.truncated],
            physics_blowup: vec![false, stepped.info.physics_blowup],
        };
        assert_eq!(step, expected);
        // A NaN for an env that is stepped names the env.
        let err = session.step(&batch, &[None, None]).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("env 0: action component 2 is NaN"),
            "{err}"
        );
        assert_eq!(err.kind(), crate::ErrorKind::Value);
        // A partial reset returns the others' current observations.
        let partial = session.reset(&[None, Some(9)]).unwrap();
        let expected = [reset, singles[1].reset(9).unwrap()];
        assert_eq!(partial, ObsArrays::pack(&expected));
    }

    #[test]
    fn a_first_reset_needs_every_seed() {
        let mut session = VecSession::new("lift", &EnvConfig::default(), 2).unwrap();
        let err = session.reset(&[Some(1), None]).unwrap_err();
        assert!(matches!(err, Error::NeverReset { index: 1 }), "{err}");
        let err = session.step(&[0.0; 7], &[None, None]).unwrap_err();
        assert!(
            err.to_string().contains("got 7 components for 2 envs of 4"),
            "{err}"
        );
    }
}
