// three.js port, vertex stage: appended to MeshStandardMaterial's vertex shader by onBeforeCompile
// (pipeline/export/three.py, shaders/web/viewer.js). The same tangent-space vectors as
// shaders/surface.vert: the eye and light vectors projected into the per-vertex frame, interpolated
// per pixel. Object space = world space (the page never moves the mesh), as in our viewer.
// Needs common/tbn.glsl before it. GLSL ES 3.0.

in vec4 p_tangent;     // xyz unit tangent along +u; w = +-1, B = w * cross(N, T)
in vec2 p_uv;          // OpenGL UVs: (0, 0) bottom-left, v up (the page converts glTF's v')

uniform vec3 u_eye;    // camera position, world (three's cameraPosition is the same point)
uniform vec3 u_light;  // point-light position, world

out vec2 v_uv;
out vec3 v_view_ts;
out vec3 v_light_ts;

void parallax_vertex()
{
    mat3 tbn = tangent_frame(normal, p_tangent);
    v_uv = p_uv;
    v_view_ts = world_to_tangent(tbn, u_eye - position);
    v_light_ts = world_to_tangent(tbn, u_light - position);
}
