//! `xtask plot`: success-rate curves (mean ± standard error across seeds), the same for any
//! logged metric (`--metric train:cde/recons_loss`), and the paper's exploration heatmap
//! (end-effector positions at 33 / 66 / 100 % of training).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::csvlog;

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

/// Reads `metric` from every run and averages it across the runs of each key, after a trailing
/// mean over `smooth` logged points per run (1 = raw). Empty cells (a metric not logged yet, such
/// as the losses before the first update) are skipped, and so is a run that does not log the
/// metric at all (an RGB run has no `cde/recons_loss`), with a warning; it is an error only when
/// no run logs it.
pub fn curves(run_dirs: &[PathBuf], metric: &Metric, smooth: usize) -> Result<BTreeMap<RunKey, Curve>> {
    let mut by_key: BTreeMap<RunKey, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    let mut missing = None;
    for run in run_dirs {
        let key = RunKey::of_run(run)?;
        let path = run.join(metric.file);
        let (header, rows) = csvlog::read(&path)?;
        let frames = csvlog::column(&header, &rows, "frame").with_context(|| format!("{} has no frame column", path.display()))?;
        let Some(values) = csvlog::column(&header, &rows, &metric.column) else {
            let message = format!("{} has no `{}` column; it has: {}", path.display(), metric.column, header.join(", "));
            if run_dirs.len() > 1 {
                eprintln!("warning: {message}; that run is left out of the figure");
            }
            missing.get_or_insert(message);
            continue;
        };
        let logged: Vec<(f64, f64)> = frames.into_iter().zip(values).filter(|(_, v)| v.is_finite()).collect();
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
    let png = out_stem.with_extension("png");
    let svg = out_stem.with_extension("svg");
    let tasks: Vec<String> = {
        let mut t: Vec<String> = curves.keys().map(|k| k.task.clone()).collect();
        t.dedup();
        t
    };
    let size = (480 * tasks.len() as u32, 380);
    draw_curves(BitMapBackend::new(&png, size).into_drawing_area(), curves, metric, &tasks)?;
    draw_curves(SVGBackend::new(&svg, size).into_drawing_area(), curves, metric, &tasks)?;
    Ok(vec![png, svg])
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

fn draw_curves<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    curves: &BTreeMap<RunKey, Curve>,
    metric: &Metric,
    tasks: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing: {e}");
    root.fill(&WHITE).map_err(err)?;
    let (y_lo, y_hi) = y_range(curves, metric);
    let y_desc = if *metric == Metric::success() { "success rate".to_owned() } else { metric.column.replace('_', " ") };
    let panels = root.split_evenly((1, tasks.len()));
    for (panel, task) in panels.iter().zip(tasks) {
        let max_frame = curves.iter().filter(|(k, _)| &k.task == task).flat_map(|(_, c)| c.iter().map(|p| p.0)).fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .caption(task, ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..max_frame, y_lo..y_hi)
            .map_err(err)?;
        chart.configure_mesh().x_desc("frames").y_desc(y_desc.as_str()).draw().map_err(err)?;
        for (index, (key, curve)) in curves.iter().filter(|(k, _)| &k.task == task).enumerate() {
            let color = Palette99::pick(index).to_rgba();
            let band: Vec<(f64, f64)> = curve
                .iter()
                .map(|p| (p.0, (p.1 + p.2).min(y_hi)))
                .chain(curve.iter().rev().map(|p| (p.0, (p.1 - p.2).max(y_lo))))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled()))).map_err(err)?;
            chart
                .draw_series(LineSeries::new(curve.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))
                .map_err(err)?
                .label(key.label())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(err)?;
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
