//! The loop as a library: [`Trainer`] (what `xtask train` runs, and what a program with
//! exploration methods of its own calls), its [`UserMethod`]s, and the set-up of a process's run
//! around the [`Workspace`]: the run directory, `config.toml`, Ctrl-C, the warnings a config earns.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use cde_agents::burn::tensor::Device;
use cde_agents::{AgentConfig, Exploration, GateSource};
use cde_core::{MaskSpec, write_atomic};

use super::{Summary, Workspace, holds_run};
use crate::config::TrainConfig;

/// What a [`UserMethod`]'s constructor is given: the agent it joins (sizes: `image_size`,
/// `frame_stack`, `channels_per_frame()`), the agent's Burn device and the run's seed.
pub struct MethodContext<'a> {
    /// The agent's config, its sizes derived from the run and the task.
    pub agent: &'a AgentConfig,
    /// The device the agent's tensors live on (`run.device`).
    pub device: &'a Device,
    /// `run.seed`.
    pub seed: u64,
}

type BuildMethod = dyn Fn(&MethodContext<'_>) -> anyhow::Result<Box<dyn Exploration>>;

/// An exploration method of the user's own (an [`Exploration`]), added to the agent beside the
/// ones its `agent.method` builds. The loop calls `build` once per process: for a new run, and
/// again on resume, where the checkpoint then restores the method's state (`load_state`).
pub struct UserMethod {
    name: String,
    build: Box<BuildMethod>,
}

/// Builds the user's methods for `config`'s agent, checking each against the name it was added
/// under (the name keys its metrics, its checkpoint state and `config.toml`'s `user_methods`).
pub(super) fn build_methods(methods: &[UserMethod], config: &TrainConfig, device: &Device) -> Result<Vec<Box<dyn Exploration>>> {
    let context = MethodContext { agent: &config.agent, device, seed: config.run.seed };
    methods
        .iter()
        .map(|method| {
            let built = (method.build)(&context).with_context(|| format!("building user method `{}`", method.name))?;
            anyhow::ensure!(
                built.name() == method.name,
                "user method `{}` built an exploration method named `{}`; add it under the name its `Exploration::name` \
                 returns",
                method.name,
                built.name()
            );
            Ok(built)
        })
        .collect()
}

/// The training loop as a library: what `xtask train` runs, callable from a program that adds
/// exploration methods of its own. It writes the same run directory (config.toml, train.csv,
/// eval.csv, TensorBoard events, GIFs, positions, replay, checkpoints), so `xtask plot`, `report`,
/// `eval` and `train --resume`'s rules all apply.
///
/// ```no_run
/// # fn rnd(_: &xtask::MethodContext<'_>) -> anyhow::Result<Box<dyn cde_agents::Exploration>> { unimplemented!() }
/// use xtask::{Preset, TrainConfig, Trainer};
///
/// let config = TrainConfig::resolve(Preset::Quick, None, &["run.task=knob".into(), "agent.method=rgb".into()])?;
/// let summary = Trainer::new(config, "runs/rnd_knob").method("rnd", rnd).run()?;
/// println!("stopped at step {}", summary.global_step);
/// # Ok::<(), anyhow::Error>(())
/// ```
pub struct Trainer {
    config: TrainConfig,
    run_dir: PathBuf,
    resume: bool,
    methods: Vec<UserMethod>,
}

impl Trainer {
    /// A run of `config` in `run_dir`, as `xtask train --run-dir` starts it: a directory that
    /// already holds a run (a checkpoint or finished episodes) is resumed with its own
    /// `config.toml`, never overwritten.
    pub fn new(config: TrainConfig, run_dir: impl Into<PathBuf>) -> Trainer {
        Trainer { config, run_dir: run_dir.into(), resume: false, methods: Vec::new() }
    }

    /// Continues the run in `run_dir` with its own `config.toml`, as `xtask train --resume`
    /// does; `overrides` (`key=value`) may change only how long or where it runs
    /// (`run.num_train_frames`, `run.max_wall_s`, `run.device`, `run.checkpoint_every_frames`)
    /// and are recorded in `config.toml`.
    pub fn resume(run_dir: impl Into<PathBuf>, overrides: &[String]) -> Result<Trainer> {
        let run_dir = run_dir.into();
        let path = run_dir.join("config.toml");
        let config = TrainConfig::load_for_resume(&path, overrides)?;
        if !overrides.is_empty() {
            // Recorded, so the run directory says how it was run.
            write_atomic(&path, config.to_toml()?.as_bytes())?;
            println!("{}: {}", path.display(), overrides.join(" "));
        }
        Ok(Trainer { config, run_dir, resume: true, methods: Vec::new() })
    }

    /// Adds an exploration method built by `build` (once for a new run, once more on every
    /// resume), named `name`: its `Exploration::name`, which keys its metrics (`name/...` in
    /// train.csv), its checkpoint state and the run's label in plots (`rgb+name`).
    pub fn method(
        mut self,
        name: &str,
        build: impl Fn(&MethodContext<'_>) -> anyhow::Result<Box<dyn Exploration>> + 'static,
    ) -> Trainer {
        self.methods.push(UserMethod { name: name.to_owned(), build: Box::new(build) });
        self
    }

    /// Trains until `run.num_train_frames`, `run.max_wall_s` or Ctrl-C (which checkpoints first),
    /// logging and checkpointing as `xtask train` does.
    pub fn run(self) -> Result<Summary> {
        let Trainer { mut config, run_dir, mut resume, methods } = self;
        if !resume && holds_run(&run_dir) {
            println!("{} already holds a run; resuming it with its own config.toml", run_dir.display());
            config = TrainConfig::load(&run_dir.join("config.toml"))?;
            resume = true;
        }
        let names: Vec<String> = methods.iter().map(|m| m.name.clone()).collect();
        let config = if resume {
            // A resumed config is the run's own config.toml, so its list is the recorded one.
            let recorded = &config.user_methods;
            anyhow::ensure!(
                *recorded == names,
                "{} was trained with user methods {recorded:?} (config.toml `user_methods`) but this program adds \
                 {names:?}; resume it from a program that adds the same methods in the same order{}",
                run_dir.display(),
                if names.is_empty() { " (`xtask train` adds none: use the program that trained it)" } else { "" }
            );
            config
        } else {
            anyhow::ensure!(
                config.user_methods.is_empty() || config.user_methods == names,
                "config.user_methods is {:?} but this program adds {names:?}; leave the field empty (the trainer \
                 fills it)",
                config.user_methods
            );
            config.user_methods = names;
            config
        };
        train(config, &run_dir, resume, &methods)
    }
}


/// Trains with `config` in `run_dir` (a new run: `config.toml` is written first) or resumes the
/// run there. Ctrl-C checkpoints and returns early.
pub(super) fn train(config: TrainConfig, run_dir: &Path, resume: bool, methods: &[UserMethod]) -> Result<Summary> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    if !resume {
        // Checked before config.toml is written, so the run there keeps its own.
        anyhow::ensure!(
            !holds_run(run_dir),
            "{} already holds a run (a checkpoint or finished episodes); continue it with --resume, or pick another \
             --run-dir",
            run_dir.display()
        );
        write_atomic(&run_dir.join("config.toml"), config.to_toml()?.as_bytes())?;
    }
    println!("run directory: {}", run_dir.display());
    println!("{}", config.to_toml()?);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second Ctrl-C while the checkpoint is written kills the process as usual.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\ninterrupted: writing a checkpoint, then exiting (Ctrl-C again to abort)");
        });
    }
    if let Some(warning) = gate_warning(&config) {
        eprintln!("{warning}");
    }
    if config.env.shaping == cde_envs::Shaping::Dense {
        eprintln!("note: env.shaping = dense: a shaped reward for checking the pipeline, not the paper's sparse setting");
    }
    let mut workspace = Workspace::new(config, run_dir, resume, methods)?;
    let summary = workspace.train(&stop)?;
    if summary.interrupted {
        let why = if summary.out_of_time { "the wall-clock budget (run.max_wall_s) is spent" } else { "interrupted" };
        let how = if methods.is_empty() {
            format!("`cargo xtask train --resume {}`", run_dir.display())
        } else {
            "the program that adds its user methods (`Trainer::new` or `Trainer::resume` on the same directory)".to_owned()
        };
        println!("{why}: stopped at step {}; resume with {how}", summary.global_step);
    }
    Ok(summary)
}


/// Why a run's training gate cannot see visibility, if it cannot: with i.i.d. pixel noise and the
/// gate counting the given masks (the paper's literal setting, kept as the default), a given mask
/// of an object out of view still has `eps` pixels or more on nearly every frame, so p is always 1
/// and c- never trains.
pub fn gate_warning(config: &TrainConfig) -> Option<String> {
    let agent = &config.agent;
    let MaskSpec::Noise { flip_probability: q } = config.run.mask_source else { return None };
    if !agent.method.components().negative_embedding || agent.cde.gate_source_train != GateSource::Given {
        return None;
    }
    let pixels = (config.run.image_size as u64).pow(2);
    let open = 1.0 - binomial_below(pixels, q, u64::from(agent.cde.eps));
    (open > 0.99).then(|| {
        format!(
            "warning: with masks noise:{q} the training gate p = 1[#given pixels >= {eps}] is open on {:.1}% of the \
             frames where the object is out of view (a {pixels}-pixel mask gets ~{:.0} flipped pixels), so p is \
             ~always 1 and c- never trains. This is the paper's literal setting; set \
             agent.cde.gate_source_train=clean to gate on the ground truth's pixel count.",
            100.0 * open,
            q * pixels as f64,
            eps = agent.cde.eps,
        )
    })
}

/// P(X < k) for X ~ Binomial(n, q).
fn binomial_below(n: u64, q: f64, k: u64) -> f64 {
    if q <= 0.0 {
        return if k > 0 { 1.0 } else { 0.0 };
    }
    if q >= 1.0 {
        return if k > n { 1.0 } else { 0.0 };
    }
    let mut term = (1.0 - q).powf(n as f64);
    let mut total = 0.0;
    for i in 0..k.min(n + 1) {
        total += term;
        term *= (n - i) as f64 / (i + 1) as f64 * q / (1.0 - q);
    }
    total.min(1.0)
}
