//! Bad input is an error that names the problem, and the renderer keeps working after it.

use cde_render::{Error, MeshDesc, MeshId};
use glam::{Mat4, Vec3};

use crate::{fixture, front_camera, instance, scene};

#[test]
fn a_mesh_id_that_was_never_uploaded_is_an_error() {
    let fixture = fixture();
    let unknown = MeshId::from_index(fixture.renderer.mesh_count() + 1000);
    let good = instance(fixture.unit_cube, Mat4::IDENTITY, [0.5; 3], 1);
    let bad = scene(
        front_camera(3.0),
        vec![good, instance(unknown, Mat4::IDENTITY, [0.5; 3], 2)],
    );
    match fixture.renderer.render(&bad) {
        Err(error @ Error::UnknownMesh { instance: 1, .. }) => {
            assert!(error.to_string().contains("upload_mesh"), "{error}");
        }
        other => panic!("expected UnknownMesh, got {other:?}"),
    }
    // The same in a batch reports the scene's position.
    let ok = scene(front_camera(3.0), vec![good]);
    assert!(matches!(
        fixture.renderer.render_batch(&[ok.clone(), bad]),
        Err(Error::UnknownMesh { scene: 1, .. })
    ));
    // And the renderer is unharmed.
    assert_eq!(fixture.renderer.render(&ok).unwrap().id_at(42, 42), 1);
}

#[test]
fn oversized_batches_and_bad_meshes_are_errors() {
    let fixture = fixture();
    let scenes = vec![scene(front_camera(3.0), vec![]); fixture.renderer.max_batch() as usize + 1];
    assert!(matches!(
        fixture.renderer.render_batch(&scenes),
        Err(Error::BatchTooLarge { .. })
    ));
    assert!(fixture.renderer.render_batch(&[]).unwrap().is_empty());
    let flat = MeshDesc::ConvexHull {
        points: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)],
    };
    assert!(matches!(
        fixture.renderer.upload_mesh(&flat),
        Err(Error::InvalidMesh { .. })
    ));
}

#[test]
fn non_finite_poses_are_errors() {
    let fixture = fixture();
    let mut nan = Mat4::IDENTITY;
    nan.w_axis.y = f32::NAN;
    let bad = scene(
        front_camera(3.0),
        vec![instance(fixture.sphere, nan, [0.5; 3], 1)],
    );
    assert!(matches!(
        fixture.renderer.render(&bad),
        Err(Error::NonFiniteTransform {
            scene: 0,
            instance: 0
        })
    ));
    let mut blind = scene(front_camera(3.0), vec![]);
    blind.camera.near = -1.0;
    assert!(matches!(
        fixture.renderer.render(&blind),
        Err(Error::InvalidCamera { .. })
    ));
}
