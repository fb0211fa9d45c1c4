//! Checkpoints of a run: `checkpoints/step_N/{agent/, state.json, config.toml}`, written under a
//! temporary name and swapped in, `checkpoints/latest` naming the newest, the newest
//! [`CHECKPOINTS_KEPT`] kept. Nothing is deleted before its replacement is complete, and
//! [`latest_checkpoint`] falls back to the newest intact checkpoint, so a SIGKILL at any instant
//! leaves a resumable run.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use cde_core::write_atomic;

use super::Workspace;

/// Where checkpoints live inside a run directory.
pub const CHECKPOINT_DIR: &str = "checkpoints";
/// The file in [`CHECKPOINT_DIR`] that names the newest complete checkpoint.
pub const LATEST_FILE: &str = "latest";
/// How many complete checkpoints are kept (the newest ones).
const CHECKPOINTS_KEPT: usize = 2;

impl Workspace {
    /// Whether `run.checkpoint_every_frames` have passed since the last checkpoint (never with 0).
    pub(super) fn checkpoint_due(&self) -> bool {
        let every = self.config.run.checkpoint_every_frames;
        let repeat = u64::from(self.config.run.action_repeat);
        let last_frame = self.checkpoint_step.unwrap_or(0) * repeat;
        every > 0 && self.global_frame() >= last_frame + every
    }

    /// Writes `checkpoints/step_N/{agent/, state.json, config.toml}` under a temporary name, renames
    /// it into place, then points `checkpoints/latest` at it; older checkpoints beyond the newest
    /// two are deleted. A crash at any point leaves the previous checkpoint intact.
    pub(super) fn checkpoint(&mut self) -> Result<()> {
        let dir = self.run_dir.join(CHECKPOINT_DIR);
        let name = format!("step_{:012}", self.state.global_step);
        let tmp = dir.join(format!(".{name}.tmp"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("removing {}", tmp.display()))?;
        }
        std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        self.agent.save(tmp.join("agent"))?;
        let mut state = self.state;
        state.total_time_s = self.total_time_s();
        write_atomic(&tmp.join("state.json"), &serde_json::to_vec_pretty(&state)?)?;
        write_atomic(&tmp.join("config.toml"), self.config.to_toml()?.as_bytes())?;
        install_checkpoint(&dir, &name, &tmp, usize::MAX)?;
        self.checkpoint_step = Some(self.state.global_step);
        Ok(())
    }
}


/// Swaps the complete checkpoint `tmp` in as `dir/name`, points `latest` at it and prunes all but
/// the newest [`CHECKPOINTS_KEPT`]; nothing is deleted before its replacement is in place, so a
/// crash between any two of these operations leaves an intact checkpoint that
/// [`latest_checkpoint`] finds. A checkpoint of the same step (a stop right after a resume) is
/// first moved aside, not deleted. `ops` stops after that many filesystem operations (tests
/// simulate a crash with it; `usize::MAX` runs them all).
fn install_checkpoint(dir: &Path, name: &str, tmp: &Path, ops: usize) -> Result<()> {
    let target = dir.join(name);
    let aside = dir.join(format!(".{name}.old"));
    let mut done = 0usize;
    let mut step = |op: &mut dyn FnMut() -> Result<()>| -> Result<bool> {
        if done >= ops {
            return Ok(false);
        }
        op()?;
        done += 1;
        Ok(true)
    };
    if target.exists() {
        if aside.exists() && !step(&mut || Ok(std::fs::remove_dir_all(&aside).with_context(|| format!("removing {}", aside.display()))?))? {
            return Ok(());
        }
        if !step(&mut || Ok(std::fs::rename(&target, &aside).with_context(|| format!("moving {} aside", target.display()))?))? {
            return Ok(());
        }
    }
    if !step(&mut || Ok(std::fs::rename(tmp, &target).with_context(|| format!("renaming {} to {}", tmp.display(), target.display()))?))? {
        return Ok(());
    }
    if !step(&mut || Ok(write_atomic(&dir.join(LATEST_FILE), name.as_bytes())?))? {
        return Ok(());
    }
    if aside.exists() && !step(&mut || Ok(std::fs::remove_dir_all(&aside).with_context(|| format!("removing {}", aside.display()))?))? {
        return Ok(());
    }
    // What earlier crashed writes left: staged or moved-aside checkpoints (this write's own are
    // gone by now), and all but the newest complete checkpoints.
    let debris: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(".step_")))
        .collect();
    let mut kept = checkpoint_dirs(dir)?;
    kept.sort();
    for stale in debris.iter().chain(kept.iter().rev().skip(CHECKPOINTS_KEPT)) {
        if !step(&mut || Ok(std::fs::remove_dir_all(stale).with_context(|| format!("removing old checkpoint {}", stale.display()))?))? {
            return Ok(());
        }
    }
    Ok(())
}

/// The `step_*` directories of a checkpoint folder (complete or not).
fn checkpoint_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step_")))
        .collect())
}

/// Whether a checkpoint directory holds everything a resume reads (the agent's manifest is
/// written last, so its presence means the agent is complete).
fn is_complete_checkpoint(dir: &Path) -> bool {
    ["state.json", "config.toml"].iter().all(|f| dir.join(f).is_file()) && dir.join("agent").join(cde_agents::MANIFEST_FILE).is_file()
}

/// The checkpoint `checkpoints/latest` names in `run_dir`, or, where that one is missing or
/// incomplete (a crash while a checkpoint was swapped in), the newest complete one, with a warning.
pub fn latest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    let checkpoints = run_dir.join(CHECKPOINT_DIR);
    let latest = checkpoints.join(LATEST_FILE);
    let name = std::fs::read_to_string(&latest)
        .with_context(|| format!("{} has no checkpoint yet ({} is missing)", run_dir.display(), latest.display()))?;
    let named = checkpoints.join(name.trim());
    if is_complete_checkpoint(&named) {
        return Ok(named);
    }
    // First the checkpoint `latest` named, moved aside just before its same-step replacement was
    // renamed in; else the newest complete one.
    let aside = checkpoints.join(format!(".{}.old", name.trim()));
    let mut complete: Vec<PathBuf> = checkpoint_dirs(&checkpoints)?.into_iter().filter(|d| is_complete_checkpoint(d)).collect();
    complete.sort();
    let fallback = if is_complete_checkpoint(&aside) { Some(aside) } else { complete.pop() };
    match fallback {
        Some(dir) => {
            eprintln!("warning: {} names {}, which is missing or incomplete; using {}", latest.display(), named.display(), dir.display());
            Ok(dir)
        }
        None => anyhow::bail!("{} names {}, which does not exist, and no other checkpoint is complete", latest.display(), named.display()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint as `Workspace::checkpoint` writes it, under `dir/.NAME.tmp`, marked `tag`.
    fn staged_checkpoint(dir: &Path, name: &str, tag: &str) -> PathBuf {
        let tmp = dir.join(format!(".{name}.tmp"));
        std::fs::create_dir_all(tmp.join("agent")).unwrap();
        std::fs::write(tmp.join("agent").join(cde_agents::MANIFEST_FILE), tag).unwrap();
        std::fs::write(tmp.join("state.json"), tag).unwrap();
        std::fs::write(tmp.join("config.toml"), tag).unwrap();
        tmp
    }

    fn tag_of(checkpoint: &Path) -> String {
        std::fs::read_to_string(checkpoint.join("state.json")).unwrap()
    }

    /// A crash between any two filesystem operations of a checkpoint write, a new step's or a
    /// rewrite of the same step's, leaves `latest_checkpoint` a complete checkpoint (the old one
    /// or the new one, never a missing directory), and the next write leaves the folder clean.
    #[test]
    fn a_crash_at_any_point_of_a_checkpoint_write_leaves_a_complete_checkpoint() {
        for (new_name, new_tag) in [("step_000000000200", "new step"), ("step_000000000100", "same step again")] {
            for crash_after in 0..8 {
                let run = tempfile::tempdir().unwrap();
                let dir = run.path().join(CHECKPOINT_DIR);
                std::fs::create_dir_all(&dir).unwrap();
                for (name, tag) in [("step_000000000050", "older"), ("step_000000000100", "previous")] {
                    install_checkpoint(&dir, name, &staged_checkpoint(&dir, name, tag), usize::MAX).unwrap();
                }
                assert_eq!(tag_of(&latest_checkpoint(run.path()).unwrap()), "previous");

                install_checkpoint(&dir, new_name, &staged_checkpoint(&dir, new_name, new_tag), crash_after).unwrap();
                let found = latest_checkpoint(run.path()).unwrap_or_else(|e| panic!("{new_tag}, crash after {crash_after} ops: {e}"));
                let tag = tag_of(&found);
                assert!(["previous", new_tag].contains(&tag.as_str()), "{new_tag}, crash after {crash_after}: found `{tag}`");

                // The next checkpoint (as a resumed run writes) installs cleanly over the debris.
                let name = "step_000000000300";
                install_checkpoint(&dir, name, &staged_checkpoint(&dir, name, "next"), usize::MAX).unwrap();
                assert_eq!(tag_of(&latest_checkpoint(run.path()).unwrap()), "next");
                let mut left: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
                left.sort();
                let stray: Vec<&String> = left.iter().filter(|n| n.starts_with('.')).collect();
                assert!(stray.is_empty(), "{new_tag}, crash after {crash_after}: {left:?}");
                assert_eq!(checkpoint_dirs(&dir).unwrap().len(), CHECKPOINTS_KEPT, "{left:?}");
            }
        }
    }
}
