"""Blender (Cycles, CPU) peer of the benchmark: a height + tangent-space normal bake, selected-to-active.

Runs under a Python that can ``import bpy`` (the PyPI wheel ``bpy==5.0.1``, Python 3.11; it pins
numpy < 2, so the bench keeps it in its own virtual environment, see bench/README.md)::

    python bench/blender_bake.py --high H.ply --low L.obj --out DIR --resolution 1024 \\
        --front 0.15 --back 0.15 --padding 16

What it does, in this order (each step timed, ``DIR/timings.json``):

1. ``import``: the high (PLY or OBJ) and the low (OBJ with ``vt`` and ``vn``) with
   ``forward_axis='Y', up_axis='Z'`` (no axis conversion: Blender's world = the files' frame). The
   low's ``vn`` become Blender custom normals; the high is shaded smooth (Blender's own
   angle-weighted vertex normals), as a sculpt would be.
2. ``bake_normal``: NORMAL bake, ``normal_space='TANGENT'``, swizzle ``POS_X POS_Y POS_Z`` (green =
   +Y = +bitangent, OpenGL: our ``gl``), selected-to-active with ``cage_extrusion = front`` and
   ``max_ray_distance = front + back``: rays start at ``P + front N`` and go along ``-N``; the first
   high-poly surface within ``front + back`` is taken - the same window as ours.
3. ``bake_position_high``: EMIT bake, selected-to-active, of a high-poly material emitting
   Geometry > Position: each texel receives its hit point ``P_high`` (world = object space).
4. ``bake_position_low`` and ``bake_normal_low``: EMIT bakes of the low alone emitting its own
   Geometry > Position ``P_low`` and Geometry > Normal ``N_low`` (the interpolated custom normals),
   i.e. Blender's own sample point and ray direction for each texel.
5. ``height``: ``h = dot(P_high - P_low, N_low / |N_low|)`` (object units, + outward).
6. ``save``: ``normal.exr`` (RGB = n * 0.5 + 0.5, float32) and ``height.exr`` (height in R, G and B).

Conventions: Blender's ``Image.pixels`` start at the BOTTOM-left texel (row 0 = v = 0); every
array this script writes (EXR files and the ``.npy`` diagnostics) is flipped to row 0 = TOP (v = 1),
as docs/CONVENTIONS.md asks. Blender samples texel (x, y) at uv = ((x + 0.501) / W, (y + 0.502) / H)
(a deliberate 0.001-texel nudge in its rasteriser), so its sample points differ very slightly from
our texel centres; the diagnostics let the bench measure both effects apart.

``--diagnostics`` (untimed) also writes ``P_low.npy``, ``N_low.npy``, ``P_high.npy`` ((H, W, 3)
float32, row 0 = top) and ``frame.npz`` (per loop triangle: ``corner_uvs`` (n, 3, 2),
``corner_normals``, ``corner_tangents`` (n, 3, 3), ``corner_signs`` (n, 3)): Blender's MikkTSpace
tangent frame, with which the bench decodes ``normal.exr`` back into object space.
"""

import argparse
import json
import os
import sys
import time

import numpy as np


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--high", required=True)
    p.add_argument("--low", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--resolution", type=int, default=1024)
    p.add_argument("--front", type=float, required=True)
    p.add_argument("--back", type=float, required=True)
    p.add_argument("--padding", type=int, default=16, help="Blender bake margin, texels (EXTEND)")
    p.add_argument("--threads", type=int, default=0, help="0 = all cores")
    p.add_argument("--diagnostics", action="store_true")
    return p.parse_args(argv)


def _import(path):
    import bpy

    before = set(bpy.data.objects)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".obj":
        bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    elif ext == ".ply":
        bpy.ops.wm.ply_import(filepath=path, forward_axis="Y", up_axis="Z")
    else:
        raise SystemExit(f"{path}: blender_bake reads .obj or .ply")
    new = [o for o in bpy.data.objects if o not in before]
    if len(new) != 1:
        raise SystemExit(f"{path}: expected one object, the importer made {len(new)}")
    return new[0]


def _float_image(name, size):
    import bpy

    image = bpy.data.images.new(name, size, size, alpha=True, float_buffer=True, is_data=True)
    image.use_half_precision = False
    return image


def _pixels(image):
    """(H, W, 4) float32, row 0 = top."""
    w, h = image.size
    buf = np.empty(w * h * 4, dtype=np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)[::-1]


def _save_exr(image, path, pixels=None):
    if pixels is not None:  # (H, W, 4) row 0 = top -> Blender's bottom-up order
        image.pixels.foreach_set(np.ascontiguousarray(pixels[::-1], dtype=np.float32).ravel())
    image.filepath_raw = path
    image.file_format = "OPEN_EXR"
    image.save()


def _emission_material(name, image=None):
    """A material ``Add(Diffuse, Emission(colour))`` (+ an active image node when ``image``).

    Returns the material and its Geometry and Emission nodes (to relink the colour per bake).
    """
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    geometry = nodes.new("ShaderNodeNewGeometry")
    add = nodes.new("ShaderNodeAddShader")
    links.new(diffuse.outputs["BSDF"], add.inputs[0])
    links.new(emission.outputs["Emission"], add.inputs[1])
    links.new(add.outputs["Shader"], out.inputs["Surface"])
    links.new(geometry.outputs["Position"], emission.inputs["Color"])
    if image is not None:
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = image
        nodes.active = tex
        mat["bench_tex"] = tex.name
    return mat, geometry, emission


def _target(mat, image):
    node = mat.node_tree.nodes[mat["bench_tex"]]
    node.image = image
    mat.node_tree.nodes.active = node


def _frame(low):
    """Blender's MikkTSpace frame per loop triangle (what its tangent-space bake used)."""
    me = low.data
    me.calc_tangents(uvmap=me.uv_layers.active.name)
    me.calc_loop_triangles()
    n_loops = len(me.loops)
    tangents = np.empty(n_loops * 3, np.float32)
    signs = np.empty(n_loops, np.float32)
    normals = np.empty(n_loops * 3, np.float32)
    uvs = np.empty(n_loops * 2, np.float32)
    me.loops.foreach_get("tangent", tangents)
    me.loops.foreach_get("bitangent_sign", signs)
    me.corner_normals.foreach_get("vector", normals)
    me.uv_layers.active.data.foreach_get("uv", uvs)
    tri = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("loops", tri)
    tri = tri.reshape(-1, 3)
    return {
        "corner_uvs": uvs.reshape(-1, 2)[tri],
        "corner_normals": normals.reshape(-1, 3)[tri],
        "corner_tangents": tangents.reshape(-1, 3)[tri],
        "corner_signs": signs[tri],
    }


def main(argv=None):
    args = _parse(sys.argv[1:] if argv is None else argv)
    t_start = time.perf_counter()
    import bpy

    timings = {"bpy_import": time.perf_counter() - t_start}
    os.makedirs(args.out, exist_ok=True)
    res = args.resolution

    def stage(name, t0):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0
        return time.perf_counter()

    t = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    scene.cycles.use_denoising = False
    if args.threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = args.threads
    t = stage("setup", t)

    high = _import(os.path.abspath(args.high))
    high.data.shade_smooth()
    low = _import(os.path.abspath(args.low))
    if not low.data.has_custom_normals:
        raise SystemExit(f"{args.low}: expected vn normals (Blender custom normals)")
    t = stage("import", t)

    images = {k: _float_image(k, res) for k in ("normal", "P_high", "P_low", "N_low", "height")}
    high_mat, _, _ = _emission_material("bench_high")
    high.data.materials.append(high_mat)
    low_mat, low_geometry, low_emission = _emission_material("bench_low", images["normal"])
    low.data.materials.append(low_mat)
    bake_common = dict(
        margin=args.padding, margin_type="EXTEND", target="IMAGE_TEXTURES", use_clear=True, save_mode="INTERNAL"
    )
    t = stage("setup", t)

    def select(selected_to_active):
        bpy.ops.object.select_all(action="DESELECT")
        high.hide_render = not selected_to_active
        if selected_to_active:
            high.select_set(True)
        low.select_set(True)
        bpy.context.view_layer.objects.active = low

    select(True)
    t = time.perf_counter()
    bpy.ops.object.bake(
        type="NORMAL",
        normal_space="TANGENT",
        normal_r="POS_X",
        normal_g="POS_Y",
        normal_b="POS_Z",
        use_selected_to_active=True,
        cage_extrusion=args.front,
        max_ray_distance=args.front + args.back,
        **bake_common,
    )
    t = stage("bake_normal", t)

    _target(low_mat, images["P_high"])
    bpy.ops.object.bake(
        type="EMIT",
        use_selected_to_active=True,
        cage_extrusion=args.front,
        max_ray_distance=args.front + args.back,
        **bake_common,
    )
    t = stage("bake_position_high", t)

    select(False)
    _target(low_mat, images["P_low"])
    bpy.ops.object.bake(type="EMIT", use_selected_to_active=False, **bake_common)
    t = stage("bake_position_low", t)

    _target(low_mat, images["N_low"])
    low_mat.node_tree.links.new(low_geometry.outputs["Normal"], low_emission.inputs["Color"])
    bpy.ops.object.bake(type="EMIT", use_selected_to_active=False, **bake_common)
    t = stage("bake_normal_low", t)

    p_high = _pixels(images["P_high"])[..., :3]
    p_low_rgba = _pixels(images["P_low"])
    p_low = p_low_rgba[..., :3]
    n_low = _pixels(images["N_low"])[..., :3]
    length = np.linalg.norm(n_low, axis=-1, keepdims=True)
    unit = np.divide(n_low, length, out=np.zeros_like(n_low), where=length > 0)
    height = np.einsum("ijk,ijk->ij", (p_high - p_low).astype(np.float64), unit).astype(np.float32)
    height[p_low_rgba[..., 3] <= 0] = 0.0
    t = stage("height", t)

    _save_exr(images["normal"], os.path.join(args.out, "normal.exr"))
    rgba = np.repeat(height[..., None], 4, axis=-1)
    rgba[..., 3] = 1.0
    _save_exr(images["height"], os.path.join(args.out, "height.exr"), rgba)
    t = stage("save", t)
    timings["total"] = time.perf_counter() - t_start

    info = {
        "tool": "blender",
        "blender": bpy.app.version_string,
        "resolution": res,
        "front": args.front,
        "back": args.back,
        "padding": args.padding,
        "threads": scene.render.threads,
        "timings_s": timings,
        "high_faces": len(high.data.polygons),
        "low_faces": len(low.data.polygons),
    }
    if args.diagnostics:
        t = time.perf_counter()
        np.save(os.path.join(args.out, "P_high.npy"), p_high)
        np.save(os.path.join(args.out, "P_low.npy"), p_low)
        np.save(os.path.join(args.out, "N_low.npy"), n_low)
        np.savez(os.path.join(args.out, "frame.npz"), **_frame(low))
        info["diagnostics_s"] = time.perf_counter() - t
    with open(os.path.join(args.out, "timings.json"), "w") as fh:
        json.dump(info, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
