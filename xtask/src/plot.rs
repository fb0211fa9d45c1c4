//! `xtask plot`: success-rate curves (mean ± standard error across seeds), the same for any
//! logged metric (`--metric train:cde/recons_loss`), and the paper's exploration heatmap
//! (end-effector positions at 33 / 66 / 100 % of training); and, after Agarwal et al. 2021 (see
//! [`crate::stats`]), sample-efficiency curves (IQM across seeds with a 95 % stratified-bootstrap
//! interval at each evaluation) and performance profiles (the fraction of runs whose final score
//! exceeds tau, with a bootstrap band) for each score in [`SCORES`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::csvlog;
use crate::stats::{Bootstrap, Estimate};

/// What identifies a curve: runs that differ only in their seed are averaged.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct RunKey {
    /// Task id.
    pub task: String,
    /// Agent variant, with the user methods a program added (`rgb+rnd`).
    pub method: String,
    /// Mask source spec.
    pub masks: String,
    /// Whether the run trained on the dense pipeline-check reward (`env.shaping = dense`) rather
    /// than the paper's sparse one; such curves are labelled so.
    pub dense: bool,
}

impl RunKey {
    /// Reads the key from a run directory's resolved `config.toml`.
    pub fn of_run(run_dir: &Path) -> Result<RunKey> {
        let path = run_dir.join("config.toml");
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}; is {} a run directory?", path.display(), run_dir.display()))?;
        let config: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        let get = |section: &str, key: &str| -> Result<String> {
            config
                .get(section)
                .and_then(|s| s.get(key))
                .map(|v| v.as_str().map(str::to_owned).unwrap_or_else(|| v.to_string()))
                .with_context(|| format!("{} has no `{section}.{key}`", path.display()))
        };
        let dense = get("env", "shaping").is_ok_and(|s| s == "dense");
        // A run of a user's method (`xtask::Trainer::method`) is labelled `METHOD+NAME`.
        let user_methods: Vec<String> = config
            .get("user_methods")
            .and_then(|v| v.as_array())
            .map(|names| names.iter().filter_map(|n| n.as_str().map(str::to_owned)).collect())
            .unwrap_or_default();
        let method = crate::config::method_label(&get("agent", "method")?, &user_methods);
        Ok(RunKey { task: get("run", "task")?, method, masks: get("run", "mask_source")?, dense })
    }

    /// `method (masks)`, the legend label; `method (masks, dense reward)` for a dense run.
    pub fn label(&self) -> String {
        if self.dense { format!("{} ({}, dense reward)", self.method, self.masks) } else { format!("{} ({})", self.method, self.masks) }
    }
}

/// Mean and standard error of the mean (0 for a single value).
pub fn mean_and_stderr(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (variance / n).sqrt())
}

/// One averaged curve: `(frame, mean, stderr, seeds)` at each frame that some run logged.
pub type Curve = Vec<(f64, f64, f64, usize)>;

/// What to plot against frames: a column of a run's `eval.csv` or `train.csv`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Metric {
    /// `eval.csv` or `train.csv`.
    pub file: &'static str,
    /// The column, e.g. `success_rate`, `episode_reward`, `cde/recons_loss`.
    pub column: String,
}

impl Metric {
    /// The evaluation success rate, the paper's y axis.
    pub fn success() -> Metric {
        Metric { file: "eval.csv", column: "success_rate".to_owned() }
    }

    /// `eval:COLUMN` or `train:COLUMN`; a bare `COLUMN` means `train:COLUMN`, since every
    /// training metric is logged there (eval.csv has only the episode statistics).
    pub fn parse(spec: &str) -> Result<Metric> {
        let (file, column) = match spec.split_once(':') {
            Some(("eval", column)) => ("eval.csv", column),
            Some(("train", column)) => ("train.csv", column),
            Some((other, _)) => bail!("unknown log `{other}` in metric `{spec}`: write eval:COLUMN or train:COLUMN"),
            None => ("train.csv", spec),
        };
        if column.is_empty() {
            bail!("metric `{spec}` names no column: write eval:COLUMN or train:COLUMN, e.g. train:episode_reward");
        }
        Ok(Metric { file, column: column.to_owned() })
    }

    /// A file name for the figure: `success_rate`, `train_cde_recons_loss`.
    pub fn stem(&self) -> String {
        if *self == Metric::success() {
            return self.column.clone();
        }
        let log = self.file.trim_end_matches(".csv");
        let column: String = self.column.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
        format!("{log}_{column}")
    }

    fn is_rate(&self) -> bool {
        self.column.ends_with("success_rate")
            || ["episode_success", "episode_visible_fraction", "episode_best_progress"].contains(&self.column.as_str())
    }
}

/// The `eval.csv` columns a run is scored by: `success_rate`, the fraction of evaluation episodes
/// that succeeded at some step, and `success_at_end_rate`, the fraction still in success at their
/// last step (absent from logs written before it existed).
pub const SCORES: [&str; 2] = ["success_rate", "success_at_end_rate"];

/// A run's `eval.csv`, one row per evaluated frame, and the row that scores the run.
///
/// The row that scores a run is the end-of-run evaluation (`final` = 1), else the last row. Where
/// the end-of-run evaluation shares its frame with a scheduled one, its row (more episodes)
/// stands for that frame in curves too, so no run counts twice at one frame.
#[derive(Clone, Debug)]
pub struct EvalLog {
    path: PathBuf,
    header: Vec<String>,
    /// Rows in frame order, one per frame.
    rows: Vec<Vec<f64>>,
    /// The row that scores the run.
    score: Option<Vec<f64>>,
}

impl EvalLog {
    /// Reads `RUN_DIR/eval.csv`.
    pub fn read(run_dir: &Path) -> Result<EvalLog> {
        let path = run_dir.join("eval.csv");
        let (header, rows) = csvlog::read(&path)?;
        let frame = header.iter().position(|h| h == "frame").with_context(|| format!("{} has no frame column", path.display()))?;
        let final_column = header.iter().position(|h| h == "final");
        let is_final = |row: &[f64]| final_column.is_some_and(|i| row.get(i) == Some(&1.0));
        let mut by_frame: BTreeMap<u64, usize> = BTreeMap::new();
        for (index, row) in rows.iter().enumerate() {
            let Some(&at) = row.get(frame).filter(|f| f.is_finite()) else { continue };
            let kept = by_frame.entry(at as u64).or_insert(index);
            if !is_final(&rows[*kept]) || is_final(row) {
                *kept = index;
            }
        }
        let score_row = rows.iter().rposition(|row| is_final(row)).or_else(|| by_frame.values().next_back().copied());
        let score = score_row.map(|i| rows[i].clone());
        let rows = by_frame.values().map(|&i| rows[i].clone()).collect();
        Ok(EvalLog { path, header, rows, score })
    }

    /// `(frame, value)` of `column` at each evaluated frame that has a value; `None` if the log
    /// has no such column.
    pub fn series(&self, column: &str) -> Option<Vec<(f64, f64)>> {
        let frames = csvlog::column(&self.header, &self.rows, "frame")?;
        let values = csvlog::column(&self.header, &self.rows, column)?;
        Some(frames.into_iter().zip(values).filter(|(_, v)| v.is_finite()).collect())
    }

    /// The run's score in `column`: its value in the row that scores the run, if it has one.
    pub fn score(&self, column: &str) -> Option<f64> {
        let index = self.header.iter().position(|h| h == column)?;
        self.score.as_ref()?.get(index).copied().filter(|v| v.is_finite())
    }

    /// Whether the run's score is an end-of-run evaluation (`final` = 1) rather than its last
    /// scheduled one.
    pub fn has_final(&self) -> bool {
        let Some(index) = self.header.iter().position(|h| h == "final") else { return false };
        self.score.as_ref().and_then(|row| row.get(index)) == Some(&1.0)
    }

    fn missing_column(&self, column: &str) -> String {
        format!("{} has no `{column}` column; it has: {}", self.path.display(), self.header.join(", "))
    }
}

/// Reads `metric` from every run and averages it across the runs of each key, after a trailing
/// mean over `smooth` logged points per run (1 = raw). Empty cells (a metric not logged yet, such
/// as the losses before the first update) are skipped, and so is a run that does not log the
/// metric at all (an RGB run has no `cde/recons_loss`), with a warning; it is an error only when
/// no run logs it. An `eval.csv` contributes one value per frame ([`EvalLog`]).
pub fn curves(run_dirs: &[PathBuf], metric: &Metric, smooth: usize) -> Result<BTreeMap<RunKey, Curve>> {
    let mut by_key: BTreeMap<RunKey, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    let mut missing = None;
    for run in run_dirs {
        let key = RunKey::of_run(run)?;
        let logged = if metric.file == "eval.csv" {
            let log = EvalLog::read(run)?;
            log.series(&metric.column).ok_or_else(|| log.missing_column(&metric.column))
        } else {
            let path = run.join(metric.file);
            let (header, rows) = csvlog::read(&path)?;
            let frames = csvlog::column(&header, &rows, "frame").with_context(|| format!("{} has no frame column", path.display()))?;
            csvlog::column(&header, &rows, &metric.column)
                .map(|values| frames.into_iter().zip(values).filter(|(_, v)| v.is_finite()).collect())
                .ok_or_else(|| format!("{} has no `{}` column; it has: {}", path.display(), metric.column, header.join(", ")))
        };
        let logged: Vec<(f64, f64)> = match logged {
            Ok(logged) => logged,
            Err(message) => {
                if run_dirs.len() > 1 {
                    eprintln!("warning: {message}; that run is left out of the figure");
                }
                missing.get_or_insert(message);
                continue;
            }
        };
        let points = by_key.entry(key).or_default();
        for (index, (frame, _)) in logged.iter().enumerate() {
            let window = &logged[(index + 1).saturating_sub(smooth.max(1))..=index];
            let mean = window.iter().map(|(_, v)| v).sum::<f64>() / window.len() as f64;
            points.entry(*frame as u64).or_default().push(mean);
        }
    }
    if let (true, Some(message)) = (by_key.is_empty(), missing) {
        bail!(message);
    }
    Ok(by_key
        .into_iter()
        .map(|(key, points)| {
            let curve = points
                .into_iter()
                .map(|(frame, values)| {
                    let (mean, stderr) = mean_and_stderr(&values);
                    (frame as f64, mean, stderr, values.len())
                })
                .collect();
            (key, curve)
        })
        .collect())
}

/// Reads `eval.csv` of every run and averages `success_rate` across the runs of each key.
pub fn success_curves(run_dirs: &[PathBuf]) -> Result<BTreeMap<RunKey, Curve>> {
    curves(run_dirs, &Metric::success(), 1)
}

/// The success-rate figure: [`plot_curves`] of [`Metric::success`].
pub fn plot_success(curves: &BTreeMap<RunKey, Curve>, out_stem: &Path) -> Result<Vec<PathBuf>> {
    plot_curves(curves, &Metric::success(), out_stem)
}

/// Draws one panel per task, one line with a ±stderr band per method, into PNG and SVG files.
/// Rates are drawn on [0, 1]; other metrics on the range of their bands.
pub fn plot_curves(curves: &BTreeMap<RunKey, Curve>, metric: &Metric, out_stem: &Path) -> Result<Vec<PathBuf>> {
    if curves.is_empty() {
        bail!("no runs to plot");
    }
    let y_desc = if *metric == Metric::success() { "success rate".to_owned() } else { metric.column.replace('_', " ") };
    let panels = panels(curves, |curve| curve.iter().map(|p| (p.0, p.1, p.1 - p.2, p.1 + p.2)).collect());
    let axes = Axes {
        title: format!("{y_desc}: mean ± standard error across seeds"),
        x_desc: "frames".to_owned(),
        y_desc,
        y_range: y_range(curves, metric),
    };
    draw_figure(&panels, &axes, out_stem)
}

fn y_range(curves: &BTreeMap<RunKey, Curve>, metric: &Metric) -> (f64, f64) {
    if metric.is_rate() {
        return (0.0, 1.0);
    }
    let (lo, hi) = curves
        .values()
        .flatten()
        .fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.1 - p.2), hi.max(p.1 + p.2)));
    if !(lo.is_finite() && hi.is_finite()) || lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// Thresholds of a performance profile: tau = 0, 0.01, ..., 1 ([`crate::stats::thresholds`]).
pub const PROFILE_THRESHOLDS: usize = 101;

/// The task of the panel that aggregates every task, stratified by task.
pub const ALL_TASKS: &str = "all tasks";

/// A sample-efficiency curve: at each evaluated frame, the IQM across runs with its 95 %
/// interval, and how many runs it pools.
pub type IqmCurve = Vec<(f64, Estimate, usize)>;

/// A performance profile: at each threshold tau, the fraction of runs whose score exceeds it,
/// with its 95 % band.
pub type Profile = Vec<(f64, Estimate)>;

/// The runs of each key, each as its [`EvalLog`].
fn eval_logs(run_dirs: &[PathBuf]) -> Result<BTreeMap<RunKey, Vec<EvalLog>>> {
    let mut logs: BTreeMap<RunKey, Vec<EvalLog>> = BTreeMap::new();
    for run in run_dirs {
        logs.entry(RunKey::of_run(run)?).or_default().push(EvalLog::read(run)?);
    }
    Ok(logs)
}

/// Groups per-task values by the key without its task (task [`ALL_TASKS`]), keeping only the
/// groups that have every task of the figure; empty unless there are several tasks.
fn across_tasks<V>(per_task: &BTreeMap<RunKey, V>) -> BTreeMap<RunKey, Vec<&V>> {
    let tasks: BTreeSet<&str> = per_task.keys().map(|k| k.task.as_str()).collect();
    let mut groups: BTreeMap<RunKey, Vec<&V>> = BTreeMap::new();
    if tasks.len() < 2 {
        return groups;
    }
    for (key, values) in per_task {
        groups.entry(RunKey { task: ALL_TASKS.to_owned(), ..key.clone() }).or_default().push(values);
    }
    groups.retain(|_, values| values.len() == tasks.len());
    groups
}

/// Sample-efficiency curves of `column` (a rate of `eval.csv`, one of [`SCORES`]): per key,
/// the IQM across seeds at each frame with its 95 % bootstrap interval; with several tasks, also
/// one curve per method across tasks (key task [`ALL_TASKS`]): the IQM of every task's runs
/// pooled, resampled within each task, at the frames every task evaluated. Runs without the
/// column are left out; no run with it gives an empty map.
pub fn iqm_curves(run_dirs: &[PathBuf], column: &str, bootstrap: &Bootstrap) -> Result<BTreeMap<RunKey, IqmCurve>> {
    let mut per_task: BTreeMap<RunKey, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for (key, logs) in eval_logs(run_dirs)? {
        for series in logs.iter().filter_map(|log| log.series(column)) {
            for (frame, value) in series {
                per_task.entry(key.clone()).or_default().entry(frame as u64).or_default().push(value);
            }
        }
    }
    let mut curves: BTreeMap<RunKey, IqmCurve> = per_task
        .iter()
        .map(|(key, frames)| {
            let curve = frames.iter().map(|(&frame, runs)| (frame as f64, bootstrap.iqm(std::slice::from_ref(runs)), runs.len())).collect();
            (key.clone(), curve)
        })
        .collect();
    for (key, tasks) in across_tasks(&per_task) {
        let frames: BTreeSet<u64> = tasks.iter().flat_map(|frames| frames.keys().copied()).collect();
        let curve = frames
            .into_iter()
            .filter_map(|frame| {
                let strata: Option<Vec<Vec<f64>>> = tasks.iter().map(|frames| frames.get(&frame).cloned()).collect();
                let strata = strata?;
                Some((frame as f64, bootstrap.iqm(&strata), strata.iter().map(Vec::len).sum()))
            })
            .collect();
        curves.insert(key, curve);
    }
    Ok(curves)
}

/// Performance profiles of `column`'s run scores ([`EvalLog::score`]) at thresholds `taus`, per
/// key and, with several tasks, per method across tasks (every task's runs pooled, bands from the
/// bootstrap within each task). Runs without a score are left out.
pub fn performance_profiles(run_dirs: &[PathBuf], column: &str, taus: &[f64], bootstrap: &Bootstrap) -> Result<BTreeMap<RunKey, Profile>> {
    let per_task: BTreeMap<RunKey, Vec<f64>> = eval_logs(run_dirs)?
        .into_iter()
        .map(|(key, logs)| (key, logs.iter().filter_map(|log| log.score(column)).collect::<Vec<f64>>()))
        .filter(|(_, scores)| !scores.is_empty())
        .collect();
    let profile = |strata: &[Vec<f64>]| -> Profile { taus.iter().copied().zip(bootstrap.performance_profile(strata, taus)).collect() };
    let mut profiles: BTreeMap<RunKey, Profile> = per_task.iter().map(|(key, scores)| (key.clone(), profile(std::slice::from_ref(scores)))).collect();
    for (key, tasks) in across_tasks(&per_task) {
        let strata: Vec<Vec<f64>> = tasks.into_iter().cloned().collect();
        profiles.insert(key, profile(&strata));
    }
    Ok(profiles)
}

/// The sample-efficiency figure of `column`: one panel per task (and one across tasks), the IQM
/// across seeds of each method with its 95 % band.
pub fn plot_iqm_curves(curves: &BTreeMap<RunKey, IqmCurve>, column: &str, bootstrap: &Bootstrap, out_stem: &Path) -> Result<Vec<PathBuf>> {
    if curves.is_empty() {
        bail!("no runs log `{column}`");
    }
    let panels = panels(curves, |curve| curve.iter().map(|(frame, e, _)| (*frame, e.point, e.lo, e.hi)).collect());
    let axes = Axes {
        title: format!(
            "{column}: IQM across seeds, {:.0} % stratified-bootstrap interval ({} reps)",
            bootstrap.confidence * 100.0,
            bootstrap.reps
        ),
        x_desc: "frames".to_owned(),
        y_desc: format!("IQM {}", column.replace('_', " ")),
        y_range: (0.0, 1.0),
    };
    draw_figure(&panels, &axes, out_stem)
}

/// The performance-profile figure of `column`: one panel per task (and one across tasks), the
/// fraction of runs whose final score exceeds tau, with its 95 % band.
pub fn plot_profiles(profiles: &BTreeMap<RunKey, Profile>, column: &str, bootstrap: &Bootstrap, out_stem: &Path) -> Result<Vec<PathBuf>> {
    if profiles.is_empty() {
        bail!("no run has a score in `{column}`");
    }
    let panels = panels(profiles, |profile| profile.iter().map(|(tau, e)| (*tau, e.point, e.lo, e.hi)).collect());
    let axes = Axes {
        title: format!(
            "{column}: performance profile of final scores, {:.0} % bootstrap band ({} reps)",
            bootstrap.confidence * 100.0,
            bootstrap.reps
        ),
        x_desc: format!("tau ({} threshold)", column.replace('_', " ")),
        y_desc: "fraction of runs with score > tau".to_owned(),
        y_range: (0.0, 1.0),
    };
    draw_figure(&panels, &axes, out_stem)
}

/// One line of a figure: its legend label and `(x, y, band low, band high)` per point.
struct Line {
    label: String,
    points: Vec<(f64, f64, f64, f64)>,
}

/// One panel: a task's lines.
struct Panel {
    title: String,
    lines: Vec<Line>,
}

/// What a figure's panels share.
struct Axes {
    title: String,
    x_desc: String,
    y_desc: String,
    y_range: (f64, f64),
}

/// Panels by task, in the paper's task order, [`ALL_TASKS`] last.
fn panels<V>(by_key: &BTreeMap<RunKey, V>, points: impl Fn(&V) -> Vec<(f64, f64, f64, f64)>) -> Vec<Panel> {
    let order = cde_core::TaskSpec::ids();
    let mut tasks: Vec<&str> = by_key.keys().map(|k| k.task.as_str()).collect::<BTreeSet<_>>().into_iter().collect();
    tasks.sort_by_key(|t| order.iter().position(|o| o == t).unwrap_or(usize::MAX));
    tasks
        .into_iter()
        .map(|task| Panel {
            title: task.to_owned(),
            lines: by_key.iter().filter(|(k, _)| k.task == task).map(|(k, v)| Line { label: k.label(), points: points(v) }).collect(),
        })
        .collect()
}

/// A tick label without float noise: `0`, `0.25`, `20k`, `2.5k`, `1.25M`, `5e-4`.
pub fn tick_label(value: f64) -> String {
    let trim = |text: String| if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.').to_owned() } else { text };
    let magnitude = value.abs();
    if magnitude >= 1e6 {
        format!("{}M", trim(format!("{:.2}", value / 1e6)))
    } else if magnitude >= 1e3 {
        format!("{}k", trim(format!("{:.1}", value / 1e3)))
    } else if magnitude >= 1e-2 {
        trim(format!("{value:.4}"))
    } else if magnitude > 1e-12 {
        let text = format!("{value:.1e}");
        let (mantissa, exponent) = text.split_once('e').expect("{:e} writes an exponent");
        format!("{}e{exponent}", trim(mantissa.to_owned()))
    } else {
        "0".to_owned()
    }
}

/// The colour of the `index`-th legend entry: Tableau 10 (matplotlib's default cycle, which
/// readers of RL figures know, and whose colours stay apart on white), then plotters' Palette99.
fn line_color(index: usize) -> RGBAColor {
    const TABLEAU_10: [(u8, u8, u8); 10] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ];
    match TABLEAU_10.get(index) {
        Some(&(r, g, b)) => RGBColor(r, g, b).to_rgba(),
        None => Palette99::pick(index - TABLEAU_10.len()).to_rgba(),
    }
}

/// Pixels of one panel, and of the figure's title strip.
const PANEL_SIZE: (u32, u32) = (500, 400);
const TITLE_HEIGHT: u32 = 36;

/// Draws `panels` side by side with one legend to their right, into `OUT_STEM.png` and `.svg`.
fn draw_figure(panels: &[Panel], axes: &Axes, out_stem: &Path) -> Result<Vec<PathBuf>> {
    let labels: Vec<String> = panels.iter().flat_map(|p| p.lines.iter().map(|l| l.label.clone())).collect::<BTreeSet<_>>().into_iter().collect();
    // About 8 px per character of 15 px sans-serif, plus the swatch.
    let legend_width = 60 + 8 * labels.iter().map(|l| l.chars().count()).max().unwrap_or(0) as u32;
    let legend_height = 50 + 24 * labels.len() as u32;
    // The title (18 px, about 9 px per character) must fit too, over one narrow panel.
    let width = (PANEL_SIZE.0 * panels.len() as u32 + legend_width).max(40 + 9 * axes.title.chars().count() as u32);
    let size = (width, (PANEL_SIZE.1 + TITLE_HEIGHT).max(legend_height + TITLE_HEIGHT));
    let png = out_stem.with_extension("png");
    let svg = out_stem.with_extension("svg");
    draw_panels(BitMapBackend::new(&png, size).into_drawing_area(), panels, axes, &labels)?;
    draw_panels(SVGBackend::new(&svg, size).into_drawing_area(), panels, axes, &labels)?;
    Ok(vec![png, svg])
}

fn draw_panels<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, panels: &[Panel], axes: &Axes, labels: &[String]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing: {e}");
    root.fill(&WHITE).map_err(err)?;
    let (header, body) = root.split_vertically(TITLE_HEIGHT);
    header.titled(&axes.title, ("sans-serif", 18)).map_err(err)?;
    let (plots, legend) = body.split_horizontally(PANEL_SIZE.0 * panels.len() as u32);
    let color = |label: &str| line_color(labels.iter().position(|l| l == label).unwrap_or(0));
    let (y_lo, y_hi) = axes.y_range;
    for (area, panel) in plots.split_evenly((1, panels.len())).iter().zip(panels) {
        let x_hi = panel.lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)).fold(f64::MIN_POSITIVE, f64::max);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 20))
            .margin_top(4)
            .margin_left(8)
            // Room for the last frame label ("300k") centred on the right edge.
            .margin_right(28)
            .margin_bottom(8)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_hi, y_lo..y_hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&|x| tick_label(*x))
            .y_label_formatter(&|y| tick_label(*y))
            .x_desc(axes.x_desc.as_str())
            .y_desc(axes.y_desc.as_str())
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .light_line_style(WHITE)
            .bold_line_style(BLACK.mix(0.1))
            .draw()
            .map_err(err)?;
        for line in &panel.lines {
            let color = color(&line.label);
            let band: Vec<(f64, f64)> = line
                .points
                .iter()
                .map(|p| (p.0, p.3.min(y_hi)))
                .chain(line.points.iter().rev().map(|p| (p.0, p.2.max(y_lo))))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled()))).map_err(err)?;
            chart.draw_series(LineSeries::new(line.points.iter().map(|p| (p.0, p.1)), color.stroke_width(2))).map_err(err)?;
            if line.points.len() == 1 {
                // A single evaluation is a dot, not an invisible line.
                chart.draw_series(line.points.iter().map(|p| Circle::new((p.0, p.1), 4, color.filled()))).map_err(err)?;
            }
        }
    }
    legend.draw(&Text::new("method (masks)", (12, 30), ("sans-serif", 15).into_font().color(&BLACK.mix(0.7)))).map_err(err)?;
    for (index, label) in labels.iter().enumerate() {
        let y = 62 + 24 * index as i32;
        let color = color(label);
        legend.draw(&PathElement::new(vec![(12, y), (40, y)], color.stroke_width(3))).map_err(err)?;
        legend.draw(&Text::new(label.clone(), (48, y - 8), ("sans-serif", 15))).map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// End-effector positions logged by `xtask train` in `ee_positions.csv` (`frame,x,y,z`).
pub fn read_ee_positions(run_dir: &Path) -> Result<Vec<(f64, [f64; 3])>> {
    let path = run_dir.join("ee_positions.csv");
    let (header, rows) = csvlog::read(&path)?;
    let col = |name: &str| csvlog::column(&header, &rows, name).with_context(|| format!("{} has no `{name}` column", path.display()));
    let (frame, x, y, z) = (col("frame")?, col("x")?, col("y")?, col("z")?);
    Ok((0..frame.len()).map(|i| (frame[i], [x[i], y[i], z[i]])).collect())
}

/// The per-episode exploration measures `xtask train` logs (`train.csv`), which `xtask plot`
/// draws for every run that has them: visibility of the concept object, the tool point's closest
/// and mean distance to it, the task joint's best progress, and the env's return.
pub const EXPLORATION_METRICS: [&str; 5] = [
    "train:episode_visible_fraction",
    "train:episode_min_distance_m",
    "train:episode_mean_distance_m",
    "train:episode_best_progress",
    "train:episode_reward",
];

/// Where the task's concept object is (`concept_object.json`, written by `xtask train` at its
/// first reset): its name and the world position (m) of the point a hand acts on.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ConceptObject {
    /// The concept's name, e.g. `microwave door handle`.
    pub name: String,
    /// World position (m) at the reset.
    pub position_m: [f64; 3],
}

/// The file in a run directory that holds its [`ConceptObject`].
pub const CONCEPT_OBJECT_FILE: &str = "concept_object.json";

/// The run's [`ConceptObject`], if it was written (runs before it existed have none).
pub fn read_concept_object(run_dir: &Path) -> Option<ConceptObject> {
    let text = std::fs::read_to_string(run_dir.join(CONCEPT_OBJECT_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// The (x, y) extent of a heatmap: `(lo, hi)` per axis, in metres.
pub type HeatmapBounds = ([f64; 2], [f64; 2]);

/// The smallest [`HeatmapBounds`] holding the end-effector positions and the concept object of
/// every run given, so that runs drawn on them can be compared panel by panel.
pub fn heatmap_bounds<'a>(runs: impl IntoIterator<Item = (&'a [(f64, [f64; 3])], Option<&'a ConceptObject>)>) -> HeatmapBounds {
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for (positions, object) in runs {
        let marked = object.map(|o| [o.position_m[0], o.position_m[1], o.position_m[2]]);
        for p in positions.iter().map(|(_, p)| p).chain(marked.as_ref()) {
            for axis in 0..2 {
                lo[axis] = lo[axis].min(p[axis]);
                hi[axis] = hi[axis].max(p[axis]);
            }
        }
    }
    for axis in 0..2 {
        if hi[axis] - lo[axis] < 1e-3 {
            hi[axis] = lo[axis] + 1e-3;
        }
    }
    (lo, hi)
}

/// The paper's exploration heatmap: top-down (x, y) histograms of the end-effector positions
/// visited in the first, middle and last third of training (early, middle, late stage), side by
/// side, on one colour scale per panel, with the concept object marked where it is known.
/// `bounds` (from [`heatmap_bounds`] over several runs) puts runs on one extent; `None` fits this
/// run's positions.
pub fn plot_heatmap(
    positions: &[(f64, [f64; 3])],
    title: &str,
    out: &Path,
    object: Option<&ConceptObject>,
    bounds: Option<HeatmapBounds>,
) -> Result<()> {
    const BINS: usize = 40;
    if positions.is_empty() {
        bail!("no end-effector positions to plot");
    }
    let last = positions.iter().map(|p| p.0).fold(0.0, f64::max);
    let (lo, hi) = bounds.unwrap_or_else(|| heatmap_bounds([(positions, object)]));
    let root = BitMapBackend::new(out, (1200, 430)).into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing {}: {e}", out.display());
    root.fill(&WHITE).map_err(err)?;
    let (header, body) = root.split_vertically(40);
    header.titled(title, ("sans-serif", 24)).map_err(err)?;
    let stages = [("early", 0.0, 1.0 / 3.0), ("middle", 1.0 / 3.0, 2.0 / 3.0), ("late", 2.0 / 3.0, 1.0)];
    for (panel, (stage, from, to)) in body.split_evenly((1, 3)).iter().zip(stages) {
        let mut counts = vec![0u32; BINS * BINS];
        let in_stage = |frame: f64| (from == 0.0 || frame > last * from + 0.5) && frame <= last * to + 0.5;
        for (_, p) in positions.iter().filter(|(frame, _)| in_stage(*frame)) {
            let bin = |axis: usize| (((p[axis] - lo[axis]) / (hi[axis] - lo[axis]) * BINS as f64) as usize).min(BINS - 1);
            counts[bin(1) * BINS + bin(0)] += 1;
        }
        let peak = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{stage} ({:.0}-{:.0}% of training)", from * 100.0, to * 100.0), ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(lo[0]..hi[0], lo[1]..hi[1])
            .map_err(err)?;
        chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").disable_mesh().draw().map_err(err)?;
        let (dx, dy) = ((hi[0] - lo[0]) / BINS as f64, (hi[1] - lo[1]) / BINS as f64);
        chart
            .draw_series((0..BINS * BINS).filter(|&i| counts[i] > 0).map(|i| {
                let (bx, by) = ((i % BINS) as f64, (i / BINS) as f64);
                // log scale: a few visits stay visible next to the start position's pile.
                let heat = (1.0 + counts[i] as f64).ln() / (1.0 + peak).ln();
                let color = ViridisRGB::get_color(heat);
                Rectangle::new([(lo[0] + bx * dx, lo[1] + by * dy), (lo[0] + (bx + 1.0) * dx, lo[1] + (by + 1.0) * dy)], color.filled())
            }))
            .map_err(err)?;
        if let Some(object) = object {
            let at = (object.position_m[0], object.position_m[1]);
            chart.draw_series(std::iter::once(Cross::new(at, 9, RED.stroke_width(3)))).map_err(err)?;
            chart
                .draw_series(std::iter::once(Text::new(object.name.clone(), at, ("sans-serif", 13).into_font().color(&RED))))
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}

/// A run directory of `method` on `task` (ground-truth masks) whose eval.csv is `csv`, for the
/// tests of this module and of `report`.
#[cfg(test)]
pub(crate) fn run_with_eval(dir: &Path, task: &str, method: &str, seed: u64, csv: &str) -> PathBuf {
    let run = dir.join(format!("{task}__{method}__gt__{seed}"));
    std::fs::create_dir_all(&run).unwrap();
    let config = format!("[run]\ntask = \"{task}\"\nmask_source = \"gt\"\n[agent]\nmethod = \"{method}\"\n");
    std::fs::write(run.join("config.toml"), config).unwrap();
    std::fs::write(run.join("eval.csv"), csv).unwrap();
    run
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_error_of_known_values() {
        let (mean, stderr) = mean_and_stderr(&[0.0, 0.5, 1.0]);
        assert!((mean - 0.5).abs() < 1e-12);
        assert!((stderr - (0.25f64 / 3.0).sqrt()).abs() < 1e-12); // sample var 0.25, n = 3
        assert_eq!(mean_and_stderr(&[0.7]), (0.7, 0.0));
    }

    fn fake_run(dir: &Path, seed: u64, rates: &[f64]) -> PathBuf {
        let run = dir.join(format!("microwave__cde__gt__{seed}"));
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join("config.toml"), "[run]\ntask = \"microwave\"\nmask_source = \"gt\"\n[agent]\nmethod = \"cde\"\n").unwrap();
        let mut csv = String::from("frame,success_rate\n");
        for (i, r) in rates.iter().enumerate() {
            csv.push_str(&format!("{},{r}\n", (i + 1) * 10_000));
        }
        std::fs::write(run.join("eval.csv"), csv).unwrap();
        run
    }

    #[test]
    fn seeds_are_averaged_and_figures_written() {
        let dir = tempfile::tempdir().unwrap();
        let runs = vec![fake_run(dir.path(), 0, &[0.0, 0.4]), fake_run(dir.path(), 1, &[0.2, 0.8])];
        let curves = success_curves(&runs).unwrap();
        assert_eq!(curves.len(), 1);
        let curve = curves.values().next().unwrap();
        assert_eq!(curve.len(), 2);
        assert!((curve[1].1 - 0.6).abs() < 1e-12 && curve[1].3 == 2);
        let files = plot_success(&curves, &dir.path().join("success")).unwrap();
        for file in files {
            assert!(std::fs::metadata(&file).unwrap().len() > 1000, "{} is nearly empty", file.display());
        }
    }

    #[test]
    fn train_metrics_are_smoothed_averaged_and_drawn_on_their_range() {
        let dir = tempfile::tempdir().unwrap();
        let run = fake_run(dir.path(), 0, &[0.0]);
        // Rows before the first update have no loss yet (empty cells).
        std::fs::write(run.join("train.csv"), "frame,episode_reward,cde/recons_loss\n100,1,\n200,3,0.8\n300,5,0.4\n").unwrap();
        let metric = Metric::parse("cde/recons_loss").unwrap();
        assert_eq!((metric.file, metric.stem().as_str()), ("train.csv", "train_cde_recons_loss"));
        let curve = curves(std::slice::from_ref(&run), &metric, 1).unwrap().into_values().next().unwrap();
        assert_eq!(curve.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(), vec![(200.0, 0.8), (300.0, 0.4)]);
        let reward = Metric::parse("train:episode_reward").unwrap();
        let smoothed = curves(std::slice::from_ref(&run), &reward, 2).unwrap().into_values().next().unwrap();
        assert_eq!(smoothed.iter().map(|p| p.1).collect::<Vec<_>>(), vec![1.0, 2.0, 4.0]);
        let all = curves(std::slice::from_ref(&run), &reward, 1).unwrap();
        let (lo, hi) = y_range(&all, &reward);
        assert!((lo - 0.8).abs() < 1e-9 && (hi - 5.2).abs() < 1e-9, "{lo}..{hi}");
        assert!(plot_curves(&all, &reward, &dir.path().join("reward")).unwrap().iter().all(|f| f.exists()));
        let missing = curves(std::slice::from_ref(&run), &Metric::parse("train:nope").unwrap(), 1).unwrap_err();
        assert!(format!("{missing:#}").contains("has no `nope` column; it has: frame, episode_reward"), "{missing:#}");
        assert!(Metric::parse("test:x").is_err() && Metric::parse("eval:").is_err());
        // A run that does not log the metric (an RGB run has no reconstruction loss) is left out
        // of a figure of several runs; the others are still drawn.
        let other = fake_run(dir.path(), 1, &[0.0]);
        std::fs::write(other.join("train.csv"), "frame,episode_reward\n100,2\n").unwrap();
        let both = curves(&[run.clone(), other], &metric, 1).unwrap();
        assert_eq!(both.values().map(Vec::len).sum::<usize>(), 2, "only the run that logs it");
    }

    #[test]
    fn tick_labels_are_integers_or_thousands() {
        let values = [0.0, 20_000.0, 2_500.0, 300_000.0, 1_000_000.0, 1_250_000.0, 0.25, 0.1 + 0.2, -0.0, 12.0, 5e-4, 1.5e-3, -0.05];
        let labels: Vec<String> = values.map(tick_label).into();
        assert_eq!(labels, ["0", "20k", "2.5k", "300k", "1M", "1.25M", "0.25", "0.3", "0", "12", "5e-4", "1.5e-3", "-0.05"]);
    }

    #[test]
    fn a_run_is_scored_by_its_final_evaluation_else_its_last() {
        let dir = tempfile::tempdir().unwrap();
        // The end-of-run evaluation shares frame 20000 with a scheduled one and stands for it.
        let new = run_with_eval(
            dir.path(),
            "knob",
            "cde",
            0,
            "frame,success_rate,success_at_end_rate,final\n10000,0.2,0.1,0\n20000,0.4,0.3,0\n20000,0.6,,1\n",
        );
        let log = EvalLog::read(&new).unwrap();
        assert_eq!(log.score("success_rate"), Some(0.6));
        assert_eq!(log.score("success_at_end_rate"), None, "an empty cell is no score, not 0");
        assert!(log.has_final());
        assert_eq!(log.series("success_rate").unwrap(), [(10000.0, 0.2), (20000.0, 0.6)]);
        assert_eq!(log.series("success_at_end_rate").unwrap(), [(10000.0, 0.1)]);
        // A log from before the final evaluation and the end-of-episode success: its last row.
        let old = run_with_eval(dir.path(), "knob", "cde", 1, "frame,success_rate\n10000,0.2\n20000,0.5\n");
        let log = EvalLog::read(&old).unwrap();
        assert_eq!((log.score("success_rate"), log.score("success_at_end_rate"), log.has_final()), (Some(0.5), None, false));
        assert!(log.series("success_at_end_rate").is_none());
        // The mean ± s.e. curve counts each run once per frame: (0.6 + 0.5) / 2 at 20000.
        let curve = success_curves(&[new, old]).unwrap().into_values().next().unwrap();
        assert_eq!(curve.iter().map(|p| p.3).collect::<Vec<_>>(), [2, 2]);
        assert!((curve[1].1 - 0.55).abs() < 1e-12);
    }

    #[test]
    fn iqm_curves_and_profiles_equal_hand_values() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = Vec::new();
        // Microwave's four seeds end at (0.2, 0.4, 0.6, 1.0), knob's at (0, 0, 0.5, 0.5); only
        // microwave's logs have success_at_end_rate.
        for (seed, (microwave, knob)) in [(0.2, 0.0), (0.4, 0.0), (0.6, 0.5), (1.0, 0.5)].into_iter().enumerate() {
            let csv = format!("frame,success_rate,success_at_end_rate\n10000,0,0\n20000,{microwave},{}\n", microwave / 2.0);
            runs.push(run_with_eval(dir.path(), "microwave", "cde", seed as u64, &csv));
            runs.push(run_with_eval(dir.path(), "knob", "cde", seed as u64, &format!("frame,success_rate\n10000,0\n20000,{knob}\n")));
        }
        // A method on microwave alone gets its own panel line but no across-tasks line.
        runs.push(run_with_eval(dir.path(), "microwave", "rgb", 0, "frame,success_rate\n10000,0\n20000,0.3\n"));
        let bootstrap = Bootstrap::default();
        let curves = iqm_curves(&runs, "success_rate", &bootstrap).unwrap();
        let key = |task: &str, method: &str| RunKey { task: task.into(), method: method.into(), masks: "gt".into(), dense: false };
        assert_eq!(curves.len(), 4, "{:?}", curves.keys().collect::<Vec<_>>());
        assert!(!curves.contains_key(&key(ALL_TASKS, "rgb")));
        // Microwave at 20000: sorted (.2, .4, .6, 1), cut 1 each end: (.4 + .6) / 2 = 0.5.
        let (frame, estimate, runs_at) = curves[&key("microwave", "cde")][1];
        assert_eq!((frame, runs_at), (20000.0, 4));
        assert!((estimate.point - 0.5).abs() < 1e-12 && estimate.lo <= 0.5 && 0.5 <= estimate.hi, "{estimate:?}");
        // Across tasks at 20000: pooled (0, 0, .2, .4, .5, .5, .6, 1), cut 2 each end:
        // (.2 + .4 + .5 + .5) / 4 = 0.4, over 8 runs.
        let (_, estimate, runs_at) = curves[&key(ALL_TASKS, "cde")][1];
        assert!((estimate.point - 0.4).abs() < 1e-12 && runs_at == 8, "{estimate:?}");
        // At 10000 every run has 0: a zero-width interval.
        assert_eq!(curves[&key(ALL_TASKS, "cde")][0].1, Estimate { point: 0.0, lo: 0.0, hi: 0.0 });
        // success_at_end_rate: microwave only, so no across-tasks curve; halves: IQM 0.25.
        let at_end = iqm_curves(&runs, "success_at_end_rate", &bootstrap).unwrap();
        assert_eq!(at_end.keys().cloned().collect::<Vec<_>>(), [key("microwave", "cde")]);
        assert!((at_end[&key("microwave", "cde")][1].1.point - 0.25).abs() < 1e-12);

        let taus = [0.0, 0.5, 1.0];
        let profiles = performance_profiles(&runs, "success_rate", &taus, &bootstrap).unwrap();
        let points = |key: &RunKey| profiles[key].iter().map(|(_, e)| e.point).collect::<Vec<_>>();
        // Microwave's finals above 0 / 0.5 / 1: 4, 2, 0 of 4; knob's: 2, 0, 0; pooled: 6, 2, 0 of 8.
        assert_eq!(points(&key("microwave", "cde")), [1.0, 0.5, 0.0]);
        assert_eq!(points(&key("knob", "cde")), [0.5, 0.0, 0.0]);
        assert_eq!(points(&key(ALL_TASKS, "cde")), [0.75, 0.25, 0.0]);
        for (_, estimate) in &profiles[&key(ALL_TASKS, "cde")] {
            assert!(estimate.lo <= estimate.point && estimate.point <= estimate.hi, "{estimate:?}");
        }

        let written = [
            plot_iqm_curves(&curves, "success_rate", &bootstrap, &dir.path().join("iqm")).unwrap(),
            plot_profiles(&profiles, "success_rate", &bootstrap, &dir.path().join("profile")).unwrap(),
        ];
        for file in written.iter().flatten() {
            assert!(std::fs::metadata(file).unwrap().len() > 1000, "{} is nearly empty", file.display());
        }
        assert!(plot_iqm_curves(&BTreeMap::new(), "success_at_end_rate", &bootstrap, &dir.path().join("none")).is_err());
    }

    #[test]
    fn heatmap_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let positions: Vec<_> = (0..300).map(|i| (i as f64, [(i as f64 * 0.01).sin() * 0.2, (i as f64 * 0.013).cos() * 0.2, 1.0])).collect();
        let out = dir.path().join("heatmap.png");
        plot_heatmap(&positions, "microwave / cde", &out, None, None).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
        let object = ConceptObject { name: "microwave door handle".into(), position_m: [0.5, 0.5, 1.6] };
        let marked = dir.path().join("marked.png");
        plot_heatmap(&positions, "microwave / cde", &marked, Some(&object), None).unwrap();
        assert_ne!(std::fs::read(&out).unwrap(), std::fs::read(&marked).unwrap(), "the object's marker is drawn");
    }

    #[test]
    fn heatmap_bounds_hold_every_run_and_the_object() {
        let near = [(1.0, [0.0, 0.1, 1.0]), (2.0, [0.2, 0.3, 1.0])];
        let far = [(1.0, [-0.7, 0.2, 1.0])];
        let object = ConceptObject { name: "handle".into(), position_m: [0.1, 0.6, 1.6] };
        let (lo, hi) = heatmap_bounds([(&near[..], None), (&far[..], Some(&object))]);
        assert_eq!((lo, hi), ([-0.7, 0.1], [0.2, 0.6]));
        // One run alone gets its own, smaller extent.
        assert_eq!(heatmap_bounds([(&near[..], None)]), ([0.0, 0.1], [0.2, 0.3]));
    }
}
