//! `xtask plot`: success-rate curves (mean ± standard error across seeds) and the paper's
//! exploration heatmap (end-effector positions at 33 / 66 / 100 % of training).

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
    /// Agent variant.
    pub method: String,
    /// Mask source spec.
    pub masks: String,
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
        Ok(RunKey { task: get("run", "task")?, method: get("agent", "method")?, masks: get("run", "mask_source")? })
    }

    /// `method (masks)`, the legend label.
    pub fn label(&self) -> String {
        format!("{} ({})", self.method, self.masks)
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

/// One averaged curve: `(frame, mean, stderr, seeds)` at each frame that some run evaluated.
pub type Curve = Vec<(f64, f64, f64, usize)>;

/// Reads `eval.csv` of every run and averages `success_rate` across the runs of each key.
pub fn success_curves(run_dirs: &[PathBuf]) -> Result<BTreeMap<RunKey, Curve>> {
    let mut by_key: BTreeMap<RunKey, BTreeMap<u64, Vec<f64>>> = BTreeMap::new();
    for run in run_dirs {
        let key = RunKey::of_run(run)?;
        let path = run.join("eval.csv");
        let (header, rows) = csvlog::read(&path)?;
        let frames = csvlog::column(&header, &rows, "frame").with_context(|| format!("{} has no frame column", path.display()))?;
        let success = csvlog::column(&header, &rows, "success_rate").with_context(|| format!("{} has no success_rate column", path.display()))?;
        let points = by_key.entry(key).or_default();
        for (frame, rate) in frames.into_iter().zip(success) {
            points.entry(frame as u64).or_default().push(rate);
        }
    }
    Ok(by_key
        .into_iter()
        .map(|(key, points)| {
            let curve = points
                .into_iter()
                .map(|(frame, rates)| {
                    let (mean, stderr) = mean_and_stderr(&rates);
                    (frame as f64, mean, stderr, rates.len())
                })
                .collect();
            (key, curve)
        })
        .collect())
}

/// Draws one panel per task, one line with a ±stderr band per method, into PNG and SVG files.
pub fn plot_success(curves: &BTreeMap<RunKey, Curve>, out_stem: &Path) -> Result<Vec<PathBuf>> {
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
    draw_success(BitMapBackend::new(&png, size).into_drawing_area(), curves, &tasks)?;
    draw_success(SVGBackend::new(&svg, size).into_drawing_area(), curves, &tasks)?;
    Ok(vec![png, svg])
}

fn draw_success<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, curves: &BTreeMap<RunKey, Curve>, tasks: &[String]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing: {e}");
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((1, tasks.len()));
    for (panel, task) in panels.iter().zip(tasks) {
        let max_frame = curves.iter().filter(|(k, _)| &k.task == task).flat_map(|(_, c)| c.iter().map(|p| p.0)).fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .caption(task, ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..max_frame, 0.0..1.0)
            .map_err(err)?;
        chart.configure_mesh().x_desc("frames").y_desc("success rate").draw().map_err(err)?;
        for (index, (key, curve)) in curves.iter().filter(|(k, _)| &k.task == task).enumerate() {
            let color = Palette99::pick(index).to_rgba();
            let band: Vec<(f64, f64)> = curve
                .iter()
                .map(|p| (p.0, (p.1 + p.2).min(1.0)))
                .chain(curve.iter().rev().map(|p| (p.0, (p.1 - p.2).max(0.0))))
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

/// The paper's exploration heatmap: top-down (x, y) histograms of every end-effector position
/// visited up to 33 %, 66 % and 100 % of training, side by side, on one colour scale per panel.
pub fn plot_heatmap(positions: &[(f64, [f64; 3])], title: &str, out: &Path) -> Result<()> {
    const BINS: usize = 40;
    if positions.is_empty() {
        bail!("no end-effector positions to plot");
    }
    let last = positions.iter().map(|p| p.0).fold(0.0, f64::max);
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for (_, p) in positions {
        for axis in 0..2 {
            lo[axis] = lo[axis].min(p[axis]);
            hi[axis] = hi[axis].max(p[axis]);
        }
    }
    for axis in 0..2 {
        if hi[axis] - lo[axis] < 1e-3 {
            hi[axis] = lo[axis] + 1e-3;
        }
    }
    let root = BitMapBackend::new(out, (1200, 430)).into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing {}: {e}", out.display());
    root.fill(&WHITE).map_err(err)?;
    let (header, body) = root.split_vertically(40);
    header.titled(title, ("sans-serif", 24)).map_err(err)?;
    for (panel, fraction) in body.split_evenly((1, 3)).iter().zip([1.0 / 3.0, 2.0 / 3.0, 1.0]) {
        let mut counts = vec![0u32; BINS * BINS];
        for (_, p) in positions.iter().filter(|(frame, _)| *frame <= last * fraction + 0.5) {
            let bin = |axis: usize| (((p[axis] - lo[axis]) / (hi[axis] - lo[axis]) * BINS as f64) as usize).min(BINS - 1);
            counts[bin(1) * BINS + bin(0)] += 1;
        }
        let peak = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{:.0}% of training", fraction * 100.0), ("sans-serif", 18))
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
    fn heatmap_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let positions: Vec<_> = (0..300).map(|i| (i as f64, [(i as f64 * 0.01).sin() * 0.2, (i as f64 * 0.013).cos() * 0.2, 1.0])).collect();
        let out = dir.path().join("heatmap.png");
        plot_heatmap(&positions, "microwave / cde", &out).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
    }
}
