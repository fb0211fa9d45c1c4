//! Crash safety: episode files as they are written, restored, damaged and evicted.

use std::fs;
use std::path::{Path, PathBuf};

use cde_core::{REPLAY_DIR_NAME, ReplayBuffer, ReplayError, ReplaySpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::fixtures::{self, add_episode, capture_warnings};

fn episode_files(run_dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(run_dir.join(REPLAY_DIR_NAME))
        .unwrap()
        .map(|entry| entry.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    names
}

fn file_path(run_dir: &Path, name: &str) -> PathBuf {
    run_dir.join(REPLAY_DIR_NAME).join(name)
}

/// A persisted buffer with episodes of 5, 7 and 6 steps (the second ends on a terminal).
fn persisted(run_dir: &Path, spec: &ReplaySpec) -> ReplayBuffer {
    let (mut buffer, report) = ReplayBuffer::open(spec.clone(), run_dir).unwrap();
    assert_eq!(report, Default::default(), "a fresh run directory holds nothing");
    for (episode, steps) in [(0, 5), (1, 7), (2, 6)] {
        add_episode(&mut buffer, episode, steps, episode == 1);
    }
    buffer
}

#[test]
fn each_episode_is_on_disk_as_soon_as_it_finishes() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    let (mut buffer, _) = ReplayBuffer::open(spec, run.path()).unwrap();
    assert_eq!(episode_files(run.path()), Vec::<String>::new());
    add_episode(&mut buffer, 0, 5, false);
    assert_eq!(episode_files(run.path()), ["episode_000000_5.bin"]);
    add_episode(&mut buffer, 1, 12, true);
    assert_eq!(episode_files(run.path()), ["episode_000000_5.bin", "episode_000001_12.bin"]);
    assert_eq!(buffer.dir(), Some(run.path().join(REPLAY_DIR_NAME).as_path()));
}

#[test]
fn disk_round_trip_is_byte_identical() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(2, 3, 1_000);
    let original = persisted(run.path(), &spec);
    let (restored, report) = ReplayBuffer::load(spec, run.path()).unwrap();
    assert_eq!((report.loaded_episodes, report.loaded_transitions), (3, 18));
    assert!(report.skipped.is_empty() && report.evicted_episodes == 0, "{report:?}");

    assert_eq!(restored.num_transitions(), original.num_transitions());
    assert!(original.episodes().eq(restored.episodes()), "restored episodes equal the originals");
    for episode in restored.episodes() {
        let name = format!("episode_{:06}_{}.bin", episode.index(), episode.num_steps());
        let on_disk = fs::read(file_path(run.path(), &name)).unwrap();
        assert_eq!(on_disk, ReplayBuffer::episode_file_bytes(episode), "{name} re-encodes to the same bytes");
    }
    assert!(restored.episodes().nth(1).unwrap().is_terminated());
    assert_eq!(restored.episodes().nth(2).unwrap().frame(6), fixtures::frame(2, 6));

    let a = original.sample(64, true, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    let b = restored.sample(64, true, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    assert_eq!(a, b, "a restored buffer samples exactly what the original did");
}

#[test]
fn a_resumed_run_continues_the_episode_numbering() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &spec));
    let (mut resumed, _) = ReplayBuffer::open(spec, run.path()).unwrap();
    add_episode(&mut resumed, 3, 4, false);
    assert_eq!(resumed.episodes().last().unwrap().index(), 3);
    assert_eq!(episode_files(run.path()).last().unwrap(), "episode_000003_4.bin");
    assert_eq!(resumed.num_episodes(), 4);
}

#[test]
fn a_file_cut_in_half_is_skipped_and_reported() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &spec));
    let victim = file_path(run.path(), "episode_000001_7.bin");
    let bytes = fs::read(&victim).unwrap();
    fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();

    let (result, warnings) = capture_warnings(|| ReplayBuffer::load(spec.clone(), run.path()));
    let (buffer, report) = result.unwrap();
    assert_eq!(report.skipped.len(), 1, "{report:?}");
    assert_eq!(report.skipped[0].path, victim);
    assert!(report.skipped[0].reason.contains("truncated"), "{}", report.skipped[0].reason);
    assert_eq!(buffer.episodes().map(|e| e.index()).collect::<Vec<_>>(), [0, 2]);
    assert_eq!(buffer.num_transitions(), 11);
    let victim_text = victim.display().to_string();
    assert!(
        warnings.iter().any(|w| w.starts_with("WARN") && w.contains(&victim_text) && w.contains("truncated")),
        "no warning names {victim_text}: {warnings:?}"
    );
    // The damaged file stays for inspection, and a new episode does not overwrite it.
    assert!(victim.exists());
    let (mut resumed, _) = ReplayBuffer::open(spec, run.path()).unwrap();
    add_episode(&mut resumed, 3, 4, false);
    assert_eq!(resumed.episodes().last().unwrap().index(), 3);
}

#[test]
fn a_flipped_byte_fails_the_checksum() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &spec));
    let victim = file_path(run.path(), "episode_000002_6.bin");
    let mut bytes = fs::read(&victim).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    fs::write(&victim, &bytes).unwrap();
    let (buffer, report) = ReplayBuffer::load(spec, run.path()).unwrap();
    assert_eq!(report.skipped.len(), 1);
    assert!(report.skipped[0].reason.contains("checksum mismatch"), "{}", report.skipped[0].reason);
    assert_eq!(buffer.num_episodes(), 2);
}

#[test]
fn damaged_names_headers_and_leftover_temporaries_are_reported() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &spec));
    let dir = run.path().join(REPLAY_DIR_NAME);
    // A write that died before its rename.
    let temporary = dir.join("episode_000003_9.bin.tmp");
    fs::write(&temporary, b"half an episode").unwrap();
    // A file renamed by hand: its name no longer matches its header.
    fs::copy(dir.join("episode_000000_5.bin"), dir.join("episode_000010_5.bin")).unwrap();
    // Not an episode file at all, and a name that is not ours.
    fs::write(dir.join("episode_000011_2.bin"), vec![0u8; 300]).unwrap();
    fs::write(dir.join("episode_notes.bin"), b"x").unwrap();
    fs::write(dir.join("README.txt"), b"ignored").unwrap();

    let (buffer, report) = ReplayBuffer::load(spec.clone(), run.path()).unwrap();
    let reasons: Vec<(String, &str)> = report
        .skipped
        .iter()
        .map(|s| (s.path.file_name().unwrap().to_string_lossy().into_owned(), s.reason.as_str()))
        .collect();
    let find = |name: &str| reasons.iter().find(|(n, _)| n == name).map(|(_, r)| *r).unwrap_or("");
    assert!(find("episode_000003_9.bin.tmp").contains("unfinished write"), "{reasons:?}");
    assert!(find("episode_000010_5.bin").contains("its name says episode 10"), "{reasons:?}");
    assert!(find("episode_000011_2.bin").contains("bad magic"), "{reasons:?}");
    assert!(find("episode_notes.bin").contains("name does not read"), "{reasons:?}");
    assert_eq!(report.skipped.len(), 4, "{reasons:?}");
    assert_eq!(buffer.num_episodes(), 3);
    assert!(!temporary.exists(), "an unfinished write is removed once reported");
    // The numbering continues past every name seen, damaged or not.
    let (mut resumed, _) = ReplayBuffer::open(spec, run.path()).unwrap();
    add_episode(&mut resumed, 12, 3, false);
    assert_eq!(resumed.episodes().last().unwrap().index(), 12);
}

#[test]
fn loading_keeps_the_newest_episodes_within_capacity() {
    let run = tempfile::tempdir().unwrap();
    let big = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &big)); // 5, 7 and 6 steps
    let small = ReplaySpec { capacity_transitions: 13, ..big };
    let (buffer, report) = ReplayBuffer::load(small, run.path()).unwrap();
    assert_eq!(buffer.episodes().map(|e| e.index()).collect::<Vec<_>>(), [1, 2]);
    assert_eq!((report.loaded_episodes, report.evicted_episodes), (2, 1));
    assert_eq!(episode_files(run.path()), ["episode_000001_7.bin", "episode_000002_6.bin"]);
}

#[test]
fn eviction_during_a_run_deletes_the_evicted_files() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 20);
    let (mut buffer, _) = ReplayBuffer::open(spec.clone(), run.path()).unwrap();
    for episode in 0..4 {
        add_episode(&mut buffer, episode, 8, false);
    }
    assert_eq!(episode_files(run.path()), ["episode_000002_8.bin", "episode_000003_8.bin"]);
    let (restored, _) = ReplayBuffer::load(spec, run.path()).unwrap();
    assert!(buffer.episodes().eq(restored.episodes()));
}

#[test]
fn a_run_directory_of_another_configuration_is_an_error() {
    let run = tempfile::tempdir().unwrap();
    drop(persisted(run.path(), &fixtures::spec(1, 3, 1_000)));
    let err = ReplayBuffer::load(fixtures::spec(2, 3, 1_000), run.path()).unwrap_err();
    assert!(matches!(err, ReplayError::IncompatibleEpisode { .. }), "{err}");
    assert!(err.to_string().contains("1 concepts") && err.to_string().contains("expects"), "{err}");
    let empty = tempfile::tempdir().unwrap();
    let err = ReplayBuffer::load(fixtures::spec(1, 3, 1_000), empty.path()).unwrap_err();
    assert!(matches!(err, ReplayError::MissingDir { .. }), "{err}");
}

#[test]
fn clean_counts_round_trip_through_the_file_and_come_back_in_batches() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(2, 3, 1_000);
    let original = persisted(run.path(), &spec);
    let (restored, _) = ReplayBuffer::load(spec.clone(), run.path()).unwrap();
    for episode in restored.episodes() {
        for t in 0..=episode.num_steps() {
            assert_eq!(episode.clean_counts(t), fixtures::clean_counts(episode.index(), t, 2), "episode {} step {t}", episode.index());
        }
    }
    assert!(original.episodes().eq(restored.episodes()));

    // Each sample carries the clean counts of its stacks' newest frames: idx - 1 and idx + n - 1.
    let batch = restored.sample(64, true, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
    assert_eq!((batch.obs_clean_counts.len(), batch.next_obs_clean_counts.len()), (64 * 2, 64 * 2));
    for b in 0..64 {
        let action = &batch.action[b * fixtures::ACTION_DIM..(b + 1) * fixtures::ACTION_DIM];
        let (episode, idx) = (action[0] as u64, action[1] as usize);
        assert_eq!(batch.obs_clean_counts[2 * b..2 * b + 2], fixtures::clean_counts(episode, idx - 1, 2)[..]);
        assert_eq!(batch.next_obs_clean_counts[2 * b..2 * b + 2], fixtures::clean_counts(episode, idx + spec.nstep - 1, 2)[..]);
    }
}

/// Bit-at-a-time CRC-32 (IEEE), to forge files of another format version.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// `bytes` of a format 3 file, rewritten as format 2 wrote it: no intrinsic rewards (the column
/// between the env's rewards and the discounts).
fn as_format_2(bytes: &[u8], num_steps: usize) -> Vec<u8> {
    let body = &bytes[..bytes.len() - 4];
    let column = 4 * (num_steps + 1);
    let discounts_start = body.len() - column;
    let intrinsic_start = discounts_start - column;
    let mut old = body[..intrinsic_start].to_vec();
    old[8..12].copy_from_slice(&2u32.to_le_bytes());
    old.extend_from_slice(&body[discounts_start..]);
    let checksum = crc32(&old);
    old.extend_from_slice(&checksum.to_le_bytes());
    old
}

#[test]
fn a_file_of_the_previous_format_is_reported_not_misread() {
    let run = tempfile::tempdir().unwrap();
    let spec = fixtures::spec(1, 3, 1_000);
    drop(persisted(run.path(), &spec));
    let victim = file_path(run.path(), "episode_000001_7.bin");
    let current = fs::read(&victim).unwrap();
    assert_eq!(crc32(&current[..current.len() - 4]).to_le_bytes(), current[current.len() - 4..], "the test's CRC is the file's");
    let old = as_format_2(&current, 7);
    fs::write(&victim, &old).unwrap();
    let err = ReplayBuffer::load(spec.clone(), run.path()).unwrap_err();
    assert!(matches!(err, ReplayError::UnsupportedFormat { version: 2, supported: 3, .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains("episode_000001_7.bin") && message.contains("version 2") && message.contains("intrinsic"), "{message}");

    // A damaged file whose version field reads 2 is damage, skipped like any other.
    let mut damaged = old;
    let middle = damaged.len() / 2;
    damaged[middle] ^= 0x01;
    fs::write(&victim, &damaged).unwrap();
    let (buffer, report) = ReplayBuffer::load(spec, run.path()).unwrap();
    assert_eq!(report.skipped.len(), 1, "{report:?}");
    assert!(report.skipped[0].reason.contains("checksum mismatch"), "{}", report.skipped[0].reason);
    assert_eq!(buffer.num_episodes(), 2);
}
