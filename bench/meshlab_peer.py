"""pymeshlab peer of the benchmark: a closest-point attribute-transfer bake.

The classic "transfer attributes" baker: every covered texel centre of the low-poly becomes a vertex
of a point cloud, and MeshLab's ``transfer_attributes_per_vertex`` (geometry + normal transfer, a
uniform-grid closest-point query bounded by ``front + back``) moves it to the closest point of the
high-poly and gives it the high-poly's interpolated vertex normal there. Height is the signed
distance to that point (sign of its offset along the low normal); the normal is encoded in a
tangent frame built from the low's UV gradients (:func:`bench.evaluate.vertex_tangent_frame`).
Closest point is not ray casting: where the surface is tilted, the closest point is not the point
along the normal, which the accuracy figures show.

    python bench/meshlab_peer.py --high H.ply --low L.obj --out DIR --resolution 1024 \\
        --front 0.15 --back 0.15 --padding 16

Writes ``DIR/height.exr`` (float32, 1 channel), ``DIR/normal.exr`` (RGB = n * 0.5 + 0.5, green =
+bitangent), ``DIR/misses.png``, ``DIR/frame.npz`` (the tangent frame used) and
``DIR/timings.json``. Images have row 0 = top (v = 1), as docs/CONVENTIONS.md asks.
"""

import argparse
import importlib.metadata
import json
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np


def _parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--high", required=True)
    p.add_argument("--low", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--resolution", type=int, default=1024)
    p.add_argument("--front", type=float, required=True)
    p.add_argument("--back", type=float, required=True)
    p.add_argument("--padding", type=int, default=16)
    return p.parse_args(argv)


def pad(images, mask, padding):
    """Fill texels up to ``padding`` (Euclidean) from the nearest covered texel with its value.

    Parameters
    ----------
    images : sequence of (H, W, C) float32
    mask : (H, W) bool — covered texels
    padding : int

    Returns
    -------
    list of (H, W, C) float32
    """
    from scipy import ndimage

    if padding <= 0 or mask.all() or not mask.any():
        return list(images)
    dist, (ri, ci) = ndimage.distance_transform_edt(~mask, return_indices=True)
    fill = (dist > 0) & (dist <= padding)
    src_r, src_c = ri[fill], ci[fill]
    out = []
    for image in images:
        image = image.copy()
        image[fill] = image[src_r, src_c]
        out.append(image)
    return out


def main(argv=None):
    args = _parse(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    import pymeshlab

    from bench import cases, evaluate, ground_truth, texels
    from pipeline.asset.images import write_exr, write_png

    timings = {"python_import": time.perf_counter() - t0}
    res = args.resolution
    os.makedirs(args.out, exist_ok=True)

    def stage(name, t):
        timings[name] = time.perf_counter() - t
        return time.perf_counter()

    t = time.perf_counter()
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(os.path.abspath(args.high))
    high_id = ms.current_mesh_id()
    high_faces = ms.current_mesh().face_number()
    low = cases.read_obj_low(args.low)
    t = stage("load", t)

    texel_ids, faces, bary = texels.rasterize(low.corner_uvs, res)
    P, N = ground_truth.low_samples(low, faces, bary)
    frame = evaluate.vertex_tangent_frame(low.corner_uvs, low.corner_positions, low.corner_normals)
    T = texels.interpolate(frame.corner_tangents, faces, bary)
    Nf = texels.interpolate(frame.corner_normals, faces, bary)
    w = np.where(texels.interpolate(frame.corner_signs[..., None], faces, bary)[:, 0] < 0, -1.0, 1.0)
    t = stage("raster", t)

    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=P, v_normals_matrix=N), "texels")
    cloud_id = ms.current_mesh_id()
    ms.transfer_attributes_per_vertex(
        sourcemesh=high_id,
        targetmesh=cloud_id,
        geomtransfer=True,
        normaltransfer=True,
        colortransfer=False,
        upperbound=pymeshlab.PureValue(args.front + args.back),
    )
    cloud = ms.mesh(cloud_id)
    Q = cloud.vertex_matrix()
    normals = cloud.vertex_normal_matrix()
    t = stage("closest_point", t)

    offset = Q - P
    missed = np.all(offset == 0, axis=1)
    height = np.sign(np.einsum("ij,ij->i", offset, N)) * np.linalg.norm(offset, axis=1)
    height[missed] = 0.0
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    normals[missed] = N[missed]
    encoded = evaluate.encode_tangent(normals, T, Nf, w) * 0.5 + 0.5
    t = stage("shading", t)

    mask = np.zeros(res * res, bool)
    mask[texel_ids] = True
    mask = mask.reshape(res, res)
    height_map = np.zeros((res * res, 1), np.float32)
    height_map[texel_ids, 0] = height
    normal_map = np.tile(np.array([0.5, 0.5, 1.0], np.float32), (res * res, 1))
    normal_map[texel_ids] = encoded
    height_map, normal_map = pad([height_map.reshape(res, res, 1), normal_map.reshape(res, res, 3)], mask, args.padding)
    misses = np.zeros(res * res, np.float32)
    misses[texel_ids[missed]] = 1.0
    t = stage("padding", t)

    write_exr(os.path.join(args.out, "height.exr"), height_map)
    write_exr(os.path.join(args.out, "normal.exr"), normal_map)
    write_png(os.path.join(args.out, "misses.png"), misses.reshape(res, res), bits=8)
    frame.save(os.path.join(args.out, "frame.npz"))
    t = stage("export", t)
    timings["total"] = time.perf_counter() - t0
    info = {
        "tool": "meshlab",
        "pymeshlab": importlib.metadata.version("pymeshlab"),
        "resolution": res,
        "front": args.front,
        "back": args.back,
        "padding": args.padding,
        "timings_s": timings,
        "queries": int(len(texel_ids)),
        "misses": int(missed.sum()),
        "high_faces": int(high_faces),
        "low_faces": int(len(low.faces)),
    }
    with open(os.path.join(args.out, "timings.json"), "w") as fh:
        json.dump(info, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
