// One pass, two targets: shaded colour (location 0) and the object id (location 1).
//
// Vertex pulling: there are no vertex buffers. Each index names an instance slot (high bits) and
// a vertex of that instance's mesh (low `vertex_bits` bits), so one draw covers a whole scene.
// Per scene: a uniform block at a dynamic offset.

struct SceneUniform {
    clip_from_world: mat4x4<f32>,
    // xyz: camera position in the world.
    camera_position: vec4<f32>,
    // xyz: unit direction towards the light.
    light_direction: vec4<f32>,
    // rgb: light colour; a: ambient strength.
    light_color_ambient: vec4<f32>,
    // Low bits of an index that address the vertex within its mesh.
    vertex_bits: u32,
};

struct Vertex {
    position: vec4<f32>,
    normal: vec4<f32>,
};

struct InstanceData {
    world_from_local: mat4x4<f32>,
    // Inverse transpose of the linear part.
    normal_from_local: mat3x3<f32>,
    // rgb: diffuse colour; a: specular weight.
    material: vec4<f32>,
    object_id: u32,
    // Where this instance's mesh starts in `vertices`.
    first_vertex: u32,
};

@group(0) @binding(0) var<uniform> scene: SceneUniform;
@group(0) @binding(1) var<storage, read> vertices: array<Vertex>;
@group(0) @binding(2) var<storage, read> instances: array<InstanceData>;

struct VertexOut {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) color: vec3<f32>,
    @location(1) @interpolate(flat) object_id: u32,
};

// Blinn-Phong exponent: a broad highlight, as on painted metal or plastic.
const SHININESS: f32 = 32.0;

// Lighting is computed per vertex and interpolated (Gouraud shading, as in fixed-function OpenGL
// and MuJoCo's renderer): on a CPU rasterizer the fragment stage is the main cost, and at 84x84
// the difference to per-pixel lighting is a fraction of a grey level on most pixels.
@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> VertexOut {
    let instance = instances[index >> scene.vertex_bits];
    let vertex = vertices[instance.first_vertex + (index & ((1u << scene.vertex_bits) - 1u))];
    let world = instance.world_from_local * vec4<f32>(vertex.position.xyz, 1.0);
    let normal = normalize(instance.normal_from_local * vertex.normal.xyz);
    let to_light = scene.light_direction.xyz;
    let to_eye = normalize(scene.camera_position.xyz - world.xyz);
    let diffuse = max(dot(normal, to_light), 0.0);
    let halfway = normalize(to_light + to_eye);
    let highlight = select(0.0, pow(max(dot(normal, halfway), 0.0), SHININESS), diffuse > 0.0);
    let light = scene.light_color_ambient.rgb;
    let ambient = scene.light_color_ambient.a;
    let rgb = instance.material.rgb * (ambient + diffuse * light) + instance.material.a * highlight * light;
    var out: VertexOut;
    out.clip_position = scene.clip_from_world * world;
    out.color = clamp(rgb, vec3<f32>(0.0), vec3<f32>(1.0));
    out.object_id = instance.object_id;
    return out;
}

struct FragmentOut {
    @location(0) color: vec4<f32>,
    @location(1) object_id: u32,
};

@fragment
fn fs_main(in: VertexOut) -> FragmentOut {
    var out: FragmentOut;
    out.color = vec4<f32>(in.color, 1.0);
    out.object_id = in.object_id;
    return out;
}
