// Soft self-shadowing: Tatarchuk 2006, "Practical parallax occlusion mapping with approximate soft
// shadows for detailed surface rendering" (I3D 2006 / SIGGRAPH 2006 course, ch. 5): from the
// displaced point, sample the height field along the ray towards the light and estimate the
// light's visibility from how far the blockers rise above that ray.
//
// Model. The light is a disc of angular radius u_shadow_softness (radians) around the direction L.
// Seen from the displaced point, a blocker at horizontal distance x that rises r above the point
// hides the sky up to the elevation atan(r / x). The highest such horizon along the light's
// azimuth, compared with the light's elevation, gives the visible part of the disc: a linear ramp
// from fully lit (horizon one radius below the light's centre) to fully shadowed (one radius
// above). The penumbra so widens with the blocker-receiver distance, as an area light's does
// (Tatarchuk's w_p = w_s (d_r - d_b) / d_b). u_shadow_softness -> 0 is a hard shadow.
//
// Conventions (docs/CONVENTIONS.md, parallax.glsl): depth white = deep, a point at normalised depth
// d lies d * height_scale UV units below the polygon; L: unit tangent-space vector towards the
// light. The shadow ray climbs from the point's depth to depth 0 (above it nothing can block) and
// moves uv by +L.xy / L.z * height_scale per unit depth climbed.
//
// Uniforms: u_shadows (on / off), u_shadow_strength (0 .. 1: the fraction of the direct light a
// full shadow removes), u_shadow_samples (height-field reads along the ray), u_shadow_softness.

uniform bool u_shadows;
uniform float u_shadow_strength;
uniform int u_shadow_samples;
uniform float u_shadow_softness;

// V.z-like guard: a light within ~3 deg of the horizon would send the ray across the whole map.
#define SHADOW_MIN_LIGHT_Z 0.05

// depth_map, duv_dx, duv_dy: as for parallax_uv (the search footprint is taken here as well);
// uv, depth: the displaced point (normalised depth); L: unit, tangent space; height_scale: UV
// units (with the LOD fade applied); chart: (entry uv, chart_radius) as for parallax_uv: the
// shadow ray's reads stay on that disc (chart_clamp), so no blocker is read from another chart;
// enabled: false returns 1 at no cost (the caller passes u_shadows, or true for the debug view).
// samples (inout): depth reads are added. The reference plane (u_reference_depth) plays no part:
// blockers and receiver are both in the relief, whose top is depth 0 wherever the polygon lies.
// Returns the direct light's multiplier in [1 - u_shadow_strength, 1].
float parallax_shadow(sampler2D depth_map, vec2 uv, float depth, vec3 L, vec2 duv_dx, vec2 duv_dy,
                      float height_scale, vec3 chart, bool enabled, inout float samples)
{
    if (!enabled || u_shadow_samples < 1 || height_scale <= 0.0) return 1.0;
    float light_z = max(L.z, SHADOW_MIN_LIGHT_Z);
    float light_xy = length(L.xy);
    // uv travelled per unit of depth climbed, and the whole climb's length in texels
    vec2 uv_per_depth = L.xy / light_z * height_scale;
    vec2 texels = vec2(textureSize(depth_map, 0));
    float travel = depth * length(uv_per_depth * texels);
    // A point on top (depth 0) or a light overhead (the ray stays within its texel): unshadowed,
    // and no reads spent.
    if (depth <= 0.0 || travel < 0.5) return 1.0;
    vec2 search_dx, search_dy;
    search_gradients(duv_dx, duv_dy, search_dx, search_dy);

    float light_elevation = atan(light_z, light_xy);
    float horizon = -1.5707963;  // highest blocker elevation seen so far, radians
    int count = u_shadow_samples;
    for (int i = 1; i <= PARALLAX_MAX_LAYERS; ++i) {
        if (i > count) break;
        // climb in equal depth steps; the last one stops short of depth 0, where nothing blocks
        float climb = depth * float(i) / float(count + 1);
        vec2 sample_uv = chart_clamp(uv + uv_per_depth * climb, chart);
        float map_depth = parallax_depth(depth_map, sample_uv, search_dx, search_dy);
        samples += 1.0;
        // rise above the point and horizontal distance, both in UV units
        float rise = (depth - map_depth) * height_scale;
        float run = climb * light_xy / light_z * height_scale;
        horizon = max(horizon, atan(rise, run));
        if (horizon >= light_elevation + u_shadow_softness) break;  // fully shadowed: done
    }
    float softness = max(u_shadow_softness, 1e-4);
    float visible = clamp(0.5 + (light_elevation - horizon) / (2.0 * softness), 0.0, 1.0);
    return 1.0 - u_shadow_strength * (1.0 - visible);
}
