//! The two looks (`camera.render_quality`): the reference's lights and textures, and the flat
//! look. They draw the same geometry, so every mask is the same; only the colours differ.

use cde_core::{Action, Env};
use cde_envs::{EnvConfig, RenderQuality, make_env};

use crate::common::{ALL_TASKS, renderer};

#[test]
fn the_textured_and_flat_looks_differ_in_colour_but_never_in_the_masks() {
    for task in ALL_TASKS {
        let env_of = |quality: RenderQuality| {
            let mut cfg = EnvConfig::default();
            cfg.camera.render_quality = quality;
            make_env(task, &cfg, Some(renderer())).unwrap()
        };
        let (mut textured, mut flat) =
            (env_of(RenderQuality::Textured), env_of(RenderQuality::Flat));
        textured.reset(4).unwrap();
        flat.reset(4).unwrap();
        for step in 0..12 {
            let (a, b) = (
                renderer().render(&textured.scene().unwrap()).unwrap(),
                renderer().render(&flat.scene().unwrap()).unwrap(),
            );
            assert!(
                a.ids == b.ids,
                "{task} step {step}: the looks disagree on object ids"
            );
            let differing = a
                .rgb
                .as_bytes()
                .iter()
                .zip(b.rgb.as_bytes())
                .filter(|(x, y)| x.abs_diff(**y) > 8)
                .count();
            assert!(
                differing > 84 * 84 * 3 / 4,
                "{task} step {step}: only {differing} channels differ between the looks"
            );
            let action = Action::new(vec![0.3, -0.2, 0.1, 0.0]);
            textured.step(&action).unwrap();
            flat.step(&action).unwrap();
        }
    }
}
