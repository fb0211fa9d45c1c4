//! The front door, driven as a researcher drives it: the `xtask` binary in child processes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn xtask() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_xtask"));
    command.env("RUST_LOG", "warn");
    command
}

fn run(args: &[&str]) -> Output {
    xtask().args(args).output().expect("the xtask binary runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// A run small enough for CI that still goes through every phase: random seed steps, updates,
/// episode ends (replay files, checkpoints), evaluations (eval.csv, GIFs).
const TINY: &[&str] = &[
    "--preset",
    "quick",
    "run.num_train_frames=120",
    "run.num_seed_frames=40",
    "run.num_expl_steps=40",
    "run.eval_every_frames=60",
    "run.num_eval_episodes=1",
    "run.final_eval_episodes=1",
    "run.batch_size=4",
    "env.episode_steps=30",
];

fn read_column(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let index = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("{} has no `{name}`: {header:?}", path.display()));
    lines.map(|line| line.split(',').nth(index).unwrap().parse().unwrap_or(f64::NAN)).collect()
}

fn episode_files(run_dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(run_dir.join("replay"))
        .map(|entries| entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "bin")).collect())
        .unwrap_or_default();
    files.sort();
    files
}

/// Columns a seed does not fix: wall-clock times and rates.
fn is_wall_clock(column: &str) -> bool {
    column.starts_with("timing/") || ["fps", "total_time"].contains(&column)
}

/// What a seed fixes of a run, as text: every row of its logs without the wall-clock columns
/// (csvlog writes the shortest text that reads back as the same f64, so equal text is equal bits)
/// and a CRC32C of its latest checkpoint's weights and optimizer state.
fn run_fingerprint(run_dir: &Path) -> String {
    let mut out = String::new();
    for file in ["train.csv", "eval.csv", "ee_positions.csv"] {
        let text = std::fs::read_to_string(run_dir.join(file)).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
        for (row, line) in lines.enumerate() {
            let cells = header.iter().zip(line.split(',')).filter(|(column, _)| !is_wall_clock(column));
            let cells: Vec<String> = cells.map(|(column, value)| format!("{column}={value}")).collect();
            out.push_str(&format!("{file} {row} {}\n", cells.join(" ")));
        }
    }
    let latest = std::fs::read_to_string(run_dir.join("checkpoints/latest")).unwrap();
    for file in [cde_agents::WEIGHTS_FILE, cde_agents::OPTIMIZER_FILE] {
        let bytes = std::fs::read(run_dir.join("checkpoints").join(latest.trim()).join("agent").join(file)).unwrap();
        out.push_str(&format!("checkpoint {file} {:08x}\n", cde_agents::tensors_crc32c(&bytes).unwrap()));
    }
    out
}

/// The fixture's first line: the SIMD level of the CPU that wrote it ([`cde_agents::simd_level`]).
const CPU_LINE: &str = "# cpu: ";

/// Columns that count (frames, steps, episodes, rows): the same on every CPU.
const COUNTS: [&str; 7] = ["frame", "step", "episode", "episode_length", "buffer_size", "episodes", "final"];

/// A fingerprint line as a CPU of another SIMD level must reproduce it: file, row, column names
/// and the counting columns; the learner's numbers may differ there in their last bits and then
/// steer the arm elsewhere.
fn structure(line: &str) -> String {
    let mut tokens = line.split_whitespace();
    let head: Vec<String> = tokens.by_ref().take(2).map(str::to_owned).collect();
    let checkpoint = head[0] == "checkpoint";
    let cells = tokens.map(|cell| match cell.split_once('=') {
        Some((column, value)) if COUNTS.contains(&column) => format!("{column}={value}"),
        Some((column, _)) => column.to_owned(),
        None if checkpoint => String::new(),
        None => cell.to_owned(),
    });
    head.into_iter().chain(cells).collect::<Vec<_>>().join(" ")
}

/// Holds a run's fingerprint to `tests/fixtures/NAME.txt`, so a refactor of the loop that moves
/// any logged number fails here, naming the rows. `CDE_WRITE_FINGERPRINTS=1` rewrites the fixture
/// instead (a deliberate change), for the diff to show. On a CPU of another SIMD level than the
/// fixture's it says so and compares the structure and the counts only (cde-agents'
/// fingerprint test holds the learner's numbers to a tolerance there).
fn assert_matches_fingerprint(run_dir: &Path, name: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(format!("{name}.txt"));
    let got = run_fingerprint(run_dir);
    let cpu = cde_agents::simd_level();
    if std::env::var("CDE_WRITE_FINGERPRINTS").as_deref() == Ok("1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, format!("{CPU_LINE}{cpu}\n{got}")).unwrap();
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}; write it with CDE_WRITE_FINGERPRINTS=1", path.display()));
    let written_on = text.lines().next().and_then(|line| line.strip_prefix(CPU_LINE)).unwrap_or("an unnamed CPU");
    let want: Vec<&str> = text.lines().filter(|line| !line.starts_with('#')).collect();
    let same_cpu = written_on == cpu;
    if !same_cpu {
        eprintln!(
            "fingerprint: {} was written on {written_on}, this CPU is {cpu}: comparing the rows' structure and counts only",
            path.display()
        );
    }
    let moved: Vec<String> = want
        .iter()
        .zip(got.lines())
        .filter(|(w, g)| if same_cpu { *w != g } else { structure(w) != structure(g) })
        .map(|(w, g)| format!("  fixture: {w}\n  now:     {g}"))
        .collect();
    assert!(
        moved.is_empty() && want.len() == got.lines().count(),
        "{} of the run's {} fingerprint lines moved against {} ({} lines there, written on {written_on}, this CPU \
         {cpu}):\n{}\nIf deliberate, rerun with CDE_WRITE_FINGERPRINTS=1 and commit the fixture's diff",
        moved.len(),
        got.lines().count(),
        path.display(),
        want.len(),
        moved.join("\n")
    );
}

#[test]
fn bad_input_is_an_error_that_names_the_field_and_the_valid_values() {
    let output = run(&["train", "--task", "kettle"]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("valid tasks are: microwave, knob, switch, cabinet, lift"), "{}", stderr(&output));

    let output = run(&["train", "--method", "ppo"]);
    assert!(!output.status.success());
    let message = stderr(&output);
    assert!(message.contains("`agent.method`") && message.contains("`rgb`, `rgbm`, `rgb-drnd`, `rgbm-drnd`, `cde`"), "{message}");

    let output = run(&["train", "run.batch_size=0"]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("batch_size"), "{}", stderr(&output));

    let output = run(&["train", "agent.no_such_knob=1"]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("no_such_knob"), "{}", stderr(&output));

    // A bad config file: the error gives the file, line and column, and the field.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    std::fs::write(&file, "[run]\nseed = 2\nnstep = 'three'\n").unwrap();
    let output = run(&["train", "--config", file.to_str().unwrap()]);
    assert!(!output.status.success());
    let message = stderr(&output);
    assert!(message.contains(&format!("{}:3:1: config field `run.nstep`", file.display())), "{message}");

    let output = run(&["eval", "/nonexistent/run"]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("/nonexistent/run"), "{}", stderr(&output));

    let help = run(&["train", "--help"]);
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in ["--preset", "--task", "--method", "--masks", "--device", "--frames", "--seed", "--batch-size", "--run-dir", "--resume"] {
        assert!(help.contains(flag), "--help does not document {flag}");
    }
    assert!(!help.contains("--steps"), "--steps is the old name of --frames");
    let output = run(&["train", "--steps", "1000"]);
    assert!(!output.status.success());
    assert!(stderr(&output).contains("--frames 1000"), "{}", stderr(&output));
}

#[test]
fn a_tiny_run_writes_every_artifact_and_its_checkpoint_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let mut args = vec!["train", "--run-dir", run_dir.to_str().unwrap()];
    args.extend_from_slice(TINY);
    let output = run(&args);
    assert!(output.status.success(), "train failed:\n{}", stderr(&output));
    // Mesa's Wayland probe is kept quiet (xtask gives itself an XDG_RUNTIME_DIR when it has none).
    assert!(!stderr(&output).contains("XDG_RUNTIME_DIR"), "{}", stderr(&output));

    for file in ["config.toml", "train.csv", "eval.csv", "ee_positions.csv", "checkpoints/latest"] {
        assert!(run_dir.join(file).is_file(), "{file} is missing");
    }
    let config = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(config.contains("[run]") && config.contains("[agent]") && config.contains("[env]"));
    // 120 steps of 30-step episodes: 4 episode files, 4 train rows with DrQ-v2's columns.
    assert_eq!(episode_files(&run_dir).len(), 4);
    assert_eq!(read_column(&run_dir.join("train.csv"), "frame"), [30.0, 60.0, 90.0, 120.0]);
    let critic_loss = read_column(&run_dir.join("train.csv"), "critic_loss");
    assert!(critic_loss[3].is_finite(), "updates ran and were logged: {critic_loss:?}");
    // Evaluations at frames 0, 60 and the end, the last one the final evaluation.
    assert_eq!(read_column(&run_dir.join("eval.csv"), "frame"), [0.0, 60.0, 120.0]);
    assert_eq!(read_column(&run_dir.join("eval.csv"), "final"), [0.0, 0.0, 1.0]);
    for rate in ["success_rate", "success_at_end_rate"] {
        assert!(read_column(&run_dir.join("eval.csv"), rate).iter().all(|r| (0.0..=1.0).contains(r)), "{rate}");
    }
    let gifs = std::fs::read_dir(run_dir.join("eval")).unwrap().count();
    assert_eq!(gifs, 3, "one GIF per evaluation");
    let tb = std::fs::read_dir(run_dir.join("tb")).unwrap().next().unwrap().unwrap().path();
    // TensorBoard gets the evaluation scalars and each evaluation's first episode as a GIF.
    let summaries = xtask::tensorboard::read_summaries(&tb).unwrap();
    let images: Vec<(&str, u64)> = summaries
        .iter()
        .filter_map(|s| match s {
            xtask::tensorboard::Summary::Image(tag, step, width, height, gif) => {
                assert!(gif.starts_with(b"GIF89a") && *width > *height && *height > 0, "{tag} at {step}");
                Some((tag.as_str(), *step))
            }
            xtask::tensorboard::Summary::Scalar(..) => None,
        })
        .collect();
    assert_eq!(images, [("eval/episode", 0), ("eval/episode", 60), ("eval_final/episode", 120)]);
    let final_at_end = |s: &xtask::tensorboard::Summary| {
        matches!(s, xtask::tensorboard::Summary::Scalar(tag, 120, _) if tag == "eval_final/success_at_end_rate")
    };
    assert!(summaries.iter().any(final_at_end), "the final evaluation's scalars are logged");
    assert_eq!(read_column(&run_dir.join("ee_positions.csv"), "frame").len(), 120);
    assert_matches_fingerprint(&run_dir, "tiny_run");

    // Deployment: the checkpoint acts without any mask source.
    let output = run(&["eval", run_dir.to_str().unwrap(), "--episodes", "1", "--out", dir.path().join("eval").to_str().unwrap()]);
    assert!(output.status.success(), "eval failed:\n{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains("success rate"));
    assert!(dir.path().join("eval/eval_episode_0.gif").is_file());
    // With the training noise at the checkpoint's step (linear(1.0, 0.1, 1e5) at step 120).
    let output = run(&["eval", run_dir.to_str().unwrap(), "--episodes", "1", "--noise", "train"]);
    assert!(output.status.success(), "eval --noise failed:\n{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains("at noise std 0.999"), "{}", String::from_utf8_lossy(&output.stdout));

    // Figures.
    let figures = dir.path().join("figures");
    let output = run(&["plot", run_dir.to_str().unwrap(), "--out", figures.to_str().unwrap()]);
    assert!(output.status.success(), "plot failed:\n{}", stderr(&output));
    for file in ["success_rate.png", "success_rate.svg", "heatmap_run.png"] {
        assert!(figures.join(file).is_file(), "{file} is missing");
    }

    // The weights are a safetensors file named after the modules.
    let latest = run_dir.join("checkpoints").join(std::fs::read_to_string(run_dir.join("checkpoints/latest")).unwrap().trim());
    let weights = std::fs::read(latest.join("agent/model.safetensors")).unwrap();
    let header_len = u64::from_le_bytes(weights[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&weights[8..8 + header_len]);
    assert!(header.contains("\"critic.q1.layers.0.weight\"") && header.contains("\"cde.decoder.deconvs.0.weight\""), "{header}");

    // A checkpoint in the format before safetensors is refused, naming the file and the way out.
    let manifest = latest.join("agent/agent.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(&manifest, text.replace("\"format\": 2", "\"format\": 1")).unwrap();
    let output = run(&["train", "--resume", run_dir.to_str().unwrap()]);
    assert!(!output.status.success());
    let message = stderr(&output);
    assert!(message.contains(&manifest.display().to_string()) && message.contains("format 1"), "{message}");
}

#[test]
fn a_checkpoint_older_than_the_replay_resumes_after_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let mut args = vec!["train", "--run-dir", run_dir.to_str().unwrap()];
    args.extend_from_slice(TINY);
    args.push("run.checkpoint_every_frames=60");
    let output = run(&args);
    assert!(output.status.success(), "train failed:\n{}", stderr(&output));
    // Checkpoints at the episode end of frame 60 and at the end (frame 120), not per episode.
    let mut checkpoints: Vec<String> = std::fs::read_dir(run_dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with("step_"))
        .collect();
    checkpoints.sort();
    assert_eq!(checkpoints, ["step_000000000060", "step_000000000120"]);

    // As if killed after storing episodes 2 and 3 but before their checkpoint.
    std::fs::write(run_dir.join("checkpoints/latest"), "step_000000000060").unwrap();
    let output = run(&["train", "--resume", run_dir.to_str().unwrap(), "run.num_train_frames=180"]);
    assert!(output.status.success(), "resume failed:\n{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("older than the replay") && stdout.contains("at step 120 (episode 4)"), "{stdout}");
    // Every episode once, numbered on: 6 files of 30 steps, frames continuous.
    let names: Vec<String> = episode_files(&run_dir).iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    let expected: Vec<String> = (0..6).map(|i| format!("episode_{i:06}_30.bin")).collect();
    assert_eq!(names, expected);
    assert_eq!(read_column(&run_dir.join("train.csv"), "frame"), [30.0, 60.0, 90.0, 120.0, 150.0, 180.0]);
    assert_eq!(read_column(&run_dir.join("eval.csv"), "frame"), [0.0, 60.0, 120.0, 180.0]);
    assert_eq!(read_column(&run_dir.join("ee_positions.csv"), "frame").len(), 180);
}

#[test]
fn a_killed_run_resumes_without_losing_finished_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let mut args = vec!["train", "--run-dir", run_dir.to_str().unwrap()];
    args.extend_from_slice(TINY);
    args.extend_from_slice(&["run.num_train_frames=300", "run.eval_every_frames=100000", "run.checkpoint_every_frames=60"]);
    let mut child = xtask().args(&args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();

    // Kill it (SIGKILL: no chance to clean up) once three episodes are on disk, the first two
    // checkpointed (a checkpoint every 60 frames): the replay is usually ahead of the checkpoint.
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        assert!(Instant::now() < deadline, "the run never finished three episodes");
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it was killed");
        if episode_files(&run_dir).len() >= 3 && run_dir.join("checkpoints/latest").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = episode_files(&run_dir);

    let output = run(&["train", "--resume", run_dir.to_str().unwrap()]);
    assert!(output.status.success(), "resume failed:\n{}", stderr(&output));
    let after = episode_files(&run_dir);
    for file in &before {
        assert!(after.contains(file), "{} was lost", file.display());
    }
    // Every episode stored once: 10 episodes of 30 steps, whatever the checkpoint lagged.
    assert_eq!(after.len(), 10, "{after:?}");
    // Step counts continue after the last stored episode: one row per 30-step episode.
    let frames = read_column(&run_dir.join("train.csv"), "frame");
    let expected: Vec<f64> = (1..=frames.len()).map(|i| 30.0 * i as f64).collect();
    assert_eq!(frames, expected, "train.csv frames are continuous");
    assert_eq!(*frames.last().unwrap(), 300.0);
    let state = std::fs::read_to_string(
        run_dir.join("checkpoints").join(std::fs::read_to_string(run_dir.join("checkpoints/latest")).unwrap().trim()).join("state.json"),
    )
    .unwrap();
    assert!(state.contains("\"global_step\": 300"), "{state}");
    // The final checkpoint loads and acts.
    let output = run(&["eval", run_dir.to_str().unwrap(), "--episodes", "1"]);
    assert!(output.status.success(), "eval of the resumed run failed:\n{}", stderr(&output));
}

#[test]
fn a_wall_clock_budget_stops_between_episodes_and_resume_finishes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let mut args = vec!["train", "--run-dir", run_dir.to_str().unwrap(), "--max-wall-s", "0.001"];
    args.extend_from_slice(TINY);
    let output = run(&args);
    assert!(output.status.success(), "train failed:\n{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains("wall-clock budget"), "{}", String::from_utf8_lossy(&output.stdout));
    // Spent during the first episode: stopped at its end, checkpointed.
    assert_eq!(read_column(&run_dir.join("train.csv"), "frame"), [30.0]);
    assert_eq!(episode_files(&run_dir).len(), 1);

    // Resuming may change how long it runs, never what it is.
    let output = run(&["train", "--resume", run_dir.to_str().unwrap(), "agent.lr=1e-3"]);
    assert!(!output.status.success());
    let message = stderr(&output);
    assert!(message.contains("`agent.lr`") && message.contains("run.max_wall_s"), "{message}");
    let output = run(&["train", "--resume", run_dir.to_str().unwrap(), "--max-wall-s", "0"]);
    assert!(output.status.success(), "resume failed:\n{}", stderr(&output));
    assert!(std::fs::read_to_string(run_dir.join("config.toml")).unwrap().contains("max_wall_s = 0"), "the new budget is recorded");
    // The same step counts as an uninterrupted run (a_tiny_run_writes_every_artifact...).
    assert_eq!(read_column(&run_dir.join("train.csv"), "frame"), [30.0, 60.0, 90.0, 120.0]);
    assert_eq!(read_column(&run_dir.join("eval.csv"), "frame"), [0.0, 60.0, 120.0]);
    // Both parts of the reward and the loop's timing are logged per episode.
    for column in [
        "episode_reward",
        "episode_intrinsic_reward",
        "timing/update_s",
        "timing/env_s",
        "timing/intrinsic_s",
        "episode_visible_fraction",
        "episode_min_distance_m",
        "episode_mean_distance_m",
        "episode_best_progress",
        "episode_action_saturated_fraction",
        "episode_mean_abs_action",
    ] {
        assert!(read_column(&run_dir.join("train.csv"), column).iter().all(|v| v.is_finite() && *v >= 0.0), "{column}");
    }
    assert!(read_column(&run_dir.join("train.csv"), "episode_intrinsic_reward").iter().all(|r| *r > 0.0), "CDE pays r_int at collection");
}

#[test]
fn sweep_writes_a_manifest_and_a_valid_slurm_array() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let output = run(&[
        "sweep", "--tasks", "microwave,lift", "--methods", "cde,rgb", "--masks", "gt,noise:0.25", "--seeds", "0,1", "--out",
        out.to_str().unwrap(), "--slurm",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let manifest = std::fs::read_to_string(out.join("manifest.jsonl")).unwrap();
    assert_eq!(manifest.lines().count(), 16);
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-15"));
    assert!(Command::new("bash").arg("-n").arg(out.join("sweep.sbatch")).status().unwrap().success());
}
