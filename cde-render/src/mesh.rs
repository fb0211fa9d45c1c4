//! Mesh descriptions and their tessellation into triangles.
//!
//! Every mesh is closed, its triangles wound counter-clockwise seen from outside (the renderer culls
//! back faces), with outward normals: smooth on curved surfaces, per face on flat ones.

use glam::Vec3;

use crate::error::{Error, Result};

/// Segments around the axis of spheres, capsules and cylinders. A 16-gon strays from its circle by
/// r (1 - cos(pi / 16)) = 0.019 r: under half a pixel for objects up to ~50 pixels across, which
/// at 84x84 covers nearly everything, while keeping the triangle count (the software
/// rasterizer's main cost) low.
const ROUND_SEGMENTS: u32 = 16;

/// A primitive shape, in its local frame, to be uploaded once with `Renderer::upload_mesh`.
///
/// Sizes are in metres. Round shapes have their axis along local +Y. A mesh serves any number of
/// instances, and `Instance::world_from_local` may scale it: a unit `Cuboid` can serve every box
/// (non-uniform scaling distorts the caps of capsules, so those need one mesh per size). How many
/// meshes a scene uses does not change its cost: a scene is drawn in one call.
#[derive(Clone, Debug, PartialEq)]
pub enum MeshDesc {
    /// A box centred on the origin.
    Cuboid {
        /// Half the box's size along local X, Y and Z.
        half_extents: Vec3,
    },
    /// A sphere centred on the origin.
    Sphere {
        /// Radius.
        radius: f32,
    },
    /// A cylinder with hemispherical caps, axis along local +Y, centred on the origin.
    Capsule {
        /// Half the length of the cylindrical part (the caps add `radius` at each end).
        half_height: f32,
        /// Radius of the cylinder and of the caps.
        radius: f32,
    },
    /// A flat-capped cylinder, axis along local +Y, centred on the origin.
    Cylinder {
        /// Half the cylinder's length.
        half_height: f32,
        /// Radius.
        radius: f32,
    },
    /// The convex hull of a point set (at least 4 points, not all in one plane), flat shaded.
    ConvexHull {
        /// The points, in the local frame.
        points: Vec<Vec3>,
    },
}

/// A handle to a mesh uploaded with `Renderer::upload_mesh`: ids are dense, in upload order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MeshId(u32);

impl MeshId {
    /// The id of the `index`-th uploaded mesh. Renderers hand ids out themselves; this exists for
    /// code that stores scenes as plain data. An id that was never uploaded is refused at render.
    pub fn from_index(index: u32) -> MeshId {
        MeshId(index)
    }

    /// The upload-order index of this mesh.
    pub fn index(self) -> u32 {
        self.0
    }
}

/// One mesh vertex as the vertex shader reads it from its storage buffer (two vec4s).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Vertex {
    pub(crate) position: [f32; 3],
    _padding_0: f32,
    pub(crate) normal: [f32; 3],
    _padding_1: f32,
}

/// A tessellated mesh: triangle list, indices into `vertices`.
#[derive(Clone, Debug, Default)]
pub(crate) struct MeshData {
    pub(crate) vertices: Vec<Vertex>,
    pub(crate) indices: Vec<u32>,
}

impl MeshData {
    fn push_vertex(&mut self, position: Vec3, normal: Vec3) -> u32 {
        let index =
            u32::try_from(self.vertices.len()).expect("a primitive has fewer than 2^32 vertices");
        self.vertices.push(Vertex {
            position: position.to_array(),
            _padding_0: 0.0,
            normal: normal.to_array(),
            _padding_1: 0.0,
        });
        index
    }

    fn push_triangle(&mut self, a: u32, b: u32, c: u32) {
        self.indices.extend_from_slice(&[a, b, c]);
    }
}

/// Where an uploaded mesh lives in the [`MeshCatalog`], and the box that bounds it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct MeshInfo {
    pub(crate) first_vertex: u32,
    pub(crate) vertex_count: u32,
    pub(crate) first_index: u32,
    pub(crate) index_count: u32,
    /// Centre of the mesh's axis-aligned bounding box, local frame.
    pub(crate) bounds_center: Vec3,
    /// Half size of that box.
    pub(crate) bounds_half_extents: Vec3,
}

/// Every uploaded mesh, on the CPU: their vertices back to back (the GPU holds a copy) and their
/// indices, each mesh's local to its own vertices (batches are indexed from these).
#[derive(Clone, Debug, Default)]
pub(crate) struct MeshCatalog {
    pub(crate) meshes: Vec<MeshInfo>,
    pub(crate) vertices: Vec<Vertex>,
    pub(crate) indices: Vec<u32>,
}

impl MeshCatalog {
    /// Appends a mesh and hands out its id.
    pub(crate) fn add(&mut self, mesh: MeshData) -> MeshId {
        let (low, high) = mesh
            .vertices
            .iter()
            .fold((Vec3::MAX, Vec3::MIN), |(low, high), v| {
                (low.min(v.position.into()), high.max(v.position.into()))
            });
        let id = MeshId(self.meshes.len() as u32);
        self.meshes.push(MeshInfo {
            first_vertex: self.vertices.len() as u32,
            vertex_count: mesh.vertices.len() as u32,
            first_index: self.indices.len() as u32,
            index_count: mesh.indices.len() as u32,
            bounds_center: (low + high) / 2.0,
            bounds_half_extents: (high - low) / 2.0,
        });
        self.vertices.extend_from_slice(&mesh.vertices);
        self.indices.extend_from_slice(&mesh.indices);
        id
    }

    /// Bits of a batch index that address a vertex within its mesh: enough for the largest mesh.
    pub(crate) fn vertex_bits(&self) -> u32 {
        let largest = self
            .meshes
            .iter()
            .map(|mesh| mesh.vertex_count)
            .max()
            .unwrap_or(1);
        largest.next_power_of_two().trailing_zeros()
    }
}

impl MeshDesc {
    /// Checks the description and builds its triangles.
    pub(crate) fn tessellate(&self) -> Result<MeshData> {
        match self {
            MeshDesc::Cuboid { half_extents } => {
                let [x, y, z] = half_extents.to_array();
                positive("cuboid half_extents.x", x)?;
                positive("cuboid half_extents.y", y)?;
                positive("cuboid half_extents.z", z)?;
                Ok(cuboid(*half_extents))
            }
            MeshDesc::Sphere { radius } => {
                positive("sphere radius", *radius)?;
                Ok(sphere(*radius))
            }
            MeshDesc::Capsule {
                half_height,
                radius,
            } => {
                positive("capsule half_height", *half_height)?;
                positive("capsule radius", *radius)?;
                Ok(capsule(*half_height, *radius))
            }
            MeshDesc::Cylinder {
                half_height,
                radius,
            } => {
                positive("cylinder half_height", *half_height)?;
                positive("cylinder radius", *radius)?;
                Ok(cylinder(*half_height, *radius))
            }
            MeshDesc::ConvexHull { points } => convex_hull(points),
        }
    }
}

fn positive(what: &str, value: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidMesh {
            reason: format!("{what} is {value}; it must be finite and > 0"),
        })
    }
}

fn cuboid(half_extents: Vec3) -> MeshData {
    let mut mesh = MeshData::default();
    let axes = [Vec3::X, Vec3::Y, Vec3::Z];
    for axis in 0..3 {
        for sign in [1.0f32, -1.0] {
            let normal = axes[axis] * sign;
            // Tangents with u x v = normal, so the corners below run counter-clockwise seen from
            // outside.
            let (u, v) = if sign > 0.0 {
                (axes[(axis + 1) % 3], axes[(axis + 2) % 3])
            } else {
                (axes[(axis + 2) % 3], axes[(axis + 1) % 3])
            };
            let corner = |su: f32, sv: f32| (normal + u * su + v * sv) * half_extents;
            let first = mesh.push_vertex(corner(-1.0, -1.0), normal);
            mesh.push_vertex(corner(1.0, -1.0), normal);
            mesh.push_vertex(corner(1.0, 1.0), normal);
            mesh.push_vertex(corner(-1.0, 1.0), normal);
            mesh.push_triangle(first, first + 1, first + 2);
            mesh.push_triangle(first, first + 2, first + 3);
        }
    }
    mesh
}

/// One ring of a surface of revolution about +Y: its radius and height, and the outward normal's
/// radial and axial components.
#[derive(Clone, Copy)]
struct Ring {
    radius: f32,
    y: f32,
    normal_radial: f32,
    normal_y: f32,
}

/// A smooth surface of revolution about +Y from rings ordered top to bottom. Rings of radius 0 are
/// poles and get triangles instead of quads.
fn revolve(mesh: &mut MeshData, rings: &[Ring]) {
    let segments = ROUND_SEGMENTS;
    let first_ring = mesh.vertices.len() as u32;
    for ring in rings {
        for segment in 0..segments {
            let angle = std::f32::consts::TAU * segment as f32 / segments as f32;
            let (sin, cos) = angle.sin_cos();
            let position = Vec3::new(ring.radius * cos, ring.y, ring.radius * sin);
            let normal = Vec3::new(
                ring.normal_radial * cos,
                ring.normal_y,
                ring.normal_radial * sin,
            );
            mesh.push_vertex(position, normal.normalize());
        }
    }
    let at = |ring: usize, segment: u32| first_ring + ring as u32 * segments + segment % segments;
    for ring in 0..rings.len() - 1 {
        for segment in 0..segments {
            // a, b on the upper ring (b one step further round), c, d below them.
            let (a, b) = (at(ring, segment), at(ring, segment + 1));
            let (c, d) = (at(ring + 1, segment), at(ring + 1, segment + 1));
            if rings[ring].radius > 0.0 {
                mesh.push_triangle(a, b, d);
            }
            if rings[ring + 1].radius > 0.0 {
                mesh.push_triangle(a, d, c);
            }
        }
    }
}

/// Rings of a hemisphere-like arc: polar angles from `start` to `end` (radians from +Y), centred at
/// height `center_y`.
fn arc_rings(
    radius: f32,
    center_y: f32,
    start: f32,
    end: f32,
    steps: u32,
) -> impl Iterator<Item = Ring> {
    (0..=steps).map(move |step| {
        let polar = start + (end - start) * step as f32 / steps as f32;
        let (sin, cos) = polar.sin_cos();
        // Exact zeros at the poles, so that they are recognised as such.
        let sin = if polar == 0.0 || polar == std::f32::consts::PI {
            0.0
        } else {
            sin
        };
        Ring {
            radius: radius * sin,
            y: center_y + radius * cos,
            normal_radial: sin,
            normal_y: cos,
        }
    })
}

fn sphere(radius: f32) -> MeshData {
    let mut mesh = MeshData::default();
    let rings: Vec<Ring> =
        arc_rings(radius, 0.0, 0.0, std::f32::consts::PI, ROUND_SEGMENTS / 2).collect();
    revolve(&mut mesh, &rings);
    mesh
}

fn capsule(half_height: f32, radius: f32) -> MeshData {
    use std::f32::consts::{FRAC_PI_2, PI};
    let mut mesh = MeshData::default();
    let steps = ROUND_SEGMENTS / 4;
    // The two equators are consecutive rings, so the quads between them form the cylinder.
    let rings: Vec<Ring> = arc_rings(radius, half_height, 0.0, FRAC_PI_2, steps)
        .chain(arc_rings(radius, -half_height, FRAC_PI_2, PI, steps))
        .collect();
    revolve(&mut mesh, &rings);
    mesh
}

fn cylinder(half_height: f32, radius: f32) -> MeshData {
    let mut mesh = MeshData::default();
    let side = |y| Ring {
        radius,
        y,
        normal_radial: 1.0,
        normal_y: 0.0,
    };
    revolve(&mut mesh, &[side(half_height), side(-half_height)]);
    for (y, normal) in [(half_height, Vec3::Y), (-half_height, Vec3::NEG_Y)] {
        let center = mesh.push_vertex(Vec3::new(0.0, y, 0.0), normal);
        let rim: Vec<u32> = (0..ROUND_SEGMENTS)
            .map(|segment| {
                let angle = std::f32::consts::TAU * segment as f32 / ROUND_SEGMENTS as f32;
                let (sin, cos) = angle.sin_cos();
                mesh.push_vertex(Vec3::new(radius * cos, y, radius * sin), normal)
            })
            .collect();
        for segment in 0..rim.len() {
            let (this, next) = (rim[segment], rim[(segment + 1) % rim.len()]);
            // Going round with increasing angle turns towards -Y (x cross z), so the top cap takes
            // its rim backwards.
            if normal.y > 0.0 {
                mesh.push_triangle(center, next, this);
            } else {
                mesh.push_triangle(center, this, next);
            }
        }
    }
    mesh
}

fn convex_hull(points: &[Vec3]) -> Result<MeshData> {
    if points.len() < 4 {
        return Err(Error::InvalidMesh {
            reason: format!(
                "a convex hull needs at least 4 points, got {}",
                points.len()
            ),
        });
    }
    if let Some(index) = points.iter().position(|point| !point.is_finite()) {
        return Err(Error::InvalidMesh {
            reason: format!("convex hull point {index} is not finite: {}", points[index]),
        });
    }
    let (vertices, triangles) =
        parry3d::transformation::try_convex_hull(points).map_err(|error| Error::InvalidMesh {
            reason: format!(
                "convex hull of {} points failed ({error:?}); are they all in one plane?",
                points.len()
            ),
        })?;
    let centroid = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
    let mut mesh = MeshData::default();
    for [a, b, c] in triangles {
        let (mut pa, pb, mut pc) = (
            vertices[a as usize],
            vertices[b as usize],
            vertices[c as usize],
        );
        let mut normal = (pb - pa).cross(pc - pa);
        if normal.length_squared() <= f32::EPSILON * f32::EPSILON {
            continue;
        }
        // Whatever winding the hull routine uses, face away from the inside.
        if normal.dot((pa + pb + pc) / 3.0 - centroid) < 0.0 {
            std::mem::swap(&mut pa, &mut pc);
            normal = -normal;
        }
        let normal = normal.normalize();
        let first = mesh.push_vertex(pa, normal);
        mesh.push_vertex(pb, normal);
        mesh.push_vertex(pc, normal);
        mesh.push_triangle(first, first + 1, first + 2);
    }
    // The enclosed volume (divergence theorem over the outward triangles) against the size of the
    // bounding box tells a solid from a flat or collinear point set.
    let volume: f32 = mesh
        .indices
        .chunks(3)
        .map(|t| {
            let [a, b, c] =
                [0, 1, 2].map(|k| Vec3::from(mesh.vertices[t[k] as usize].position) - centroid);
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    let (low, high) = vertices
        .iter()
        .fold((Vec3::MAX, Vec3::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
    let extent = (high - low).max_element();
    // (Written so that a NaN volume also counts as flat.)
    if volume.is_nan() || volume <= 1e-6 * extent * extent * extent {
        return Err(Error::InvalidMesh {
            reason: format!(
                "convex hull of {} points is flat (all points in one plane)",
                points.len()
            ),
        });
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_shapes() -> Vec<(&'static str, MeshDesc)> {
        vec![
            (
                "cuboid",
                MeshDesc::Cuboid {
                    half_extents: Vec3::new(0.5, 0.2, 0.1),
                },
            ),
            ("sphere", MeshDesc::Sphere { radius: 0.3 }),
            (
                "capsule",
                MeshDesc::Capsule {
                    half_height: 0.2,
                    radius: 0.05,
                },
            ),
            (
                "cylinder",
                MeshDesc::Cylinder {
                    half_height: 0.1,
                    radius: 0.4,
                },
            ),
            (
                "hull",
                MeshDesc::ConvexHull {
                    points: vec![
                        Vec3::ZERO,
                        Vec3::X,
                        Vec3::Y,
                        Vec3::Z,
                        Vec3::new(0.1, 0.1, 0.1), // inside: not a hull vertex
                        Vec3::new(0.6, 0.6, 0.6),
                    ],
                },
            ),
        ]
    }

    /// Every shape is convex and contains its own origin or centroid, so each triangle must face
    /// away from that interior point, and its vertex normals must agree with its face.
    #[test]
    fn triangles_wind_counter_clockwise_seen_from_outside() {
        for (name, desc) in all_shapes() {
            let mesh = desc.tessellate().unwrap();
            assert!(
                mesh.indices.len() % 3 == 0 && !mesh.indices.is_empty(),
                "{name}"
            );
            let positions: Vec<Vec3> = mesh
                .vertices
                .iter()
                .map(|v| Vec3::from(v.position))
                .collect();
            let interior = positions.iter().copied().sum::<Vec3>() / positions.len() as f32;
            for triangle in mesh.indices.chunks(3) {
                let [a, b, c] = [0, 1, 2].map(|k| triangle[k] as usize);
                let face = (positions[b] - positions[a]).cross(positions[c] - positions[a]);
                assert!(
                    face.length() > 0.0,
                    "{name}: degenerate triangle {triangle:?}"
                );
                let outward = (positions[a] + positions[b] + positions[c]) / 3.0 - interior;
                assert!(
                    face.dot(outward) > 0.0,
                    "{name}: triangle {triangle:?} faces inwards"
                );
                for k in [a, b, c] {
                    let normal = Vec3::from(mesh.vertices[k].normal);
                    assert!(
                        (normal.length() - 1.0).abs() < 1e-5,
                        "{name}: normal not unit"
                    );
                    assert!(
                        normal.dot(face) > 0.0,
                        "{name}: vertex normal disagrees with its face"
                    );
                }
            }
        }
    }

    #[test]
    fn shapes_have_the_sizes_they_were_given() {
        let extent = |desc: MeshDesc| {
            let mesh = desc.tessellate().unwrap();
            let (mut low, mut high) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
            for vertex in &mesh.vertices {
                low = low.min(vertex.position.into());
                high = high.max(vertex.position.into());
            }
            (low, high)
        };
        let close = |a: Vec3, b: Vec3| (a - b).abs().max_element() < 1e-5;
        let (low, high) = extent(MeshDesc::Cuboid {
            half_extents: Vec3::new(0.5, 0.2, 0.1),
        });
        assert!(close(low, Vec3::new(-0.5, -0.2, -0.1)) && close(high, Vec3::new(0.5, 0.2, 0.1)));
        let (low, high) = extent(MeshDesc::Capsule {
            half_height: 0.2,
            radius: 0.05,
        });
        assert!(
            close(low, Vec3::new(-0.05, -0.25, -0.05)) && close(high, Vec3::new(0.05, 0.25, 0.05)),
            "{low} {high}"
        );
        let (low, high) = extent(MeshDesc::Cylinder {
            half_height: 0.1,
            radius: 0.4,
        });
        assert!(
            close(low, Vec3::new(-0.4, -0.1, -0.4)) && close(high, Vec3::new(0.4, 0.1, 0.4)),
            "{low} {high}"
        );
        let (low, high) = extent(MeshDesc::Sphere { radius: 0.3 });
        assert!(
            close(low, Vec3::splat(-0.3)) && close(high, Vec3::splat(0.3)),
            "{low} {high}"
        );
    }

    #[test]
    fn the_catalog_places_meshes_back_to_back_with_their_bounds() {
        let mut catalog = MeshCatalog::default();
        let cube = catalog.add(cuboid(Vec3::new(0.5, 0.2, 0.1)));
        let ball = catalog.add(sphere(0.3));
        assert_eq!((cube.index(), ball.index()), (0, 1));
        let (first, second) = (catalog.meshes[0], catalog.meshes[1]);
        assert_eq!(
            (first.first_vertex, first.vertex_count, first.index_count),
            (0, 24, 36)
        );
        assert_eq!(second.first_vertex, 24);
        assert_eq!(second.first_index, 36);
        assert_eq!(catalog.vertices.len() as u32, 24 + second.vertex_count);
        assert!((first.bounds_half_extents - Vec3::new(0.5, 0.2, 0.1)).length() < 1e-6);
        assert!(first.bounds_center.length() < 1e-6);
        // The sphere has more vertices than the cube: its count sets the address bits.
        assert_eq!(
            catalog.vertex_bits(),
            second.vertex_count.next_power_of_two().trailing_zeros()
        );
        assert!(1 << catalog.vertex_bits() >= second.vertex_count);
    }

    #[test]
    fn the_hull_drops_interior_points() {
        let desc = &all_shapes()[4].1;
        let mesh = desc.tessellate().unwrap();
        assert!(
            mesh.vertices
                .iter()
                .all(|v| Vec3::from(v.position) != Vec3::new(0.1, 0.1, 0.1))
        );
    }

    #[test]
    fn bad_descriptions_are_errors_that_name_the_field() {
        let cases = [
            (MeshDesc::Sphere { radius: 0.0 }, "sphere radius"),
            (
                MeshDesc::Cuboid {
                    half_extents: Vec3::new(1.0, f32::NAN, 1.0),
                },
                "half_extents.y",
            ),
            (
                MeshDesc::Capsule {
                    half_height: -1.0,
                    radius: 0.1,
                },
                "capsule half_height",
            ),
            (
                MeshDesc::Cylinder {
                    half_height: 1.0,
                    radius: f32::INFINITY,
                },
                "cylinder radius",
            ),
            (
                MeshDesc::ConvexHull {
                    points: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
                },
                "at least 4 points",
            ),
            (
                MeshDesc::ConvexHull {
                    points: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)],
                },
                "plane",
            ),
        ];
        for (desc, needle) in cases {
            let message = desc.tessellate().unwrap_err().to_string();
            assert!(
                message.contains(needle),
                "{message:?} should mention {needle:?}"
            );
        }
    }
}
