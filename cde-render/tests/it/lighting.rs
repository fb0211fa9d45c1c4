//! Several lights of three kinds, each checked against its formula: a headlight follows the
//! camera, a spot lights what is inside its cone, attenuated with distance.

use cde_render::{Camera, Instance, Light, LightKind, Lighting, Material, Scene};
use glam::{Mat4, Quat, Vec3};

use crate::{SIZE, fixture};

fn matte(color: [f32; 3]) -> Material {
    Material {
        specular: 0.0,
        ..Material::diffuse(color)
    }
}

/// The pixel's red channel where a world point lands.
fn red_at(frame: &cde_render::Frame, camera: &Camera, point: Vec3) -> u8 {
    let at = camera.project(point, SIZE, SIZE).unwrap();
    frame.rgb.pixel(at.x as u32, at.y as u32)[0]
}

#[test]
fn the_headlight_lights_what_faces_the_camera() {
    let fixture = fixture();
    let lighting = Lighting {
        ambient: [0.0; 3],
        lights: vec![Light {
            kind: LightKind::Headlight,
            diffuse: [0.5; 3],
            specular: [0.0; 3],
        }],
    };
    // A slab tilted 60 degrees about x: its normal is (0, -sin 60, cos 60).
    let tilt = Quat::from_rotation_x(60f32.to_radians());
    let slab = Instance::new(
        fixture.unit_cube,
        Mat4::from_scale_rotation_translation(Vec3::new(1.0, 1.0, 0.02), tilt, Vec3::ZERO),
        matte([0.8, 0.8, 0.8]),
        1,
    );
    let render = |camera: Camera| {
        let scene = Scene {
            instances: vec![slab],
            camera,
            lighting: lighting.clone(),
        };
        (fixture.renderer.render(&scene).unwrap(), camera)
    };
    let centre = tilt * Vec3::new(0.0, 0.0, 0.01);
    // Seen from above: the light meets the face at 60 degrees, 0.8 x 0.5 x cos 60 x 255 = 51.
    let (frame, camera) = render(Camera::look_at(
        Vec3::new(0.0, 0.0, 3.0),
        Vec3::ZERO,
        Vec3::Y,
    ));
    assert!(
        red_at(&frame, &camera, centre).abs_diff(51) <= 2,
        "{}",
        red_at(&frame, &camera, centre)
    );
    // Seen along the normal: 0.8 x 0.5 x 255 = 102.
    let normal = tilt * Vec3::Z;
    let (frame, camera) = render(Camera::look_at(normal * 3.0, Vec3::ZERO, Vec3::Y));
    assert!(
        red_at(&frame, &camera, centre).abs_diff(102) <= 2,
        "{}",
        red_at(&frame, &camera, centre)
    );
}

#[test]
fn a_spot_lights_inside_its_cone_attenuated_with_distance() {
    let fixture = fixture();
    let cube_at = |x: f32, id: u16| {
        Instance::new(
            fixture.unit_cube,
            Mat4::from_scale_rotation_translation(
                Vec3::splat(0.1),
                Quat::IDENTITY,
                Vec3::new(x, 0.0, 0.05),
            ),
            matte([0.8, 0.8, 0.8]),
            id,
        )
    };
    let camera = Camera::look_at(Vec3::new(0.3, -0.8, 2.0), Vec3::new(0.3, 0.0, 0.0), Vec3::Z);
    let spot = |attenuation: [f32; 3]| Light {
        kind: LightKind::Spot {
            position: Vec3::new(0.0, 0.0, 1.0),
            direction: Vec3::NEG_Z,
            cutoff_deg: 20.0,
            exponent: 0.0,
            attenuation,
        },
        diffuse: [0.6; 3],
        specular: [0.0; 3],
    };
    let render = |attenuation: [f32; 3]| {
        let scene = Scene {
            // Under the spot, and 0.6 m off its axis: 34 degrees, outside its 20 degree cone.
            instances: vec![cube_at(0.0, 1), cube_at(0.6, 2)],
            camera,
            lighting: Lighting {
                ambient: [0.2; 3],
                lights: vec![spot(attenuation)],
            },
        };
        fixture.renderer.render(&scene).unwrap()
    };
    // The top faces (z = 0.1) are 0.9 m below the light; at their corners n.l = 0.9969.
    let (lit_top, dark_top) = (Vec3::new(0.0, 0.0, 0.1), Vec3::new(0.6, 0.0, 0.1));
    let frame = render([1.0, 0.0, 0.0]);
    // 255 x 0.8 x (0.2 + 0.6 x 0.9969) = 162.8; outside the cone ambient only: 40.8.
    let (lit, dark) = (
        red_at(&frame, &camera, lit_top),
        red_at(&frame, &camera, dark_top),
    );
    assert!(lit.abs_diff(163) <= 2, "under the spot {lit}");
    assert!(dark.abs_diff(41) <= 1, "outside the cone {dark}");
    // Quadratic attenuation at the corners' 0.9028 m: 255 x 0.8 x (0.2 + 0.6 x 0.9969 / 0.815) = 190.5.
    let lit = red_at(&render([0.0, 0.0, 1.0]), &camera, lit_top);
    assert!(lit.abs_diff(190) <= 2, "attenuated {lit}");
}

#[test]
fn lights_add_up() {
    let fixture = fixture();
    let camera = Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y);
    let slab = Instance::new(
        fixture.unit_cube,
        Mat4::from_scale(Vec3::new(1.0, 1.0, 0.02)),
        matte([0.5, 0.5, 0.5]),
        1,
    );
    let render = |lights: Vec<Light>| {
        let scene = Scene {
            instances: vec![slab],
            camera,
            lighting: Lighting {
                ambient: [0.1; 3],
                lights,
            },
        };
        red_at(
            &fixture.renderer.render(&scene).unwrap(),
            &camera,
            Vec3::new(0.0, 0.0, 0.01),
        )
    };
    // Two lights at 60 degrees from the normal, each 0.4: 255 x 0.5 x (0.1 + 2 x 0.4 x 0.5) = 63.75.
    let from = |angle: f32| Light::directional(Quat::from_rotation_y(angle) * Vec3::Z, [0.4; 3]);
    let one = render(vec![from(60f32.to_radians())]);
    let two = render(vec![from(60f32.to_radians()), from(-60f32.to_radians())]);
    assert!(one.abs_diff(38) <= 1, "one light {one}");
    assert!(two.abs_diff(64) <= 1, "two lights {two}");
    // No light: ambient only, 12.75.
    assert!(render(Vec::new()).abs_diff(13) <= 1);
}
