//! Adding an exploration method to CDE-rs from outside `cde-agents`: plain Random Network
//! Distillation (Burda et al., 2018), through the public `Exploration` trait alone.
//!
//! RND keeps a frozen random network g and trains a predictor f to match it on the frames the
//! agent sees; the prediction error ||f(x) - g(x)||² is high on unfamiliar frames and becomes the
//! intrinsic reward. Here the error is also the auxiliary loss: the agent adds it to the critic's
//! loss, runs one backward, and hands the leftover gradients to `apply_gradients`, where RND steps
//! its own Adam. Run it with `cargo run --release -p cde-agents --example rnd`.

use cde_agents::burn::module::Module;
use cde_agents::burn::nn::Linear;
use cde_agents::burn::nn::LinearConfig;
use cde_agents::burn::optim::GradientsParams;
use cde_agents::burn::tensor::activation::relu;
use cde_agents::burn::tensor::{Device, Gradients, Tensor};
use cde_agents::{
    Adam, AdamConfig, Agent, AgentConfig, DeviceKind, Exploration, ExplorationInput, ExplorationOutput, Method,
    StateRecord, burn_device,
};

/// A two-layer MLP on the newest frame, flattened and scaled to [0, 1].
#[derive(Module, Debug)]
struct Embedding {
    hidden: Linear,
    output: Linear,
}

impl Embedding {
    fn new(input: usize, width: usize, device: &Device) -> Embedding {
        Embedding { hidden: LinearConfig::new(input, width).init(device), output: LinearConfig::new(width, width).init(device) }
    }

    fn forward(&self, frame: Tensor<4>) -> Tensor<2> {
        let [batch, c, h, w] = frame.dims();
        let x = frame.reshape([batch, c * h * w]).div_scalar(255.0);
        self.output.forward(relu(self.hidden.forward(x)))
    }
}

/// Plain RND.
struct Rnd {
    target: Embedding,
    predictor: Embedding,
    adam: Adam,
    scale: f64,
}

impl Rnd {
    /// RND for frames of `channels x size x size`; `device` is the agent's (Burn draws the
    /// initial weights from its own generator, seeded here).
    fn new(channels: usize, size: usize, device: &Device, seed: u64) -> Rnd {
        device.seed(seed);
        let input = channels * size * size;
        Rnd {
            target: Embedding::new(input, 64, &device.clone().without_autodiff()).no_grad(),
            predictor: Embedding::new(input, 64, &device.clone().autodiff()),
            adam: Adam::new(AdamConfig::new(1e-4, 1e-8)),
            scale: 1.0,
        }
    }
}

impl Exploration for Rnd {
    fn name(&self) -> &str {
        "rnd"
    }

    fn describe(&self) -> String {
        format!("rnd(width=64, scale={})", self.scale)
    }

    fn evaluate(&mut self, input: &ExplorationInput<'_>) -> cde_agents::Result<ExplorationOutput> {
        // The frame the action led to, as the agent feeds it (RGB, or RGBM channels).
        let frame = input.last_frame(true);
        let [batch, _, _, _] = frame.dims();
        let target = self.target.forward(frame.clone());
        let predicted = self.predictor.forward(Tensor::from_inner(frame));
        let error = predicted.sub(Tensor::from_inner(target)).square().mean_dim(1).reshape([batch]);
        let reward = error.clone().detach().without_autodiff().mul_scalar(self.scale);
        Ok(ExplorationOutput::reward("reward", reward).with_auxiliary_loss(error.mean()))
    }

    fn apply_gradients(&mut self, grads: &mut Gradients) -> cde_agents::Result<()> {
        let mut params = GradientsParams::from_module(grads, &self.predictor);
        self.predictor = self.adam.step("rnd/predictor", self.predictor.clone(), &mut params);
        Ok(())
    }

    fn save_state(&self, record: &mut StateRecord) -> cde_agents::Result<()> {
        record.put_module("rnd.target", &self.target);
        record.put_module("rnd.predictor", &self.predictor);
        record.put_adam("rnd.adam", &self.adam);
        Ok(())
    }

    fn load_state(&mut self, record: &mut StateRecord) -> cde_agents::Result<()> {
        self.target = record.take_module("rnd.target", self.target.clone())?;
        self.predictor = record.take_module("rnd.predictor", self.predictor.clone())?;
        record.take_adam("rnd.adam", &mut self.adam, &self.predictor.devices()[0].clone().without_autodiff())
    }
}

/// A batch of random frames, as `cde_core::ReplayBuffer::sample` would return.
fn random_batch(config: &AgentConfig, batch_size: usize, seed: u64) -> cde_core::Batch {
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) as u32
    };
    let s = config.image_size;
    let frames = batch_size * 3 * config.frame_stack * s * s;
    cde_core::Batch {
        batch_size,
        frame_stack: config.frame_stack,
        height: s,
        width: s,
        num_concepts: 0,
        action_dim: config.action_dim,
        obs: (0..frames).map(|_| next() as u8).collect(),
        next_obs: (0..frames).map(|_| next() as u8).collect(),
        obs_masks: Vec::new(),
        next_obs_masks: Vec::new(),
        obs_clean_counts: Vec::new(),
        next_obs_clean_counts: Vec::new(),
        obs_given_counts: Vec::new(),
        next_obs_given_counts: Vec::new(),
        action: (0..batch_size * config.action_dim).map(|_| (next() % 2000) as f32 / 1000.0 - 1.0).collect(),
        reward: (0..batch_size).map(|_| (next() % 100) as f32 / 100.0).collect(),
        intrinsic_reward: vec![0.0; batch_size],
        discount: vec![0.99f32.powi(3); batch_size],
        ee_pos: vec![0.0; batch_size * 3],
    }
}

fn main() -> cde_agents::Result<()> {
    // A small RGB agent so the example runs in seconds on a CPU.
    let config = AgentConfig {
        method: Method::Rgb,
        image_size: 32,
        frame_stack: 2,
        num_filters: 8,
        hidden_dim: 64,
        ..AgentConfig::default()
    };
    let device = burn_device(DeviceKind::Flex)?;
    let rnd = Rnd::new(config.channels_per_frame(), config.image_size, &device, 7);
    let mut agent = Agent::with_explorations(config.clone(), &device, 7, vec![Box::new(rnd)])?;
    println!("explorations: {:?}", agent.exploration_names());
    for step in 0..3 {
        let metrics = agent.update(&random_batch(&config, 16, step), step)?;
        println!(
            "update {step}: critic_loss {:.4}, rnd/reward {:.5}",
            metrics.get("critic_loss").unwrap_or(f64::NAN),
            metrics.get("rnd/reward").unwrap_or(f64::NAN)
        );
    }

    // Checkpoints carry RND's state too; loading needs a fresh instance of the same method.
    let dir = std::env::temp_dir().join(format!("cde-agents-rnd-example-{}", std::process::id()));
    agent.save(&dir)?;
    let fresh = Rnd::new(config.channels_per_frame(), config.image_size, &device, 99);
    let mut loaded = Agent::load_with_explorations(&dir, &device, vec![Box::new(fresh)])?;
    let frames = vec![128u8; 3 * config.frame_stack * config.image_size * config.image_size];
    assert_eq!(agent.act(&frames, None, None, 10_000, true)?, loaded.act(&frames, None, None, 10_000, true)?);
    std::fs::remove_dir_all(&dir).map_err(|source| cde_agents::Error::Io { path: dir.clone(), source })?;
    println!("checkpoint round trip with RND: ok");
    Ok(())
}
