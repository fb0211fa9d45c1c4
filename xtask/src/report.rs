//! `xtask report`: the paper's tables from a sweep or from run directories. Per task and method
//! (one table per mask setting, like the ablation table): the final success rate as mean ±
//! standard error across seeds; for each score in [`SCORES`], the IQM and the mean with 95 %
//! stratified-bootstrap intervals over seeds, per task and over tasks, after Agarwal et al. 2021
//! ([`crate::stats`]); and the probability of improvement P(A > B) for every ordered pair of
//! methods. Then per task across mask settings (the noise-robustness figure as a table), and which
//! visibility gate each run's concept head was trained with.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::plot::{EvalLog, RunKey, SCORES, mean_and_stderr};
use crate::stats::{Bootstrap, Estimate};
use crate::sweep::ManifestLine;

/// One run to report, and the cell of the tables it counts in.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Entry {
    /// The run directory (config.toml, eval.csv).
    pub run_dir: PathBuf,
    /// Task id.
    pub task: String,
    /// The method as plots label it (`cde`, `rgb+rnd`; `cde (dense reward)` for a run on the
    /// dense pipeline-check reward).
    pub method: String,
    /// Mask source spec.
    pub masks: String,
}

/// The runs of a sweep's manifest; a run's own config.toml names the method as plots do
/// (`rgb+rnd` for a user method), else the manifest's name stands (a run not started yet).
pub fn sweep_entries(lines: &[ManifestLine]) -> Vec<Entry> {
    lines
        .iter()
        .map(|line| Entry {
            run_dir: line.run_dir.clone(),
            task: line.task.clone(),
            method: crate::config::TrainConfig::load(&line.run_dir.join("config.toml"))
                .map_or_else(|_| line.method.clone(), |config| config.method_label()),
            masks: line.masks.clone(),
        })
        .collect()
}

/// Run directories, each keyed by its config.toml ([`RunKey::of_run`]).
pub fn run_entries(run_dirs: &[PathBuf]) -> Result<Vec<Entry>> {
    run_dirs
        .iter()
        .map(|run_dir| {
            let key = RunKey::of_run(run_dir)?;
            let method = if key.dense { format!("{} (dense reward)", key.method) } else { key.method };
            Ok(Entry { run_dir: run_dir.clone(), task: key.task, method, masks: key.masks })
        })
        .collect()
}

/// What `xtask report PATH...` reads: a path holding `manifest.jsonl` is a sweep (all its runs),
/// any other a run directory.
pub fn entries(paths: &[PathBuf]) -> Result<Vec<Entry>> {
    let mut entries = Vec::new();
    for path in paths {
        let manifest = path.join("manifest.jsonl");
        if manifest.exists() {
            entries.extend(sweep_entries(&crate::sweep::read_manifest(&manifest)?));
        } else {
            entries.extend(run_entries(std::slice::from_ref(path))?);
        }
    }
    Ok(entries)
}

/// A run's scores: its final evaluation's row of eval.csv ([`EvalLog`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RunScores {
    /// Fraction of the evaluation episodes that succeeded at some step.
    pub success_rate: f64,
    /// Fraction of the evaluation episodes in success at their last step; `None` for logs from
    /// before it was recorded.
    pub success_at_end_rate: Option<f64>,
    /// Whether the row is the end-of-run evaluation (`final` = 1) rather than the last scheduled one.
    pub is_final: bool,
}

impl RunScores {
    /// The score named `column` (one of [`SCORES`]).
    pub fn get(&self, column: &str) -> Option<f64> {
        match column {
            "success_rate" => Some(self.success_rate),
            "success_at_end_rate" => self.success_at_end_rate,
            _ => None,
        }
    }
}

/// Scores of finished runs, keyed by `(masks, method, task)`.
pub type Results = BTreeMap<(String, String, String), Vec<RunScores>>;

/// Each run's scores; runs without a `success_rate` yet are listed as missing.
pub fn collect(entries: &[Entry]) -> Result<(Results, Vec<String>)> {
    let mut results = Results::new();
    let mut missing = Vec::new();
    for entry in entries {
        let scores = if entry.run_dir.join("eval.csv").exists() {
            let log = EvalLog::read(&entry.run_dir)?;
            log.score("success_rate").map(|success_rate| RunScores {
                success_rate,
                success_at_end_rate: log.score("success_at_end_rate"),
                is_final: log.has_final(),
            })
        } else {
            None
        };
        match scores {
            Some(scores) => results.entry((entry.masks.clone(), entry.method.clone(), entry.task.clone())).or_default().push(scores),
            None => missing.push(entry.run_dir.display().to_string()),
        }
    }
    Ok((results, missing))
}

/// The values of `column` among `runs` (those that have it).
fn values(runs: Option<&Vec<RunScores>>, column: &str) -> Vec<f64> {
    runs.map(|runs| runs.iter().filter_map(|r| r.get(column)).collect()).unwrap_or_default()
}

fn cell(values: &[f64]) -> String {
    if values.is_empty() {
        return "–".to_owned();
    }
    let (mean, stderr) = mean_and_stderr(values);
    format!("{mean:.2} ± {stderr:.2} (n={})", values.len())
}

fn interval_cell(estimate: Estimate, runs: usize) -> String {
    if runs == 0 || estimate.point.is_nan() {
        return "–".to_owned();
    }
    format!("{:.2} [{:.2}, {:.2}] (n={runs})", estimate.point, estimate.lo, estimate.hi)
}

/// Renders the markdown report, its intervals from `bootstrap`.
pub fn render(results: &Results, missing: &[String], bootstrap: &Bootstrap) -> String {
    let masks: BTreeSet<&String> = results.keys().map(|k| &k.0).collect();
    let methods: BTreeSet<&String> = results.keys().map(|k| &k.1).collect();
    let tasks: Vec<&String> = {
        let set: BTreeSet<&String> = results.keys().map(|k| &k.2).collect();
        let order = cde_core::TaskSpec::ids();
        let mut tasks: Vec<&String> = set.into_iter().collect();
        tasks.sort_by_key(|t| order.iter().position(|o| o == t).unwrap_or(usize::MAX));
        tasks
    };
    let confidence = bootstrap.confidence * 100.0;
    let runs = results.values().map(Vec::len).sum::<usize>();
    let finals = results.values().flatten().filter(|r| r.is_final).count();
    let mut out = String::from("# Report\n\n");
    let _ = writeln!(
        out,
        "A run's score is its final evaluation: the row of `eval.csv` with `final` = 1 (the end-of-run evaluation; \
         {finals} of {runs} runs), else its last row. `success_rate`: the fraction of evaluation episodes that \
         succeeded at some step; `success_at_end_rate`: the fraction in success at their last step (– where a run's \
         `eval.csv` predates it). Intervals are {confidence:.0} % percentile intervals of a stratified bootstrap over \
         seeds (each task's runs resampled within that task; {} replicates, seed {}); n counts the runs (seeds) in a \
         cell. IQM is the mean of the middle half of the runs; \"all tasks\" pools every task's runs. P(A > B) is the \
         probability that a run of A scores above a run of B on the same task (ties count half), averaged over \
         tasks: 0.5 is no difference.",
        bootstrap.reps, bootstrap.seed
    );
    for mask in &masks {
        let key = |method: &String, task: &String| ((*mask).clone(), method.clone(), task.clone());
        // The methods run with these masks.
        let methods: BTreeSet<&String> = results.keys().filter(|k| &k.0 == *mask).map(|k| &k.1).collect();
        let _ = write!(out, "\n## Masks: `{mask}`\n\n### `success_rate`: mean ± standard error\n\n| method |");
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
                let success = values(results.get(&key(method, task)), "success_rate");
                if !success.is_empty() {
                    task_means.push(mean_and_stderr(&success).0);
                }
                let _ = write!(out, " {} |", cell(&success));
            }
            // The average over tasks of the per-task means, as in the paper's "Average" column.
            let average = if task_means.len() == tasks.len() {
                format!("{:.2}", task_means.iter().sum::<f64>() / task_means.len() as f64)
            } else {
                "–".to_owned()
            };
            let _ = writeln!(out, " {average} |");
        }
        for column in SCORES {
            // Per method, the runs of each task: the strata of the bootstrap.
            let strata = |method: &String| -> Vec<Vec<f64>> { tasks.iter().map(|task| values(results.get(&key(method, task)), column)).collect() };
            for (name, statistic) in [("IQM", Bootstrap::iqm as fn(&Bootstrap, &[Vec<f64>]) -> Estimate), ("mean", Bootstrap::mean)] {
                let _ = write!(out, "\n### `{column}`: {name} [{confidence:.0} % CI]\n\n| method |");
                for task in &tasks {
                    let _ = write!(out, " {task} |");
                }
                if tasks.len() > 1 {
                    out.push_str(" all tasks |");
                }
                out.push_str("\n|---|");
                out.push_str(&"---|".repeat(tasks.len() + usize::from(tasks.len() > 1)));
                out.push('\n');
                for method in &methods {
                    let strata = strata(method);
                    let _ = write!(out, "| {method} |");
                    for runs in &strata {
                        let _ = write!(out, " {} |", interval_cell(statistic(bootstrap, std::slice::from_ref(runs)), runs.len()));
                    }
                    if tasks.len() > 1 {
                        // Over tasks only where the method has every task, as the average column.
                        let all = if strata.iter().all(|runs| !runs.is_empty()) {
                            interval_cell(statistic(bootstrap, &strata), strata.iter().map(Vec::len).sum())
                        } else {
                            "–".to_owned()
                        };
                        let _ = write!(out, " {all} |");
                    }
                    out.push('\n');
                }
            }
            if methods.len() > 1 {
                let _ = write!(
                    out,
                    "\n### `{column}`: probability of improvement P(A > B) [{confidence:.0} % CI]\n\n| A | B | P(A > B) | tasks |\n|---|---|---|---|\n"
                );
                let mut pairs = 0;
                for a in &methods {
                    for b in methods.iter().filter(|b| *b != a) {
                        // On the tasks where both have runs with this score.
                        let (x, y) = (strata(a), strata(b));
                        let common: Vec<usize> = (0..tasks.len()).filter(|&t| !x[t].is_empty() && !y[t].is_empty()).collect();
                        if common.is_empty() {
                            continue;
                        }
                        let pick = |s: &[Vec<f64>]| -> Vec<Vec<f64>> { common.iter().map(|&t| s[t].clone()).collect() };
                        let p = bootstrap.probability_of_improvement(&pick(&x), &pick(&y));
                        let names: Vec<&str> = common.iter().map(|&t| tasks[t].as_str()).collect();
                        let _ = writeln!(out, "| {a} | {b} | {:.2} [{:.2}, {:.2}] | {} |", p.point, p.lo, p.hi, names.join(", "));
                        pairs += 1;
                    }
                }
                if pairs == 0 {
                    let _ = writeln!(out, "| – | – | – | no two methods both have `{column}` on a task |");
                }
            }
        }
    }
    if masks.len() > 1 {
        out.push_str("\n## Robustness to mask quality\n\n`success_rate`, mean ± standard error across seeds.\n");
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
                    let success = values(results.get(&((*mask).clone(), (*method).clone(), (*task).clone())), "success_rate");
                    let _ = write!(out, " {} |", cell(&success));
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

/// The training (and evaluation) gate sources of the runs with a concept head, from each run's
/// `config.toml`, keyed by `(masks, method)`: `given`, `clean` or `predicted` (see
/// `agent.cde.gate_source_train`); runs without a readable config count as `unknown`.
pub type GateSources = BTreeMap<(String, String), BTreeSet<String>>;

/// Reads the gate sources of `entries`' runs.
pub fn gate_sources(entries: &[Entry]) -> GateSources {
    let mut sources = GateSources::new();
    for entry in entries {
        let gated = entry.method.parse::<cde_agents::Method>().map_or(true, |m| m.components().positive_embedding);
        if !gated {
            continue;
        }
        let source = match crate::config::TrainConfig::load(&entry.run_dir.join("config.toml")) {
            Ok(config) if !config.agent.method.components().positive_embedding => continue,
            Ok(config) => format!("train `{}`, eval `{}`", config.agent.cde.gate_source_train, config.agent.cde.gate_source_eval),
            Err(_) => "unknown (no readable config.toml yet)".to_owned(),
        };
        sources.entry((entry.masks.clone(), entry.method.clone())).or_default().insert(source);
    }
    sources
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

/// A rendered report and the files it was written to.
#[derive(Clone, Debug)]
pub struct Report {
    /// The markdown.
    pub markdown: String,
    /// `SWEEP_DIR/report.md` when the only path was a sweep, and `out` when given.
    pub written: Vec<PathBuf>,
}

/// Collects and renders the report of `paths` (see [`entries`]); writes it into
/// `SWEEP_DIR/report.md` when `paths` is one sweep, and into `out` when given.
pub fn report_paths(paths: &[PathBuf], bootstrap: &Bootstrap, out: Option<&Path>) -> Result<Report> {
    let entries = entries(paths)?;
    anyhow::ensure!(!entries.is_empty(), "no runs to report: give a sweep directory (with manifest.jsonl) or run directories");
    let (results, missing) = collect(&entries)?;
    let mut markdown = render(&results, &missing, bootstrap);
    markdown.push_str(&render_gates(&gate_sources(&entries)));
    let mut written = Vec::new();
    if paths.len() == 1 && paths[0].join("manifest.jsonl").exists() {
        written.push(paths[0].join("report.md"));
    }
    written.extend(out.map(Path::to_path_buf));
    for path in &written {
        cde_core::write_atomic(path, markdown.as_bytes())?;
    }
    Ok(Report { markdown, written })
}

/// The report of one sweep with the default bootstrap, written to `SWEEP_DIR/report.md`;
/// returns the markdown.
pub fn report(sweep_dir: &Path) -> Result<String> {
    Ok(report_paths(&[sweep_dir.to_path_buf()], &Bootstrap::default(), None)?.markdown)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::run_with_eval as run_dir;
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


    #[test]
    fn run_dirs_get_iqm_mean_and_improvement_with_intervals() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = Vec::new();
        // cde logs the end-of-run evaluation (final = 1) after a scheduled one at the same frame,
        // which must not be the score (0.9); knob's seeds 2 and 3 are old logs without
        // success_at_end_rate or final. rgb's logs are all old: their last row scores them.
        let new = |success: f64, at_end: f64| {
            format!("frame,success_rate,success_at_end_rate,final\n10000,0,0,0\n20000,0.9,0.9,0\n20000,{success},{at_end},1\n")
        };
        let old = |success: f64| format!("frame,success_rate\n10000,0.9\n20000,{success}\n");
        for (seed, (success, at_end)) in [(0.2, 0.0), (0.6, 0.4), (1.0, 0.8)].into_iter().enumerate() {
            runs.push(run_dir(dir.path(), "microwave", "cde", seed as u64, &new(success, at_end)));
        }
        for (seed, success) in [0.0, 0.5].into_iter().enumerate() {
            runs.push(run_dir(dir.path(), "knob", "cde", seed as u64, &new(success, 0.5)));
        }
        for (seed, success) in [(2, 0.5), (3, 1.0)] {
            runs.push(run_dir(dir.path(), "knob", "cde", seed, &old(success)));
        }
        for (seed, (microwave, knob)) in [(0.2, 0.0), (0.4, 0.2)].into_iter().enumerate() {
            runs.push(run_dir(dir.path(), "microwave", "rgb", seed as u64, &old(microwave)));
            runs.push(run_dir(dir.path(), "knob", "rgb", seed as u64, &old(knob)));
        }
        let out = dir.path().join("report.md");
        let report = report_paths(&runs, &Bootstrap::default(), Some(&out)).unwrap();
        let markdown = report.markdown;
        assert_eq!(report.written, std::slice::from_ref(&out));
        assert_eq!(std::fs::read_to_string(&out).unwrap(), markdown);
        assert!(markdown.contains("(the end-of-run evaluation; 5 of 11 runs)"), "{markdown}");
        assert!(markdown.contains("2000 replicates, seed 0"), "{markdown}");

        // success_rate, cde: microwave (.2, .6, 1), n = 3 < 4 cuts nothing: IQM = mean = 0.6.
        // knob (0, .5, .5, 1): IQM cuts 1 each end, (.5 + .5) / 2 = 0.5; mean 0.5.
        // All tasks: pooled (0, .2, .5, .5, .6, 1, 1), n = 7 cuts 1: (.2+.5+.5+.6+1) / 5 = 0.56;
        // mean of task means (0.6 + 0.5) / 2 = 0.55.
        // rgb: microwave (.2, .4): replicates' means .2, .3, .4, so [0.20, 0.40], IQM = mean;
        // knob (0, .2): [0.00, 0.20]; pooled (0, .2, .2, .4) cuts 1: 0.2; mean (.3 + .1) / 2 = 0.2.
        let table = |title: &str| -> String {
            let start = markdown.find(title).unwrap_or_else(|| panic!("no {title} in {markdown}"));
            markdown[start..].split("\n\n").nth(1).unwrap().to_owned()
        };
        let iqm = table("### `success_rate`: IQM [95 % CI]");
        assert!(iqm.starts_with("| method | microwave | knob | all tasks |"), "{iqm}");
        let cde_iqm = iqm.lines().find(|l| l.starts_with("| cde |")).unwrap();
        assert!(cde_iqm.starts_with("| cde | 0.60 ["), "{cde_iqm}");
        assert!(cde_iqm.contains("(n=3) | 0.50 [") && cde_iqm.contains("(n=4) | 0.56 [") && cde_iqm.ends_with("(n=7) |"), "{cde_iqm}");
        assert!(iqm.contains("| rgb | 0.30 [0.20, 0.40] (n=2) | 0.10 [0.00, 0.20] (n=2) | 0.20 ["), "{iqm}");
        let mean = table("### `success_rate`: mean [95 % CI]");
        assert!(mean.contains("(n=4) | 0.55 ["), "{mean}");
        assert!(mean.contains("| rgb | 0.30 [0.20, 0.40] (n=2) | 0.10 [0.00, 0.20] (n=2) | 0.20 ["), "{mean}");
        // The mean ± s.e. table is still there: cde microwave mean .6, sample sd .4, s.e. .4/sqrt 3.
        assert!(markdown.contains("| cde | 0.60 ± 0.23 (n=3) | 0.50 ± 0.20 (n=4) | 0.55 |"), "{markdown}");

        // success_at_end_rate: cde microwave (0, .4, .8): 0.4; knob (.5, .5) from the two new
        // logs only, a zero-width interval; pooled (0, .4, .5, .5, .8) cuts 1: (.4+.5+.5) / 3.
        // rgb has none: dashes, never 0.
        let at_end = table("### `success_at_end_rate`: IQM [95 % CI]");
        assert!(at_end.contains("| cde | 0.40 [") && at_end.contains("(n=3) | 0.50 [0.50, 0.50] (n=2) | 0.47 ["), "{at_end}");
        assert!(at_end.contains("| rgb | – | – | – |"), "{at_end}");

        // P(cde > rgb): microwave, x = (.2, .6, 1) vs y = (.2, .4): .5 + 0 + 1 + 1 + 1 + 1 = 4.5 of 6;
        // knob, x = (0, .5, .5, 1) vs y = (0, .2): .5 + 0 + 2 + 2 + 2 = 6.5 of 8. Mean 0.78125;
        // P(rgb > cde) = 1 - that = 0.21875.
        let improvement = table("### `success_rate`: probability of improvement P(A > B) [95 % CI]");
        assert!(improvement.contains("| cde | rgb | 0.78 ["), "{improvement}");
        assert!(improvement.contains("| rgb | cde | 0.22 ["), "{improvement}");
        assert!(improvement.lines().all(|l| !l.starts_with("| cde") || l.ends_with("| microwave, knob |")), "{improvement}");
        let at_end = table("### `success_at_end_rate`: probability of improvement");
        assert!(at_end.contains("no two methods both have `success_at_end_rate`"), "{at_end}");

        // The intervals are the stats module's, with its default seed: reproducible.
        let p = Bootstrap::default().probability_of_improvement(
            &[vec![0.2, 0.6, 1.0], vec![0.0, 0.5, 0.5, 1.0]],
            &[vec![0.2, 0.4], vec![0.0, 0.2]],
        );
        assert!(improvement.contains(&format!("| cde | rgb | 0.78 [{:.2}, {:.2}] |", p.lo, p.hi)), "{improvement}");
        assert_eq!(report_paths(&runs, &Bootstrap::default(), None).unwrap().markdown, markdown);
    }
}
