//! DrQ-v2 n-step sampling, frame stacks, the random shift and eviction, through the public API.

use std::collections::{BTreeMap, BTreeSet};

use cde_core::{
    Batch, FrameRecord, FrameStack, Image, Mask, RANDOM_SHIFT_PAD, ReplayBuffer, ReplayError, ReplaySpec, Shift,
    shift_plane,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::fixtures::{self, ACTION_DIM, SIZE, add_episode, build_episode, frame, masks_of};

const TOLERANCE: f32 = 1e-5;

/// `(episode, idx)` of sample `b`, read back from its action `[episode, idx]`.
fn origin(batch: &Batch, b: usize) -> (u64, usize) {
    let action = &batch.action[b * ACTION_DIM..(b + 1) * ACTION_DIM];
    (action[0] as u64, action[1] as usize)
}

fn plane_len() -> usize {
    (SIZE * SIZE) as usize
}

/// The CHW stack `FrameStack` holds after frame `t` of `episode`.
fn expected_stack(episode: u64, t: usize) -> Vec<u8> {
    let mut stack = FrameStack::new(3);
    stack.reset(frame(episode, 0));
    for step in 1..=t {
        stack.push(frame(episode, step));
    }
    stack.to_chw()
}

fn sample_stack(obs: &[u8], b: usize) -> &[u8] {
    let stack_bytes = 9 * plane_len();
    &obs[b * stack_bytes..(b + 1) * stack_bytes]
}

#[test]
fn n_step_reward_and_discount_match_hand_computed_values() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(0, 3, 1_000)).unwrap();
    // Episode 0: truncated after 5 steps, rewards 1..5.
    let truncated = build_episode(&buffer, 0, &[1.0, 2.0, 3.0, 4.0, 5.0], false);
    buffer.finish_episode(truncated).unwrap();
    // Episode 1: a true terminal at step 4, whose reward (10) still counts.
    let terminal = build_episode(&buffer, 1, &[1.0, 1.0, 1.0, 10.0], true);
    buffer.finish_episode(terminal).unwrap();

    // gamma = 0.99: gamma^2 = 0.9801, gamma^3 = 0.970299.
    let expected: BTreeMap<(u64, usize), (f32, f32)> = [
        ((0, 1), (1.0 + 0.99 * 2.0 + 0.9801 * 3.0, 0.970299)), // 5.9203
        ((0, 2), (2.0 + 0.99 * 3.0 + 0.9801 * 4.0, 0.970299)), // 8.8904
        ((0, 3), (3.0 + 0.99 * 4.0 + 0.9801 * 5.0, 0.970299)), // 11.8605
        ((1, 1), (1.0 + 0.99 + 0.9801, 0.970299)),             // window 1..=3: no terminal
        ((1, 2), (1.0 + 0.99 + 0.9801 * 10.0, 0.0)),           // window 2..=4 holds the terminal
    ]
    .into_iter()
    .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let batch = buffer.sample(400, false, &mut rng).unwrap();
    let mut seen = BTreeSet::new();
    for b in 0..batch.batch_size {
        let key = origin(&batch, b);
        let (reward, discount) = expected[&key];
        assert!((batch.reward[b] - reward).abs() < TOLERANCE, "{key:?}: {} vs {reward}", batch.reward[b]);
        assert!((batch.discount[b] - discount).abs() < TOLERANCE, "{key:?}: {}", batch.discount[b]);
        assert_eq!(&batch.ee_pos[3 * b..3 * b + 3], &fixtures::ee_pos(key.0, key.1 - 1));
        seen.insert(key);
    }
    assert_eq!(seen, expected.keys().copied().collect(), "every valid (episode, idx) is drawn");
}

/// Algorithm 1 stores `r_env_t + r_int_t` per step; the replay keeps the two apart and the n-step
/// return sums both with the same discounts.
#[test]
fn n_step_return_sums_the_env_and_the_intrinsic_rewards() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(0, 3, 1_000)).unwrap();
    let env = [1.0f32, 0.0, 2.0, 0.0, 5.0];
    let intrinsic = [0.25f32, 0.5, 0.125, 0.0, 0.375];
    let first = frame(0, 0);
    let mut episode = buffer.start_episode(FrameRecord::new(&first, &[], fixtures::ee_pos(0, 0))).unwrap();
    for t in 1..=env.len() {
        let next = frame(0, t);
        let record = FrameRecord::new(&next, &[], fixtures::ee_pos(0, t));
        let terminal = t == env.len();
        episode.push_with_intrinsic(&fixtures::action(0, t), env[t - 1], intrinsic[t - 1], terminal, record).unwrap();
    }
    let stored = buffer.finish_episode(episode).unwrap();
    assert_eq!((stored.reward(3), stored.intrinsic_reward(3)), (2.0, 0.125));
    assert_eq!((stored.reward(0), stored.intrinsic_reward(0)), (0.0, 0.0));

    let gamma = 0.99f64;
    let batch = buffer.sample(200, false, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let mut seen = BTreeSet::new();
    for b in 0..batch.batch_size {
        let (_, idx) = origin(&batch, b);
        let by_hand = |rewards: &[f32]| (0..3).map(|i| gamma.powi(i) * f64::from(rewards[idx + i as usize - 1])).sum::<f64>();
        let (env_sum, intrinsic_sum) = (by_hand(&env), by_hand(&intrinsic));
        assert!((f64::from(batch.reward[b]) - env_sum).abs() < 1e-5, "idx {idx}: {} vs {env_sum}", batch.reward[b]);
        assert!((f64::from(batch.intrinsic_reward[b]) - intrinsic_sum).abs() < 1e-5, "idx {idx}");
        let total = f64::from(batch.reward[b] + batch.intrinsic_reward[b]);
        let expected: f64 = (0..3).map(|i| gamma.powi(i) * f64::from(env[idx + i as usize - 1] + intrinsic[idx + i as usize - 1])).sum();
        assert!((total - expected).abs() < 1e-5, "idx {idx}: {total} vs {expected}");
        seen.insert(idx);
    }
    assert_eq!(seen.len(), 3, "idx 1..=3 all drawn");
    // A non-finite intrinsic reward is refused before anything is stored.
    let mut episode = buffer.start_episode(FrameRecord::new(&first, &[], [0.0; 3])).unwrap();
    let err = episode.push_with_intrinsic(&[0.0, 0.0], 0.0, f32::NAN, false, FrameRecord::new(&first, &[], [0.0; 3])).unwrap_err();
    assert!(matches!(err, ReplayError::NonFinite { what: "intrinsic reward", .. }), "{err}");
    assert_eq!(episode.num_steps(), 0);
}

/// The given gate counts the stored mask, as acting does: the count a batch reports is the
/// unshifted mask's for every shift, never the crop's.
#[test]
fn given_counts_are_the_unshifted_masks_for_every_shift() {
    let num_concepts = 2;
    let mut buffer = ReplayBuffer::new(fixtures::spec(num_concepts, 3, 10_000)).unwrap();
    for episode in 0..3 {
        add_episode(&mut buffer, episode, 8, false);
    }
    let plane = plane_len();
    let mut crop_differed = false;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let batch = buffer.sample(256, true, &mut rng).unwrap();
    for b in 0..batch.batch_size {
        let (episode, idx) = origin(&batch, b);
        for (t, counts, masks) in [
            (idx - 1, &batch.obs_given_counts, batch.last_obs_masks()),
            (idx + 2, &batch.next_obs_given_counts, batch.last_next_obs_masks()),
        ] {
            let stored = masks_of(&frame(episode, t), num_concepts);
            for concept in 0..num_concepts {
                assert_eq!(counts[b * num_concepts + concept], stored[concept].count(), "sample {b} concept {concept}");
                let shifted = &masks[(b * num_concepts + concept) * plane..][..plane];
                let crop_count = shifted.iter().filter(|&&m| m != 0).count() as u32;
                crop_differed |= crop_count != stored[concept].count();
            }
        }
    }
    assert!(crop_differed, "some shift moved pixels in or out of the crop, so the test can tell the counts apart");
}

#[test]
fn samples_never_cross_an_episode_end() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(1, 3, 10_000)).unwrap();
    let lengths = [3usize, 4, 9, 20];
    for (episode, &steps) in lengths.iter().enumerate() {
        add_episode(&mut buffer, episode as u64, steps, episode % 2 == 0);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let batch = buffer.sample(2_000, false, &mut rng).unwrap();
    let mut per_episode = BTreeMap::<u64, BTreeSet<usize>>::new();
    for b in 0..batch.batch_size {
        let (episode, idx) = origin(&batch, b);
        let steps = lengths[episode as usize];
        assert!((1..=steps - 3 + 1).contains(&idx), "episode {episode} ({steps} steps) gave idx {idx}");
        // obs is the stack after idx - 1, next_obs the stack after idx + n - 1 <= T, same episode.
        assert_eq!(sample_stack(&batch.obs, b), expected_stack(episode, idx - 1).as_slice());
        assert_eq!(sample_stack(&batch.next_obs, b), expected_stack(episode, idx + 2).as_slice());
        per_episode.entry(episode).or_default().insert(idx);
    }
    for (episode, &steps) in lengths.iter().enumerate() {
        let drawn = &per_episode[&(episode as u64)];
        assert_eq!(*drawn, (1..=steps - 2).collect(), "episode {episode}");
    }
}

#[test]
fn episodes_are_drawn_uniformly_not_by_length() {
    // DrQ-v2 picks an episode first, then a step: a 2-step episode is drawn as often as a 50-step one.
    let mut buffer = ReplayBuffer::new(fixtures::spec(0, 1, 10_000)).unwrap();
    add_episode(&mut buffer, 0, 2, false);
    add_episode(&mut buffer, 1, 50, false);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let batch = buffer.sample(4_000, false, &mut rng).unwrap();
    let short = (0..batch.batch_size).filter(|&b| origin(&batch, b).0 == 0).count();
    // Binomial(4000, 0.5): the standard deviation is ~32, so +-200 cannot fail by chance.
    assert!((1_800..=2_200).contains(&short), "{short} of 4000 samples from the short episode");
}

#[test]
fn episodes_shorter_than_nstep_are_kept_but_never_sampled() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(0, 3, 10_000)).unwrap();
    add_episode(&mut buffer, 0, 2, true);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let err = buffer.sample(4, false, &mut rng).unwrap_err();
    assert!(matches!(err, ReplayError::NothingToSample { episodes: 1, transitions: 2, nstep: 3 }), "{err}");
    add_episode(&mut buffer, 1, 3, false);
    add_episode(&mut buffer, 2, 1, false);
    let batch = buffer.sample(200, false, &mut rng).unwrap();
    assert!((0..200).all(|b| origin(&batch, b) == (1, 1)));
    assert_eq!(buffer.num_transitions(), 6);
}

/// `plane` replicate-padded by 4 then cropped at `shift`, written out pixel by pixel.
fn padded_crop(plane: &[u8], shift: Shift) -> Vec<u8> {
    let (size, pad) = (SIZE as usize, RANDOM_SHIFT_PAD as isize);
    let mut out = Vec::with_capacity(size * size);
    for i in 0..size {
        for j in 0..size {
            let y = (i as isize + shift.sy as isize - pad).clamp(0, size as isize - 1) as usize;
            let x = (j as isize + shift.sx as isize - pad).clamp(0, size as isize - 1) as usize;
            out.push(plane[y * size + x]);
        }
    }
    out
}

#[test]
fn random_shift_is_the_padded_crop_and_moves_masks_identically() {
    let num_concepts = 2;
    let mut buffer = ReplayBuffer::new(fixtures::spec(num_concepts, 3, 10_000)).unwrap();
    for episode in 0..3 {
        add_episode(&mut buffer, episode, 8, false);
    }
    let plane = plane_len();
    let mut shifts_seen = BTreeSet::new();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..60 {
        // Same stream: the episode and idx are drawn first, so both batches hold the same sample.
        let mut plain_rng = rng.clone();
        let shifted = buffer.sample(1, true, &mut rng).unwrap();
        let plain = buffer.sample(1, false, &mut plain_rng).unwrap();
        assert_eq!(origin(&shifted, 0), origin(&plain, 0));
        assert_eq!((shifted.reward[0], shifted.discount[0]), (plain.reward[0], plain.discount[0]));

        for (aug, raw) in [(&shifted.obs, &plain.obs), (&shifted.next_obs, &plain.next_obs)] {
            // Exactly the shifts that explain channel 0 must explain all 9 channels.
            let candidates: Vec<Shift> = (0..=2 * RANDOM_SHIFT_PAD)
                .flat_map(|sy| (0..=2 * RANDOM_SHIFT_PAD).map(move |sx| Shift { sx, sy }))
                .filter(|&shift| padded_crop(&raw[..plane], shift) == aug[..plane])
                .collect();
            assert_eq!(candidates.len(), 1, "frames are distinct enough to pin the shift");
            let shift = candidates[0];
            for channel in 0..9 {
                let range = channel * plane..(channel + 1) * plane;
                assert_eq!(padded_crop(&raw[range.clone()], shift), aug[range.clone()]);
                let mut via_api = vec![0u8; plane];
                shift_plane(&raw[range.clone()], SIZE as usize, SIZE as usize, shift, &mut via_api);
                assert_eq!(via_api, aug[range]);
            }
            shifts_seen.insert((shift.sx, shift.sy));
        }
        // The masks are a pixelwise function of the frame, so with the same shift they must equal
        // that function of the shifted frame, frame by frame and concept by concept.
        for (frames, masks) in [(&shifted.obs, &shifted.obs_masks), (&shifted.next_obs, &shifted.next_obs_masks)] {
            for k in 0..3 {
                for concept in 0..num_concepts {
                    let channel = &frames[(3 * k + concept % 3) * plane..][..plane];
                    let mask = &masks[(k * num_concepts + concept) * plane..][..plane];
                    for (pixel, (&value, &bit)) in channel.iter().zip(mask).enumerate() {
                        assert_eq!(bit, (value >> concept) & 1, "frame {k} concept {concept} pixel {pixel}");
                    }
                }
            }
        }
        // Without augmentation the masks are the stored ones.
        let (episode, idx) = origin(&plain, 0);
        let stored = masks_of(&frame(episode, idx - 1), num_concepts);
        let newest = plain.last_obs_masks();
        assert_eq!(newest.len(), num_concepts * plane);
        for concept in 0..num_concepts {
            assert_eq!(newest[concept * plane..(concept + 1) * plane], stored[concept].to_bytes()[..]);
        }
    }
    assert!(shifts_seen.len() > 30, "only {} distinct shifts in 120 draws", shifts_seen.len());
}

#[test]
fn sampling_is_deterministic_and_sample_into_reuses_the_batch() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(1, 3, 10_000)).unwrap();
    for episode in 0..4 {
        add_episode(&mut buffer, episode, 10, episode == 3);
    }
    let a = buffer.sample(32, true, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
    let b = buffer.sample(32, true, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
    assert_eq!(a, b);
    let mut reused = buffer.sample(8, false, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    buffer.sample_into(&mut reused, 32, true, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
    assert_eq!(reused, a);
    assert_eq!(a.obs_shape(), [32, 9, SIZE as usize, SIZE as usize]);
    assert_eq!(a.masks_shape(), [32, 3, 1, SIZE as usize, SIZE as usize]);
    assert_eq!(a.last_next_obs_masks().len(), 32 * plane_len());
    let c = buffer.sample(32, true, &mut ChaCha8Rng::seed_from_u64(10)).unwrap();
    assert_ne!(a.obs, c.obs);
}

#[test]
fn eviction_drops_whole_oldest_episodes() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(1, 1, 25)).unwrap();
    for episode in 0..5 {
        add_episode(&mut buffer, episode, 10, false);
        assert!(buffer.num_transitions() <= 25);
    }
    let kept: Vec<u64> = buffer.episodes().map(|e| e.index()).collect();
    assert_eq!(kept, [3, 4]);
    assert_eq!(buffer.num_transitions(), 20);
    // The survivors are the newest data, intact.
    let newest = buffer.episodes().last().unwrap();
    assert_eq!(newest.frame(10), frame(4, 10));
    let batch = buffer.sample(100, false, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
    assert!((0..100).all(|b| origin(&batch, b).0 >= 3));
    // An episode longer than the capacity replaces everything but is itself kept.
    add_episode(&mut buffer, 5, 40, false);
    assert_eq!(buffer.episodes().map(|e| e.index()).collect::<Vec<_>>(), [5]);
}

#[test]
fn push_checks_its_inputs() {
    let buffer = ReplayBuffer::new(fixtures::spec(1, 3, 100)).unwrap();
    let rgb = frame(0, 0);
    let masks = masks_of(&rgb, 1);
    let good = FrameRecord::new(&rgb, &masks, [0.0; 3]);
    let mut episode = buffer.start_episode(good).unwrap();

    let small = Image::new(8, 8, 3);
    let err = episode.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&small, &masks, [0.0; 3])).unwrap_err();
    assert!(err.to_string().contains("rgb frame is 8x8x3 but the replay buffer stores 12x12x3"), "{err}");
    let err = episode.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&rgb, &[], [0.0; 3])).unwrap_err();
    assert!(matches!(err, ReplayError::MaskCount { expected: 1, got: 0 }), "{err}");
    let wrong_mask = [Mask::new(SIZE, SIZE + 1)];
    let err = episode.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&rgb, &wrong_mask, [0.0; 3])).unwrap_err();
    assert!(matches!(err, ReplayError::FrameSize { what: "mask", .. }), "{err}");
    let err = episode.push(&[0.0], 0.0, false, good).unwrap_err();
    assert!(matches!(err, ReplayError::ActionLength { expected: 2, got: 1 }), "{err}");
    let err = episode.push(&[0.0, f32::NAN], 0.0, false, good).unwrap_err();
    assert!(matches!(err, ReplayError::NonFinite { what: "action", index: 1, .. }), "{err}");
    let err = episode.push(&[0.0, 0.0], f32::INFINITY, false, good).unwrap_err();
    assert!(matches!(err, ReplayError::NonFinite { what: "reward", .. }), "{err}");
    let err = episode.push(&[0.0, 0.0], 0.0, false, good.with_clean_counts(&[1, 2])).unwrap_err();
    assert!(matches!(err, ReplayError::CleanCountLength { expected: 1, got: 2 }), "{err}");
    let err = episode.push(&[0.0, 0.0], 0.0, false, good.with_clean_counts(&[145])).unwrap_err();
    assert!(matches!(err, ReplayError::CleanCountTooLarge { concept: 0, count: 145, pixels: 144 }), "{err}");
    assert_eq!(episode.num_steps(), 0, "failed pushes append nothing");

    episode.push(&[0.0, 0.0], 1.0, true, good).unwrap();
    assert!(episode.is_terminated());
    let err = episode.push(&[0.0, 0.0], 1.0, false, good).unwrap_err();
    assert!(matches!(err, ReplayError::PushAfterTerminal { steps: 1 }), "{err}");

    let mut buffer = buffer;
    let empty = buffer.start_episode(good).unwrap();
    assert!(matches!(buffer.finish_episode(empty).unwrap_err(), ReplayError::EmptyEpisode));
    let other = ReplayBuffer::new(fixtures::spec(2, 3, 100)).unwrap();
    let two_masks = masks_of(&rgb, 2);
    let mut foreign = other.start_episode(FrameRecord::new(&rgb, &two_masks, [0.0; 3])).unwrap();
    foreign.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&rgb, &two_masks, [0.0; 3])).unwrap();
    assert!(matches!(buffer.finish_episode(foreign).unwrap_err(), ReplayError::SpecMismatch { .. }));
    assert!(matches!(buffer.sample(0, false, &mut ChaCha8Rng::seed_from_u64(0)), Err(ReplayError::EmptyBatch)));
}

#[test]
fn without_clean_counts_the_given_masks_are_counted() {
    let mut buffer = ReplayBuffer::new(fixtures::spec(2, 1, 100)).unwrap();
    let rgb = frame(0, 0);
    let masks = masks_of(&rgb, 2);
    let mut episode = buffer.start_episode(FrameRecord::new(&rgb, &masks, [0.0; 3])).unwrap();
    episode.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&rgb, &masks, [0.0; 3]).with_clean_counts(&[0, 7])).unwrap();
    let stored = buffer.finish_episode(episode).unwrap();
    let given: Vec<u32> = masks.iter().map(Mask::count).collect();
    assert!(given.iter().all(|&count| count > 0), "the fixture's masks are not empty");
    assert_eq!(stored.clean_counts(0), given);
    assert_eq!(stored.clean_counts(1), [0, 7]);
}

#[test]
fn spec_validation_names_the_field() {
    let base = fixtures::spec(1, 3, 100);
    for (spec, field) in [
        (ReplaySpec { nstep: 0, ..base.clone() }, "nstep"),
        (ReplaySpec { frame_stack: 0, ..base.clone() }, "frame_stack"),
        (ReplaySpec { discount: 1.5, ..base.clone() }, "discount"),
        (ReplaySpec { discount: f32::NAN, ..base.clone() }, "discount"),
        (ReplaySpec { width: 2, ..base.clone() }, "width"),
        (ReplaySpec { capacity_transitions: 0, ..base.clone() }, "capacity_transitions"),
        (ReplaySpec { action_dim: 0, ..base.clone() }, "action_dim"),
    ] {
        let err = ReplayBuffer::new(spec).unwrap_err();
        assert!(err.to_string().contains(&format!("`{field}`")), "{err}");
    }
}

#[test]
fn memory_accounting_matches_the_per_step_size() {
    let spec = fixtures::spec(1, 3, 10_000);
    // 12x12: 432 frame bytes, 12 rows x 2 bytes of mask, a u32 clean count, 4 * (3 + 2 + 3)
    // floats (ee_pos, action, env reward, intrinsic reward, discount).
    assert_eq!(spec.bytes_per_step(), 432 + 24 + 4 + 32);
    let mut buffer = ReplayBuffer::new(spec.clone()).unwrap();
    for episode in 0..4 {
        add_episode(&mut buffer, episode, 9, false);
    }
    let data = spec.estimated_bytes(36, 9);
    assert_eq!(data, 40 * spec.bytes_per_step());
    assert!(buffer.memory_bytes() >= data && buffer.memory_bytes() < data + 4 * 1024, "{}", buffer.memory_bytes());
    let paper = ReplaySpec { height: 84, width: 84, num_concepts: 1, action_dim: 4, ..spec };
    assert_eq!(paper.bytes_per_step(), 21_168 + 924 + 4 + 40);
}

/// Brute force: `sum_i gamma^i r[idx + i]`, discount `gamma^n`, or 0 when the window ends on
/// the episode's terminal (the only place a terminal can be).
fn brute_force(rewards: &[f32], terminated: bool, idx: usize, nstep: usize, gamma: f32) -> (f64, f64) {
    let gamma = f64::from(gamma);
    let reward = (0..nstep).map(|i| gamma.powi(i as i32) * f64::from(rewards[idx + i - 1])).sum();
    let hits_terminal = terminated && idx + nstep - 1 == rewards.len();
    (reward, if hits_terminal { 0.0 } else { gamma.powi(nstep as i32) })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn n_step_return_equals_the_brute_force_sum(
        episodes in proptest::collection::vec(
            (proptest::collection::vec(-2.0f32..2.0, 1..12), proptest::bool::ANY), 1..5),
        nstep in 1usize..5,
        gamma in prop_oneof![Just(0.9f32), Just(0.99f32), Just(1.0f32)],
        seed in 0u64..1000,
    ) {
        let spec = ReplaySpec { discount: gamma, ..fixtures::spec(0, nstep, 100_000) };
        let mut buffer = ReplayBuffer::new(spec).unwrap();
        for (episode, (rewards, terminated)) in episodes.iter().enumerate() {
            let builder = build_episode(&buffer, episode as u64, rewards, *terminated);
            buffer.finish_episode(builder).unwrap();
        }
        prop_assume!(episodes.iter().any(|(rewards, _)| rewards.len() >= nstep));
        let batch = buffer.sample(64, seed % 2 == 0, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
        for b in 0..64 {
            let (episode, idx) = origin(&batch, b);
            let (rewards, terminated) = &episodes[episode as usize];
            prop_assert!(idx >= 1 && idx + nstep - 1 <= rewards.len());
            let (reward, discount) = brute_force(rewards, *terminated, idx, nstep, gamma);
            prop_assert!((f64::from(batch.reward[b]) - reward).abs() < 1e-4, "{} vs {}", batch.reward[b], reward);
            prop_assert!((f64::from(batch.discount[b]) - discount).abs() < 1e-5);
        }
    }

    #[test]
    fn packed_masks_round_trip(
        width in 5u32..40, height in 5u32..24, bits in proptest::collection::vec(proptest::bool::ANY, 40 * 24),
    ) {
        let spec = ReplaySpec { width, height, ..fixtures::spec(1, 1, 100) };
        let mut buffer = ReplayBuffer::new(spec).unwrap();
        let rgb = Image::new(width, height, 3);
        let mask = Mask::from_fn(width, height, |x, y| bits[(y * width + x) as usize]);
        let masks = [mask.clone()];
        let empty = [Mask::new(width, height)];
        let mut episode = buffer.start_episode(FrameRecord::new(&rgb, &masks, [0.0; 3])).unwrap();
        episode.push(&[0.0, 0.0], 0.0, false, FrameRecord::new(&rgb, &empty, [0.0; 3])).unwrap();
        let stored = buffer.finish_episode(episode).unwrap();
        prop_assert_eq!(stored.mask(0, 0), mask.clone());
        prop_assert_eq!(stored.mask(1, 0), empty[0].clone());
        let batch = buffer.sample(1, false, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        // obs is the reset stack: frame 0 three times.
        let plane = (width * height) as usize;
        for k in 0..3 {
            prop_assert_eq!(&batch.obs_masks[k * plane..(k + 1) * plane], &mask.to_bytes()[..]);
        }
        prop_assert_eq!(batch.last_next_obs_masks(), empty[0].to_bytes());
    }
}
