// Supersampling: each output pixel from the 2x2 block of the double-size render.
// Colour: box filter (the mean). Ids: the most frequent id of the block; a tie goes to the id met
// first in the order top-left, top-right, bottom-left, bottom-right.

@group(0) @binding(0) var fine_color: texture_2d_array<f32>;
@group(0) @binding(1) var fine_ids: texture_2d_array<u32>;
@group(0) @binding(2) var out_color: texture_storage_2d_array<rgba8unorm, write>;
@group(0) @binding(3) var out_ids: texture_storage_2d_array<r32uint, write>;

@compute @workgroup_size(8, 8, 1)
fn downsample(@builtin(global_invocation_id) id: vec3<u32>) {
    let size = textureDimensions(out_color);
    if (id.x >= size.x || id.y >= size.y) {
        return;
    }
    let layer = id.z;
    let origin = id.xy * 2u;
    let offsets = array<vec2<u32>, 4>(vec2<u32>(0u, 0u), vec2<u32>(1u, 0u), vec2<u32>(0u, 1u), vec2<u32>(1u, 1u));

    var color_sum = vec4<f32>(0.0);
    var ids: array<u32, 4>;
    for (var k = 0u; k < 4u; k++) {
        color_sum += textureLoad(fine_color, origin + offsets[k], layer, 0);
        ids[k] = textureLoad(fine_ids, origin + offsets[k], layer, 0).r;
    }

    var best_id = ids[0];
    var best_count = 0u;
    for (var k = 0u; k < 4u; k++) {
        var count = 0u;
        for (var m = 0u; m < 4u; m++) {
            count += select(0u, 1u, ids[m] == ids[k]);
        }
        if (count > best_count) {
            best_count = count;
            best_id = ids[k];
        }
    }

    textureStore(out_color, id.xy, layer, color_sum * 0.25);
    textureStore(out_ids, id.xy, layer, vec4<u32>(best_id, 0u, 0u, 0u));
}
