//! `xtask sweep`: a grid of runs written as a manifest, run by local workers or a Slurm job array.
//!
//! The manifest (`manifest.jsonl`, one JSON object per line) is the single source of truth: local
//! workers and Slurm array tasks both execute "line `i` of the manifest", and every line points at
//! its own run directory, so a preempted or repeated line resumes that run instead of starting over.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// One run of a sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestLine {
    /// Position in the manifest (the Slurm array index).
    pub index: usize,
    /// Task id.
    pub task: String,
    /// Agent variant (`cde`, `rgb`, ...).
    pub method: String,
    /// Mask source spec (`gt`, `noise:0.25`, `vlm`, ...).
    pub masks: String,
    /// Seed.
    pub seed: u64,
    /// The run directory, named `{task}__{method}__{masks}__{seed}`.
    pub run_dir: PathBuf,
    /// `key=value` config overrides applied to every run of the sweep, before the grid's own.
    pub overrides: Vec<String>,
}

impl ManifestLine {
    /// All overrides for this run: the sweep-wide ones, then the grid's coordinates.
    pub fn all_overrides(&self) -> Vec<String> {
        let mut all = self.overrides.clone();
        all.push(format!("run.task={}", self.task));
        all.push(format!("agent.method={}", self.method));
        all.push(format!("run.mask_source={}", self.masks));
        all.push(format!("run.seed={}", self.seed));
        all
    }
}

/// The grid's axes.
#[derive(Clone, Debug)]
pub struct Grid {
    /// Task ids.
    pub tasks: Vec<String>,
    /// Agent variants.
    pub methods: Vec<String>,
    /// Mask source specs.
    pub masks: Vec<String>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Overrides shared by every run.
    pub overrides: Vec<String>,
}

impl Grid {
    /// Expands the grid, tasks outermost and seeds innermost, so that consecutive array indices
    /// are the seeds of one cell (handy for watching a cell fill in).
    pub fn expand(&self, sweep_dir: &Path) -> Result<Vec<ManifestLine>> {
        for (name, axis) in [("--tasks", self.tasks.len()), ("--methods", self.methods.len()), ("--masks", self.masks.len()), ("--seeds", self.seeds.len())] {
            if axis == 0 {
                bail!("{name} is empty; give at least one value");
            }
        }
        let mut lines = Vec::new();
        for task in &self.tasks {
            for method in &self.methods {
                for masks in &self.masks {
                    for &seed in &self.seeds {
                        let name = format!("{task}__{method}__{}__{seed}", masks.replace([':', '/', ' '], "_"));
                        lines.push(ManifestLine {
                            index: lines.len(),
                            task: task.clone(),
                            method: method.clone(),
                            masks: masks.clone(),
                            seed,
                            run_dir: sweep_dir.join("runs").join(name),
                            overrides: self.overrides.clone(),
                        });
                    }
                }
            }
        }
        Ok(lines)
    }
}

/// Writes the manifest atomically.
pub fn write_manifest(path: &Path, lines: &[ManifestLine]) -> Result<()> {
    let mut text = String::new();
    for line in lines {
        text.push_str(&serde_json::to_string(line)?);
        text.push('\n');
    }
    Ok(cde_core::write_atomic(path, text.as_bytes())?)
}

/// Reads a manifest, naming the line that does not parse.
pub fn read_manifest(path: &Path) -> Result<Vec<ManifestLine>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading manifest {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(number, line)| {
            serde_json::from_str(line).with_context(|| format!("{} line {}: not a manifest entry", path.display(), number + 1))
        })
        .collect()
}

/// Slurm resources for the job-array script.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// `--cpus-per-task`.
    pub cpus_per_task: u32,
    /// `--time`, e.g. `48:00:00`.
    pub time: String,
    /// Extra `#SBATCH` lines (partition, account, gres), written verbatim.
    pub extra: Vec<String>,
}

/// A Slurm job-array script: task `$SLURM_ARRAY_TASK_ID` runs that manifest line. `--requeue` lets
/// Slurm preempt and resubmit a task; the line then resumes from its last checkpoint.
pub fn slurm_script(manifest: &Path, lines: usize, xtask_binary: &Path, options: &SlurmOptions) -> String {
    let log_dir = manifest.parent().unwrap_or(Path::new(".")).join("slurm-logs");
    let mut script = String::new();
    script.push_str("#!/usr/bin/env bash\n");
    script.push_str("#SBATCH --job-name=cde-sweep\n");
    script.push_str(&format!("#SBATCH --array=0-{}\n", lines.saturating_sub(1)));
    script.push_str(&format!("#SBATCH --cpus-per-task={}\n", options.cpus_per_task));
    script.push_str(&format!("#SBATCH --time={}\n", options.time));
    script.push_str("#SBATCH --requeue\n");
    script.push_str(&format!("#SBATCH --output={}/%A_%a.out\n", log_dir.display()));
    for line in &options.extra {
        script.push_str(&format!("#SBATCH {line}\n"));
    }
    script.push_str("set -euo pipefail\n");
    script.push_str(&format!("mkdir -p {}\n", shell_quote(&log_dir.display().to_string())));
    script.push_str("# Each array task runs one manifest line; rerunning a line resumes its run directory.\n");
    script.push_str(&format!(
        "exec \"${{CDE_XTASK:-{}}}\" sweep-run --manifest {} --index \"$SLURM_ARRAY_TASK_ID\"\n",
        xtask_binary.display(),
        shell_quote(&manifest.display().to_string())
    ));
    script
}

fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Grid {
        Grid {
            tasks: vec!["microwave".into(), "knob".into()],
            methods: vec!["cde".into(), "rgb".into(), "rgbm-drnd".into()],
            masks: vec!["gt".into(), "noise:0.25".into()],
            seeds: vec![0, 1, 2],
            overrides: vec!["run.num_train_frames=1000".into()],
        }
    }

    #[test]
    fn expansion_is_the_full_product_in_a_stable_order() {
        let lines = grid().expand(Path::new("/sweeps/a")).unwrap();
        assert_eq!(lines.len(), 2 * 3 * 2 * 3);
        assert!(lines.iter().enumerate().all(|(i, line)| line.index == i));
        assert_eq!(lines[0].run_dir, Path::new("/sweeps/a/runs/microwave__cde__gt__0"));
        assert_eq!(lines[4].run_dir, Path::new("/sweeps/a/runs/microwave__cde__noise_0.25__1"));
        assert_eq!(lines.last().unwrap().task, "knob");
        let dirs: std::collections::HashSet<_> = lines.iter().map(|l| &l.run_dir).collect();
        assert_eq!(dirs.len(), lines.len(), "run directories are unique");
        assert_eq!(
            lines[4].all_overrides(),
            ["run.num_train_frames=1000", "run.task=microwave", "agent.method=cde", "run.mask_source=noise:0.25", "run.seed=1"]
        );
    }

    #[test]
    fn an_empty_axis_is_an_error_naming_the_flag() {
        let mut grid = grid();
        grid.seeds.clear();
        assert!(grid.expand(Path::new("x")).unwrap_err().to_string().contains("--seeds"));
    }

    #[test]
    fn manifest_round_trips_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let lines = grid().expand(dir.path()).unwrap();
        let path = dir.path().join("manifest.jsonl");
        write_manifest(&path, &lines).unwrap();
        assert_eq!(read_manifest(&path).unwrap(), lines);
        std::fs::write(&path, "{\"index\": 0}\n").unwrap();
        assert!(format!("{:#}", read_manifest(&path).unwrap_err()).contains("line 1"));
    }

    #[test]
    fn slurm_script_is_valid_bash_with_the_right_array_range() {
        let dir = tempfile::tempdir().unwrap();
        let manifest = dir.path().join("manifest.jsonl");
        let options = SlurmOptions { cpus_per_task: 4, time: "48:00:00".into(), extra: vec!["--partition=gpu".into()] };
        let script = slurm_script(&manifest, 36, Path::new("/opt/cde/xtask"), &options);
        assert!(script.contains("#SBATCH --array=0-35\n"), "{script}");
        assert!(script.contains("--index \"$SLURM_ARRAY_TASK_ID\""));
        assert!(script.contains("#SBATCH --partition=gpu\n"));
        let path = dir.path().join("sweep.sbatch");
        std::fs::write(&path, &script).unwrap();
        let status = std::process::Command::new("bash").arg("-n").arg(&path).status().unwrap();
        assert!(status.success(), "bash -n rejected:\n{script}");
    }
}
