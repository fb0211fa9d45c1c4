//! Replay sampling: one DrQ-v2 minibatch of 256 n-step transitions (nstep 3, frame stack 3,
//! 84x84 RGB plus one concept mask per frame) from a buffer of 100k transitions in 280-step
//! episodes (the kitchen tasks' length), on one core.
//!
//! - `replay/sample_into_augmented/256`: the training path, random shift on, batch reused.
//! - `replay/sample_into_plain/256`: no shift (the crop's cost is the difference).
//! - `replay/sample_fresh_batch/256`: `sample`, allocating a new ~45 MB batch every call.
//! - `replay/copy_floor/256`: the same bytes moved with no crop, stacking or unpacking: the
//!   memory-bandwidth floor of this machine, for reading the three numbers above.
//! - `replay/finish_episode_to_disk/280`: what crash safety costs per finished episode (the
//!   collection loop pays it once per 280 env steps).
//!
//! Target: well under 10 ms per batch (a DrQ-v2 update on the CPU takes far longer). The memory
//! a buffer takes is printed before the timings: measured for the 100k buffer, computed for the
//! paper's 3e5-step run; set `CDE_BENCH_REPLAY_3E5=1` to also build the 3e5-transition buffer and
//! measure its resident memory (needs ~7 GiB free); that run should fit in 8 GiB.

use std::hint::black_box;

use cde_core::{Batch, FrameRecord, Image, Mask, ReplayBuffer, ReplaySpec};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const FRAME_SIZE: u32 = 84;
const EPISODE_STEPS: usize = 280;
const BUFFER_TRANSITIONS: usize = 100_000;
const PAPER_TRANSITIONS: usize = 300_000;
const BATCH_SIZE: usize = 256;
const GIB: f64 = (1u64 << 30) as f64;

fn spec(capacity_transitions: usize) -> ReplaySpec {
    ReplaySpec {
        height: FRAME_SIZE,
        width: FRAME_SIZE,
        num_concepts: 1,
        action_dim: 4,
        frame_stack: 3,
        nstep: 3,
        discount: 0.99,
        capacity_transitions,
    }
}

/// A buffer of `transitions` transitions in `EPISODE_STEPS`-step episodes of noise frames and
/// blob masks (a pool of distinct frames is reused so building stays fast).
fn filled_buffer(transitions: usize) -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let pool: Vec<(Image, Vec<Mask>)> = (0..16)
        .map(|i| {
            let data = (0..FRAME_SIZE * FRAME_SIZE * 3).map(|_| rng.random::<u8>()).collect();
            let rgb = Image::from_raw(FRAME_SIZE, FRAME_SIZE, 3, data).expect("sizes match");
            let (cx, cy) = (10 + 4 * i, 40);
            let mask = Mask::from_fn(FRAME_SIZE, FRAME_SIZE, |x, y| x.abs_diff(cx) < 8 && y.abs_diff(cy) < 6);
            (rgb, vec![mask])
        })
        .collect();
    let mut buffer = ReplayBuffer::new(spec(transitions.max(1))).expect("valid spec");
    let mut stored = 0;
    while stored < transitions {
        let steps = EPISODE_STEPS.min(transitions - stored);
        let (rgb, masks) = &pool[stored % pool.len()];
        let mut episode = buffer
            .start_episode(FrameRecord::new(rgb, masks, [0.0; 3]))
            .expect("frame matches the spec");
        for t in 1..=steps {
            let (rgb, masks) = &pool[(stored + t) % pool.len()];
            let action = [rng.random_range(-1.0..1.0), 0.0, 0.0, 1.0];
            let frame = FrameRecord::new(rgb, masks, [0.1, 0.2, t as f32 * 1e-3]);
            episode.push(&action, rng.random(), false, frame).expect("step matches the spec");
        }
        buffer.finish_episode(episode).expect("in-memory store cannot fail");
        stored += steps;
    }
    buffer
}

/// Resident memory of this process in bytes (Linux), for measuring a buffer's real footprint.
fn resident_bytes() -> Option<usize> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: usize = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

fn report_memory(label: &str, buffer: &ReplayBuffer, resident_before: Option<usize>) {
    let resident = resident_bytes().zip(resident_before).map(|(after, before)| after.saturating_sub(before));
    println!(
        "replay memory [{label}]: {} transitions in {} episodes, heap {:.3} GiB ({:.0} B/transition), \
         resident growth {}",
        buffer.num_transitions(),
        buffer.num_episodes(),
        buffer.memory_bytes() as f64 / GIB,
        buffer.memory_bytes() as f64 / buffer.num_transitions() as f64,
        resident.map_or("n/a".to_owned(), |bytes| format!("{:.3} GiB", bytes as f64 / GIB)),
    );
}

fn sampling(c: &mut Criterion) {
    let paper = spec(PAPER_TRANSITIONS);
    println!(
        "replay memory [computed]: {} B/step at 84x84 with 1 concept; a {PAPER_TRANSITIONS}-transition \
         buffer in {EPISODE_STEPS}-step episodes takes {:.3} GiB",
        paper.bytes_per_step(),
        paper.estimated_bytes(PAPER_TRANSITIONS, EPISODE_STEPS) as f64 / GIB,
    );
    if std::env::var_os("CDE_BENCH_REPLAY_3E5").is_some() {
        let before = resident_bytes();
        let full = filled_buffer(PAPER_TRANSITIONS);
        report_memory("3e5, measured", &full, before);
    }

    let before = resident_bytes();
    let buffer = filled_buffer(BUFFER_TRANSITIONS);
    report_memory("1e5, measured", &buffer, before);

    let mut group = c.benchmark_group("replay");
    group.throughput(Throughput::Elements(BATCH_SIZE as u64));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut batch = Batch::default();
    group.bench_function(format!("sample_into_augmented/{BATCH_SIZE}"), |b| {
        b.iter(|| {
            buffer.sample_into(&mut batch, BATCH_SIZE, true, &mut rng).expect("buffer is full");
            black_box(&batch);
        })
    });
    group.bench_function(format!("sample_into_plain/{BATCH_SIZE}"), |b| {
        b.iter(|| {
            buffer.sample_into(&mut batch, BATCH_SIZE, false, &mut rng).expect("buffer is full");
            black_box(&batch);
        })
    });
    group.bench_function(format!("sample_fresh_batch/{BATCH_SIZE}"), |b| {
        b.iter(|| black_box(buffer.sample(BATCH_SIZE, true, &mut rng).expect("buffer is full")))
    });
    // The floor any sampler must pay on this machine: the same bytes moved, with no cropping,
    // stacking or unpacking (whole stored frames copied from random places, masks just written).
    let episodes: Vec<_> = buffer.episodes().collect();
    group.bench_function(format!("copy_floor/{BATCH_SIZE}"), |b| {
        b.iter(|| {
            let frame_bytes = buffer.spec().frame_bytes();
            for (out, masks) in [(&mut batch.obs, &mut batch.obs_masks), (&mut batch.next_obs, &mut batch.next_obs_masks)] {
                for chunk in out.chunks_exact_mut(frame_bytes) {
                    let episode = episodes[rng.random_range(0..episodes.len())];
                    chunk.copy_from_slice(episode.frame_chw(rng.random_range(0..=episode.num_steps())));
                }
                masks.fill(rng.random());
            }
            black_box(&batch);
        })
    });
    group.finish();
}

/// The price of crash safety: storing a finished 280-step episode in a persisted buffer (encode,
/// CRC-32, write 6.2 MB to a temporary file, fsync, rename, fsync the folder, evict the oldest).
fn persisting(c: &mut Criterion) {
    let run_dir = std::env::temp_dir().join(format!("cde-bench-replay-{}", std::process::id()));
    let (mut buffer, _) = ReplayBuffer::open(spec(4 * EPISODE_STEPS), &run_dir).expect("temp dir is writable");
    let source = filled_buffer(EPISODE_STEPS);
    let stored = source.episodes().next().expect("one episode");
    let first = stored.frame(0);
    let first_masks = [stored.mask(0, 0)];
    let mut template = buffer
        .start_episode(FrameRecord::new(&first, &first_masks, stored.ee_pos(0)))
        .expect("frame matches the spec");
    for t in 1..=stored.num_steps() {
        let (rgb, masks) = (stored.frame(t), [stored.mask(t, 0)]);
        let record = FrameRecord::new(&rgb, &masks, stored.ee_pos(t));
        template.push(stored.action(t), stored.reward(t), false, record).expect("step matches the spec");
    }
    let mut group = c.benchmark_group("replay");
    group.throughput(Throughput::Elements(EPISODE_STEPS as u64));
    group.bench_function(format!("finish_episode_to_disk/{EPISODE_STEPS}"), |b| {
        b.iter_batched(
            || template.clone(),
            |episode| {
                buffer.finish_episode(episode).expect("disk write");
            },
            criterion::BatchSize::LargeInput,
        )
    });
    group.finish();
    drop(buffer);
    std::fs::remove_dir_all(&run_dir).expect("bench temp dir can be removed");
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = sampling, persisting
}
criterion_main!(benches);
