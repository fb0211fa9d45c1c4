//! Training an exploration method of your own on a CDE task, from outside the crates: plain
//! Random Network Distillation (Burda et al., 2018) on DrQ-v2, through the public
//! [`Exploration`] trait and [`xtask::Trainer`].
//!
//! RND keeps a frozen random network g and trains a predictor f to match it on the frames the
//! agent learns from; the error ||f(x) - g(x)||² is high on unfamiliar frames and becomes the
//! intrinsic reward. Here it is also the auxiliary loss: the agent adds it to the critic's loss,
//! runs one backward, and hands the leftover gradients to `apply_gradients`, where RND steps its
//! own Adam. The run directory is the one `xtask train` writes, so the usual tools read it:
//!
//! ```text
//! cargo run --release --example train_rnd -- --task knob --preset quick
//! cargo run --release --example train_rnd -- --task knob --preset paper run.batch_size=64
//! cargo xtask plot runs/rnd__knob__0 --out plots   # curves labelled rgb+rnd
//! ```
//!
//! Running it again on the same `--run-dir` resumes the run, RND's networks and Adam included.

use std::path::PathBuf;

use cde_agents::burn; // the name `#[derive(Module)]` expands to
use cde_agents::burn::module::Module;
use cde_agents::burn::nn::{Linear, LinearConfig};
use cde_agents::burn::optim::GradientsParams;
use cde_agents::burn::tensor::activation::relu;
use cde_agents::burn::tensor::{Device, Gradients, Tensor};
use cde_agents::{Adam, AdamConfig, Exploration, ExplorationInput, ExplorationOutput, StateRecord};
use clap::Parser;
use xtask::{MethodContext, Preset, Summary, TrainConfig, Trainer};

cde_bench::use_mimalloc!();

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
    /// RND on the agent's frames (`channels_per_frame x image_size²`), on the agent's device
    /// (Burn draws the initial weights from the device's generator, seeded here).
    fn new(context: &MethodContext<'_>) -> Rnd {
        let (agent, device) = (context.agent, context.device);
        device.seed(context.seed);
        let input = agent.channels_per_frame() * agent.image_size * agent.image_size;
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

/// DrQ-v2 (`agent.method = rgb`) with RND on `task`, from `preset` and `key=value` overrides.
fn train_rnd(task: &str, preset: Preset, run_dir: PathBuf, overrides: &[String]) -> anyhow::Result<Summary> {
    let mut settings = vec![format!("run.task={task}"), "agent.method=rgb".to_owned()];
    settings.extend_from_slice(overrides);
    let config = TrainConfig::resolve(preset, None, &settings)?;
    Trainer::new(config, run_dir).method("rnd", |context| Ok(Box::new(Rnd::new(context)))).run()
}

/// Plain RND on DrQ-v2, trained on a CDE task.
#[derive(Parser, Debug)]
struct Args {
    /// microwave, knob, switch, cabinet or lift.
    #[arg(long, default_value = "knob")]
    task: String,
    /// `quick` (minutes; every artifact) or `paper` (3e5 frames, batch 256).
    #[arg(long, value_enum, default_value = "quick")]
    preset: Preset,
    /// Default: `runs/rnd__TASK__SEED`; an existing run there is resumed.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// `key=value` overrides, as `xtask train` takes them (`run.seed=1 run.batch_size=64`).
    overrides: Vec<String>,
}

fn main() -> anyhow::Result<()> {
    cde_render::set_runtime_dir_if_unset();
    xtask::keep_freed_memory();
    let args = Args::parse();
    let seed = args.overrides.iter().find_map(|o| o.strip_prefix("run.seed=")).unwrap_or("1");
    let run_dir = args.run_dir.unwrap_or_else(|| PathBuf::from(format!("runs/rnd__{}__{seed}", args.task)));
    let summary = train_rnd(&args.task, args.preset, run_dir, &args.overrides)?;
    println!("stopped at step {} in {}", summary.global_step, summary.run_dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quick preset cut to CI's size: seed steps, updates, two episodes, an evaluation.
    fn tiny(frames: u32) -> Vec<String> {
        [
            format!("run.num_train_frames={frames}"),
            "run.num_seed_frames=40".to_owned(),
            "run.num_expl_steps=40".to_owned(),
            "run.eval_every_frames=60".to_owned(),
            "run.num_eval_episodes=1".to_owned(),
            "run.final_eval_episodes=1".to_owned(),
            "run.batch_size=4".to_owned(),
            "env.episode_steps=30".to_owned(),
        ]
        .to_vec()
    }

    fn column(path: &std::path::Path, name: &str) -> Vec<f64> {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let index = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no `{name}` in {header:?}"));
        lines.map(|line| line.split(',').nth(index).unwrap().parse().unwrap_or(f64::NAN)).collect()
    }

    #[test]
    fn rnd_trains_on_knob_through_the_library_loop_and_resumes_with_its_state() {
        let dir = tempfile::tempdir().unwrap();
        let run_dir = dir.path().join("rnd");
        let summary = train_rnd("knob", Preset::Quick, run_dir.clone(), &tiny(90)).unwrap();
        assert_eq!(summary.global_step, 90);

        // The run names its method, and RND's reward is logged once updates run.
        let config = TrainConfig::load(&run_dir.join("config.toml")).unwrap();
        assert_eq!(config.user_methods, ["rnd"]);
        assert_eq!(config.method_label(), "rgb+rnd");
        let rewards: Vec<f64> = column(&run_dir.join("train.csv"), "rnd/reward").into_iter().filter(|r| r.is_finite()).collect();
        assert!(!rewards.is_empty() && rewards.iter().all(|r| *r > 0.0), "{rewards:?}");

        // Without RND the run cannot go on: the error says which methods it needs.
        let error = Trainer::resume(&run_dir, &[]).unwrap().run().unwrap_err().to_string();
        assert!(error.contains("user methods [\"rnd\"]"), "{error}");

        // With it, the run resumes from its checkpoint (RND's networks and Adam load) and goes on.
        let summary = train_rnd("knob", Preset::Quick, run_dir.clone(), &[]).unwrap();
        assert_eq!(summary.global_step, 90, "a finished run stays finished");
        let summary = Trainer::resume(&run_dir, &["run.num_train_frames=150".to_owned()])
            .unwrap()
            .method("rnd", |context| Ok(Box::new(Rnd::new(context))))
            .run()
            .unwrap();
        assert_eq!(summary.global_step, 150);
        assert_eq!(column(&run_dir.join("train.csv"), "frame").last().copied(), Some(150.0));
    }
}
