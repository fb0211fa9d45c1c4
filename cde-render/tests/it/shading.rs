//! Images look like a simulator frame: faces differ in shade, colours survive, supersampling
//! smooths edges without moving objects.

use glam::{Mat4, Quat, Vec3};

use cde_render::{Camera, Instance, Light, Lighting, Material, Texture};

use crate::{SIZE, fixture, instance, scene, supersampled_fixture};

fn luminance(pixel: &[u8]) -> f32 {
    0.299 * pixel[0] as f32 + 0.587 * pixel[1] as f32 + 0.114 * pixel[2] as f32
}

#[test]
fn faces_turned_to_the_light_are_brighter_and_colours_stay_distinct() {
    let fixture = fixture();
    // Look at a box corner-on so three faces show; the light comes from +Z (the top face).
    let camera = Camera::look_at(Vec3::new(2.0, -2.5, 2.2), Vec3::ZERO, Vec3::Z);
    let mut lit = scene(
        camera,
        vec![instance(
            fixture.unit_cube,
            Mat4::IDENTITY,
            [0.8, 0.25, 0.2],
            1,
        )],
    );
    lit.lighting = Lighting {
        ambient: [0.3; 3],
        lights: vec![Light::directional(Vec3::new(0.0, 0.0, 1.0), [0.7; 3])],
    };
    let frame = fixture.renderer.render(&lit).unwrap();
    let project = |p: Vec3| camera.project(p, SIZE, SIZE).unwrap();
    // Points in the middle of the top face (+Z) and of the front face (-Y).
    let top = project(Vec3::new(0.0, 0.0, 0.5));
    let front = project(Vec3::new(0.0, -0.5, 0.0));
    let pixel = |p: glam::Vec2| frame.rgb.pixel(p.x as u32, p.y as u32).to_vec();
    assert_eq!(frame.id_at(top.x as u32, top.y as u32), 1);
    assert_eq!(frame.id_at(front.x as u32, front.y as u32), 1);
    let (top_pixel, front_pixel) = (pixel(top), pixel(front));
    assert!(
        luminance(&top_pixel) > luminance(&front_pixel) + 20.0,
        "top {top_pixel:?} vs side {front_pixel:?}"
    );
    // A red object renders red.
    assert!(
        top_pixel[0] > 2 * top_pixel[1] && top_pixel[0] > 2 * top_pixel[2],
        "{top_pixel:?}"
    );
    // Lit by ambient only, the side face keeps about ambient x colour: 0.3 x 0.8 x 255 = 61.
    assert!(front_pixel[0].abs_diff(61) <= 3, "{front_pixel:?}");
}

#[test]
fn supersampling_smooths_edges_but_keeps_objects_in_place() {
    let plain = fixture();
    let smooth = supersampled_fixture();
    let camera = Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y);
    let pose =
        Mat4::from_rotation_translation(Quat::from_rotation_z(0.4), Vec3::new(0.1, 0.0, 0.0));
    // A matte cube seen face-on: one flat colour, its edges diagonal to the pixel grid.
    let frame = |fixture: &crate::Fixture| {
        let cube = Instance::new(
            fixture.unit_cube,
            pose,
            Material {
                color: [0.9, 0.9, 0.9],
                specular: 0.0,
                texture: Texture::None,
            },
            3,
        );
        fixture.renderer.render(&scene(camera, vec![cube])).unwrap()
    };
    let (sharp, soft) = (frame(plain), frame(smooth));
    let (sharp_mask, soft_mask) = (sharp.mask_of(&[3]), soft.mask_of(&[3]));
    assert!(
        sharp_mask.iou(&soft_mask) > 0.9,
        "iou {}",
        sharp_mask.iou(&soft_mask)
    );
    // Without supersampling there are two colours, face and background; with it, edge pixels
    // take values in between.
    let distinct = |frame: &cde_render::Frame| {
        let mut values: Vec<&[u8]> = frame.rgb.as_bytes().chunks(3).collect();
        values.sort_unstable();
        values.dedup();
        values.len()
    };
    assert_eq!(distinct(&sharp), 2);
    assert!(distinct(&soft) > 4, "{} colours", distinct(&soft));
    // Inside the face both renders agree exactly.
    let (cx, cy) = (SIZE / 2, SIZE / 2);
    assert_eq!(sharp.rgb.pixel(cx, cy), soft.rgb.pixel(cx, cy));
}
