// One pass, two targets: shaded colour (location 0) and the object id (location 1).
//
// Vertex pulling: there are no vertex buffers. Each index names an instance slot (high bits) and
// a vertex of that instance's mesh (low `vertex_bits` bits), so one draw covers all of a scene's
// instances of one kind (`batch::DrawKind`: the culled face and the texture's pattern).
// Per scene: a uniform block at a dynamic offset.

// One light. Directional lights (position.w = 0) have no cone or attenuation.
struct LightUniform {
    // xyz: unit direction towards a directional light (w = 0) or a spot's position (w = 1).
    position: vec4<f32>,
    // xyz: a spot's unit axis, away from the light; w: the cosine of its cutoff.
    spot_direction: vec4<f32>,
    // rgb: diffuse colour; w: spot exponent.
    diffuse: vec4<f32>,
    // rgb: specular colour.
    specular: vec4<f32>,
    // xyz: constant, linear and quadratic attenuation.
    attenuation: vec4<f32>,
};

const MAX_LIGHTS: u32 = 6u;

struct SceneUniform {
    clip_from_world: mat4x4<f32>,
    // xyz: camera position in the world.
    camera_position: vec4<f32>,
    // rgb: ambient light.
    ambient: vec4<f32>,
    // Low bits of an index that address the vertex within its mesh.
    vertex_bits: u32,
    lights: array<LightUniform, MAX_LIGHTS>,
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
    // The texture's pattern (0: none) and its parameter.
    texture: u32,
    texture_size: f32,
};

@group(0) @binding(0) var<uniform> scene: SceneUniform;
@group(0) @binding(1) var<storage, read> vertices: array<Vertex>;
@group(0) @binding(2) var<storage, read> instances: array<InstanceData>;

struct VertexOut {
    @builtin(position) clip_position: vec4<f32>,
    // Untextured: the final colour. Textured: the diffuse part, which the texture scales.
    @location(0) color: vec3<f32>,
    @location(1) @interpolate(flat) object_id: u32,
    // Textured only: the highlight, added after the texture.
    @location(2) specular: vec3<f32>,
    // The surface point in the instance's frame, in metres (the unit mesh's point times the
    // instance's scale along each local axis).
    @location(3) texture_position: vec3<f32>,
    // Textured only: the pattern's parameter (the pipeline fixes the pattern).
    @location(4) @interpolate(flat) texture_size: f32,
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
    let to_eye = normalize(scene.camera_position.xyz - world.xyz);
    var diffuse_light = vec3<f32>(0.0);
    var highlights = vec3<f32>(0.0);
    // A fixed trip count and no branch on a uniform value: lavapipe (Mesa 22.3) recompiles a
    // shader whose control flow is decided by uniforms at every bind of its uniform block, to
    // inline them (see tests/it/shader_flow.rs). Unused slots hold a light of colour 0.
    for (var i = 0u; i < MAX_LIGHTS; i++) {
        let light = scene.lights[i];
        let is_spot = light.position.w != 0.0;
        let offset = light.position.xyz - world.xyz;
        let distance = length(offset);
        let to_light = select(light.position.xyz, offset / max(distance, 1e-9), is_spot);
        let spot_cos = dot(-to_light, light.spot_direction.xyz);
        let exponent = light.diffuse.w;
        let cone = select(pow(max(spot_cos, 1e-6), exponent), 1.0, exponent == 0.0);
        let a = light.attenuation.xyz;
        let spot = select(0.0, cone, spot_cos >= light.spot_direction.w)
            / (a.x + a.y * distance + a.z * distance * distance);
        let strength = select(1.0, spot, is_spot);
        let diffuse = max(dot(normal, to_light), 0.0);
        let halfway = normalize(to_light + to_eye);
        let highlight = select(0.0, pow(max(dot(normal, halfway), 0.0), SHININESS), diffuse > 0.0);
        diffuse_light += diffuse * strength * light.diffuse.rgb;
        highlights += instance.material.a * highlight * strength * light.specular.rgb;
    }
    let lit = instance.material.rgb * (scene.ambient.rgb + diffuse_light);
    var out: VertexOut;
    out.clip_position = scene.clip_from_world * world;
    out.object_id = instance.object_id;
    out.texture_size = instance.texture_size;
    if (instance.texture == 0u) {
        out.color = clamp(lit + highlights, vec3<f32>(0.0), vec3<f32>(1.0));
        out.specular = vec3<f32>(0.0);
        out.texture_position = vec3<f32>(0.0);
    } else {
        // As OpenGL's texture modulation, which MuJoCo draws with (a textured MJCF material's
        // rgba is white): the light is clamped to 1 before the texture's colour scales it, so a
        // textured surface is never brighter than its texture.
        out.color = instance.material.rgb * min(scene.ambient.rgb + diffuse_light, vec3<f32>(1.0));
        out.specular = highlights;
        let m = instance.world_from_local;
        let scale = vec3<f32>(length(m[0].xyz), length(m[1].xyz), length(m[2].xyz));
        out.texture_position = vertex.position.xyz * scale;
    }
    return out;
}

// ---- Procedural textures: functions of the surface point p (m, instance frame) -> a factor
// around 1 on the diffuse colour. Integer hashing keeps them identical on every device.

// A hash of a lattice cell to [0, 1).
fn hash(cell: vec3<i32>) -> f32 {
    let c = bitcast<vec3<u32>>(cell);
    var h = (c.x * 0x8da6b343u) ^ (c.y * 0xd8163841u) ^ (c.z * 0xcb1ab31fu);
    h = (h ^ (h >> 16u)) * 0x7feb352du;
    h = (h ^ (h >> 15u)) * 0x846ca68bu;
    h = h ^ (h >> 16u);
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

// Value noise in [0, 1]: lattice values smoothly interpolated.
fn noise(p: vec3<f32>) -> f32 {
    let cell = floor(p);
    let f = p - cell;
    let u = f * f * (3.0 - 2.0 * f);
    let c = vec3<i32>(cell);
    let x00 = mix(hash(c), hash(c + vec3<i32>(1, 0, 0)), u.x);
    let x10 = mix(hash(c + vec3<i32>(0, 1, 0)), hash(c + vec3<i32>(1, 1, 0)), u.x);
    let x01 = mix(hash(c + vec3<i32>(0, 0, 1)), hash(c + vec3<i32>(1, 0, 1)), u.x);
    let x11 = mix(hash(c + vec3<i32>(0, 1, 1)), hash(c + vec3<i32>(1, 1, 1)), u.x);
    return mix(mix(x00, x10, u.y), mix(x01, x11, u.y), u.z);
}

// Detail finer than a pixel would alias into speckle: each term fades out as its feature size
// (1 / frequency, m) approaches the pixel's footprint on the surface, `blur` (m).
fn fade(frequency: f32, blur: f32) -> f32 {
    return clamp(1.5 - 2.0 * blur * frequency, 0.0, 1.0);
}

// How much of a pixel of footprint `width` (m) at distance `distance` (m) from the centre of a
// line of half-width `half` (m) the line covers: box-filtered, so that a line thinner than a pixel
// darkens it by its share instead of flickering between hit and miss.
fn line_coverage(distance: f32, half: f32, width: f32) -> f32 {
    let w = max(width, 1e-6);
    return min(clamp((half + 0.5 * w - distance) / w, 0.0, 1.0), 2.0 * half / w);
}

fn pattern(texture: u32, p: vec3<f32>, size: f32, footprint: vec3<f32>) -> f32 {
    let blur = max(footprint.x, max(footprint.y, footprint.z));
    switch texture {
        // Metal: fine mottling, +-3 %.
        case 1u: {
            return 1.0 + 0.06 * fade(90.0, blur) * (noise(p * 90.0) - 0.5);
        }
        // Marble: soft clouds, +-5 %, with faint darker veins.
        case 2u: {
            let clouds = 0.6 * noise(p * 14.0) + 0.4 * fade(45.0, blur) * noise(p * 45.0);
            let vein = 1.0 - abs(sin(30.0 * (p.x + 0.6 * p.y + 0.3 * p.z) + 7.0 * clouds));
            return 1.0 + 0.1 * (clouds - 0.5) - 0.08 * fade(60.0, blur) * smoothstep(0.9, 1.0, vein);
        }
        // Wood: growth rings around an axis along the local y (off the instance's centre, so
        // every face shows bands), wavy with noise, +-6 %.
        case 3u: {
            let wave = noise(p * vec3<f32>(25.0, 3.0, 25.0));
            let grain = sin(6.2831853 * (length(p.xz + vec2<f32>(0.31, 0.17)) * 45.0 + 1.5 * wave));
            return 1.0 + 0.05 * fade(45.0, blur) * grain
                + 0.04 * fade(120.0, blur) * (noise(p * 120.0) - 0.5);
        }
        // Ceramic: near-uniform glaze, +-2 %.
        case 4u: {
            return 1.0 + 0.04 * fade(40.0, blur) * (noise(p * 40.0) - 0.5);
        }
        // Tiles in the local xy plane: a shade per tile, speckle, dark grout 2 % of a tile wide.
        case 5u: {
            let q = p.xy / size;
            let tile = floor(q);
            let f = q - tile;
            let to_grout = min(f, 1.0 - f) * size;
            let half = 0.01 * size;
            let grout = max(
                line_coverage(to_grout.x, half, footprint.x),
                line_coverage(to_grout.y, half, footprint.y),
            );
            let shade = 1.0 + 0.08 * (hash(vec3<i32>(vec2<i32>(tile), 7)) - 0.5)
                + 0.06 * fade(60.0, blur) * (noise(p * 60.0) - 0.5);
            return mix(shade, 0.55, grout);
        }
        default: {
            return 1.0;
        }
    }
}

struct FragmentOut {
    @location(0) color: vec4<f32>,
    @location(1) object_id: u32,
};

// Untextured instances: the interpolated colour. A separate entry point (and pipeline), because
// lavapipe runs both sides of a branch whenever it cannot prove the branch uniform, so a texture
// branch here would shade every untextured pixel at a textured pixel's cost.
@fragment
fn fs_flat(in: VertexOut) -> FragmentOut {
    var out: FragmentOut;
    out.color = vec4<f32>(in.color, 1.0);
    out.object_id = in.object_id;
    return out;
}

// The pattern of a textured pipeline, set when the pipeline is made (one per pattern, so that the
// `switch` in `pattern` folds away: lavapipe would otherwise compute every case on every pixel).
override TEXTURE: u32 = 0u;

// Textured instances: the texture scales the diffuse part, then the highlight is added.
@fragment
fn fs_textured(in: VertexOut) -> FragmentOut {
    // The pixel's footprint on the surface, per axis of the instance frame (m).
    let footprint = fwidth(in.texture_position);
    let factor = pattern(TEXTURE, in.texture_position, in.texture_size, footprint);
    var out: FragmentOut;
    out.color = vec4<f32>(clamp(in.color * factor + in.specular, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    out.object_id = in.object_id;
    return out;
}
