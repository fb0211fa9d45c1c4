//! Small, deterministic episodes whose every value says where it came from.

use cde_core::{EpisodeBuilder, FrameRecord, Image, Mask, ReplayBuffer, ReplaySpec};

pub const SIZE: u32 = 12;
pub const ACTION_DIM: usize = 2;

pub fn spec(num_concepts: usize, nstep: usize, capacity_transitions: usize) -> ReplaySpec {
    install_capture();
    ReplaySpec {
        height: SIZE,
        width: SIZE,
        num_concepts,
        action_dim: ACTION_DIM,
        frame_stack: 3,
        nstep,
        discount: 0.99,
        capacity_transitions,
    }
}

/// Frame `t` of episode `episode`: every pixel differs from its neighbours and from other frames,
/// so any misplaced crop or wrong frame shows.
pub fn frame(episode: u64, t: usize) -> Image {
    let mut image = Image::new(SIZE, SIZE, 3);
    for y in 0..SIZE {
        for x in 0..SIZE {
            let base = x as u64 * 7 + y as u64 * 19 + t as u64 * 31 + episode * 57;
            let pixel = image.pixel_mut(x, y);
            for (channel, value) in pixel.iter_mut().enumerate() {
                *value = ((base + channel as u64 * 101) % 256) as u8;
            }
        }
    }
    image
}

/// The given mask of concept `concept` for an RGB frame: a pixelwise function of the frame, so a
/// sampled mask must equal the same function of the sampled (shifted) frame.
pub fn mask_of(rgb: &Image, concept: usize) -> Mask {
    Mask::from_fn(rgb.width(), rgb.height(), |x, y| (rgb.pixel(x, y)[concept % 3] >> concept) & 1 == 1)
}

pub fn masks_of(rgb: &Image, num_concepts: usize) -> Vec<Mask> {
    (0..num_concepts).map(|c| mask_of(rgb, c)).collect()
}

/// The clean (ground-truth) pixel count of `concept` at frame `t`: unrelated to the given mask
/// (as with noisy masks), distinct per frame, and within the 144 pixels of a frame.
pub fn clean_count(episode: u64, t: usize, concept: usize) -> u32 {
    ((episode as usize * 37 + t * 11 + concept * 5) % (SIZE * SIZE) as usize) as u32
}

pub fn clean_counts(episode: u64, t: usize, num_concepts: usize) -> Vec<u32> {
    (0..num_concepts).map(|c| clean_count(episode, t, c)).collect()
}

/// The action of step `t`: `[episode, t]`, so a sample's action tells its `idx`.
pub fn action(episode: u64, t: usize) -> [f32; ACTION_DIM] {
    [episode as f32, t as f32]
}

/// The end-effector position at frame `t`: `[episode, t, -1]`.
pub fn ee_pos(episode: u64, t: usize) -> [f32; 3] {
    [episode as f32, t as f32, -1.0]
}

/// Builds episode `episode` with the given rewards (one per step); `terminated` marks the last.
pub fn build_episode(buffer: &ReplayBuffer, episode: u64, rewards: &[f32], terminated: bool) -> EpisodeBuilder {
    let concepts = buffer.spec().num_concepts;
    let first = frame(episode, 0);
    let first_masks = masks_of(&first, concepts);
    let first_counts = clean_counts(episode, 0, concepts);
    let first_record = FrameRecord::new(&first, &first_masks, ee_pos(episode, 0)).with_clean_counts(&first_counts);
    let mut builder = buffer.start_episode(first_record).unwrap();
    for (i, &reward) in rewards.iter().enumerate() {
        let t = i + 1;
        let next = frame(episode, t);
        let next_masks = masks_of(&next, concepts);
        let next_counts = clean_counts(episode, t, concepts);
        let record = FrameRecord::new(&next, &next_masks, ee_pos(episode, t)).with_clean_counts(&next_counts);
        let is_last = t == rewards.len();
        builder.push(&action(episode, t), reward, terminated && is_last, record).unwrap();
    }
    builder
}

/// Adds an episode of `steps` steps with reward `t` at step `t`.
pub fn add_episode(buffer: &mut ReplayBuffer, episode: u64, steps: usize, terminated: bool) {
    let rewards: Vec<f32> = (1..=steps).map(|t| t as f32).collect();
    let builder = build_episode(buffer, episode, &rewards, terminated);
    buffer.finish_episode(builder).unwrap();
}

/// Collects the `tracing` events (level and fields) that `f` emits on this thread.
pub fn capture_warnings<T>(f: impl FnOnce() -> T) -> (T, Vec<String>) {
    install_capture();
    EVENTS.with(|events| events.borrow_mut().clear());
    let result = f();
    (result, EVENTS.with(|events| events.take()))
}

thread_local! {
    static EVENTS: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Installs the capturing subscriber as the global default, once. Every test calls it (through
/// [`spec`]) before any event can fire: `tracing` caches a callsite's interest the first time it
/// is hit, so a subscriber installed later, or scoped to one thread, could miss events.
fn install_capture() {
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    INSTALLED.call_once(|| {
        tracing::subscriber::set_global_default(Capture).expect("no other global subscriber in this test binary");
    });
}

struct Capture;

struct Fields(String);

impl tracing::field::Visit for Fields {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        self.0.push_str(&format!(" {}={:?}", field.name(), value));
    }
}

impl tracing::Subscriber for Capture {
    fn enabled(&self, _: &tracing::Metadata<'_>) -> bool {
        true
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, event: &tracing::Event<'_>) {
        let mut fields = Fields(event.metadata().level().to_string());
        event.record(&mut fields);
        EVENTS.with(|events| events.borrow_mut().push(fields.0));
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}
