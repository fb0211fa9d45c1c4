//! A unit box at a known pose covers the pixel rectangle a pinhole model predicts.

use glam::{Mat4, Vec3};

use crate::{SIZE, bounds, fixture, front_camera, instance, scene};

/// Pixel-centre rule: column x is covered when x + 0.5 lies in [left, right) (likewise rows).
fn covered_range(low: f32, high: f32) -> (u32, u32) {
    (
        (low - 0.5).ceil() as u32,
        ((high - 0.5).ceil() - 1.0) as u32,
    )
}

/// Pinhole projection worked out by hand for a camera at (0, 0, camera_z) looking down -Z with
/// +Y up: a point at camera depth d and offset (X, Y) lands at
/// u = W/2 + (X / d) * f * H/2, v = H/2 - (Y / d) * f * H/2, with f = 1 / tan(fovy / 2).
fn expected_front_face(center: Vec3, camera_z: f32, fovy_deg: f32) -> (u32, u32, u32, u32) {
    let half = SIZE as f32 / 2.0;
    let focal = 1.0 / (fovy_deg.to_radians() / 2.0).tan();
    // The camera sits above the box's x and y ranges, so only the face at z = center.z + 0.5
    // faces it and the silhouette is that face.
    let depth = camera_z - (center.z + 0.5);
    let u = |x: f32| half + x / depth * focal * half;
    let v = |y: f32| half - y / depth * focal * half;
    let (x0, x1) = covered_range(u(center.x - 0.5), u(center.x + 0.5));
    let (y0, y1) = covered_range(v(center.y + 0.5), v(center.y - 0.5));
    (x0, y0, x1, y1)
}

#[test]
fn a_unit_box_covers_the_analytic_pixel_rectangle() {
    let fixture = fixture();
    for (center, camera_z, fovy_deg) in [
        (Vec3::new(0.3, -0.2, 0.0), 3.0, 45.0),
        (Vec3::new(-0.45, 0.35, -1.0), 2.5, 60.0),
        (Vec3::new(0.0, 0.0, 0.0), 5.0, 30.0),
    ] {
        let camera = front_camera(camera_z).with_fovy_deg(fovy_deg);
        let boxed = scene(
            camera,
            vec![instance(
                fixture.unit_cube,
                Mat4::from_translation(center),
                [0.8, 0.3, 0.2],
                9,
            )],
        );
        let frame = fixture.renderer.render(&boxed).unwrap();
        let mask = frame.mask_of(&[9]);
        let (x0, y0, x1, y1) = bounds(&mask).expect("the box is in view");
        let expected = expected_front_face(center, camera_z, fovy_deg);
        let (ex0, ey0, ex1, ey1) = expected;
        for (got, want, what) in [
            (x0, ex0, "left"),
            (y0, ey0, "top"),
            (x1, ex1, "right"),
            (y1, ey1, "bottom"),
        ] {
            assert!(
                got.abs_diff(want) <= 1,
                "box at {center}: {what} edge at pixel {got}, analytic {want}"
            );
        }
        // A filled rectangle: every pixel inside the bounds belongs to the box.
        assert_eq!(
            mask.count(),
            (x1 - x0 + 1) * (y1 - y0 + 1),
            "box at {center}: holes or ragged edges"
        );
    }
}

#[test]
fn the_library_projection_agrees_with_the_rendered_corner() {
    let fixture = fixture();
    let camera = front_camera(3.0);
    let center = Vec3::new(0.3, -0.2, 0.0);
    let frame = fixture
        .renderer
        .render(&scene(
            camera,
            vec![instance(
                fixture.unit_cube,
                Mat4::from_translation(center),
                [0.5; 3],
                4,
            )],
        ))
        .unwrap();
    let (x0, y0, _, _) = bounds(&frame.mask_of(&[4])).unwrap();
    let corner = camera
        .project(center + Vec3::new(-0.5, 0.5, 0.5), SIZE, SIZE)
        .unwrap();
    assert!(
        (corner.x - x0 as f32).abs() <= 1.0 && (corner.y - y0 as f32).abs() <= 1.0,
        "{corner} vs ({x0}, {y0})"
    );
}

#[test]
fn a_box_cut_by_the_image_edge_keeps_its_visible_part() {
    let fixture = fixture();
    let (camera_z, fovy_deg) = (6.0, 20.0);
    // The front face spans x in [-0.99, 0.01] at depth 5.5, where the image edge is at
    // x = -5.5 tan(10 deg) = -0.97; the camera's x lies within the box, so no side face shows.
    let center = Vec3::new(-0.49, 0.0, 0.0);
    let camera = front_camera(camera_z).with_fovy_deg(fovy_deg);
    let boxed = scene(
        camera,
        vec![instance(
            fixture.unit_cube,
            Mat4::from_translation(center),
            [0.3, 0.6, 0.9],
            5,
        )],
    );
    let mask = fixture.renderer.render(&boxed).unwrap().mask_of(&[5]);
    let (x0, y0, x1, y1) = bounds(&mask).expect("the visible half is drawn");
    let (_, ey0, ex1, ey1) = expected_front_face(center, camera_z, fovy_deg);
    assert_eq!(x0, 0, "the box runs off the left edge");
    assert!(
        x1.abs_diff(ex1) <= 1 && y0.abs_diff(ey0) <= 1 && y1.abs_diff(ey1) <= 1,
        "({x0}, {y0}, {x1}, {y1})"
    );
    assert_eq!(mask.count(), (x1 + 1) * (y1 - y0 + 1));
}
