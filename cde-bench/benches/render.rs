//! Rendering: `Renderer::render_batch` of N = 1, 16, 64, 256 kitchen-like scenes of 80 primitives
//! at 84x84, RGB + object ids, readback included (what an env step pays for its observation).
//!
//! Two measurements per size: `render_batch/wall_84x84/N` (wall clock) and
//! `render_batch/cpu_84x84/N`, whose "time" is the CPU time of the whole process (every thread,
//! lavapipe's rasterizer threads included), so its throughput reads as frames per CPU-second.
//! Compare the latter with MuJoCo's ~16 RGB + segmentation frames per CPU-second for
//! FrankaKitchen-v1 at 84x84 on the same machine (Gymnasium-Robotics, MuJoCo 3.3.7); the goal is
//! 50x that (800) per core.

use std::hint::black_box;
use std::time::Duration;

use cde_render::glam::{Mat4, Quat, Vec3};
use cde_render::{
    Camera, Instance, Lighting, Material, MeshDesc, MeshId, Renderer, RendererBuilder, Scene,
};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use cde_bench::process_cpu_time;

const BATCH_SIZES: [usize; 4] = [1, 16, 64, 256];
const SIZE: u32 = 84;

/// The handful of meshes a kitchen needs when boxes, cylinders and spheres are unit shapes scaled
/// per instance (capsules cannot be scaled without distorting their caps, so each size is one).
struct Meshes {
    cube: MeshId,
    cylinder: MeshId,
    sphere: MeshId,
    upper_link: MeshId,
    lower_link: MeshId,
    bottle: MeshId,
    rock: MeshId,
}

impl Meshes {
    fn upload(renderer: &Renderer) -> Meshes {
        let upload = |desc| renderer.upload_mesh(&desc).expect("bench meshes are valid");
        Meshes {
            cube: upload(MeshDesc::Cuboid {
                half_extents: Vec3::splat(0.5),
            }),
            cylinder: upload(MeshDesc::Cylinder {
                half_height: 0.5,
                radius: 0.5,
            }),
            sphere: upload(MeshDesc::Sphere { radius: 0.5 }),
            upper_link: upload(MeshDesc::Capsule {
                half_height: 0.15,
                radius: 0.06,
            }),
            lower_link: upload(MeshDesc::Capsule {
                half_height: 0.08,
                radius: 0.045,
            }),
            bottle: upload(MeshDesc::ConvexHull {
                // A wide ring at the bottom, a narrow one at the top: a tapered octagonal bottle.
                points: (0..16)
                    .map(|k| {
                        let (s, c) = (k as f32 * std::f32::consts::TAU / 8.0).sin_cos();
                        let (radius, height) = if k < 8 { (0.04, 0.0) } else { (0.015, 0.2) };
                        Vec3::new(radius * c, radius * s, height)
                    })
                    .collect(),
            }),
            rock: upload(MeshDesc::ConvexHull {
                points: vec![
                    Vec3::new(0.05, 0.0, 0.0),
                    Vec3::new(-0.03, 0.04, 0.01),
                    Vec3::new(-0.03, -0.04, 0.0),
                    Vec3::new(0.0, 0.0, 0.05),
                    Vec3::new(0.01, 0.0, -0.02),
                ],
            }),
        }
    }
}

/// Builds scenes instance by instance, counting them.
struct KitchenBuilder<'a> {
    meshes: &'a Meshes,
    instances: Vec<Instance>,
}

impl KitchenBuilder<'_> {
    fn add(&mut self, mesh: MeshId, world_from_local: Mat4, color: [f32; 3], object_id: u16) {
        self.instances.push(Instance::new(
            mesh,
            world_from_local,
            Material::diffuse(color),
            object_id,
        ));
    }

    /// An axis-aligned box from its centre and full size.
    fn cube(&mut self, center: Vec3, size: Vec3, color: [f32; 3], object_id: u16) {
        self.add(
            self.meshes.cube,
            Mat4::from_scale_rotation_translation(size, Quat::IDENTITY, center),
            color,
            object_id,
        );
    }

    /// A cylinder of the given radius and length whose axis is `axis` (unit cylinder's +Y).
    fn cylinder(
        &mut self,
        center: Vec3,
        axis: Vec3,
        radius: f32,
        length: f32,
        color: [f32; 3],
        object_id: u16,
    ) {
        let rotation = Quat::from_rotation_arc(Vec3::Y, axis.normalize());
        let scale = Vec3::new(2.0 * radius, length, 2.0 * radius);
        self.add(
            self.meshes.cylinder,
            Mat4::from_scale_rotation_translation(scale, rotation, center),
            color,
            object_id,
        );
    }

    fn sphere(&mut self, center: Vec3, radius: f32, color: [f32; 3], object_id: u16) {
        self.add(
            self.meshes.sphere,
            Mat4::from_scale_rotation_translation(
                Vec3::splat(2.0 * radius),
                Quat::IDENTITY,
                center,
            ),
            color,
            object_id,
        );
    }
}

/// A Franka-Kitchen-like scene of 80 primitives (room, counter, cabinets, microwave, stove with
/// knobs, light switch, slide cabinet, kettle, clutter, a 7-link arm) in a z-up world, seen by a
/// wrist camera whose pose (and the arm's) varies with `seed`.
fn kitchen_scene(meshes: &Meshes, seed: u64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut k = KitchenBuilder {
        meshes,
        instances: Vec::with_capacity(80),
    };
    let (wall, wood, steel, dark) = (
        [0.75, 0.73, 0.7],
        [0.55, 0.4, 0.25],
        [0.6, 0.62, 0.65],
        [0.15, 0.15, 0.17],
    );

    // Room: floor and three walls (id 0: never masked).
    k.cube(
        Vec3::new(0.0, 0.0, -0.01),
        Vec3::new(4.0, 4.0, 0.02),
        [0.4, 0.38, 0.36],
        0,
    );
    k.cube(Vec3::new(0.0, 1.0, 1.2), Vec3::new(4.0, 0.02, 2.4), wall, 0);
    k.cube(
        Vec3::new(-1.5, 0.0, 1.2),
        Vec3::new(0.02, 4.0, 2.4),
        wall,
        0,
    );
    k.cube(Vec3::new(1.5, 0.0, 1.2), Vec3::new(0.02, 4.0, 2.4), wall, 0);
    // Counter: body, top, four doors with handles.
    k.cube(
        Vec3::new(0.0, 0.7, 0.42),
        Vec3::new(2.4, 0.6, 0.84),
        wood,
        0,
    );
    k.cube(
        Vec3::new(0.0, 0.68, 0.86),
        Vec3::new(2.5, 0.66, 0.04),
        [0.85, 0.85, 0.82],
        0,
    );
    for door in 0..4 {
        let x = -0.9 + 0.6 * door as f32;
        k.cube(
            Vec3::new(x, 0.395, 0.42),
            Vec3::new(0.56, 0.02, 0.76),
            [0.6, 0.45, 0.3],
            0,
        );
        k.cylinder(Vec3::new(x + 0.2, 0.37, 0.6), Vec3::Z, 0.01, 0.12, steel, 0);
    }
    // Upper cabinets: two bodies, four doors, four handles.
    for side in [-1.0f32, 1.0] {
        k.cube(
            Vec3::new(0.75 * side, 0.8, 1.75),
            Vec3::new(0.9, 0.4, 0.7),
            wood,
            0,
        );
        for door in 0..2 {
            let x = 0.75 * side - 0.22 + 0.44 * door as f32;
            k.cube(
                Vec3::new(x, 0.595, 1.75),
                Vec3::new(0.42, 0.02, 0.66),
                [0.6, 0.45, 0.3],
                0,
            );
            k.cylinder(
                Vec3::new(x + 0.15, 0.57, 1.55),
                Vec3::Z,
                0.01,
                0.1,
                steel,
                0,
            );
        }
    }
    // Microwave (id 1 for its door handle, the concept object).
    k.cube(
        Vec3::new(-0.7, 0.75, 1.05),
        Vec3::new(0.5, 0.35, 0.32),
        [0.25, 0.25, 0.27],
        2,
    );
    k.cube(
        Vec3::new(-0.76, 0.57, 1.05),
        Vec3::new(0.36, 0.02, 0.28),
        dark,
        2,
    );
    k.cube(
        Vec3::new(-0.78, 0.56, 1.05),
        Vec3::new(0.26, 0.01, 0.18),
        [0.1, 0.12, 0.15],
        2,
    );
    k.cylinder(Vec3::new(-0.6, 0.54, 1.05), Vec3::Z, 0.012, 0.22, steel, 1);
    k.cube(
        Vec3::new(-0.5, 0.575, 1.05),
        Vec3::new(0.1, 0.01, 0.28),
        [0.3, 0.3, 0.32],
        2,
    );
    k.cylinder(
        Vec3::new(-0.5, 0.565, 1.1),
        Vec3::Y,
        0.015,
        0.01,
        [0.2, 0.6, 0.2],
        2,
    );
    k.cylinder(
        Vec3::new(-0.5, 0.565, 1.0),
        Vec3::Y,
        0.015,
        0.01,
        [0.6, 0.2, 0.2],
        2,
    );
    // Stove: top, four burners, four knobs (ids 3..=6), backsplash.
    k.cube(
        Vec3::new(0.3, 0.7, 0.89),
        Vec3::new(0.6, 0.5, 0.02),
        dark,
        0,
    );
    for burner in 0..4 {
        let (bx, by) = (
            0.17 + 0.26 * (burner % 2) as f32,
            0.6 + 0.2 * (burner / 2) as f32,
        );
        k.cylinder(
            Vec3::new(bx, by, 0.905),
            Vec3::Z,
            0.08,
            0.01,
            [0.3, 0.3, 0.3],
            0,
        );
        k.cylinder(
            Vec3::new(0.08 + 0.15 * burner as f32, 0.42, 0.8),
            Vec3::Y,
            0.025,
            0.04,
            steel,
            3 + burner,
        );
    }
    k.cube(
        Vec3::new(0.3, 0.97, 1.0),
        Vec3::new(0.6, 0.02, 0.2),
        [0.8, 0.8, 0.85],
        0,
    );
    // Light switch (id 7) on the wall.
    k.cube(
        Vec3::new(0.9, 0.985, 1.2),
        Vec3::new(0.1, 0.01, 0.14),
        [0.9, 0.9, 0.88],
        0,
    );
    k.cube(
        Vec3::new(0.9, 0.97, 1.2),
        Vec3::new(0.03, 0.02, 0.06),
        [0.95, 0.95, 0.95],
        7,
    );
    // Slide cabinet (id 8 for its door).
    k.cube(
        Vec3::new(0.75, 0.85, 1.3),
        Vec3::new(0.6, 0.3, 0.2),
        wood,
        0,
    );
    let slide = rng.random_range(-0.1..0.1);
    k.cube(
        Vec3::new(0.65 + slide, 0.69, 1.3),
        Vec3::new(0.3, 0.02, 0.18),
        [0.65, 0.5, 0.35],
        8,
    );
    k.cylinder(
        Vec3::new(0.55 + slide, 0.67, 1.3),
        Vec3::Z,
        0.01,
        0.1,
        steel,
        8,
    );
    // Kettle (id 9): body, lid, handle and spout.
    let kettle = Vec3::new(0.17 + rng.random_range(-0.05..0.05), 0.6, 1.0);
    k.cylinder(kettle, Vec3::Z, 0.08, 0.16, [0.2, 0.35, 0.6], 9);
    k.sphere(
        kettle + Vec3::new(0.0, 0.0, 0.08),
        0.05,
        [0.2, 0.35, 0.6],
        9,
    );
    k.add(
        meshes.lower_link,
        Mat4::from_rotation_translation(
            Quat::from_rotation_x(1.2),
            kettle + Vec3::new(0.0, 0.1, 0.03),
        ),
        steel,
        9,
    );
    k.add(
        meshes.lower_link,
        Mat4::from_rotation_translation(
            Quat::from_rotation_x(-0.8),
            kettle + Vec3::new(0.0, -0.12, 0.0),
        ),
        steel,
        9,
    );
    // Clutter on the counter: fruit, bottles, rocks, boxes, shelf items.
    for fruit in 0..3 {
        let center = Vec3::new(
            -0.2 + 0.09 * fruit as f32,
            0.55 + rng.random_range(-0.05..0.05),
            0.92,
        );
        k.sphere(center, 0.035, [0.9, 0.4 + 0.2 * fruit as f32, 0.1], 10);
    }
    k.add(
        meshes.bottle,
        Mat4::from_translation(Vec3::new(-1.0, 0.6, 0.88)),
        [0.2, 0.6, 0.3],
        11,
    );
    k.add(
        meshes.rock,
        Mat4::from_translation(Vec3::new(-0.35, 0.5, 0.9)),
        [0.5, 0.45, 0.4],
        12,
    );
    k.cube(
        Vec3::new(1.0, 0.6, 0.93),
        Vec3::new(0.12, 0.1, 0.1),
        [0.8, 0.7, 0.2],
        13,
    );
    k.cube(
        Vec3::new(1.15, 0.62, 0.96),
        Vec3::new(0.08, 0.08, 0.16),
        [0.3, 0.3, 0.8],
        13,
    );
    for item in 0..5 {
        let x = -1.05 + 0.12 * item as f32;
        k.cube(
            Vec3::new(x, 0.9, 1.5),
            Vec3::new(0.08, 0.1, 0.12 + 0.02 * item as f32),
            [0.3 + 0.1 * item as f32, 0.5, 0.6],
            14,
        );
    }
    // Arm: base, 7 links with joints between, hand, two fingers (ids 20..).
    let base = Vec3::new(0.0, -0.4, 0.0);
    let hand = Vec3::new(
        rng.random_range(-0.4..0.4),
        rng.random_range(0.1..0.35),
        rng.random_range(0.95..1.3),
    );
    k.cylinder(
        base + Vec3::new(0.0, 0.0, 0.15),
        Vec3::Z,
        0.1,
        0.3,
        [0.9, 0.9, 0.9],
        20,
    );
    let elbow = base.lerp(hand, 0.5) + Vec3::new(0.0, -0.25, 0.45);
    let mut previous = base + Vec3::new(0.0, 0.0, 0.3);
    for link in 1..=7 {
        let t = link as f32 / 7.0;
        let point = if t < 0.5 {
            previous.lerp(elbow, 0.5)
        } else {
            elbow.lerp(hand, (t - 0.5) * 2.0)
        };
        let mid = (previous + point) / 2.0;
        let axis = (point - previous).normalize_or(Vec3::Z);
        let mesh = if link <= 4 {
            meshes.upper_link
        } else {
            meshes.lower_link
        };
        k.add(
            mesh,
            Mat4::from_rotation_translation(Quat::from_rotation_arc(Vec3::Y, axis), mid),
            [0.92, 0.92, 0.92],
            20,
        );
        k.cylinder(
            point,
            axis.cross(Vec3::Z).normalize_or(Vec3::X),
            0.055,
            0.12,
            dark,
            20,
        );
        previous = point;
    }
    k.cube(hand, Vec3::new(0.2, 0.06, 0.06), [0.9, 0.9, 0.9], 21);
    let opening = rng.random_range(0.01..0.04);
    for side in [-1.0, 1.0] {
        k.cube(
            hand + Vec3::new(side * (0.02 + opening), 0.0, -0.06),
            Vec3::new(0.02, 0.02, 0.06),
            dark,
            22,
        );
    }
    assert_eq!(
        k.instances.len(),
        80,
        "the benchmark scene has 80 primitives"
    );

    // Wrist camera: just above and behind the hand, looking past the fingers at the counter.
    let eye = hand + Vec3::new(0.0, -0.05, 0.1);
    let target = Vec3::new(
        rng.random_range(-0.8..0.8),
        0.7,
        rng.random_range(0.85..1.2),
    );
    let camera = Camera::look_at(eye, target, Vec3::Z)
        .with_fovy_deg(58.0)
        .with_clip(0.01, 5.0);
    Scene {
        instances: k.instances,
        camera,
        lighting: Lighting::default(),
    }
}

fn render_batch(c: &mut Criterion) {
    let renderer = RendererBuilder::new()
        .size(SIZE, SIZE)
        .max_batch(256)
        .build()
        .expect("a renderer (install mesa-vulkan-drivers)");
    eprintln!("render benchmark adapter: {}", renderer.adapter_info());
    let meshes = Meshes::upload(&renderer);
    let scenes: Vec<Scene> = (0..256).map(|seed| kitchen_scene(&meshes, seed)).collect();
    eprintln!("{} primitives per scene", scenes[0].instances.len());

    let mut group = c.benchmark_group("render_batch");
    group
        .measurement_time(Duration::from_secs(8))
        .sample_size(20);
    for size in BATCH_SIZES {
        let batch = &scenes[..size];
        group.throughput(Throughput::Elements(size as u64));
        group.bench_with_input(
            BenchmarkId::new(format!("wall_{SIZE}x{SIZE}"), size),
            batch,
            |b, batch| b.iter(|| black_box(renderer.render_batch(batch).expect("render"))),
        );
        group.bench_with_input(
            BenchmarkId::new(format!("cpu_{SIZE}x{SIZE}"), size),
            batch,
            |b, batch| {
                b.iter_custom(|iterations| {
                    let start = process_cpu_time();
                    for _ in 0..iterations {
                        black_box(renderer.render_batch(batch).expect("render"));
                    }
                    process_cpu_time() - start
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, render_batch);

/// `criterion_main!`, after silencing Mesa's Wayland probe while the process has one thread.
fn main() {
    cde_render::set_runtime_dir_if_unset();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
