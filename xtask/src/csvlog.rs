//! `train.csv` and `eval.csv`, with DrQ-v2's column names so curves overlay the PyTorch ones.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// An append-only CSV whose header is fixed by the first row written (or found on disk).
pub struct CsvLog {
    path: PathBuf,
    header: Option<Vec<String>>,
    writer: Option<csv::Writer<File>>,
}

impl CsvLog {
    /// Opens `path` for appending; an existing file's header is kept, so a resumed run continues it.
    pub fn open(path: &Path) -> Result<CsvLog> {
        let header = if path.exists() {
            let mut reader = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
            Some(reader.headers()?.iter().map(str::to_owned).collect())
        } else {
            None
        };
        Ok(CsvLog { path: path.to_path_buf(), header, writer: None })
    }

    /// Appends one row. The first row of a new file fixes the columns; a row that brings new
    /// columns (the agent's metrics appear once updates start) widens the header, rewriting the
    /// rows so far with those cells empty. A column missing from a row is written empty.
    pub fn write(&mut self, row: &[(String, f64)]) -> Result<()> {
        let header = self.header.get_or_insert_with(|| row.iter().map(|(k, _)| k.clone()).collect());
        let new_columns: Vec<String> = row.iter().map(|(k, _)| k.clone()).filter(|k| !header.contains(k)).collect();
        if !new_columns.is_empty() {
            header.extend(new_columns);
            let header = header.clone();
            self.writer = None;
            self.rewrite_with_header(&header)?;
        }
        let header = self.header.clone().expect("header set above");
        if self.writer.is_none() {
            let fresh = !self.path.exists() || std::fs::metadata(&self.path)?.len() == 0;
            let file = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)
                .with_context(|| format!("opening {}", self.path.display()))?;
            let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(file);
            if fresh {
                writer.write_record(&header)?;
            }
            self.writer = Some(writer);
        }
        let writer = self.writer.as_mut().expect("writer opened above");
        let record: Vec<String> = header
            .iter()
            .map(|column| row.iter().find(|(k, _)| k == column).map(|(_, v)| format_value(*v)).unwrap_or_default())
            .collect();
        writer.write_record(&record)?;
        writer.flush().with_context(|| format!("writing {}", self.path.display()))?;
        Ok(())
    }

    fn rewrite_with_header(&self, header: &[String]) -> Result<()> {
        if !self.path.exists() {
            return Ok(());
        }
        let (old_header, rows) = read(&self.path)?;
        let mut writer = csv::Writer::from_writer(Vec::new());
        writer.write_record(header)?;
        for row in &rows {
            writer.write_record(header.iter().map(|column| {
                old_header.iter().position(|h| h == column).map(|i| row[i]).filter(|v| !v.is_nan()).map(format_value).unwrap_or_default()
            }))?;
        }
        let bytes = writer.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(cde_core::write_atomic(&self.path, &bytes)?)
    }
}

fn format_value(value: f64) -> String {
    if value.fract() == 0.0 && value.abs() < 1e15 { format!("{}", value as i64) } else { format!("{value}") }
}

/// Reads a CSV into its header and rows of numbers (empty cells become NaN).
pub fn read(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let mut reader = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header: Vec<String> = reader.headers()?.iter().map(str::to_owned).collect();
    let mut rows = Vec::new();
    for (number, record) in reader.records().enumerate() {
        let record = record.with_context(|| format!("{} row {}", path.display(), number + 2))?;
        rows.push(record.iter().map(|cell| cell.parse().unwrap_or(f64::NAN)).collect());
    }
    Ok((header, rows))
}

/// One column of a CSV read with [`read`].
pub fn column(header: &[String], rows: &[Vec<f64>], name: &str) -> Option<Vec<f64>> {
    let index = header.iter().position(|h| h == name)?;
    Some(rows.iter().map(|row| row.get(index).copied().unwrap_or(f64::NAN)).collect())
}

/// Drops the rows whose `frame` exceeds `last_frame`: after a crash, the log rows written past the
/// checkpoint being resumed are rewritten by the resumed run, so step counts stay continuous.
pub fn truncate_after(path: &Path, last_frame: u64) -> Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let (header, rows) = read(path)?;
    let Some(frame) = header.iter().position(|h| h == "frame") else { return Ok(()) };
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.write_record(&header)?;
    for row in rows.iter().filter(|row| row[frame] <= last_frame as f64) {
        writer.write_record(row.iter().map(|v| if v.is_nan() { String::new() } else { format_value(*v) }))?;
    }
    let bytes = writer.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(cde_core::write_atomic(path, &bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: f64, reward: f64) -> Vec<(String, f64)> {
        vec![("frame".into(), frame), ("episode_reward".into(), reward)]
    }

    #[test]
    fn appends_keep_one_header_across_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("eval.csv");
        let mut log = CsvLog::open(&path).unwrap();
        log.write(&row(10000.0, 1.5)).unwrap();
        drop(log);
        let mut log = CsvLog::open(&path).unwrap();
        log.write(&row(20000.0, 2.0)).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "frame,episode_reward\n10000,1.5\n20000,2\n");
        // Metrics that appear later widen the header; earlier rows get empty cells.
        log.write(&[("frame".into(), 30000.0), ("critic_loss".into(), 0.25)]).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "frame,episode_reward,critic_loss\n10000,1.5,\n20000,2,\n30000,,0.25\n"
        );
    }

    #[test]
    fn truncation_drops_rows_past_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.csv");
        let mut log = CsvLog::open(&path).unwrap();
        for frame in [280.0, 560.0, 840.0] {
            log.write(&row(frame, 0.0)).unwrap();
        }
        truncate_after(&path, 560).unwrap();
        let (header, rows) = read(&path).unwrap();
        assert_eq!(column(&header, &rows, "frame").unwrap(), [280.0, 560.0]);
    }
}
