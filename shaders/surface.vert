#version 330 core
// Surface pass, vertex stage: clip position, the per-vertex tangent frame, and the eye and light
// vectors projected into that frame (the lecture's tangent-space vectors, interpolated per pixel).
//
// Defines: USE_DISPLACEMENT - the `displaced` reference: each vertex of a densely tessellated copy
// of the surface moves along -D by (depth - u_reference_depth) * u_displace_scale (object units),
// i.e. the depth map turned into real geometry about the reference plane. Depth and direction D
// come per vertex (in_depth, in_displace_dir: viewer/displacement.py samples the depth map on the
// CPU and averages both over every vertex welded to the same point, so the two sides of a UV seam
// move alike and the surface stays closed).

#include "common/tbn.glsl"

in vec3 in_position;   // object space = world space (the camera orbits the object)
in vec3 in_normal;     // unit smooth normal
in vec2 in_uv;         // OpenGL UVs: (0, 0) bottom-left, v up
in vec4 in_tangent;    // xyz unit tangent along +u; w = +-1, B = w * cross(N, T)
// shape operator (S_TT, S_TB, S_BB) of the surface in this vertex's T, B frame, 1 / object units,
// > 0 convex (pipeline/geometry/curvature.py, welded across UV seams); the parallax march's curved
// reference. Meshes drawn without it (the plane's grid, the displaced and high-poly meshes) read
// the attribute's default, 0: flat.
in vec3 in_curvature;

uniform mat4 u_view_proj;
uniform vec3 u_eye;     // camera position, world
uniform vec3 u_light;   // point-light position, world

#ifdef USE_DISPLACEMENT
in float in_depth;        // depth map at the vertex (bilinear, level 0), averaged over its weld
in vec3 in_displace_dir;  // unit smooth normal averaged over the weld
uniform float u_displace_scale;  // depth range in object units = height_scale_uv / uv_per_object_unit
uniform float u_reference_depth; // depth of the polygon (height 0)
#endif

out vec3 v_position;  // world (displaced for USE_DISPLACEMENT): pixel depth offset starts here
out vec3 v_normal;
out vec4 v_tangent;
out vec2 v_uv;
out vec3 v_view_ts;    // towards the eye, tangent space, unnormalised (linear over a flat triangle)
out vec3 v_light_ts;   // towards the light, tangent space, unnormalised
out vec3 v_shape;      // in_curvature, interpolated (in the interpolated frame of v_view_ts)

void main()
{
    vec3 position = in_position;
#ifdef USE_DISPLACEMENT
    position -= in_displace_dir * ((in_depth - u_reference_depth) * u_displace_scale);
#endif
    mat3 tbn = tangent_frame(in_normal, in_tangent);
    v_position = position;
    v_normal = in_normal;
    v_tangent = in_tangent;
    v_uv = in_uv;
    v_view_ts = world_to_tangent(tbn, u_eye - position);
    v_light_ts = world_to_tangent(tbn, u_light - position);
    v_shape = in_curvature;
    gl_Position = u_view_proj * vec4(position, 1.0);
}
