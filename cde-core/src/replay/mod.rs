//! The u8 replay buffer: per-episode storage, DrQ-v2's n-step sampling, crash-safe episode files.
//! [`ReplayBuffer`]'s docs describe the layout and the persistence rules.

mod batch;
mod episode;
mod file;

use std::collections::VecDeque;
use std::fs;
use std::path::{Path, PathBuf};

use rand::Rng;

pub use batch::{Batch, RANDOM_SHIFT_PAD, Shift, shift_plane};
pub use episode::{EpisodeBuilder, FrameRecord, StoredEpisode};

use episode::RGB_CHANNELS;
use file::{DecodeError, FileKind};

/// Name of the replay folder inside a run directory.
pub const REPLAY_DIR_NAME: &str = "replay";

/// Everything that can go wrong in the replay buffer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    /// A [`ReplaySpec`] field is out of range.
    #[error("replay spec field `{field}`: {message}")]
    InvalidSpec {
        /// The field's name.
        field: &'static str,
        /// The value and the valid range.
        message: String,
    },
    /// A frame or mask does not have the size the buffer was built for.
    #[error("{what} is {got} but the replay buffer stores {expected}")]
    FrameSize {
        /// `rgb frame` or `mask`.
        what: &'static str,
        /// The spec's size.
        expected: String,
        /// The size that was passed.
        got: String,
    },
    /// The number of given masks is not the buffer's number of concepts.
    #[error("got {got} masks per frame but the replay buffer stores {expected} (one per concept)")]
    MaskCount {
        /// Concepts in the spec.
        expected: usize,
        /// Masks passed.
        got: usize,
    },
    /// The number of clean (ground-truth) pixel counts is not the buffer's number of concepts.
    #[error("got {got} clean mask counts per frame but the replay buffer stores {expected} (one per concept)")]
    CleanCountLength {
        /// Concepts in the spec.
        expected: usize,
        /// Counts passed.
        got: usize,
    },
    /// A clean pixel count larger than the frame: it was not counted on a mask of this size.
    #[error("clean mask count of concept {concept} is {count}, more than the {pixels} pixels of a frame")]
    CleanCountTooLarge {
        /// Index of the concept.
        concept: usize,
        /// The count passed.
        count: u32,
        /// Pixels of one frame.
        pixels: usize,
    },
    /// An action with the wrong number of components.
    #[error("action has {got} components but the replay buffer stores {expected}")]
    ActionLength {
        /// The spec's action dimension.
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// A reward or action component that is NaN or infinite (it would poison the critic).
    #[error("{what} component {index} is {value}, which is not finite")]
    NonFinite {
        /// `reward`, `intrinsic reward` or `action`.
        what: &'static str,
        /// Index of the component (0 for the reward).
        index: usize,
        /// The value.
        value: f32,
    },
    /// A step was pushed after the episode's true terminal.
    #[error("episode already ended on a terminal after {steps} steps; finish it and start a new one")]
    PushAfterTerminal {
        /// Steps recorded before the terminal.
        steps: usize,
    },
    /// An episode with no step was finished (it holds no transition).
    #[error("an episode with no step cannot be stored; push at least one step before finishing it")]
    EmptyEpisode,
    /// An episode built for a buffer with different sizes was handed to this one.
    #[error("episode was built for {built_for:?}, this buffer is {buffer:?}")]
    SpecMismatch {
        /// The builder's spec.
        built_for: Box<ReplaySpec>,
        /// The buffer's spec.
        buffer: Box<ReplaySpec>,
    },
    /// `sample` asked for zero samples.
    #[error("batch_size must be >= 1")]
    EmptyBatch,
    /// No stored episode is long enough for an n-step sample.
    #[error(
        "nothing to sample: {episodes} episodes ({transitions} transitions) stored, none with at \
         least nstep = {nstep} steps; collect more before sampling"
    )]
    NothingToSample {
        /// Episodes stored.
        episodes: usize,
        /// Transitions stored.
        transitions: usize,
        /// The spec's nstep.
        nstep: usize,
    },
    /// `ReplayBuffer::load` was pointed at a run without a replay folder.
    #[error("{path} does not exist; use ReplayBuffer::open to start a new replay folder")]
    MissingDir {
        /// The replay folder that was expected.
        path: PathBuf,
    },
    /// An intact episode file recorded with other sizes than the buffer's spec: the run directory
    /// belongs to another configuration.
    #[error("{path}: {reason}; is this the right run directory?")]
    IncompatibleEpisode {
        /// The file.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
    /// An intact episode file in another version of the file format (version 1 files predate the
    /// clean mask counts, version 2 the collection-time intrinsic rewards): this build does not
    /// guess at its layout.
    #[error(
        "{path}: replay file format version {version}, but this build reads only version {supported} \
         (version 2 added the clean mask counts of the visibility gate, version 3 the intrinsic \
         reward of each step, computed at collection time as the paper's Algorithm 1 does); start \
         a new run directory, or resume this one with the build that wrote it"
    )]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// The version its header states.
        version: u32,
        /// The version this build reads and writes.
        supported: u32,
    },
    /// A file-system operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// Sizes and sampling parameters of a replay buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplaySpec {
    /// Frame height in pixels (84).
    pub height: u32,
    /// Frame width in pixels (84).
    pub width: u32,
    /// Given masks per frame: 0 for the RGB baseline, 1 for the paper's CDE runs.
    pub num_concepts: usize,
    /// Action components (4 for the CDE tasks).
    pub action_dim: usize,
    /// Frames per stacked observation (DrQ-v2: 3).
    pub frame_stack: usize,
    /// Steps of the n-step return (DrQ-v2: 3).
    pub nstep: usize,
    /// Per-step discount gamma of the n-step return (DrQ-v2: 0.99).
    pub discount: f32,
    /// Transitions kept; the oldest whole episodes are evicted beyond it (DrQ-v2: 1e6).
    pub capacity_transitions: usize,
}

/// The largest frame side the buffer accepts (the CDE frames are 84).
const MAX_FRAME_SIDE: u32 = 4096;

impl ReplaySpec {
    /// Checks every field; the error names the field and the valid range.
    pub fn validate(&self) -> Result<(), ReplayError> {
        let invalid = |field, message: String| Err(ReplayError::InvalidSpec { field, message });
        let min_side = RANDOM_SHIFT_PAD as u32 + 1;
        for (field, side) in [("height", self.height), ("width", self.width)] {
            if !(min_side..=MAX_FRAME_SIDE).contains(&side) {
                return invalid(field, format!("{side} px, must be in {min_side}..={MAX_FRAME_SIDE}"));
            }
        }
        if self.action_dim == 0 {
            return invalid("action_dim", "0, must be >= 1".to_owned());
        }
        if self.frame_stack == 0 {
            return invalid("frame_stack", "0, must be >= 1".to_owned());
        }
        if self.nstep == 0 {
            return invalid("nstep", "0, must be >= 1".to_owned());
        }
        if !(self.discount > 0.0 && self.discount <= 1.0) {
            return invalid("discount", format!("{}, must be in (0, 1]", self.discount));
        }
        if self.capacity_transitions == 0 {
            return invalid("capacity_transitions", "0, must be >= 1".to_owned());
        }
        Ok(())
    }

    /// Whether episodes of `other` can be stored here: same frame size, concepts and actions.
    pub fn same_layout(&self, other: &ReplaySpec) -> bool {
        (self.height, self.width, self.num_concepts, self.action_dim)
            == (other.height, other.width, other.num_concepts, other.action_dim)
    }

    /// Bytes of one CHW RGB frame.
    pub fn frame_bytes(&self) -> usize {
        RGB_CHANNELS * self.plane_len()
    }

    fn plane_len(&self) -> usize {
        self.height as usize * self.width as usize
    }

    fn mask_row_bytes(&self) -> usize {
        (self.width as usize).div_ceil(8)
    }

    /// Bytes of one stored (row-packed) mask: 924 for 84x84.
    pub fn packed_mask_bytes(&self) -> usize {
        self.height as usize * self.mask_row_bytes()
    }

    /// Bytes stored per frame: RGB, masks, clean mask counts, ee_pos, action, extrinsic and
    /// intrinsic reward and discount (22 136 for 84x84 with one concept and 4-d actions).
    pub fn bytes_per_step(&self) -> usize {
        self.frame_bytes()
            + self.num_concepts * (self.packed_mask_bytes() + 4)
            + 4 * (3 + self.action_dim + 3)
    }

    /// Memory the episode data of a full buffer takes, for episodes of `episode_steps` steps: each
    /// episode stores `episode_steps + 1` frames. Excludes the per-episode bookkeeping (a few
    /// hundred bytes each).
    pub fn estimated_bytes(&self, num_transitions: usize, episode_steps: usize) -> usize {
        let episodes = num_transitions.div_ceil(episode_steps.max(1));
        (num_transitions + episodes) * self.bytes_per_step()
    }

    fn episode_payload_bytes(&self, num_steps: usize) -> usize {
        self.checked_episode_payload_bytes(num_steps).expect("episode size overflows usize")
    }

    fn checked_episode_payload_bytes(&self, num_steps: usize) -> Option<usize> {
        let frames = num_steps.checked_add(1)?;
        let per_step = (self.frame_bytes())
            .checked_add(self.num_concepts.checked_mul(self.packed_mask_bytes().checked_add(4)?)?)?
            .checked_add(self.action_dim.checked_add(6)?.checked_mul(4)?)?;
        frames.checked_mul(per_step)
    }
}

/// A skipped file found while loading a replay folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkippedFile {
    /// The file.
    pub path: PathBuf,
    /// Why it was skipped.
    pub reason: String,
}

/// What [`ReplayBuffer::open`] / [`ReplayBuffer::load`] found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Episodes restored.
    pub loaded_episodes: usize,
    /// Transitions restored.
    pub loaded_transitions: usize,
    /// Intact older episodes beyond the capacity; evicted, so their files were deleted.
    pub evicted_episodes: usize,
    /// Damaged files (truncated, corrupt, unfinished writes): not loaded, each logged as a
    /// warning. Damaged episode files are left in place for inspection; `.tmp` leftovers of an
    /// interrupted write are deleted.
    pub skipped: Vec<SkippedFile>,
}

/// DrQ-v2's replay buffer on u8 frames.
///
/// **Layout.** Each finished episode is one [`StoredEpisode`] holding its `T + 1` frames once (CHW
/// u8; stacks are rebuilt when sampling, never stored), its given masks bit-packed by rows, the
/// pixel count of each concept's clean (ground-truth) mask (a u32 per concept, for the clean
/// visibility gate), and per-step `ee_pos`, action, the env's reward, the intrinsic reward computed
/// at collection time (paper, Algorithm 1) and discount, with step 0 the reset step as DrQ-v2's
/// `replay_buffer.py` stores it (zero action, rewards 0, discount 1). A step takes
/// [`ReplaySpec::bytes_per_step`] bytes: 22 136 at 84x84 with one concept.
///
/// **Sampling** follows DrQ-v2's `replay_buffer.py` exactly (see [`Batch`]); episodes shorter
/// than `nstep` are kept but never sampled, and, as in DrQ-v2, the last `nstep - 1` actions of an
/// episode only enter batches inside the n-step sums of earlier samples. The random shift
/// (`RandomShiftsAug`, `drqv2.py`) is an integer crop of the replicate-padded frame on the u8 data,
/// applied with the same offset to that sample's masks.
///
/// **Persistence.** With a run directory ([`ReplayBuffer::open`]), every finished episode is
/// written to `{run_dir}/replay/episode_{index:06}_{steps}.bin` (temporary name, fsync, rename)
/// the moment it is finished, and evicting an episode deletes its file, so the folder mirrors the
/// buffer. A killed run reopens the folder and loses at most the episodes still being collected.
///
/// ```
/// use cde_core::{FrameRecord, Image, Mask, ReplayBuffer, ReplaySpec};
/// use rand::SeedableRng;
///
/// let spec = ReplaySpec {
///     height: 16, width: 16, num_concepts: 1, action_dim: 4,
///     frame_stack: 3, nstep: 3, discount: 0.99, capacity_transitions: 1000,
/// };
/// let mut buffer = ReplayBuffer::new(spec)?;
/// let rgb = Image::new(16, 16, 3);
/// let masks = [Mask::new(16, 16)];
/// let mut episode = buffer.start_episode(FrameRecord::new(&rgb, &masks, [0.0; 3]))?;
/// for step in 0..10 {
///     let terminated = step == 9;
///     episode.push(&[0.1, 0.0, 0.0, 1.0], 1.0, terminated, FrameRecord::new(&rgb, &masks, [0.0; 3]))?;
/// }
/// buffer.finish_episode(episode)?;
///
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let batch = buffer.sample(8, true, &mut rng)?;
/// assert_eq!(batch.obs_shape(), [8, 9, 16, 16]);
/// # Ok::<(), cde_core::ReplayError>(())
/// ```
#[derive(Debug)]
pub struct ReplayBuffer {
    spec: ReplaySpec,
    episodes: VecDeque<StoredEpisode>,
    num_transitions: usize,
    /// Episodes with at least `nstep` steps (the others can never be sampled).
    num_sampleable: usize,
    next_episode_index: u64,
    dir: Option<PathBuf>,
}

impl ReplayBuffer {
    /// A buffer kept in memory only.
    pub fn new(spec: ReplaySpec) -> Result<ReplayBuffer, ReplayError> {
        spec.validate()?;
        Ok(ReplayBuffer {
            spec,
            episodes: VecDeque::new(),
            num_transitions: 0,
            num_sampleable: 0,
            next_episode_index: 0,
            dir: None,
        })
    }

    /// A buffer persisted to `{run_dir}/replay/`, which is created if needed; episodes already
    /// there (a resumed run) are restored as by [`ReplayBuffer::load`].
    pub fn open(spec: ReplaySpec, run_dir: impl AsRef<Path>) -> Result<(ReplayBuffer, LoadReport), ReplayError> {
        let dir = run_dir.as_ref().join(REPLAY_DIR_NAME);
        fs::create_dir_all(&dir).map_err(|source| ReplayError::Io { path: dir.clone(), source })?;
        Self::load(spec, run_dir)
    }

    /// Restores the buffer of a run from `{run_dir}/replay/`, which must exist, and keeps
    /// persisting to it.
    ///
    /// The newest episodes are loaded, up to the capacity (older intact ones are evicted and their
    /// files deleted, as eviction during the run would have). A truncated or corrupt file is
    /// skipped with a `tracing` warning naming it and listed in the report; loading goes on. An
    /// intact file recorded with other frame sizes, concepts or action size is an error, and so is
    /// an intact file in another version of the file format ([`ReplayError::UnsupportedFormat`]).
    pub fn load(spec: ReplaySpec, run_dir: impl AsRef<Path>) -> Result<(ReplayBuffer, LoadReport), ReplayError> {
        let dir = run_dir.as_ref().join(REPLAY_DIR_NAME);
        if !dir.is_dir() {
            return Err(ReplayError::MissingDir { path: dir });
        }
        let mut buffer = ReplayBuffer::new(spec)?;
        let mut report = LoadReport::default();
        let mut candidates = Vec::new();
        let mut max_index = None::<u64>;
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ReplayError::Io { path, source }
        };
        for entry in fs::read_dir(&dir).map_err(io(&dir))? {
            let path = entry.map_err(io(&dir))?.path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
            match file::classify(name) {
                FileKind::Episode { index, num_steps } => {
                    max_index = max_index.max(Some(index));
                    candidates.push((index, num_steps, path));
                }
                FileKind::Unfinished { index } => {
                    max_index = max_index.max(index);
                    let reason = "unfinished write left by an interrupted run (deleted)".to_owned();
                    skip(&mut report, path.clone(), reason);
                    fs::remove_file(&path).map_err(io(&path))?;
                }
                FileKind::Malformed => {
                    let reason = "name does not read episode_{index}_{steps}.bin".to_owned();
                    skip(&mut report, path, reason);
                }
                FileKind::Foreign => {}
            }
        }
        buffer.next_episode_index = max_index.map_or(0, |index| index + 1);

        // Newest first, stopping at the capacity exactly as live eviction would (the newest
        // episode is kept even if it alone exceeds the capacity).
        candidates.sort_by_key(|&(index, _, _)| std::cmp::Reverse(index));
        let mut kept = Vec::new();
        let mut kept_transitions = 0usize;
        let mut candidates = candidates.into_iter();
        for (index, num_steps, path) in candidates.by_ref() {
            if !kept.is_empty() && kept_transitions + num_steps > buffer.spec.capacity_transitions {
                report.evicted_episodes += 1;
                delete_evicted(&path)?;
                break;
            }
            let bytes = match fs::read(&path) {
                Ok(bytes) => bytes,
                Err(error) => {
                    skip(&mut report, path, format!("unreadable: {error}"));
                    continue;
                }
            };
            match file::decode(&bytes, &buffer.spec, index, num_steps) {
                Ok(episode) => {
                    kept_transitions += episode.num_steps;
                    kept.push(episode);
                }
                Err(DecodeError::Corrupt(reason)) => skip(&mut report, path, reason),
                Err(DecodeError::Incompatible(reason)) => {
                    return Err(ReplayError::IncompatibleEpisode { path, reason });
                }
                Err(DecodeError::UnsupportedVersion(version)) => {
                    return Err(ReplayError::UnsupportedFormat { path, version, supported: file::FORMAT_VERSION });
                }
            }
        }
        for (_, _, path) in candidates {
            report.evicted_episodes += 1;
            delete_evicted(&path)?;
        }
        report.loaded_episodes = kept.len();
        report.loaded_transitions = kept_transitions;
        for episode in kept.into_iter().rev() {
            buffer.insert(episode);
        }
        buffer.dir = Some(dir);
        Ok((buffer, report))
    }

    /// The buffer's sizes and sampling parameters.
    pub fn spec(&self) -> &ReplaySpec {
        &self.spec
    }

    /// Transitions stored (env steps; each episode's reset frame is not a transition).
    pub fn num_transitions(&self) -> usize {
        self.num_transitions
    }

    /// Episodes stored.
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// The stored episodes, oldest first.
    pub fn episodes(&self) -> impl ExactSizeIterator<Item = &StoredEpisode> {
        self.episodes.iter()
    }

    /// The replay folder episodes are written to, if persisted.
    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    /// Heap bytes held by the stored episodes (measured from their allocations).
    pub fn memory_bytes(&self) -> usize {
        self.episodes.iter().map(StoredEpisode::heap_bytes).sum::<usize>()
            + self.episodes.capacity() * std::mem::size_of::<StoredEpisode>()
    }

    /// Starts collecting an episode from its reset observation; see [`EpisodeBuilder`].
    pub fn start_episode(&self, first: FrameRecord<'_>) -> Result<EpisodeBuilder, ReplayError> {
        EpisodeBuilder::new(&self.spec, first)
    }

    /// Stores a finished episode (terminated or truncated), writes its file if the buffer is
    /// persisted, and evicts the oldest whole episodes beyond the capacity (deleting their files).
    ///
    /// If writing the file fails the error is returned, but the episode stays in memory.
    pub fn finish_episode(&mut self, episode: EpisodeBuilder) -> Result<&StoredEpisode, ReplayError> {
        if !episode.spec.same_layout(&self.spec) {
            return Err(ReplayError::SpecMismatch {
                built_for: Box::new(episode.spec),
                buffer: Box::new(self.spec.clone()),
            });
        }
        if episode.num_steps == 0 {
            return Err(ReplayError::EmptyEpisode);
        }
        let mut stored = episode.into_stored(self.next_episode_index);
        stored.spec = self.spec.clone();
        self.next_episode_index += 1;
        let written = match &self.dir {
            Some(dir) => {
                let name = file::file_name(stored.index, stored.num_steps);
                file::write_atomically(dir, &name, &file::encode(&stored)).map(|_| ())
            }
            None => Ok(()),
        };
        self.insert(stored);
        self.evict_beyond_capacity()?;
        written?;
        Ok(self.episodes.back().expect("the newest episode is never evicted"))
    }

    fn insert(&mut self, episode: StoredEpisode) {
        self.num_transitions += episode.num_steps;
        if episode.num_steps >= self.spec.nstep {
            self.num_sampleable += 1;
        }
        self.episodes.push_back(episode);
    }

    fn evict_beyond_capacity(&mut self) -> Result<(), ReplayError> {
        while self.num_transitions > self.spec.capacity_transitions && self.episodes.len() > 1 {
            let oldest = self.episodes.pop_front().expect("len > 1");
            self.num_transitions -= oldest.num_steps;
            if oldest.num_steps >= self.spec.nstep {
                self.num_sampleable -= 1;
            }
            if let Some(dir) = &self.dir {
                delete_evicted(&dir.join(file::file_name(oldest.index, oldest.num_steps)))?;
            }
        }
        Ok(())
    }

    /// The bytes of `episode`'s file, as [`ReplayBuffer::finish_episode`] writes them.
    pub fn episode_file_bytes(episode: &StoredEpisode) -> Vec<u8> {
        file::encode(episode)
    }

    /// Samples a batch of `batch_size` n-step transitions; `augment` applies DrQ-v2's random shift
    /// (independently to obs and next_obs; each sample's masks move with its frames).
    ///
    /// Deterministic for a given `rng` state. Per sample the draws are: episode, `idx`, then, if
    /// `augment`, `sx, sy` of obs and `sx, sy` of next_obs.
    pub fn sample(&self, batch_size: usize, augment: bool, rng: &mut impl Rng) -> Result<Batch, ReplayError> {
        let mut batch = Batch::default();
        self.sample_into(&mut batch, batch_size, augment, rng)?;
        Ok(batch)
    }

    /// [`ReplayBuffer::sample`] into an existing batch, reusing its allocations (the batch is
    /// ~45 MB at B = 256, so reuse saves the page faults of a fresh allocation every update).
    pub fn sample_into(
        &self,
        batch: &mut Batch,
        batch_size: usize,
        augment: bool,
        rng: &mut impl Rng,
    ) -> Result<(), ReplayError> {
        if batch_size == 0 {
            return Err(ReplayError::EmptyBatch);
        }
        if self.num_sampleable == 0 {
            return Err(ReplayError::NothingToSample {
                episodes: self.episodes.len(),
                transitions: self.num_transitions,
                nstep: self.spec.nstep,
            });
        }
        let spec = &self.spec;
        let (height, width) = (spec.height as usize, spec.width as usize);
        let (stack, concepts, action_dim, nstep) =
            (spec.frame_stack, spec.num_concepts, spec.action_dim, spec.nstep);
        batch.reshape(batch_size, stack, height, width, concepts, action_dim);

        let sampleable: Option<Vec<usize>> = (self.num_sampleable < self.episodes.len()).then(|| {
            (0..self.episodes.len()).filter(|&i| self.episodes[i].num_steps >= nstep).collect()
        });
        let plane = height * width;
        let stack_bytes = 3 * stack * plane;
        let stack_mask_bytes = stack * concepts * plane;
        // One unpacked mask plane, with room for the last row's spill (see `unpack_mask`).
        let mut scratch = vec![0u8; plane + 8];
        let max_shift = 2 * RANDOM_SHIFT_PAD;
        for b in 0..batch_size {
            let pick = rng.random_range(0..self.num_sampleable);
            let episode = &self.episodes[sampleable.as_ref().map_or(pick, |list| list[pick])];
            // algorithm: DrQ-v2 `_sample`, idx in [1, T - n + 1].
            let idx = rng.random_range(1..=episode.num_steps - nstep + 1);
            let mut draw_shift = || {
                if augment {
                    Shift { sx: rng.random_range(0..=max_shift), sy: rng.random_range(0..=max_shift) }
                } else {
                    Shift::IDENTITY
                }
            };
            let obs_shift = draw_shift();
            let next_shift = draw_shift();
            let frames = [(idx - 1, obs_shift), (idx + nstep - 1, next_shift)];
            let outputs = [
                (&mut batch.obs, &mut batch.obs_masks),
                (&mut batch.next_obs, &mut batch.next_obs_masks),
            ];
            for ((t, shift), (rgb_out, masks_out)) in frames.into_iter().zip(outputs) {
                let rgb_out = &mut rgb_out[b * stack_bytes..(b + 1) * stack_bytes];
                let masks_out = &mut masks_out[b * stack_mask_bytes..(b + 1) * stack_mask_bytes];
                self.write_stack(episode, t, shift, rgb_out, masks_out, &mut scratch);
            }
            // The clean and given counts of each stack's newest frame, of the unshifted frame: the
            // gate asks whether the object is in view, not how much of it the crop kept.
            let counts = b * concepts..(b + 1) * concepts;
            batch.obs_clean_counts[counts.clone()].copy_from_slice(episode.clean_counts(idx - 1));
            batch.next_obs_clean_counts[counts.clone()].copy_from_slice(episode.clean_counts(idx + nstep - 1));
            for (out, count) in batch.obs_given_counts[counts.clone()].iter_mut().zip(episode.given_counts(idx - 1)) {
                *out = count;
            }
            for (out, count) in batch.next_obs_given_counts[counts].iter_mut().zip(episode.given_counts(idx + nstep - 1)) {
                *out = count;
            }

            // algorithm: DrQ-v2 n-step reward and discount, over r_env + r_int (kept apart).
            let (mut reward, mut intrinsic) = (0.0f32, 0.0f32);
            let mut discount = 1.0f32;
            for i in 0..nstep {
                reward += discount * episode.reward(idx + i);
                intrinsic += discount * episode.intrinsic_reward(idx + i);
                discount *= episode.discount(idx + i) * spec.discount;
            }
            batch.reward[b] = reward;
            batch.intrinsic_reward[b] = intrinsic;
            batch.discount[b] = discount;
            batch.action[b * action_dim..(b + 1) * action_dim].copy_from_slice(episode.action(idx));
            batch.ee_pos[3 * b..3 * b + 3].copy_from_slice(&episode.ee_pos(idx - 1));
        }
        Ok(())
    }

    /// Writes the frame stack after step `t` (frames `t - K + 1 ..= t`, the first frame repeated
    /// before the episode start, as [`FrameStack`](crate::FrameStack) builds it) and its masks.
    fn write_stack(
        &self,
        episode: &StoredEpisode,
        t: usize,
        shift: Shift,
        rgb_out: &mut [u8],
        masks_out: &mut [u8],
        scratch: &mut [u8],
    ) {
        let spec = &self.spec;
        let (height, width) = (spec.height as usize, spec.width as usize);
        let plane = height * width;
        let packed = spec.packed_mask_bytes();
        let row_bytes = spec.mask_row_bytes();
        let concepts = spec.num_concepts;
        let frame_ids = crate::frame_stack::stack_frame_indices(spec.frame_stack, t);
        for (k, frame) in frame_ids.enumerate() {
            let source = episode.frame_chw(frame);
            for channel in 0..RGB_CHANNELS {
                let out = &mut rgb_out[(k * RGB_CHANNELS + channel) * plane..][..plane];
                shift_plane(&source[channel * plane..(channel + 1) * plane], height, width, shift, out);
            }
            let masks = &episode.columns.masks[frame * concepts * packed..(frame + 1) * concepts * packed];
            for concept in 0..concepts {
                let out = &mut masks_out[(k * concepts + concept) * plane..][..plane];
                let source = &masks[concept * packed..(concept + 1) * packed];
                batch::unpack_mask(source, height, width, row_bytes, scratch);
                shift_plane(&scratch[..plane], height, width, shift, out);
            }
        }
    }
}

fn skip(report: &mut LoadReport, path: PathBuf, reason: String) {
    tracing::warn!(path = %path.display(), %reason, "skipping replay episode file");
    report.skipped.push(SkippedFile { path, reason });
}

fn delete_evicted(path: &Path) -> Result<(), ReplayError> {
    match fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(source) if source.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(ReplayError::Io { path: path.to_path_buf(), source }),
    }
}
