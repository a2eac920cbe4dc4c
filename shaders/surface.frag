#version 330 core
// Surface pass, fragment stage: parallax uv (technique by define, see parallax.glsl), faded out
// with the mip level (lod.glsl), soft self-shadows (shadow.glsl), then Blinn-Phong with the albedo
// and normal maps in tangent space, or a debug view; USE_DEPTH_OFFSET writes the depth of the
// parallax hit.
//
// Defines besides the techniques': USE_DEPTH_OFFSET - pixel depth offset (below). A define, not a
// uniform: a shader that writes gl_FragDepth at all loses early depth testing on most GPUs, even
// where it writes gl_FragCoord.z, so the plain program must not contain the write.

#include "common/color.glsl"
#include "common/tbn.glsl"
#include "common/lighting.glsl"
#include "common/debug.glsl"
#include "parallax.glsl"
#include "lod.glsl"
#include "shadow.glsl"
#ifdef USE_DISPLACEMENT
#include "shadow_map.glsl"
#endif

in vec3 v_position;
in vec3 v_normal;
in vec4 v_tangent;
in vec2 v_uv;
in vec3 v_view_ts;
in vec3 v_light_ts;
in vec3 v_shape;   // shape operator in the tangent frame, 1 / object units (surface.vert)

uniform sampler2D u_albedo_map;   // linear RGB (decoded from sRGB on upload)
uniform sampler2D u_normal_map;   // linear, rgb = n * 0.5 + 0.5, green per u_green_sign
uniform sampler2D u_depth_map;    // .r = depth, white = deep
uniform float u_green_sign;       // +1: 'gl' normal map, -1: 'dx' (green flipped)
uniform bool u_normal_mapping;    // false: shade with the polygon normal (the `flat` technique)
uniform bool u_discard_outside;   // drop fragments whose shifted uv leaves [0, 1] (planes)
uniform int u_debug_view;         // DEBUG_* in common/debug.glsl
uniform float u_heat_max;         // sample count shown as red in DEBUG_SAMPLES

#ifdef USE_DEPTH_OFFSET
uniform mat4 u_view_proj;
uniform vec3 u_eye;
// u_displace_scale (object units at depth 1) is declared by parallax.glsl
#endif

layout(location = 0) out vec4 out_color;  // sRGB-encoded colour; alpha 1 = drawn, 0 = background
// r: depth samples, g: depth at the final uv, b: parallax strength after the LOD fade,
// a: object id (1 = this surface; probe.frag writes 2)
layout(location = 1) out vec4 out_stats;

void main()
{
    // Derivatives first, in uniform control flow; every later lookup reuses them.
    vec2 duv_dx = dFdx(v_uv);
    vec2 duv_dy = dFdy(v_uv);
    vec3 V = normalize(v_view_ts);
    vec3 L = normalize(v_light_ts);

    vec2 uv = v_uv;
    float samples = 0.0;
    float hit_depth = 0.0;
    float strength = 1.0;
    float visibility = 1.0;
    float lod = 0.0;
    float chart_r = 0.0;
#ifdef HAS_PARALLAX
    lod = parallax_lod(u_depth_map, duv_dx, duv_dy);
    strength = lod_fade_strength(lod);
    chart_r = chart_radius(v_uv);
    bool missed = false;
    uv = parallax_uv_curved(u_depth_map, v_uv, duv_dx, duv_dy, V, strength, chart_r, v_shape, hit_depth,
                            samples, missed);
    // the eye ray left the relief over the curved reference without meeting it: outside the
    // relief's silhouette (the low-poly covers more than the surface it stands for)
    if (missed)
        discard;
    if (u_discard_outside && (any(lessThan(uv, vec2(0.0))) || any(greaterThan(uv, vec2(1.0)))))
        discard;
#endif

    vec3 albedo = textureGrad(u_albedo_map, uv, duv_dx, duv_dy).rgb;
    vec3 n = vec3(0.0, 0.0, 1.0);
    if (u_normal_mapping)
        n = normalize(decode_normal(textureGrad(u_normal_map, uv, duv_dx, duv_dy).rgb, u_green_sign));
    float depth = textureGrad(u_depth_map, uv, duv_dx, duv_dy).r;
#ifdef USE_DISPLACEMENT
    // the reference: real geometry casting real (shadow-mapped, soft) shadows
    // (u_shadows is a uniform: the derivatives inside are taken in uniform control flow)
    if (u_shadows || u_debug_view == DEBUG_SHADOW)
        visibility = 1.0 - u_shadow_strength * (1.0 - shadow_map_visibility(v_position, u_shadow_softness));
#endif
#ifdef HAS_PARALLAX
    // From the surface the shading sees (the map at the final uv), so a shadow ray never starts
    // below its own texel.
    // (the shadow debug view shows the term even while the shadows are off)
    visibility = parallax_shadow(u_depth_map, uv, depth, L, duv_dx, duv_dy, u_height_scale * strength,
                                 vec3(v_uv, chart_r), u_shadows || u_debug_view == DEBUG_SHADOW, samples);
#endif

#ifdef USE_DEPTH_OFFSET
    // Pixel depth offset. The parallax hit lies on the eye ray, (hit_depth - d0) * strength * depth
    // range (object units) below the polygon's plane (negative: above it, in front of the polygon,
    // where the relief rises out of a reference plane d0 > 0); along the unit eye ray that is that
    // depth / V.z (V tangent space, V.z = cos of the view angle, guarded like the search's). Its clip
    // position gives the window depth, mapped by glDepthRange like the fixed-function depth.
    vec3 eye_dir = normalize(u_eye - v_position);
    float along_ray = (hit_depth - u_reference_depth) * strength * u_displace_scale
                      / max(V.z, PARALLAX_MIN_VIEW_Z);
    vec4 clip = u_view_proj * vec4(v_position - eye_dir * along_ray, 1.0);
    float ndc_z = clip.z / clip.w;
    gl_FragDepth = clamp(0.5 * gl_DepthRange.diff * ndc_z + 0.5 * (gl_DepthRange.near + gl_DepthRange.far),
                         0.0, 1.0);
#endif

    vec3 color = linear_to_srgb(blinn_phong_shadowed(albedo, n, L, V, visibility));
    if (u_debug_view == DEBUG_DEPTH)
        color = vec3(depth);
    else if (u_debug_view == DEBUG_NORMALS)
        color = tangent_to_world(v_normal, v_tangent, n) * 0.5 + 0.5;
    else if (u_debug_view == DEBUG_UV)
        color = vec3(fract(uv), 0.0);
    else if (u_debug_view == DEBUG_TANGENT)
        color = normalize(v_tangent.xyz) * 0.5 + 0.5;
    else if (u_debug_view == DEBUG_BITANGENT)
        color = normalize(tangent_frame(v_normal, v_tangent)[1]) * 0.5 + 0.5;
    else if (u_debug_view == DEBUG_SAMPLES)
        color = heat_color(samples / max(u_heat_max, 1.0));
    else if (u_debug_view == DEBUG_SHADOW)
        color = vec3(visibility);
    else if (u_debug_view == DEBUG_LOD)
        color = heat_color((lod + 2.0) / 10.0) * (0.35 + 0.65 * strength);

    out_color = vec4(color, 1.0);
    out_stats = vec4(samples, depth, strength, 1.0);
}
