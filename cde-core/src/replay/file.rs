//! The episode file: a small header, the raw columns, a CRC-32 of everything before it.
//!
//! ```text
//! offset  bytes  field
//!      0      8  magic  b"CDEEPIS\0"
//!      8      4  format version (3)
//!     12      4  height (px)          16  4  width (px)
//!     20      4  num_concepts         24  4  action_dim
//!     28      4  num_steps (T)        32  4  flags (bit 0: ended on a true terminal)
//!     36      8  episode index
//!     44      .  frames   [(T+1), 3, H, W] u8
//!             .  masks    [(T+1), C, H, ceil(W/8)] u8, rows bit-packed LSB first
//!             .  clean    [(T+1), C] u32: pixels of each concept's ground-truth mask
//!             .  ee_pos   [(T+1), 3] f32      actions [(T+1), A] f32
//!             .  rewards  [T+1] f32           intrinsic [T+1] f32 (collection-time r_int)
//!             .  discounts [T+1] f32
//!  end-4      4  CRC-32 (IEEE) of bytes [0, end-4)
//! ```
//! All integers and floats little-endian. Files are written to `<name>.tmp`, synced, then renamed
//! (and the directory synced), so a reader only ever sees complete files or leftover `.tmp` files.
//!
//! Version 1 had no `clean` column, version 2 no `intrinsic` column. An intact file of another version is reported as such
//! ([`ReplayError::UnsupportedFormat`](super::ReplayError::UnsupportedFormat)), never read with
//! this layout; the checksum, always the last 4 bytes, tells an intact old file from a damaged one.

use std::path::{Path, PathBuf};

use super::episode::{Columns, StoredEpisode};
use super::{ReplayError, ReplaySpec};

const MAGIC: &[u8; 8] = b"CDEEPIS\0";
/// The version written, and the only one read.
pub(crate) const FORMAT_VERSION: u32 = 3;
const HEADER_BYTES: usize = 44;
const CHECKSUM_BYTES: usize = 4;
const FLAG_TERMINATED: u32 = 1;
/// Suffix of a file that is still being written (or was, when the process died).
pub(crate) const TEMP_SUFFIX: &str = crate::fsutil::TEMP_SUFFIX;

/// `episode_{index:06}_{num_steps}.bin`: the length in the name lets a restart count
/// transitions without opening the file (as DrQ-v2's `{time}_{index}_{length}.npz`).
pub(crate) fn file_name(index: u64, num_steps: usize) -> String {
    format!("episode_{index:06}_{num_steps}.bin")
}

/// What a file name in the replay directory is.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum FileKind {
    /// A committed episode file.
    Episode { index: u64, num_steps: usize },
    /// A `.tmp` left by an interrupted write.
    Unfinished { index: Option<u64> },
    /// Starts like an episode file but does not parse.
    Malformed,
    /// Something else; not ours.
    Foreign,
}

pub(crate) fn classify(name: &str) -> FileKind {
    let Some(rest) = name.strip_prefix("episode_") else {
        return FileKind::Foreign;
    };
    if let Some(stem) = rest.strip_suffix(TEMP_SUFFIX) {
        let index = stem.split('_').next().and_then(|s| s.parse().ok());
        return FileKind::Unfinished { index };
    }
    let parsed = rest.strip_suffix(".bin").and_then(|stem| {
        let (index, steps) = stem.split_once('_')?;
        Some((index.parse().ok()?, steps.parse().ok()?))
    });
    match parsed {
        Some((index, num_steps)) => FileKind::Episode { index, num_steps },
        None => FileKind::Malformed,
    }
}

fn push_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for value in values {
        out.extend_from_slice(&value.to_le_bytes());
    }
}

/// The file's bytes for `episode`.
pub(crate) fn encode(episode: &StoredEpisode) -> Vec<u8> {
    let spec = &episode.spec;
    let columns = &episode.columns;
    let total = HEADER_BYTES + spec.episode_payload_bytes(episode.num_steps) + CHECKSUM_BYTES;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(MAGIC);
    for value in [
        FORMAT_VERSION,
        spec.height,
        spec.width,
        spec.num_concepts as u32,
        spec.action_dim as u32,
        episode.num_steps as u32,
        if episode.terminated { FLAG_TERMINATED } else { 0 },
    ] {
        out.extend_from_slice(&value.to_le_bytes());
    }
    out.extend_from_slice(&episode.index.to_le_bytes());
    out.extend_from_slice(&columns.frames);
    out.extend_from_slice(&columns.masks);
    for count in &columns.clean_counts {
        out.extend_from_slice(&count.to_le_bytes());
    }
    push_f32s(&mut out, &columns.ee_pos);
    push_f32s(&mut out, &columns.actions);
    push_f32s(&mut out, &columns.rewards);
    push_f32s(&mut out, &columns.intrinsic_rewards);
    push_f32s(&mut out, &columns.discounts);
    let checksum = crc32(&out);
    out.extend_from_slice(&checksum.to_le_bytes());
    debug_assert_eq!(out.len(), total);
    out
}

/// Why a file could not be read back.
#[derive(Debug)]
pub(crate) enum DecodeError {
    /// Damaged: truncated, bad checksum, not an episode file. The file is skipped.
    Corrupt(String),
    /// Intact but recorded with other frame sizes, concepts or action size than the buffer's spec.
    Incompatible(String),
    /// Intact (its checksum holds) but in another version of the format.
    UnsupportedVersion(u32),
}

fn read_u32(bytes: &[u8], offset: usize) -> u32 {
    u32::from_le_bytes(bytes[offset..offset + 4].try_into().expect("4 bytes"))
}

fn read_f32s(bytes: &[u8], count: usize, cursor: &mut usize) -> Vec<f32> {
    let slice = &bytes[*cursor..*cursor + 4 * count];
    *cursor += 4 * count;
    slice.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect()
}

/// Parses and checks a file's bytes; `expected` is what its name announces.
pub(crate) fn decode(
    bytes: &[u8],
    spec: &ReplaySpec,
    expected_index: u64,
    expected_steps: usize,
) -> Result<StoredEpisode, DecodeError> {
    let corrupt = |reason: String| Err(DecodeError::Corrupt(reason));
    if bytes.len() < HEADER_BYTES + CHECKSUM_BYTES {
        return corrupt(format!("truncated: {} bytes, shorter than the header", bytes.len()));
    }
    if &bytes[..8] != MAGIC {
        return corrupt("not a CDE episode file (bad magic bytes)".to_owned());
    }
    let version = read_u32(bytes, 8);
    if version != FORMAT_VERSION {
        // Every version ends with the CRC of the rest, so an intact file of another version is
        // told apart from a damaged header without knowing its layout.
        let (body, checksum) = bytes.split_at(bytes.len() - CHECKSUM_BYTES);
        if crc32(body) == u32::from_le_bytes(checksum.try_into().expect("4 bytes")) {
            return Err(DecodeError::UnsupportedVersion(version));
        }
        return corrupt(format!("checksum mismatch, and its header states format version {version} (this build reads {FORMAT_VERSION})"));
    }
    let height = read_u32(bytes, 12);
    let width = read_u32(bytes, 16);
    let num_concepts = read_u32(bytes, 20) as usize;
    let action_dim = read_u32(bytes, 24) as usize;
    let num_steps = read_u32(bytes, 28) as usize;
    let flags = read_u32(bytes, 32);
    let index = u64::from_le_bytes(bytes[36..44].try_into().expect("8 bytes"));

    // The checksum covers the header, so check it before trusting any size the header states.
    let (body, checksum) = bytes.split_at(bytes.len() - CHECKSUM_BYTES);
    let stored = u32::from_le_bytes(checksum.try_into().expect("4 bytes"));
    let file_spec = ReplaySpec { height, width, num_concepts, action_dim, ..spec.clone() };
    let expected_len = file_spec
        .checked_episode_payload_bytes(num_steps)
        .map(|payload| HEADER_BYTES + payload + CHECKSUM_BYTES);
    if expected_len != Some(bytes.len()) {
        let announced = expected_len.map_or("an impossible size".to_owned(), |n| format!("{n} bytes"));
        return corrupt(format!("truncated or padded: {} bytes, its header announces {announced}", bytes.len()));
    }
    let computed = crc32(body);
    if computed != stored {
        return corrupt(format!("checksum mismatch (stored {stored:08x}, computed {computed:08x})"));
    }
    if (index, num_steps) != (expected_index, expected_steps) {
        return corrupt(format!(
            "its name says episode {expected_index} with {expected_steps} steps, its header says \
             episode {index} with {num_steps} steps"
        ));
    }
    if flags & !FLAG_TERMINATED != 0 {
        return corrupt(format!("unknown header flags {flags:#x}"));
    }
    if (height, width, num_concepts, action_dim)
        != (spec.height, spec.width, spec.num_concepts, spec.action_dim)
    {
        return Err(DecodeError::Incompatible(format!(
            "recorded with {width}x{height} frames, {num_concepts} concepts and {action_dim}-d \
             actions; the buffer expects {}x{}, {} and {}",
            spec.width, spec.height, spec.num_concepts, spec.action_dim
        )));
    }

    let frames_len = (num_steps + 1) * spec.frame_bytes();
    let masks_len = (num_steps + 1) * spec.num_concepts * spec.packed_mask_bytes();
    let mut cursor = HEADER_BYTES;
    let frames = body[cursor..cursor + frames_len].to_vec();
    cursor += frames_len;
    let masks = body[cursor..cursor + masks_len].to_vec();
    cursor += masks_len;
    let clean_len = (num_steps + 1) * num_concepts;
    let clean_counts: Vec<u32> = body[cursor..cursor + 4 * clean_len]
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
        .collect();
    cursor += 4 * clean_len;
    let ee_pos = read_f32s(body, 3 * (num_steps + 1), &mut cursor);
    let actions = read_f32s(body, action_dim * (num_steps + 1), &mut cursor);
    let rewards = read_f32s(body, num_steps + 1, &mut cursor);
    let intrinsic_rewards = read_f32s(body, num_steps + 1, &mut cursor);
    let discounts = read_f32s(body, num_steps + 1, &mut cursor);
    debug_assert_eq!(cursor, body.len());
    Ok(StoredEpisode {
        index,
        num_steps,
        terminated: flags & FLAG_TERMINATED != 0,
        spec: spec.clone(),
        columns: Columns { frames, masks, clean_counts, ee_pos, actions, rewards, intrinsic_rewards, discounts },
    })
}

/// Writes `bytes` to `dir/name` atomically ([`crate::write_atomic`]: `name.tmp`, fsync, rename,
/// fsync of the directory).
pub(crate) fn write_atomically(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf, ReplayError> {
    let path = dir.join(name);
    crate::write_atomic(&path, bytes).map_err(|source| ReplayError::Io { path: path.clone(), source })?;
    Ok(path)
}

/// CRC-32 (IEEE 802.3, the zlib/PNG polynomial; `crc32fast`).
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time CRC-32, the definition the table version must agree with.
    fn crc32_bitwise(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &byte in bytes {
            crc ^= byte as u32;
            for _ in 0..8 {
                crc = if crc & 1 == 1 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }

    #[test]
    fn crc32_check_value() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
        assert_eq!(crc32(b""), 0);
    }

    proptest::proptest! {
        #[test]
        fn crc32_matches_the_bitwise_definition(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..100)) {
            proptest::prop_assert_eq!(crc32(&bytes), crc32_bitwise(&bytes));
        }
    }

    #[test]
    fn file_names_classify() {
        assert_eq!(file_name(7, 280), "episode_000007_280.bin");
        assert_eq!(classify("episode_000007_280.bin"), FileKind::Episode { index: 7, num_steps: 280 });
        assert_eq!(classify("episode_1234567_3.bin"), FileKind::Episode { index: 1_234_567, num_steps: 3 });
        assert_eq!(classify("episode_000007_280.bin.tmp"), FileKind::Unfinished { index: Some(7) });
        assert_eq!(classify("episode_x_280.bin"), FileKind::Malformed);
        assert_eq!(classify("episode_000007.bin"), FileKind::Malformed);
        assert_eq!(classify("notes.txt"), FileKind::Foreign);
    }
}
