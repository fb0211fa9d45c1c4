//! Object ids are exact: no blending, nearest surface wins, background is 0.

use glam::{Mat4, Vec3};

use crate::{fixture, front_camera, instance, scene};

fn at(x: f32, y: f32, z: f32) -> Mat4 {
    Mat4::from_translation(Vec3::new(x, y, z))
}

#[test]
fn separate_objects_get_exactly_their_own_pixels() {
    let fixture = fixture();
    let camera = front_camera(4.0);
    let left = instance(fixture.sphere, at(-0.8, 0.0, 0.0), [0.2, 0.7, 0.2], 11);
    let right = instance(fixture.unit_cube, at(0.8, 0.2, 0.0), [0.7, 0.2, 0.2], 12);
    let render = |instances| fixture.renderer.render(&scene(camera, instances)).unwrap();
    let alone_left = render(vec![left]);
    let alone_right = render(vec![right]);
    let both = render(vec![left, right]);

    let left_mask = alone_left.mask_of(&[11]);
    let right_mask = alone_right.mask_of(&[12]);
    assert!(left_mask.count() > 50 && right_mask.count() > 50);
    assert_eq!(
        left_mask.intersection(&right_mask).count(),
        0,
        "the test objects must not overlap"
    );
    assert_eq!(both.mask_of(&[11]), left_mask);
    assert_eq!(both.mask_of(&[12]), right_mask);
    // Everything else is background, and no other id value appears.
    let background = both.mask_of(&[0]);
    assert_eq!(
        background
            .intersection(&left_mask.union(&right_mask))
            .count(),
        0
    );
    assert_eq!(
        background.count() + left_mask.count() + right_mask.count(),
        84 * 84
    );
    assert!(both.ids.iter().all(|&id| matches!(id, 0 | 11 | 12)));
    // Each object's colour is what it was alone: the other object changes nothing.
    for (index, &id) in both.ids.iter().enumerate() {
        let expected = match id {
            11 => &alone_left.rgb.as_bytes()[index * 3..][..3],
            12 => &alone_right.rgb.as_bytes()[index * 3..][..3],
            _ => continue,
        };
        assert_eq!(
            &both.rgb.as_bytes()[index * 3..][..3],
            expected,
            "pixel {index}"
        );
    }
}

#[test]
fn the_nearer_object_wins_the_overlap_in_any_draw_order() {
    let fixture = fixture();
    let camera = front_camera(4.0);
    let far = instance(fixture.unit_cube, at(0.2, 0.0, -0.5), [0.2, 0.2, 0.8], 21);
    let near = instance(fixture.sphere, at(-0.2, 0.1, 1.0), [0.8, 0.8, 0.2], 22);
    let render = |instances| fixture.renderer.render(&scene(camera, instances)).unwrap();
    let far_alone = render(vec![far]).mask_of(&[21]);
    let near_alone = render(vec![near]).mask_of(&[22]);
    let overlap = far_alone.intersection(&near_alone);
    assert!(
        overlap.count() > 20,
        "the test objects must overlap on screen"
    );
    for order in [vec![far, near], vec![near, far]] {
        let both = render(order);
        assert_eq!(
            both.mask_of(&[22]),
            near_alone,
            "the near sphere shows whole"
        );
        let far_visible = both.mask_of(&[21]);
        assert_eq!(
            far_visible.intersection(&overlap).count(),
            0,
            "the far box is hidden where they overlap"
        );
        assert_eq!(
            far_visible.union(&overlap),
            far_alone,
            "and shows everywhere else"
        );
    }
}

#[test]
fn an_empty_scene_is_all_background() {
    let fixture = fixture();
    let frame = fixture
        .renderer
        .render(&scene(front_camera(3.0), vec![]))
        .unwrap();
    assert!(frame.ids.iter().all(|&id| id == 0));
    // The background colour everywhere.
    let first = frame.rgb.pixel(0, 0).to_vec();
    assert!(
        frame
            .rgb
            .as_bytes()
            .chunks(3)
            .all(|pixel| pixel == first.as_slice())
    );
}
