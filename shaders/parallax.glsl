// Parallax mapping: one function, parallax_uv_curved() (parallax_uv() = the same on a flat
// reference), the technique chosen at compile time.
//
// Technique defines (viewer/techniques.py sets them; at most one of the first six):
//   USE_PARALLAX_OFFSET   parallax (offset) mapping: one depth sample, uv -= V.xy / V.z * d * s
//   USE_OFFSET_LIMIT      with USE_PARALLAX_OFFSET: offset limiting, the same without the divide
//   USE_STEEP             steep parallax: march fixed depth layers, stop at the first one below the map
//   USE_POM               parallax occlusion mapping: steep, then interpolate between the layers
//                         before and after the crossing
//   USE_RELIEF            relief mapping: steep, then binary-search refinement
//   USE_CONE              relaxed cone step mapping: cone steps read from the cone map, then a
//                         search over the last step (needs u_cone_map, see below)
//   USE_ADAPTIVE_LAYERS   with a layered technique: layers = mix(max, min, |V.z|) instead of max
// Defined here: HAS_PARALLAX when any technique is on.
// Optional: PARALLAX_MAX_LAYERS (default 256) bounds every loop at compile time.
//
// Conventions (docs/CONVENTIONS.md):
//   depth map: .r = depth in [0, 1], white (1) = deepest, black (0) = highest;
//   reference plane: the polygon lies at depth u_reference_depth (the manifest's
//   parallax.depth_of_zero_height, d0; 0 for a plain texture set, whose polygon is the relief's top).
//   Heights above the polygon (depth < d0) rise out of it: the eye ray enters the relief's top
//   (depth 0) at uv + V.xy / V.z * d0 * height_scale, towards the eye, and every march starts there
//   (the role of Unreal's ReferencePlane input to ParallaxOcclusionMapping);
//   V: unit tangent-space vector from the surface point towards the eye, +z out of the surface;
//   height_scale: the depth range in UV units, so the eye ray reaches depth d at
//   uv - V.xy / V.z * (d - d0) * height_scale (towards the eye above the polygon, away below).
//   charts: an atlas's charts are not neighbours in texture space. With u_chart_clamp the ray's uv
//   is kept inside the disc about the entry uv that lies in the entry's chart (radius from
//   u_chart_map, viewer/charts.py): beyond it the ray runs straight down, so no read crosses into
//   another chart (or the gutter between charts). Off for tiling texture sets.
//   curved reference (steep, pom, relief, cone; Oliveira & Policarpo 2005, "An efficient
//   representation for surface details"): the surface the relief sits on bends away from the
//   tangent plane by 0.5 * k * s^2 at a lateral distance s (object units), k = dir^T S dir the
//   normal curvature along the ray's tangent direction (S per vertex, pipeline/geometry/curvature.py,
//   in the T, B frame of V; > 0 convex). The march compares the map with the ray's depth below that
//   surface, not below the tangent plane, and a ray that leaves the relief through its top without
//   meeting the map reports `missed` (the caller discards: the silhouette). docs/TECHNIQUES.md.
// Tunables (uniforms, never defines, so changing them needs no recompile):
//   u_height_scale (UV units), u_reference_depth (d0, [0, 1]), u_min_layers, u_max_layers (float
//   layer counts), u_chart_clamp (on / off), u_curvature (on / off: the curved reference),
//   u_displace_scale (object units at depth 1: the curved reference's depth units),
//   u_refine_steps (binary-search halvings for USE_RELIEF),
//   u_search_anisotropy (>= 1: see "search footprint" below),
//   u_cone_steps, u_cone_refine_steps, u_cone_tolerance, u_cone_skip (USE_CONE, see there).
// The caller passes `strength` in [0, 1] (LOD fade, lod.glsl): the depth range and the layer
// counts are scaled by it, so 0 is plain normal mapping and costs no search.
// Every depth read inside a loop uses textureGrad with the derivatives of the *original* uv:
// the shifted uv jumps between layers from pixel to pixel, and its implicit derivatives would pick
// a far too coarse mip level along those jumps (visible as seams).

#if defined(USE_PARALLAX_OFFSET) || defined(USE_STEEP) || defined(USE_POM) || defined(USE_RELIEF) || defined(USE_CONE)
#define HAS_PARALLAX 1
#endif

#ifndef PARALLAX_MAX_LAYERS
#define PARALLAX_MAX_LAYERS 256
#endif

// V.z below this is treated as this: the offset V.xy / V.z grows without bound at grazing angles
// (1 / tan 87 deg ~ 0.05), and a back-facing view (V.z < 0) would march the wrong way.
#define PARALLAX_MIN_VIEW_Z 0.05

// Curved reference: a ray that leaves the relief having passed within this fraction of a pixel
// (in depth times the depth range, against the pixel's size on the surface) of the map counts as
// meeting it where it came closest. Such rays graze a thin relief at the silhouette (a decimated
// low-poly's relief hugs its surface); whether they meet it is below what the pixel resolves, and
// dropping them cut single pixels out of silhouettes the high-poly covers (docs/TECHNIQUES.md).
#define PARALLAX_GRAZE 0.05

uniform float u_height_scale;
uniform float u_reference_depth;  // depth of the polygon (height 0), normalised [0, 1]
uniform float u_min_layers;
uniform float u_max_layers;
uniform int u_refine_steps;
uniform float u_search_anisotropy;
uniform bool u_curvature;         // march below the curved reference surface (the shape passed in)
uniform float u_displace_scale;   // depth range in object units = u_height_scale / uv per object unit

#if defined(USE_CONE)
// The cone map: .r = depth (white = deep), .g = e = sqrt(cone ratio) (pipeline/cone.py
// encode_cone) min-filtered over 3 x 3 texels (viewer/conemap.py), one texel per depth texel;
// LINEAR filtering, no mipmaps, read at LOD 0 (a mip of ratios is not a ratio that holds; the min
// filter makes the bilinear blend one: see USE_CONE below). Depth and ratio come from one fetch,
// as in the chapter's RGBA relief map, so a cone step counts as one depth sample.
uniform sampler2D u_cone_map;
uniform int u_cone_steps;         // most cone steps (the loop ends earlier once it has converged)
uniform int u_cone_refine_steps;  // most refinement (false position) steps in the last cone step
uniform float u_cone_tolerance;   // texels of uv travel: a hit known this closely has converged
uniform float u_cone_skip;        // texels of uv travel a secant step may go beyond the cone
#endif

// The chart map: .r = distance from the texel centre to the nearest texel of another chart (or of
// no chart), UV units; 0 off every chart. One level, bilinear (a blend with an off-chart texel only
// shrinks the radius). Bound but unused (u_chart_clamp false) for tiling texture sets.
uniform bool u_chart_clamp;
uniform sampler2D u_chart_map;

float parallax_depth(sampler2D depth_map, vec2 uv, vec2 duv_dx, vec2 duv_dy)
{
    return textureGrad(depth_map, uv, duv_dx, duv_dy).r;
}

// Radius (UV units) of the disc about entry_uv (the fragment's own uv) that lies in its chart;
// effectively unbounded without the chart clamp.
float chart_radius(vec2 entry_uv)
{
    if (!u_chart_clamp) return 1e9;
    return textureLod(u_chart_map, entry_uv, 0.0).r;
}

// uv pulled back onto the chart disc (entry uv, radius): a point of the ray's uv line beyond the
// radius is moved to the radius along the same line, so the ray there descends vertically.
vec2 chart_clamp(vec2 uv, vec3 chart)
{
    vec2 d = uv - chart.xy;
    float len = length(d);
    return len > chart.z ? chart.xy + d * (chart.z / max(len, 1e-12)) : uv;
}

// Search footprint. At a grazing angle a pixel's uv footprint is an ellipse stretched along the
// view direction (ratio 1 / cos(angle): ~4 at 75 deg). Isotropic mip selection takes the LONG axis,
// so the search would read a depth map blurred across exactly the steps it must find: walls become
// slopes and the crossing moves. An anisotropic filter would take its level from the short axis;
// the same is done here by shortening each gradient to at most u_search_anisotropy times the
// shorter one (1 = the short axis' level; a large value = plain isotropic textureGrad). The search
// already samples along the long axis, layer by layer, so nothing needs averaging there.
void search_gradients(vec2 duv_dx, vec2 duv_dy, out vec2 search_dx, out vec2 search_dy)
{
    float len_x = length(duv_dx);
    float len_y = length(duv_dy);
    // 1e-12: a zero derivative (a degenerate triangle) must not divide by zero
    float limit = max(u_search_anisotropy, 1.0) * min(len_x, len_y);
    search_dx = duv_dx * min(1.0, limit / max(len_x, 1e-12));
    search_dy = duv_dy * min(1.0, limit / max(len_y, 1e-12));
}

// The mip level the search reads the depth map at: log2 of the search footprint (the shortened
// gradients above) in depth-map texels; <= 0 when a texel covers a pixel or more. lod.glsl fades
// the parallax out as it rises.
float parallax_lod(sampler2D depth_map, vec2 duv_dx, vec2 duv_dy)
{
    vec2 search_dx, search_dy;
    search_gradients(duv_dx, duv_dy, search_dx, search_dy);
    vec2 texels = vec2(textureSize(depth_map, 0));
    float footprint = max(length(search_dx * texels), length(search_dy * texels));
    return log2(max(footprint, 1e-8));
}

// depth_map: the depth texture; uv: the fragment's interpolated uv (where the eye ray crosses the
// polygon, at depth u_reference_depth); duv_dx, duv_dy: dFdx / dFdy of that uv (taken by the caller
// in uniform control flow); V: unit tangent-space vector to the eye; strength: in [0, 1], scales the
// depth range and the layer counts (1 = full parallax; LOD fade); chart_r: chart_radius(uv).
// hit_depth (out): the ray's depth at the hit, normalised [0, 1] (the depth map's units; times
// strength * u_height_scale, less u_reference_depth, it is UV units below the polygon): pixel depth
// offset and shadows use it.
// shape: the reference surface's shape operator (S_TT, S_TB, S_BB) at the fragment, 1 / object
// units, in the frame of V (vec3(0.0) or u_curvature off: the flat tangent plane, as before).
// samples (out): depth-map reads made, for the cost statistics and the heat-map view.
// missed (out): the ray left the relief through its top without meeting the map (curved reference
// only; the caller discards the fragment: outside the relief's silhouette).
// Returns the uv at which the eye ray meets the depth map.
vec2 parallax_uv_curved(sampler2D depth_map, vec2 uv, vec2 duv_dx, vec2 duv_dy, vec3 V, float strength,
                        float chart_r, vec3 shape, out float hit_depth, out float samples, out bool missed)
{
    float view_z = max(V.z, PARALLAX_MIN_VIEW_Z);
    float height_scale = u_height_scale * strength;
    float d0 = clamp(u_reference_depth, 0.0, 1.0);
    vec3 chart = vec3(uv, chart_r);
    samples = 0.0;
    hit_depth = d0;
    missed = false;
    if (height_scale <= 0.0) return uv;  // faded out (or a flat map): nothing to search
    // a pixel's size on the surface, UV units (the footprint's short axis: the long one is stretched
    // by the view's foreshortening)
    float pixel_uv = min(length(duv_dx), length(duv_dy));
    search_gradients(duv_dx, duv_dy, duv_dx, duv_dy);  // parameters are copies: safe to overwrite

    // --- curved reference: depth below the surface, not below the tangent plane ---
    // The ray point at tangent-plane depth d lies s = |d - d0| * tan(angle) * D object units from
    // the fragment's point (D = the depth range in object units), where the reference surface is
    // 0.5 * k * s^2 below the tangent plane; in depth units its depth below the surface is
    //   rel(d) = d - bend * (d - d0)^2,   bend = 0.5 * k * tan^2(angle) * D,
    // and k tan^2 = (V.xy^T S V.xy) / V.z^2 needs no normalised direction. Concave k (< 0) is
    // taken as 0 (the flat march): a ray there would bend deeper, into a depth range the map's
    // [0, 1] does not cover at the far side, and the straight ray is the safer model.
    float bend = 0.0;
    if (u_curvature) {
        float k_tan2 = (shape.x * V.x * V.x + 2.0 * shape.y * V.x * V.y + shape.z * V.y * V.y) / (view_z * view_z);
        bend = 0.5 * max(k_tan2, 0.0) * u_displace_scale * strength;
    }
    // The ray is inside the relief while 0 <= rel(d) <= 1. It enters its top (rel = 0) at d_start
    // (the smaller root, written without the cancellation of (1 - sqrt) / bend: exactly 0 when
    // bend is 0, so the flat march is unchanged). It reaches the bottom (rel = 1, where every map
    // meets it) when 1 - 4 bend (1 - d0) >= 0; otherwise it rises again (rel has its maximum
    // d0 + 1 / (4 bend) < 1 at d - d0 = 1 / (2 bend)) and leaves through the top at d_end.
    float d_start = d0 - 2.0 * d0 / (1.0 + sqrt(1.0 + 4.0 * bend * d0));
    float bottom = 1.0 - 4.0 * bend * (1.0 - d0);
    bool exits = bottom < 0.0;
    // (1.0 itself when flat: d0 + (1 - d0) can round below it and miss a texel of depth exactly 1)
    float d_end = exits ? d0 + (1.0 + sqrt(1.0 + 4.0 * bend * d0)) / (2.0 * bend)
                        : (bend > 0.0 ? d0 + 2.0 * (1.0 - d0) / (1.0 + sqrt(max(bottom, 0.0))) : 1.0);

    // --- reference plane: where the eye ray enters the relief's top ---
    // the polygon is at depth d0, so the top lies d0 * height_scale above it, towards the eye (on
    // the curved reference the ray meets the top later, at tangent-plane depth d_start >= 0)
    vec2 top_uv = uv + V.xy / view_z * ((d0 - d_start) * height_scale);

#if defined(USE_PARALLAX_OFFSET)
    // Parallax mapping: Kaneko et al. 2001, "Detailed shape representation with parallax mapping".
    // One depth read at the fragment's own uv, taken as the depth where the ray meets the map.
    float depth = parallax_depth(depth_map, uv, duv_dx, duv_dy);
    samples = 1.0;
    hit_depth = depth;
    // measured from the polygon: a texel above it (depth < d0) shifts towards the eye
#if defined(USE_OFFSET_LIMIT)
    // Offset limiting: Welsh 2004, "Parallax mapping with offset limiting". No divide by V.z: the
    // shift never exceeds |depth - d0| * height_scale, trading depth at grazing angles for stable texels.
    hit_depth = d0 + (depth - d0) * view_z;  // the shift is that of a ray reaching only this deep
    return chart_clamp(uv - V.xy * ((depth - d0) * height_scale), chart);
#else
    return chart_clamp(uv - V.xy / view_z * ((depth - d0) * height_scale), chart);
#endif

#elif defined(USE_STEEP) || defined(USE_POM) || defined(USE_RELIEF)
    // Layered linear search, shared by the three: McGuire & McGuire 2005, "Steep parallax mapping"
    // (I3D poster); each technique's own last step follows below.

    // --- layer count ---
#if defined(USE_ADAPTIVE_LAYERS)
    // Few layers head-on, many at grazing angles, where the ray crosses more texels per layer.
    float layers = mix(u_max_layers, u_min_layers, abs(V.z));
#else
    float layers = u_max_layers;
#endif
    layers *= strength;  // a faded-out (shallower) map needs proportionally fewer layers
    // The layers divide the ray's stretch inside the relief, d_start .. d_end (0 .. 1 on the flat
    // reference). One that leaves through the top can span up to 4 sqrt(1 - d0) of tangent-plane
    // depth (at the threshold curvature) with no more layers: it only skims the relief, and more
    // layers there measured no better (Spot's cage) at up to 4 times the reads of pixels that are
    // then discarded.
    float span = d_end - d_start;
    // At least one layer (a zero count would divide by zero below), at most the loop bound.
    int layer_count = int(clamp(floor(layers + 0.5), 1.0, float(PARALLAX_MAX_LAYERS)));
    float layer_step = span / float(layer_count);
    // uv shift per layer: the shift over the span divided into layer_count steps.
    vec2 uv_step = -V.xy / view_z * (height_scale * layer_step);

    // --- linear search from the top: march until the ray is at or below the map ---
    // ray_depth: tangent-plane depth (what pixel depth offset needs); ray_rel: below the reference
    // (what the map is compared with; the same on the flat reference). The chart clamp moves only
    // the reads: the ray's depth below the surface follows its true path, so a ray that leaves its
    // chart can still leave the relief through the top.
    vec2 ray_uv = chart_clamp(top_uv, chart);
    float ray_depth = d_start;
    float ray_rel = 0.0;
    float map_depth = parallax_depth(depth_map, ray_uv, duv_dx, duv_dy);
    samples = 1.0;
    int steps = 0;
    float closest = map_depth;  // the least gap (map - rel) met so far, for a grazing ray ...
    int closest_step = 0;       // ... and the layer where it was met
    for (int i = 1; i <= PARALLAX_MAX_LAYERS; ++i) {
        if (i > layer_count || ray_rel >= map_depth) break;
        ray_uv = chart_clamp(top_uv + uv_step * float(i), chart);
        // From the index, not by accumulation: summed steps can stop just short of 1.0 and miss a
        // texel of depth exactly 1.
        ray_depth = d_start + float(i) * layer_step;
        ray_rel = ray_depth - bend * (ray_depth - d0) * (ray_depth - d0);
        map_depth = parallax_depth(depth_map, ray_uv, duv_dx, duv_dy);
        samples += 1.0;
        steps = i;
        if (map_depth - ray_rel < closest) {
            closest = map_depth - ray_rel;
            closest_step = i;
        }
    }
    // Out through the top: the last layer is back at rel = 0, above any map that is not at 0 there
    // (unless it grazed the map: PARALLAX_GRAZE).
    missed = exits && ray_rel < map_depth;
    if (missed && closest * height_scale <= PARALLAX_GRAZE * pixel_uv) {
        missed = false;
        ray_uv = chart_clamp(top_uv + uv_step * float(closest_step), chart);
        hit_depth = d_start + float(closest_step) * layer_step;
        return ray_uv;
    }
    // Hit on the very first read (the map is at depth 0 here): nothing lies before it to refine.
    hit_depth = ray_depth;
    if (steps == 0 || missed) return ray_uv;

#if defined(USE_STEEP)
    // Steep parallax mapping: McGuire & McGuire 2005. The first layer below the map, as it is.
    return ray_uv;

#elif defined(USE_POM)
    // Parallax occlusion mapping: Tatarchuk 2006, "Dynamic parallax occlusion mapping with
    // approximate soft shadows". The ray and the map are both taken as straight between the layer
    // above (before) and the layer below (after) the crossing; their intersection is interpolated.
    vec2 before_uv = chart_clamp(top_uv + uv_step * float(steps - 1), chart);
    float before_depth = ray_depth - layer_step;
    float after = map_depth - ray_rel;  // <= 0: the ray is below the map
    float before = parallax_depth(depth_map, before_uv, duv_dx, duv_dy)
                   - (before_depth - bend * (before_depth - d0) * (before_depth - d0));  // >= 0
    samples += 1.0;
    float denominator = after - before;  // <= 0; zero only when both layers touch the map exactly
    float weight = denominator < -1e-6 ? after / denominator : 0.0;
    hit_depth = ray_depth - weight * layer_step;
    return mix(ray_uv, before_uv, weight);

#else  // USE_RELIEF
    // Relief mapping: Policarpo, Oliveira & Comba 2005, "Real-time relief mapping on arbitrary
    // polygonal surfaces". Binary search between the last layer above the map and the first below.
    vec2 above_uv = chart_clamp(top_uv + uv_step * float(steps - 1), chart);
    float above_depth = ray_depth - layer_step;
    vec2 below_uv = ray_uv;
    float below_depth = ray_depth;
    for (int i = 0; i < PARALLAX_MAX_LAYERS; ++i) {
        if (i >= u_refine_steps) break;
        vec2 mid_uv = 0.5 * (above_uv + below_uv);
        float mid_depth = 0.5 * (above_depth + below_depth);
        float mid_map = parallax_depth(depth_map, mid_uv, duv_dx, duv_dy);
        samples += 1.0;
        if (mid_depth - bend * (mid_depth - d0) * (mid_depth - d0) >= mid_map) {
            below_uv = mid_uv;
            below_depth = mid_depth;
        } else {
            above_uv = mid_uv;
            above_depth = mid_depth;
        }
    }
    hit_depth = 0.5 * (above_depth + below_depth);
    return 0.5 * (above_uv + below_uv);
#endif

#elif defined(USE_CONE)
    // Relaxed cone step mapping: Policarpo & Oliveira 2007, "Relaxed cone stepping for relief
    // mapping", GPU Gems 3, ch. 18 (listing 18-5), on the cone map baked by pipeline/cone.py.
    // The ray p = (uv, depth) moves by ds per unit of depth. A step reads, in one fetch, the map's
    // depth d below p and the relaxed cone ratio c there (UV units per unit depth; apex on the
    // surface) and moves p to where the ray leaves that cone: depth c * gap / (ray_ratio + c)
    // further, gap = d - p.z. A relaxed cone holds at most one crossing of the surface, so no step
    // passes a first hit and the one after it; once p is below the map, the crossing lies in the
    // last step, which a refinement then narrows down.
    // Additions to the chapter, each measured against `displaced` (see shaders/README.md):
    //   - the cone texture is read bilinearly (LOD 0) with e min-filtered over 3 x 3 texels by the
    //     viewer (viewer/conemap.py): the blend of the four texels' e is then never above the e of
    //     the texel under p, so the cone is never wider than the baked one, and the depth is the
    //     bilinear surface every other technique (and the reference) shows; nearest depth columns
    //     catch steep rays on texel tops that the bilinear surface does not have;
    //   - convergence instead of a fixed step count: when what the cone leaves of the gap is below
    //     the tolerance (u_cone_tolerance texels of uv travel), the step goes on to the map's depth
    //     below p (a jump); a second near miss right after a jump lands on the map. Near walls at
    //     grazing angles the cones are narrow (ratio ~ 1 / slope) and the ray closes in only
    //     geometrically, so
    //   - a secant step: while the gap shrinks, its linear extrapolation to zero is taken when it
    //     is longer than the cone step, but never more than u_cone_skip texels of uv travel beyond
    //     (a feature thinner than that can be missed there, as between two POM layers);
    //   - the refinement is false position (Illinois) on the filtered depth map instead of plain
    //     bisection, ending within the tolerance;
    //   - the curved reference: p.z is the tangent-plane depth, the gap is taken from rel(p.z),
    //     and a step is sized with the path's slope in rel per unit p.z, 1 - 2 bend (p.z - d0),
    //     at p (below). The path is straight in (uv, p.z); in (uv, rel) it bends upwards (bend >= 0),
    //     so its slope only falls along the step: it stays above the straight line of p's slope.
    //     The step that line may take inside the cone, ratio * (gap - slope dz) >= ray_ratio dz,
    //     i.e. dz = ratio * gap / (ray_ratio + ratio * slope) (slope clamped at 0 where the ray
    //     rises), covers the same uv, and the true path is nowhere deeper along it: it never goes
    //     further into the cone's surroundings than a straight ray the chapter's step is safe for.
    //     With bend = 0 the slope is 1, the chapter's step. (Crossing and recrossing a feature
    //     inside one step would need a feature thinner than bend * dz^2, a fraction of a texel.)
    //     A ray that passes d_end (back at the top) without meeting the map has missed.
    vec3 ds = vec3(-V.xy / view_z * height_scale, 1.0);
    float ray_ratio = length(ds.xy);  // UV units per unit depth, like the cone ratio
    vec2 texels = vec2(textureSize(u_cone_map, 0));
    float texel = 1.0 / max(texels.x, texels.y);
    float tolerance = max(u_cone_tolerance, 1e-3) * texel;  // UV units
    // the most a secant step may add, as ray depth (1e-6: a head-on ray moves no uv at all)
    float max_skip = u_cone_skip * texel / max(ray_ratio, 1e-6);
    vec3 p = vec3(top_uv, d_start);  // the ray itself; its reads are pulled onto the chart disc
    vec3 above = p;          // last point known to be above the map ...
    float above_gap = 0.0;   // ... and the map's depth there minus the ray's (> 0)
    float gap = 0.0;         // the same at p (<= 0 once p is below the map)
    float last_step = 0.0;   // ray depth moved by the last step
    bool found = false;
    bool jumped = false;
    vec3 closest = p;          // where the gap was least, for a grazing ray (PARALLAX_GRAZE) ...
    float closest_gap = 1e9;   // ... and that gap
    for (int i = 0; i < PARALLAX_MAX_LAYERS; ++i) {
        if (i >= u_cone_steps) break;
        if (exits && p.z >= d_end) {
            missed = true;  // back above the relief's top: nothing met
            break;
        }
        vec2 cone = textureLod(u_cone_map, chart_clamp(p.xy, chart), 0.0).rg;
        samples += 1.0;
        gap = cone.r - (p.z - bend * (p.z - d0) * (p.z - d0));
        if (gap < closest_gap) {
            closest_gap = gap;
            closest = p;
        }
        if (gap <= 0.0) {
            found = i > 0;  // below the map at the very start (depth 0 there): the hit is the top uv
            break;
        }
        if (jumped && gap * ray_ratio <= tolerance) {
            p += ds * gap;  // a second near miss right after a jump: land on the map
            break;
        }
        float ratio = cone.g * cone.g;  // decode_cone: ratio = e * e
        float slope = max(1.0 - 2.0 * bend * (p.z - d0), 0.0);  // d rel / d p.z at p: 1 when flat
        float t = ratio * gap / (ray_ratio + ratio * slope);
        if (i > 0 && !jumped && gap < above_gap)
            t = max(t, min(gap * last_step / (above_gap - gap), max_skip));  // secant step
        above = p;
        above_gap = gap;
        jumped = (gap - t) * ray_ratio <= tolerance;
        last_step = jumped ? gap : t;
        p += ds * last_step;
    }
    if (found) {
        // The crossing lies between above (gap > 0) and p (gap <= 0). Refine by false position
        // (the POM interpolation, repeated; Illinois variant: an end kept twice in a row has its
        // gap halved, so a curved map cannot stall it), until the estimate's step is within the
        // tolerance.
        vec3 below = p;
        float below_gap = gap;
        int kept = 0;  // +n: above kept n times in a row, -n: below
        for (int i = 0; i < PARALLAX_MAX_LAYERS; ++i) {
            float w = above_gap / max(above_gap - below_gap, 1e-9);
            p = mix(above, below, w);
            float span = (below.z - above.z) * ray_ratio;  // the bracket's length in uv
            if (i >= u_cone_refine_steps || span <= tolerance || (1.0 - w) * span <= 0.5 * tolerance) break;
            gap = parallax_depth(depth_map, chart_clamp(p.xy, chart), duv_dx, duv_dy)
                  - (p.z - bend * (p.z - d0) * (p.z - d0));
            samples += 1.0;
            if (gap <= 0.0) {
                below = p;
                below_gap = gap;
                kept = kept > 0 ? kept + 1 : 1;
                if (kept >= 2) above_gap *= 0.5;
            } else {
                above = p;
                above_gap = gap;
                kept = kept < 0 ? kept - 1 : -1;
                if (kept <= -2) below_gap *= 0.5;
            }
            if (abs(gap) * ray_ratio <= 0.25 * tolerance) break;  // on the map, within the tolerance
        }
    }
    if (missed && closest_gap * height_scale <= PARALLAX_GRAZE * pixel_uv) {
        missed = false;
        p = closest;
    }
    hit_depth = p.z;
    return chart_clamp(p.xy, chart);

#else
    return uv;  // no technique: the surface as it is
#endif
}

// parallax_uv_curved() on the flat tangent plane: the march of the lecture's plane (and of
// callers that have no curvature, e.g. the three.js page).
vec2 parallax_uv(sampler2D depth_map, vec2 uv, vec2 duv_dx, vec2 duv_dy, vec3 V, float strength,
                 float chart_r, out float hit_depth, out float samples)
{
    bool missed;
    return parallax_uv_curved(depth_map, uv, duv_dx, duv_dy, V, strength, chart_r, vec3(0.0), hit_depth,
                              samples, missed);
}
