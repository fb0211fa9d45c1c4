//! A TensorBoard event-file writer for scalars and images.
//!
//! TensorBoard reads `events.out.tfevents.*` files: TFRecords (`u64` length, masked CRC32C of the
//! length, the payload, masked CRC32C of the payload) whose payloads are `tensorflow.Event`
//! protobufs. Scalars need four protobuf fields and images (`Summary.Image`: height, width,
//! colorspace, the encoded PNG or GIF) four more, so they are encoded here by hand rather than
//! through the `tensorboard-rs` crate, which pins `image` 0.23 and `protobuf` 2 and leaves most of
//! its API `unimplemented!()`. An animated GIF in an image summary plays in TensorBoard's Images
//! tab (tensorboardX's `add_video` writes videos the same way).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};

/// Appends scalar summaries to one event file in a log directory.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<unix time>.cde-rs` and writes the file-version record.
    ///
    /// A resumed run creates a second file in the same directory; TensorBoard merges them.
    pub fn create(dir: &Path) -> Result<EventWriter> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let now = wall_time();
        let path = dir.join(format!("events.out.tfevents.{}.cde-rs", now as u64));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = EventWriter { path, out: BufWriter::new(file) };
        let mut event = Vec::new();
        put_double(&mut event, 1, now);
        put_bytes(&mut event, 3, b"brain.Event:2");
        writer.write_record(&event)?;
        Ok(writer)
    }

    /// Records `value` under `tag` (e.g. `eval/success_rate`) at `step` (we use env frames).
    pub fn scalar(&mut self, tag: &str, value: f32, step: u64) -> Result<()> {
        let mut summary_value = Vec::new();
        put_bytes(&mut summary_value, 1, tag.as_bytes());
        put_float(&mut summary_value, 2, value);
        self.write_summary(&summary_value, step)
    }

    /// Records an encoded image (PNG, or an animated GIF, which TensorBoard plays) of
    /// `width` x `height` RGB pixels under `tag` at `step`.
    pub fn image(&mut self, tag: &str, encoded: &[u8], width: u32, height: u32, step: u64) -> Result<()> {
        /// `Summary.Image.colorspace` of RGB.
        const RGB: u64 = 3;
        let mut image = Vec::new();
        put_varint_field(&mut image, 1, u64::from(height));
        put_varint_field(&mut image, 2, u64::from(width));
        put_varint_field(&mut image, 3, RGB);
        put_bytes(&mut image, 4, encoded);
        let mut summary_value = Vec::new();
        put_bytes(&mut summary_value, 1, tag.as_bytes());
        put_bytes(&mut summary_value, 4, &image);
        self.write_summary(&summary_value, step)
    }

    /// Writes an `Event` at `step` holding a `Summary` of one encoded `Summary.Value`.
    fn write_summary(&mut self, summary_value: &[u8], step: u64) -> Result<()> {
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, summary_value);
        let mut event = Vec::new();
        put_double(&mut event, 1, wall_time());
        put_varint_field(&mut event, 2, step);
        put_bytes(&mut event, 5, &summary);
        self.write_record(&event)
    }

    /// Flushes buffered records to disk (done after every eval and at exit).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().with_context(|| format!("flushing {}", self.path.display()))
    }

    fn write_record(&mut self, payload: &[u8]) -> Result<()> {
        let len = (payload.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(payload.len() + 16);
        record.extend_from_slice(&len);
        record.extend_from_slice(&masked_crc(&len).to_le_bytes());
        record.extend_from_slice(payload);
        record.extend_from_slice(&masked_crc(payload).to_le_bytes());
        self.out.write_all(&record).with_context(|| format!("writing {}", self.path.display()))
    }
}

fn wall_time() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// TFRecord's checksum: CRC32C, rotated right by 15 and offset, so that CRCs of CRCs stay useful.
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn put_varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8 & 0x7f) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire_type: u32) {
    put_varint(out, u64::from(field << 3 | wire_type));
}

fn put_varint_field(out: &mut Vec<u8>, field: u32, value: u64) {
    put_key(out, field, 0);
    put_varint(out, value);
}

fn put_double(out: &mut Vec<u8>, field: u32, value: f64) {
    put_key(out, field, 1);
    out.extend_from_slice(&value.to_le_bytes());
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_float(out: &mut Vec<u8>, field: u32, value: f32) {
    put_key(out, field, 5);
    out.extend_from_slice(&value.to_le_bytes());
}

/// One summary value read back from an event file.
#[derive(Clone, Debug, PartialEq)]
pub enum Summary {
    /// `(tag, step, value)`.
    Scalar(String, u64, f32),
    /// `(tag, step, width, height, encoded bytes)`.
    Image(String, u64, u32, u32, Vec<u8>),
}

/// Reads back the `(tag, step, value)` scalars of an event file, checking every checksum (how the
/// tests check that TensorBoard can read what the loop writes).
pub fn read_scalars(path: &Path) -> Result<Vec<(String, u64, f32)>> {
    Ok(read_summaries(path)?
        .into_iter()
        .filter_map(|s| match s {
            Summary::Scalar(tag, step, value) => Some((tag, step, value)),
            Summary::Image(..) => None,
        })
        .collect())
}

/// Reads back every scalar and image summary of an event file, checking every checksum.
pub fn read_summaries(path: &Path) -> Result<Vec<Summary>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut scalars = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let corrupt = || anyhow::anyhow!("{}: corrupt record at byte {at}", path.display());
        let header = bytes.get(at..at + 12).ok_or_else(corrupt)?;
        let len = u64::from_le_bytes(header[..8].try_into().unwrap()) as usize;
        if masked_crc(&header[..8]) != u32::from_le_bytes(header[8..12].try_into().unwrap()) {
            return Err(corrupt());
        }
        let payload = bytes.get(at + 12..at + 12 + len).ok_or_else(corrupt)?;
        let crc = bytes.get(at + 12 + len..at + 16 + len).ok_or_else(corrupt)?;
        if masked_crc(payload) != u32::from_le_bytes(crc.try_into().unwrap()) {
            return Err(corrupt());
        }
        scalars.extend(decode_event(payload).with_context(|| corrupt())?);
        at += 16 + len;
    }
    Ok(scalars)
}

/// Minimal protobuf reader: `(field, wire type, varint or slice)` triples.
fn fields(mut bytes: &[u8]) -> Result<Vec<(u32, u64, &[u8])>> {
    fn varint(bytes: &mut &[u8]) -> Result<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let (&byte, rest) = bytes.split_first().context("truncated varint")?;
            *bytes = rest;
            value |= u64::from(byte & 0x7f) << shift;
            if byte < 0x80 {
                return Ok(value);
            }
        }
        anyhow::bail!("varint too long")
    }
    fn take<'a>(bytes: &mut &'a [u8], n: usize) -> Result<&'a [u8]> {
        anyhow::ensure!(bytes.len() >= n, "truncated field");
        let (head, rest) = bytes.split_at(n);
        *bytes = rest;
        Ok(head)
    }
    let mut out = Vec::new();
    while !bytes.is_empty() {
        let key = varint(&mut bytes)?;
        let (field, wire) = ((key >> 3) as u32, key & 7);
        match wire {
            0 => out.push((field, varint(&mut bytes)?, &[][..])),
            1 => out.push((field, 0, take(&mut bytes, 8)?)),
            2 => {
                let n = varint(&mut bytes)? as usize;
                out.push((field, 0, take(&mut bytes, n)?));
            }
            5 => out.push((field, 0, take(&mut bytes, 4)?)),
            other => anyhow::bail!("unsupported wire type {other}"),
        }
    }
    Ok(out)
}

fn decode_event(payload: &[u8]) -> Result<Vec<Summary>> {
    let event = fields(payload)?;
    let step = event.iter().find(|f| f.0 == 2).map_or(0, |f| f.1);
    let mut summaries = Vec::new();
    for (_, _, summary) in event.iter().filter(|f| f.0 == 5) {
        for (_, _, value) in fields(summary)?.into_iter().filter(|f| f.0 == 1) {
            let value = fields(value)?;
            let tag = value.iter().find(|f| f.0 == 1).context("summary value without a tag")?;
            let tag = String::from_utf8_lossy(tag.2).into_owned();
            if let Some(simple) = value.iter().find(|f| f.0 == 2) {
                let number = f32::from_le_bytes(simple.2.try_into().context("scalar is not 4 bytes")?);
                summaries.push(Summary::Scalar(tag, step, number));
            } else if let Some(image) = value.iter().find(|f| f.0 == 4) {
                let image = fields(image.2)?;
                let number = |field: u32| image.iter().find(|f| f.0 == field).map(|f| f.1 as u32).context("image without its size");
                let encoded = image.iter().find(|f| f.0 == 4).context("image without its bytes")?.2.to_vec();
                summaries.push(Summary::Image(tag, step, number(2)?, number(1)?, encoded));
            } else {
                anyhow::bail!("summary value `{tag}` is neither a scalar nor an image");
            }
        }
    }
    Ok(summaries)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_crc_matches_tensorflow() {
        // CRC32C("123456789") = 0xE3069283 (the standard check value); masked by TFRecord's rule.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc(b"123456789"), 0xe306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8));
    }

    #[test]
    fn scalars_round_trip_through_an_event_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        writer.scalar("eval/success_rate", 0.5, 10_000).unwrap();
        writer.scalar("losses/critic_loss", 1.25, 300_000).unwrap();
        writer.flush().unwrap();
        let file = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
        assert!(file.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."));
        let scalars = read_scalars(&file).unwrap();
        assert_eq!(
            scalars,
            [("eval/success_rate".to_owned(), 10_000, 0.5), ("losses/critic_loss".to_owned(), 300_000, 1.25)]
        );
    }

    #[test]
    fn images_round_trip_beside_scalars() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        writer.scalar("eval/success_rate", 0.5, 100).unwrap();
        writer.image("eval/episode", b"GIF89a...", 252, 84, 100).unwrap();
        writer.flush().unwrap();
        let file = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
        assert_eq!(
            read_summaries(&file).unwrap(),
            [
                Summary::Scalar("eval/success_rate".to_owned(), 100, 0.5),
                Summary::Image("eval/episode".to_owned(), 100, 252, 84, b"GIF89a...".to_vec())
            ]
        );
    }

    #[test]
    fn a_flipped_byte_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let mut writer = EventWriter::create(dir.path()).unwrap();
        writer.scalar("a", 1.0, 1).unwrap();
        writer.flush().unwrap();
        let file = std::fs::read_dir(dir.path()).unwrap().next().unwrap().unwrap().path();
        let mut bytes = std::fs::read(&file).unwrap();
        let last = bytes.len() - 6;
        bytes[last] ^= 0xff;
        std::fs::write(&file, bytes).unwrap();
        assert!(read_scalars(&file).unwrap_err().to_string().contains("corrupt record"));
    }
}
