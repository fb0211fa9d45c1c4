//! Visual domain randomisation (`randomize`): off changes nothing, on draws a new look per seed and
//! repeats it for one seed, the physics stream and the object ids stay as they were.

use std::collections::BTreeSet;

use cde_core::{Env, VecEnv};
use cde_envs::{EnvConfig, RandomizeConfig, TaskEnv, make_env, make_vec_env, object_ids};

use crate::common::{ALL_TASKS, random_action, renderer, rng};

fn randomized(randomize: RandomizeConfig) -> EnvConfig {
    EnvConfig {
        randomize,
        ..EnvConfig::default()
    }
}

fn on() -> RandomizeConfig {
    RandomizeConfig {
        enabled: true,
        ..RandomizeConfig::default()
    }
}

fn env(task: &str, cfg: &EnvConfig) -> TaskEnv {
    make_env(task, cfg, Some(renderer())).unwrap()
}

/// The ids of every pixel of the current state's frame.
fn ids(env: &TaskEnv) -> Vec<u16> {
    renderer().render(&env.scene().unwrap()).unwrap().ids
}

#[test]
fn randomize_off_renders_the_frames_of_an_env_without_it_bit_for_bit() {
    assert!(!EnvConfig::default().randomize.enabled);
    let parsed: EnvConfig = serde_json::from_str(r#"{"randomize": {"enabled": false}}"#).unwrap();
    assert_eq!(parsed, EnvConfig::default());
    // Off, whatever the ranges say.
    let off_wide = randomized(RandomizeConfig {
        enabled: false,
        hue_jitter_deg: 90.0,
        camera_jitter_mm: 20.0,
        kettle_offset_mm: 50.0,
        ..RandomizeConfig::default()
    });
    for task in ["microwave", "lift"] {
        let mut plain = env(task, &EnvConfig::default());
        let mut off = env(task, &off_wide);
        let (a, b) = (plain.reset(4).unwrap(), off.reset(4).unwrap());
        assert_eq!(a.rgb, b.rgb, "{task}: the reset frame");
        assert_eq!(a.masks, b.masks);
        let mut actions = rng(9);
        for t in 0..5 {
            let action = random_action(&mut actions);
            let (a, b) = (plain.step(&action).unwrap(), off.step(&action).unwrap());
            assert_eq!(a.obs.rgb, b.obs.rgb, "{task}: frame of step {t}");
            assert_eq!(a.obs.masks, b.obs.masks);
        }
    }
}

#[test]
fn randomised_resets_differ_across_seeds_and_repeat_for_one_seed() {
    for task in ["microwave", "lift"] {
        let mut env = env(task, &randomized(on()));
        let first = env.reset(1).unwrap();
        let colors = |env: &TaskEnv| -> Vec<[f32; 3]> {
            env.scene()
                .unwrap()
                .instances
                .iter()
                .map(|i| i.material.color)
                .collect()
        };
        let look_1 = colors(&env);
        let other = env.reset(2).unwrap();
        let look_2 = colors(&env);
        let again = env.reset(1).unwrap();
        assert_eq!(first.rgb, again.rgb, "{task}: seed 1 repeats its frame");
        assert_eq!(first.masks, again.masks);
        assert_eq!(look_1, colors(&env), "{task}: seed 1 repeats its colours");
        assert_ne!(first.rgb, other.rgb, "{task}: seeds 1 and 2 look different");
        assert_ne!(
            look_1, look_2,
            "{task}: seeds 1 and 2 draw different colours"
        );
        // And a randomised episode does not look like the plain one of its seed.
        let mut plain = make_env(task, &EnvConfig::default(), Some(renderer())).unwrap();
        assert_ne!(
            plain.reset(1).unwrap().rgb,
            first.rgb,
            "{task}: randomised != plain"
        );
    }
}

#[test]
fn randomisation_leaves_the_physics_draw_alone_and_moves_only_the_kettle() {
    for task in ALL_TASKS {
        let mut plain = env(task, &EnvConfig::default());
        let mut random = env(task, &randomized(on()));
        for seed in [0, 5] {
            plain.reset(seed).unwrap();
            random.reset(seed).unwrap();
            let (p, r) = (plain.privileged(), random.privileged());
            assert_eq!(
                p.arm_q_rad, r.arm_q_rad,
                "{task} seed {seed}: joint noise is unchanged"
            );
            assert_eq!(
                p.object_position_m, r.object_position_m,
                "{task} seed {seed}"
            );
            assert_eq!(
                p.object_half_size_m, r.object_half_size_m,
                "{task} seed {seed}"
            );
            let kettle = |env: &TaskEnv| -> Vec<glam::Vec3> {
                let scene = env.scene().unwrap();
                scene
                    .instances
                    .iter()
                    .filter(|i| i.object_id == object_ids::KETTLE)
                    .map(|i| i.world_from_local.w_axis.truncate())
                    .collect()
            };
            let (kp, kr) = (kettle(&plain), kettle(&random));
            if task == "lift" {
                assert!(kp.is_empty() && kr.is_empty(), "Lift has no kettle");
                continue;
            }
            assert!(!kp.is_empty(), "{task}: the kitchen has a kettle");
            for (a, b) in kp.iter().zip(&kr) {
                let d = *b - *a;
                assert!(
                    d.z.abs() < 1e-6,
                    "{task}: the kettle stays on the stove top"
                );
                assert!(
                    d.x.abs() <= 0.030 + 1e-5 && d.y.abs() <= 0.030 + 1e-5,
                    "{task}: {d}"
                );
                assert!(
                    d.truncate().length() > 1e-5,
                    "{task} seed {seed}: the kettle moved"
                );
            }
        }
    }
}

#[test]
fn colours_and_lights_keep_every_object_id_and_camera_jitter_keeps_the_concepts_in_view() {
    let looks_only = RandomizeConfig {
        camera_jitter_mm: 0.0,
        camera_jitter_deg: 0.0,
        kettle_offset_mm: 0.0,
        ..on()
    };
    for task in ALL_TASKS {
        let mut plain = env(task, &EnvConfig::default());
        let mut looks = env(task, &randomized(looks_only));
        // The kettle stays put here, so the physical state is the plain one's.
        let camera_too = RandomizeConfig {
            kettle_offset_mm: 0.0,
            ..on()
        };
        let mut full = env(task, &randomized(camera_too));
        for seed in [0, 1, 2] {
            let p = plain.reset(seed).unwrap();
            let l = looks.reset(seed).unwrap();
            let f = full.reset(seed).unwrap();
            // Same physical state and camera: the id image is the same pixel for pixel.
            assert_eq!(ids(&plain), ids(&looks), "{task} seed {seed}: ids");
            assert_eq!(p.masks, l.masks, "{task} seed {seed}: masks");
            assert_ne!(p.rgb, l.rgb, "{task} seed {seed}: the colours changed");
            // A few mm and degrees of camera jitter: each concept in view stays in view, and the
            // frame shows the same objects, each one covering more than 1 % of it. Smaller ones may
            // go: a few degrees move the scene about 4 px against the kitchen's large fingers,
            // which then hide a sliver of that width (the kettle's 30 px beside a finger on knob
            // seed 1).
            for (c, (pm, fm)) in p.masks.iter().zip(&f.masks).enumerate() {
                if pm.count() > 0 {
                    assert!(
                        fm.count() > 0,
                        "{task} seed {seed}: concept {c} left the view"
                    );
                }
            }
            let (pi, fi) = (ids(&plain), ids(&full));
            let set = |ids: &[u16]| ids.iter().copied().collect::<BTreeSet<u16>>();
            let (ps, fs) = (set(&pi), set(&fi));
            let count = |ids: &[u16], id: u16| ids.iter().filter(|&&x| x == id).count();
            let big: BTreeSet<u16> = ps.iter().copied().filter(|&id| 100 * count(&pi, id) > pi.len()).collect();
            let lost: Vec<(u16, usize, usize)> =
                big.difference(&fs).map(|&id| (id, count(&pi, id), count(&fi, id))).collect();
            assert!(
                lost.is_empty(),
                "{task} seed {seed}: ids {ps:?} vs {fs:?}; lost (id, px before, px after) {lost:?}"
            );
        }
    }
}

#[test]
fn bad_randomisation_ranges_are_errors_naming_the_field() {
    let cases: [(RandomizeConfig, &str); 4] = [
        (
            RandomizeConfig {
                camera_jitter_mm: -1.0,
                ..on()
            },
            "randomize.camera_jitter_mm",
        ),
        (
            RandomizeConfig {
                light_intensity_scale: [1.2, 0.8],
                ..on()
            },
            "randomize.light_intensity_scale",
        ),
        (
            RandomizeConfig {
                texture_scale: [0.0, 1.0],
                ..RandomizeConfig::default()
            },
            "randomize.texture_scale",
        ),
        (
            RandomizeConfig {
                hue_jitter_deg: f32::NAN,
                ..on()
            },
            "randomize.hue_jitter_deg",
        ),
    ];
    for (randomize, field) in cases {
        let err = make_env(
            "microwave",
            &EnvConfig {
                randomize,
                ..EnvConfig::without_render()
            },
            None,
        )
        .err()
        .expect("a bad range is an error")
        .to_string();
        assert!(err.contains(&format!("`{field}`")), "{err}");
    }
    let err =
        serde_json::from_str::<EnvConfig>(r#"{"randomize": {"enabled": true, "hue_deg": 3}}"#)
            .unwrap_err()
            .to_string();
    assert!(err.contains("unknown field `hue_deg`"), "{err}");
}

#[test]
fn the_scripted_solves_pass_with_the_kettle_moved() {
    let cfg = EnvConfig {
        randomize: on(),
        ..EnvConfig::without_render()
    };
    for task in ALL_TASKS {
        let mut env = make_env(task, &cfg, None).unwrap();
        for seed in [0, 3] {
            let (solved, at) = crate::common::scripted_episode(&mut env, task, seed, 0);
            assert!(
                solved,
                "{task} seed {seed}: the scripted solve fails with randomisation on"
            );
            eprintln!("{task} seed {seed}: solved at step {at} with randomisation on");
        }
    }
}

#[test]
fn a_randomised_batch_env_equals_its_single_envs_frame_for_frame() {
    let cfg = randomized(on());
    let seeds = [5, 6, 7];
    let mut batch = make_vec_env("microwave", &cfg, seeds.len(), Some(renderer())).unwrap();
    let mut singles: Vec<_> = seeds.iter().map(|_| env("microwave", &cfg)).collect();
    let batch_obs = batch.reset(&seeds).unwrap();
    for (i, env) in singles.iter_mut().enumerate() {
        assert_eq!(
            env.reset(seeds[i]).unwrap(),
            batch_obs[i],
            "env {i} at reset"
        );
    }
    let mut actions = rng(2);
    for _ in 0..3 {
        let step_actions: Vec<_> = seeds.iter().map(|_| random_action(&mut actions)).collect();
        let batch_steps = batch.step(&step_actions).unwrap();
        for (i, env) in singles.iter_mut().enumerate() {
            assert_eq!(
                env.step(&step_actions[i]).unwrap(),
                batch_steps[i],
                "env {i}"
            );
        }
    }
}
