// three.js port, fragment stage: our surface shading (shaders/surface.frag without the displaced
// reference, the debug views, the pixel depth offset and the chart clamp: u_chart_clamp is false
// here, the march may read across an atlas's chart borders; see docs/ENGINES.md) as a function the MeshStandardMaterial
// patch calls first thing in main(). Before it, the page inlines common/color.glsl, common/tbn.glsl,
// common/lighting.glsl, parallax.glsl, lod.glsl and shadow.glsl unchanged: the techniques are the
// very code the desktop viewer runs (it is GLSL ES 3.0 clean: explicit float() conversions,
// textureGrad / textureLod, loops bounded by PARALLAX_MAX_LAYERS).
//
// Technique defines as viewer/techniques.py: USE_PARALLAX_OFFSET, USE_STEEP, USE_POM, USE_RELIEF,
// USE_CONE, USE_ADAPTIVE_LAYERS. u_lighting: 0 = ours (Blinn-Phong, lighting.glsl, written over
// three's result at the end of main), 1 = three.js PBR with the parallax uv.

in vec2 v_uv;
in vec3 v_view_ts;
in vec3 v_light_ts;

uniform sampler2D u_albedo_map;   // linear RGB
uniform sampler2D u_normal_map;   // linear, rgb = n * 0.5 + 0.5, green per u_green_sign
uniform sampler2D u_depth_map;    // .r = depth, white = deep
uniform float u_green_sign;
uniform bool u_normal_mapping;
uniform int u_lighting;

// Parallax uv and our shaded colour (sRGB-encoded) of this fragment.
void parallax_surface(out vec2 uv, out vec3 color)
{
    // derivatives first, in uniform control flow; every later lookup reuses them
    vec2 duv_dx = dFdx(v_uv);
    vec2 duv_dy = dFdy(v_uv);
    vec3 V = normalize(v_view_ts);
    vec3 L = normalize(v_light_ts);
    uv = v_uv;
    float samples = 0.0;
    float hit_depth = 0.0;
    float strength = 1.0;
    float visibility = 1.0;
    float chart_r = 0.0;
#ifdef HAS_PARALLAX
    float lod = parallax_lod(u_depth_map, duv_dx, duv_dy);
    strength = lod_fade_strength(lod);
    chart_r = chart_radius(v_uv);
    uv = parallax_uv(u_depth_map, v_uv, duv_dx, duv_dy, V, strength, chart_r, hit_depth, samples);
#endif
    vec3 albedo = textureGrad(u_albedo_map, uv, duv_dx, duv_dy).rgb;
    vec3 n = vec3(0.0, 0.0, 1.0);
    if (u_normal_mapping)
        n = normalize(decode_normal(textureGrad(u_normal_map, uv, duv_dx, duv_dy).rgb, u_green_sign));
    float depth = textureGrad(u_depth_map, uv, duv_dx, duv_dy).r;
#ifdef HAS_PARALLAX
    visibility = parallax_shadow(u_depth_map, uv, depth, L, duv_dx, duv_dy, u_height_scale * strength,
                                 vec3(v_uv, chart_r), u_shadows, samples);
#endif
    color = linear_to_srgb(blinn_phong_shadowed(albedo, n, L, V, visibility));
}
