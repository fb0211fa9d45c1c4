// One pass, two targets: shaded colour (location 0) and the object id (location 1).
//
// Per scene: a uniform block at a dynamic offset. Per instance: an instance-rate vertex buffer
// with the model matrix, the normal matrix, the material and the object id.

struct SceneUniform {
    clip_from_world: mat4x4<f32>,
    // xyz: camera position in the world.
    camera_position: vec4<f32>,
    // xyz: unit direction towards the light.
    light_direction: vec4<f32>,
    // rgb: light colour; a: ambient strength.
    light_color_ambient: vec4<f32>,
};

@group(0) @binding(0) var<uniform> scene: SceneUniform;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) model_0: vec4<f32>,
    @location(3) model_1: vec4<f32>,
    @location(4) model_2: vec4<f32>,
    @location(5) model_3: vec4<f32>,
    @location(6) normal_0: vec4<f32>,
    @location(7) normal_1: vec4<f32>,
    @location(8) normal_2: vec4<f32>,
    // rgb: diffuse colour; a: specular weight.
    @location(9) material: vec4<f32>,
    @location(10) object_id: u32,
};

struct VertexOut {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) world_position: vec3<f32>,
    @location(1) world_normal: vec3<f32>,
    @location(2) @interpolate(flat) material: vec4<f32>,
    @location(3) @interpolate(flat) object_id: u32,
};

@vertex
fn vs_main(in: VertexIn) -> VertexOut {
    let world_from_local = mat4x4<f32>(in.model_0, in.model_1, in.model_2, in.model_3);
    let normal_from_local = mat3x3<f32>(in.normal_0.xyz, in.normal_1.xyz, in.normal_2.xyz);
    let world = world_from_local * vec4<f32>(in.position, 1.0);
    var out: VertexOut;
    out.clip_position = scene.clip_from_world * world;
    out.world_position = world.xyz;
    out.world_normal = normal_from_local * in.normal;
    out.material = in.material;
    out.object_id = in.object_id;
    return out;
}

struct FragmentOut {
    @location(0) color: vec4<f32>,
    @location(1) object_id: u32,
};

// Blinn-Phong exponent: a broad highlight, as on painted metal or plastic.
const SHININESS: f32 = 32.0;

@fragment
fn fs_main(in: VertexOut) -> FragmentOut {
    let normal = normalize(in.world_normal);
    let to_light = scene.light_direction.xyz;
    let to_eye = normalize(scene.camera_position.xyz - in.world_position);
    let diffuse = max(dot(normal, to_light), 0.0);
    let halfway = normalize(to_light + to_eye);
    let highlight = select(0.0, pow(max(dot(normal, halfway), 0.0), SHININESS), diffuse > 0.0);
    let light = scene.light_color_ambient.rgb;
    let ambient = scene.light_color_ambient.a;
    let rgb = in.material.rgb * (ambient + diffuse * light) + in.material.a * highlight * light;
    var out: FragmentOut;
    out.color = vec4<f32>(clamp(rgb, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    out.object_id = in.object_id;
    return out;
}
