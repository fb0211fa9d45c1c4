//! The timed cases: what the criterion benches iterate and `cargo xtask bench` prints, so the two
//! measure the same code. Each case builds its inputs once; one call of its `run` method is one
//! iteration and ends with a read back to the host, so on a GPU device the work has finished
//! when it returns (wgpu runs submissions in order, and a read waits for everything before it).

use std::sync::Arc;
use std::time::{Duration, Instant};

use cde_agents::burn::module::Module;
use cde_agents::burn::tensor::{Device, Tensor, TensorData};
use cde_agents::{Agent, AgentConfig, Encoder, EncoderConfig, Method, Metrics};
use cde_core::{Action, Batch, VecEnv};
use cde_envs::{BatchEnv, EnvConfig};
use cde_render::Renderer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::process_cpu_time;

/// One full learner update (`Agent::update`) of a method at the paper's sizes on a
/// [`Batch::random`] batch: critic with encoder, actor, target EMA, and for CDE the concept head,
/// decoder and reconstruction reward.
pub struct UpdateCase {
    agent: Agent,
    batch: Batch,
    step: u64,
}

impl UpdateCase {
    /// The method's paper configuration on `device`, seed 0, and a batch of `batch_size`.
    pub fn new(method: Method, device: &Device, batch_size: usize) -> cde_agents::Result<UpdateCase> {
        let agent = Agent::new(AgentConfig::for_method(method), device, 0)?;
        // Past the seed phase, so every update trains the actor too, as it does in a run.
        Ok(UpdateCase { agent, batch: Batch::random(batch_size, batch_size as u64), step: 10_000 })
    }

    /// One update; its metrics are read back to the host.
    pub fn run(&mut self) -> cde_agents::Result<Metrics> {
        self.step += 2;
        self.agent.update(&self.batch, self.step)
    }
}

/// What one env step of the training loop costs the agent at batch 1: the collection-time
/// intrinsic reward of the new observation where the method pays one (Algorithm 1), then the
/// action on it, which reuses that encoder pass. Two random observations alternate, so every
/// call sees a new one, as the loop does.
pub struct ActCase {
    agent: Agent,
    method: Method,
    observations: [(Vec<u8>, Vec<u8>); 2],
    calls: usize,
}

impl ActCase {
    /// The method's paper configuration on `device`, after one update at batch 16 (DRND pays its
    /// bonus once an update has set its normalisation).
    pub fn new(method: Method, device: &Device) -> cde_agents::Result<ActCase> {
        let mut agent = Agent::new(AgentConfig::for_method(method), device, 0)?;
        agent.update(&Batch::random(16, 16), 10_000)?;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut observation = || {
            let frames: Vec<u8> = (0..9 * 84 * 84).map(|_| rng.random()).collect();
            let masks: Vec<u8> = (0..3 * 84 * 84).map(|i| u8::from((i % (84 * 84)) / 84 < 20)).collect();
            (frames, masks)
        };
        Ok(ActCase { agent, method, observations: [observation(), observation()], calls: 0 })
    }

    /// One step's reward (if any) and action; returns the action.
    pub fn run(&mut self) -> cde_agents::Result<Vec<f32>> {
        self.calls += 1;
        let (obs, masks) = &self.observations[self.calls % 2];
        let masks = self.method.uses_masks().then_some(masks.as_slice());
        // Zeros without any network pass for methods that pay no collection-time reward.
        self.agent.collection_rewards(obs, masks, 1, 10_000)?;
        self.agent.act(obs, masks, None, 10_000, false)
    }
}

/// The DrQ-v2 encoder (4 convs, 32 channels, `9x84x84 -> 39200`) on a fixed batch of pixels.
pub struct EncoderCase {
    encoder: Encoder,
    obs: Tensor<4>,
}

impl EncoderCase {
    /// A seeded encoder on `device` (with autodiff, as the update runs it) and `batch` frames.
    pub fn new(device: &Device, batch: usize) -> EncoderCase {
        let device = device.clone().autodiff();
        let encoder = Encoder::new(EncoderConfig { input_channels: 9, num_filters: 32 }, &device, 0);
        let pixels: Vec<f32> = (0..batch * 9 * 84 * 84).map(|i| ((i * 2654435761) >> 24) as u8 as f32).collect();
        let obs = Tensor::<4>::from_data(TensorData::new(pixels, [batch, 9, 84, 84]), &device.without_autodiff());
        EncoderCase { encoder, obs }
    }

    /// The forward without autodiff: what acting and the target's next-observation features run
    /// (on flex, cde-agents' `cpu_conv` kernels). Returns the features' sum.
    pub fn forward(&self) -> f32 {
        self.encoder.valid().forward(self.obs.clone()).sum().into_scalar::<f32>()
    }

    /// What the update runs: the taped forward and the hand-written backward. Returns the
    /// features' sum, read after the backward was queued.
    pub fn forward_backward(&self) -> f32 {
        let (features, tape) = self.encoder.forward_taped(self.obs.clone());
        let grads = self.encoder.backward(tape, features.ones_like());
        std::hint::black_box(grads);
        features.sum().into_scalar::<f32>()
    }

    /// The encoder, for benches that time Burn's own autodiff against [`Self::forward_backward`].
    pub fn encoder(&self) -> &Encoder {
        &self.encoder
    }

    /// The input batch.
    pub fn obs(&self) -> &Tensor<4> {
        &self.obs
    }
}

/// `num_envs` envs of a task stepped together with uniform random actions: the physics of all of
/// them on the rayon pool, then one `render_batch` of their wrist cameras (RGB and ids). Envs are
/// reset when their episode ends.
pub struct EnvBatchCase {
    env: BatchEnv,
    rng: ChaCha8Rng,
    seed: u64,
}

impl EnvBatchCase {
    /// The task's default env config (84x84, rendering on) on `renderer`, whose `max_batch` must
    /// hold `num_envs`.
    pub fn new(task: &str, num_envs: usize, renderer: Arc<Renderer>) -> cde_core::Result<EnvBatchCase> {
        let mut env = cde_envs::make_vec_env(task, &EnvConfig::default(), num_envs, Some(renderer))?;
        let seeds: Vec<u64> = (0..num_envs as u64).collect();
        env.reset(&seeds)?;
        Ok(EnvBatchCase { env, rng: ChaCha8Rng::seed_from_u64(0), seed: num_envs as u64 })
    }

    /// Envs in the batch.
    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// One step of every env, rendered (frames are copied back to the host by `render_batch`).
    pub fn run(&mut self) -> cde_core::Result<()> {
        let action_dim = self.env.action_dim();
        let actions: Vec<Action> = (0..self.env.num_envs())
            .map(|_| Action::new((0..action_dim).map(|_| self.rng.random_range(-1.0..1.0)).collect()))
            .collect();
        let steps = self.env.step(&actions)?;
        for (index, step) in steps.iter().enumerate() {
            if step.done() {
                self.seed += 1;
                self.env.reset_one(index, self.seed)?;
            }
        }
        Ok(())
    }
}

/// Wall and process CPU time over timed iterations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    /// Timed iterations (warm-up excluded).
    pub iters: usize,
    /// Elapsed real time over them.
    pub wall: Duration,
    /// CPU time of the whole process over them, all threads.
    pub cpu: Duration,
}

impl Timing {
    /// Milliseconds of real time per iteration.
    pub fn ms_per_iter(&self) -> f64 {
        self.wall.as_secs_f64() * 1e3 / self.iters as f64
    }

    /// Iterations per second of real time.
    pub fn per_s(&self) -> f64 {
        self.iters as f64 / self.wall.as_secs_f64()
    }

    /// CPU-seconds of the process per iteration (the figure the Python peers print).
    pub fn cpu_s_per_iter(&self) -> f64 {
        self.cpu.as_secs_f64() / self.iters as f64
    }
}

/// Runs `iteration` `warmup` times untimed, then `iters` times timed (`iters` >= 1).
///
/// # Errors
/// The first error of an iteration.
pub fn time<E>(warmup: usize, iters: usize, mut iteration: impl FnMut() -> Result<(), E>) -> Result<Timing, E> {
    let iters = iters.max(1);
    for _ in 0..warmup {
        iteration()?;
    }
    let (wall_start, cpu_start) = (Instant::now(), process_cpu_time());
    for _ in 0..iters {
        iteration()?;
    }
    Ok(Timing { iters, wall: wall_start.elapsed(), cpu: process_cpu_time().saturating_sub(cpu_start) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_counts_only_the_timed_iterations() {
        let mut calls = 0;
        let timing = time::<()>(2, 3, || {
            calls += 1;
            std::thread::sleep(Duration::from_millis(5));
            Ok(())
        })
        .unwrap();
        assert_eq!((calls, timing.iters), (5, 3));
        assert!(timing.wall >= Duration::from_millis(15) && timing.ms_per_iter() >= 5.0);
        // (The process CPU clock counts every thread, the other tests' too, so it is not compared
        // with the wall clock here; lib.rs tests the clock alone.)
        assert!(time::<&str>(0, 1, || Err("broken")).is_err());
    }

    /// Both encoder paths compute the same features, so their sums agree.
    #[test]
    fn encoder_case_paths_agree() {
        let case = EncoderCase::new(&cde_agents::burn_device(cde_agents::DeviceKind::Flex).unwrap(), 2);
        let (plain, taped) = (case.forward(), case.forward_backward());
        assert!((plain - taped).abs() <= 1e-3 * plain.abs().max(1.0), "{plain} vs {taped}");
    }
}
