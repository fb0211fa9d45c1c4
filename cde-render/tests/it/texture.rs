//! Procedural textures: they pattern a surface's colour around its flat colour, leave the ids
//! alone, are laid out in metres of the instance's own frame and move with it.

use cde_render::{Camera, Frame, Instance, Light, Lighting, Material, MeshDesc, Scene, Texture};
use glam::{Mat4, Vec3};

use crate::{SIZE, fixture};

const TEXTURES: [Texture; 5] = [
    Texture::Metal,
    Texture::Marble,
    Texture::Wood,
    Texture::Ceramic,
    Texture::Tiles { size_m: 0.1 },
];

/// A 2 m x 2 m slab (the unit cube scaled) filling the view of a camera 0.4 m away (a pixel
/// covers about 4 mm of it, fine enough that every pattern shows), lit head-on.
fn slab_scene(texture: Texture, slab_from_world: Mat4) -> Scene {
    let camera = Camera::look_at(Vec3::new(0.0, 0.0, 0.45), Vec3::ZERO, Vec3::Y);
    let slab = Instance::new(
        fixture().unit_cube,
        slab_from_world * Mat4::from_scale(Vec3::new(2.0, 2.0, 0.1)),
        Material {
            color: [0.6, 0.5, 0.4],
            specular: 0.0,
            texture,
        },
        5,
    );
    Scene {
        instances: vec![slab],
        camera,
        lighting: Lighting {
            ambient: [0.3; 3],
            lights: vec![Light::directional(Vec3::Z, [0.6; 3])],
        },
    }
}

/// Per-channel mean and the number of distinct colours over the image's central 40 x 40 pixels.
fn centre_stats(frame: &Frame) -> ([f32; 3], usize) {
    let mut sum = [0.0f32; 3];
    let mut colours = Vec::new();
    for y in 22..62 {
        for x in 22..62 {
            let pixel = frame.rgb.pixel(x, y);
            for c in 0..3 {
                sum[c] += pixel[c] as f32;
            }
            colours.push([pixel[0], pixel[1], pixel[2]]);
        }
    }
    colours.sort_unstable();
    colours.dedup();
    (sum.map(|s| s / 1600.0), colours.len())
}

#[test]
fn textures_pattern_the_colour_around_the_flat_colour_and_leave_the_ids_alone() {
    let renderer = &fixture().renderer;
    let flat = renderer
        .render(&slab_scene(Texture::None, Mat4::IDENTITY))
        .unwrap();
    let (flat_mean, flat_colours) = centre_stats(&flat);
    assert_eq!(flat_colours, 1, "an untextured face-on slab is one colour");
    for texture in TEXTURES {
        let frame = renderer
            .render(&slab_scene(texture, Mat4::IDENTITY))
            .unwrap();
        assert!(frame.ids == flat.ids, "{texture:?} changed the ids");
        let (mean, colours) = centre_stats(&frame);
        assert!(colours > 5, "{texture:?}: only {colours} colours");
        for c in 0..3 {
            // Tiles' grout darkens them on average; the other patterns centre on 1.
            let tolerance = if matches!(texture, Texture::Tiles { .. }) {
                0.08
            } else {
                0.03
            };
            assert!(
                (mean[c] / flat_mean[c] - 1.0).abs() < tolerance,
                "{texture:?}: mean {mean:?} against the flat {flat_mean:?}"
            );
        }
    }
}

#[test]
fn tiles_have_dark_grout_every_tile_size() {
    // Seen from 0.5 m a pixel covers about 5 mm of the slab; the grout (2 % of a 0.1 m tile,
    // 2 mm) is box-filtered into it, darkening it by its share rather than vanishing.
    let mut scene = slab_scene(Texture::Tiles { size_m: 0.1 }, Mat4::IDENTITY);
    scene.camera = Camera::look_at(Vec3::new(0.0, 0.0, 0.55), Vec3::ZERO, Vec3::Y);
    let frame = fixture().renderer.render(&scene).unwrap();
    let luminance = |p: Vec3| {
        let at = scene.camera.project(p, SIZE, SIZE).unwrap();
        let pixel = frame.rgb.pixel(at.x as u32, at.y as u32);
        pixel.iter().map(|&c| c as f32).sum::<f32>()
    };
    // The slab's front face is at z = 0.05; tiles meet on x = 0 and y = 0.
    for (centre, grout) in [
        (Vec3::new(0.05, 0.05, 0.05), Vec3::new(0.0, 0.05, 0.05)),
        (Vec3::new(-0.05, -0.05, 0.05), Vec3::new(-0.05, 0.0, 0.05)),
    ] {
        let (tile, line) = (luminance(centre), luminance(grout));
        assert!(line < 0.93 * tile, "grout {line} against a tile's {tile}");
    }
}

#[test]
fn a_texture_is_laid_out_in_metres_of_the_instance_frame() {
    let fixture = fixture();
    // The same slab as a 1 x 1 x 0.05 half-extent mesh at unit scale.
    let slab_mesh = fixture
        .renderer
        .upload_mesh(&MeshDesc::Cuboid {
            half_extents: Vec3::new(1.0, 1.0, 0.05),
        })
        .unwrap();
    for texture in TEXTURES {
        let scaled = slab_scene(texture, Mat4::IDENTITY);
        let mut unscaled = scaled.clone();
        unscaled.instances[0].mesh = slab_mesh;
        unscaled.instances[0].world_from_local = Mat4::IDENTITY;
        let (a, b) = (
            fixture.renderer.render(&scaled).unwrap(),
            fixture.renderer.render(&unscaled).unwrap(),
        );
        assert!(
            a.rgb == b.rgb,
            "{texture:?} depends on how the slab is scaled"
        );
    }
}

#[test]
fn a_texture_moves_with_its_object() {
    let renderer = &fixture().renderer;
    let shift = Mat4::from_translation(Vec3::new(0.25, 0.125, 0.0));
    for texture in TEXTURES {
        let here = slab_scene(texture, Mat4::IDENTITY);
        // The slab and the camera moved together: the same picture.
        let mut moved = slab_scene(texture, shift);
        moved.camera.world_from_camera.translation += glam::Vec3A::new(0.25, 0.125, 0.0);
        let (a, b) = (
            renderer.render(&here).unwrap(),
            renderer.render(&moved).unwrap(),
        );
        let differing = a
            .rgb
            .as_bytes()
            .iter()
            .zip(b.rgb.as_bytes())
            .filter(|(x, y)| x.abs_diff(**y) > 2)
            .count();
        assert!(
            differing < 10,
            "{texture:?}: {differing} channels differ after moving"
        );
        // The slab moved alone (it still fills the view): the pattern under the camera changed,
        // as it would not for a pattern fixed in the world.
        let alone = renderer.render(&slab_scene(texture, shift)).unwrap();
        let centre = |frame: &Frame| -> Vec<u8> {
            (22..62)
                .flat_map(|y| (22..62).flat_map(move |x| frame.rgb.pixel(x, y).to_vec()))
                .collect()
        };
        assert!(
            centre(&a) != centre(&alone),
            "{texture:?} did not move with the slab"
        );
    }
}
