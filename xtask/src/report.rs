//! `xtask report`: the paper's tables from a sweep: final success rate, mean ± standard error
//! across seeds, per task and method (one table per mask setting, like the ablation table), and
//! per task across mask settings (the noise-robustness figure as a table), and which visibility
//! gate each run's concept head was trained with.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use crate::csvlog;
use crate::plot::mean_and_stderr;
use crate::sweep::ManifestLine;

/// Final success rates of finished runs, keyed by `(masks, method, task)`.
pub type Results = BTreeMap<(String, String, String), Vec<f64>>;

/// The last `success_rate` in each run's `eval.csv`; runs without one are listed as missing.
pub fn collect(lines: &[ManifestLine]) -> Result<(Results, Vec<String>)> {
    let mut results = Results::new();
    let mut missing = Vec::new();
    for line in lines {
        let path = line.run_dir.join("eval.csv");
        let last = if path.exists() {
            let (header, rows) = csvlog::read(&path)?;
            csvlog::column(&header, &rows, "success_rate").and_then(|c| c.last().copied()).filter(|v| v.is_finite())
        } else {
            None
        };
        // A run's own config.toml names the method as plots do (`rgb+rnd` for a user method).
        let method = crate::config::TrainConfig::load(&line.run_dir.join("config.toml"))
            .map_or_else(|_| line.method.clone(), |config| config.method_label());
        match last {
            Some(rate) => results.entry((line.masks.clone(), method, line.task.clone())).or_default().push(rate),
            None => missing.push(line.run_dir.display().to_string()),
        }
    }
    Ok((results, missing))
}

fn cell(values: Option<&Vec<f64>>) -> String {
    match values {
        Some(v) if !v.is_empty() => {
            let (mean, stderr) = mean_and_stderr(v);
            format!("{mean:.2} ± {stderr:.2} (n={})", v.len())
        }
        _ => "–".to_owned(),
    }
}

/// The training (and evaluation) gate sources of the runs with a concept head, from each run's
/// `config.toml`, keyed by `(masks, method)`: `given`, `clean` or `predicted` (see
/// `agent.cde.gate_source_train`); runs without a readable config count as `unknown`.
pub type GateSources = BTreeMap<(String, String), BTreeSet<String>>;

/// Reads the gate sources of `lines`' runs.
pub fn gate_sources(lines: &[ManifestLine]) -> GateSources {
    let mut sources = GateSources::new();
    for line in lines {
        let gated = line.method.parse::<cde_agents::Method>().map_or(true, |m| m.components().positive_embedding);
        if !gated {
            continue;
        }
        let source = match crate::config::TrainConfig::load(&line.run_dir.join("config.toml")) {
            Ok(config) if !config.agent.method.components().positive_embedding => continue,
            Ok(config) => format!("train `{}`, eval `{}`", config.agent.cde.gate_source_train, config.agent.cde.gate_source_eval),
            Err(_) => "unknown (no readable config.toml yet)".to_owned(),
        };
        sources.entry((line.masks.clone(), line.method.clone())).or_default().insert(source);
    }
    sources
}

/// Renders the markdown report.
pub fn render(results: &Results, missing: &[String]) -> String {
    let masks: BTreeSet<&String> = results.keys().map(|k| &k.0).collect();
    let methods: BTreeSet<&String> = results.keys().map(|k| &k.1).collect();
    let tasks: Vec<&String> = {
        let set: BTreeSet<&String> = results.keys().map(|k| &k.2).collect();
        let order = cde_core::TaskSpec::ids();
        let mut tasks: Vec<&String> = set.into_iter().collect();
        tasks.sort_by_key(|t| order.iter().position(|o| o == t).unwrap_or(usize::MAX));
        tasks
    };
    let mut out = String::from("# Sweep report\n\nFinal evaluation success rate, mean ± standard error across seeds.\n");
    for mask in &masks {
        let _ = write!(out, "\n## Masks: `{mask}`\n\n| method |");
        for task in &tasks {
            let _ = write!(out, " {task} |");
        }
        out.push_str(" average |\n|---|");
        out.push_str(&"---|".repeat(tasks.len() + 1));
        out.push('\n');
        for method in &methods {
            let _ = write!(out, "| {method} |");
            let mut task_means = Vec::new();
            for task in &tasks {
                let values = results.get(&((*mask).clone(), (*method).clone(), (*task).clone()));
                if let Some(v) = values.filter(|v| !v.is_empty()) {
                    task_means.push(mean_and_stderr(v).0);
                }
                let _ = write!(out, " {} |", cell(values));
            }
            // The average over tasks of the per-task means, as in the paper's "Average" column.
            let average = if task_means.len() == tasks.len() {
                format!("{:.2}", task_means.iter().sum::<f64>() / task_means.len() as f64)
            } else {
                "–".to_owned()
            };
            let _ = writeln!(out, " {average} |");
        }
    }
    if masks.len() > 1 {
        out.push_str("\n## Robustness to mask quality\n");
        for task in &tasks {
            let _ = write!(out, "\n### {task}\n\n| method |");
            for mask in &masks {
                let _ = write!(out, " {mask} |");
            }
            out.push_str("\n|---|");
            out.push_str(&"---|".repeat(masks.len()));
            out.push('\n');
            for method in &methods {
                let _ = write!(out, "| {method} |");
                for mask in &masks {
                    let _ = write!(out, " {} |", cell(results.get(&((*mask).clone(), (*method).clone(), (*task).clone()))));
                }
                out.push('\n');
            }
        }
    }
    if !missing.is_empty() {
        let _ = write!(out, "\n{} run(s) have no evaluation yet:\n", missing.len());
        for run in missing {
            let _ = writeln!(out, "- `{run}`");
        }
    }
    out
}

/// The gate section: which visibility gate each (masks, method) group of runs used.
fn render_gates(sources: &GateSources) -> String {
    if sources.is_empty() {
        return String::new();
    }
    let mut out = String::from(
        "\n## Visibility gate\n\nWhose pixels p = 1[#pixels >= eps] counted (`agent.cde.gate_source_*`): with \
         `noise:Q` and a `given` training gate, p is open on nearly every frame.\n\n| masks | method | gate |\n|---|---|---|\n",
    );
    for ((masks, method), gates) in sources {
        let gates: Vec<&str> = gates.iter().map(String::as_str).collect();
        let _ = writeln!(out, "| {masks} | {method} | {} |", gates.join("; "));
    }
    out
}

/// Collects, renders and writes `SWEEP_DIR/report.md`; returns the markdown.
pub fn report(sweep_dir: &Path) -> Result<String> {
    let lines = crate::sweep::read_manifest(&sweep_dir.join("manifest.jsonl"))?;
    let (results, missing) = collect(&lines)?;
    let mut markdown = render(&results, &missing);
    markdown.push_str(&render_gates(&gate_sources(&lines)));
    cde_core::write_atomic(&sweep_dir.join("report.md"), markdown.as_bytes())?;
    Ok(markdown)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::Grid;

    #[test]
    fn tables_show_mean_and_stderr_per_task_and_method() {
        let dir = tempfile::tempdir().unwrap();
        let grid = Grid {
            tasks: vec!["knob".into(), "microwave".into()],
            methods: vec!["cde".into(), "rgb".into()],
            masks: vec!["gt".into(), "noise:0.25".into()],
            seeds: vec![0, 1],
            overrides: vec![],
        };
        let lines = grid.expand(dir.path()).unwrap();
        crate::sweep::write_manifest(&dir.path().join("manifest.jsonl"), &lines).unwrap();
        for line in &lines {
            if line.method == "rgb" && line.task == "knob" && line.seed == 1 {
                continue; // one run not finished yet
            }
            std::fs::create_dir_all(&line.run_dir).unwrap();
            let rate = if line.method == "cde" { 0.5 + 0.25 * line.seed as f64 } else { 0.25 };
            std::fs::write(line.run_dir.join("eval.csv"), format!("frame,success_rate\n10000,0\n20000,{rate}\n")).unwrap();
            if line.method == "cde" && line.masks == "noise:0.25" {
                let mut config = crate::config::TrainConfig::preset(crate::config::Preset::Quick);
                config.agent.cde.gate_source_train = cde_agents::GateSource::Clean;
                std::fs::write(line.run_dir.join("config.toml"), config.to_toml().unwrap()).unwrap();
            }
        }
        let markdown = report(dir.path()).unwrap();
        // The paper's task order puts microwave before knob.
        assert!(markdown.contains("| method | microwave | knob | average |"), "{markdown}");
        assert!(markdown.contains("| cde | 0.62 ± 0.12 (n=2) | 0.62 ± 0.12 (n=2) | 0.62 |"), "{markdown}");
        assert!(markdown.contains("| rgb | 0.25 ± 0.00 (n=2) | 0.25 ± 0.00 (n=1) | 0.25 |"), "{markdown}");
        assert!(markdown.contains("### knob"));
        assert!(markdown.contains("2 run(s) have no evaluation yet"));
        assert!(dir.path().join("report.md").exists());
        // Each run's gate, from its config.toml; runs of methods without a gate are not listed.
        assert!(markdown.contains("| noise:0.25 | cde | train `clean`, eval `predicted` |"), "{markdown}");
        assert!(markdown.contains("| gt | cde | unknown (no readable config.toml yet) |"), "{markdown}");
        assert!(!markdown.contains("| gt | rgb |"), "{markdown}");
    }
}
