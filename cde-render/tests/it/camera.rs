//! The camera convention: it looks along its local -Z, local +X is image right, +Y image up.

use cde_render::Camera;
use glam::{Affine3A, Mat4, Quat, Vec3};

use crate::{SIZE, centroid, fixture, instance, scene};

#[test]
fn right_of_the_camera_is_right_in_the_image_and_up_is_up() {
    let fixture = fixture();
    // A z-up world, camera at the origin looking along world +X: its right is world -Y.
    let camera = Camera::look_at(Vec3::ZERO, Vec3::X, Vec3::Z);
    let at = |p: Vec3| Mat4::from_scale_rotation_translation(Vec3::splat(0.3), Quat::IDENTITY, p);
    let objects = vec![
        instance(
            fixture.unit_cube,
            at(Vec3::new(3.0, -0.8, 0.0)),
            [0.9, 0.1, 0.1],
            1,
        ), // right
        instance(
            fixture.unit_cube,
            at(Vec3::new(3.0, 0.0, 0.8)),
            [0.1, 0.9, 0.1],
            2,
        ), // up
        instance(
            fixture.unit_cube,
            at(Vec3::new(-3.0, 0.0, 0.0)),
            [0.1, 0.1, 0.9],
            3,
        ), // behind
    ];
    let frame = fixture.renderer.render(&scene(camera, objects)).unwrap();
    let middle = SIZE as f32 / 2.0;
    let (right_x, right_y) = centroid(&frame.mask_of(&[1]));
    assert!(
        right_x > middle + 10.0 && (right_y - middle).abs() < 2.0,
        "right object at ({right_x}, {right_y})"
    );
    let (up_x, up_y) = centroid(&frame.mask_of(&[2]));
    assert!(
        up_y < middle - 10.0 && (up_x - middle).abs() < 2.0,
        "up object at ({up_x}, {up_y})"
    );
    assert!(
        frame.mask_of(&[3]).is_empty(),
        "an object behind the camera is not drawn"
    );
}

#[test]
fn a_pose_built_by_hand_matches_look_at() {
    let fixture = fixture();
    // Camera frame columns (right, up, back) in world coordinates, at eye (0, -3, 0) looking +Y in
    // a z-up world: right = +X, up = +Z, back = -Y.
    let by_hand = Camera {
        world_from_camera: Affine3A::from_cols(
            Vec3::X.into(),
            Vec3::Z.into(),
            Vec3::NEG_Y.into(),
            Vec3::new(0.0, -3.0, 0.0).into(),
        ),
        ..Camera::look_at(Vec3::ZERO, Vec3::X, Vec3::Z)
    };
    let looked = Camera::look_at(Vec3::new(0.0, -3.0, 0.0), Vec3::ZERO, Vec3::Z);
    let objects = vec![instance(
        fixture.capsule,
        Mat4::from_translation(Vec3::new(0.5, 0.0, 0.3)),
        [0.5, 0.5, 0.9],
        5,
    )];
    let a = fixture
        .renderer
        .render(&scene(by_hand, objects.clone()))
        .unwrap();
    let b = fixture.renderer.render(&scene(looked, objects)).unwrap();
    assert_eq!(a.mask_of(&[5]).iou(&b.mask_of(&[5])), 1.0);
    let (x, y) = centroid(&a.mask_of(&[5]));
    assert!(
        x > SIZE as f32 / 2.0 && y < SIZE as f32 / 2.0,
        "world +X is right, +Z is up: ({x}, {y})"
    );
}
