"""What the viewer's asset support costs: chart map, welded displaced reference, a frame.

A script, not a test. For each baked asset folder given: the chart map's build time
(viewer/charts.py), the displaced reference's CPU preparation (subdivision, weld, depth sampling;
viewer/displacement.py), the per-vertex curvature (pipeline/geometry/curvature.py) and the median
frame time of normal mapping, pom with and without the chart clamp and with the curvature off
(llvmpipe: CPU time). Prints a table, writes bench/results/viewer-assets.json.

    python bench/bench_viewer_assets.py ASSET [ASSET ...] [--size 256] [--triangles 1048576]
"""

import argparse
import json
import os
import time

import numpy as np


def measure(folder, size, triangles, ctx):
    from viewer.charts import chart_ids, scene_chart_map
    from viewer.displacement import displaced_reference
    from viewer.offscreen import frame_time_ms
    from viewer.renderer import Renderer
    from viewer.scene import load_scene
    from viewer.settings import RenderSettings

    scene = load_scene(folder)
    start = time.perf_counter()
    radius = scene_chart_map(scene)
    chart_s = time.perf_counter() - start
    start = time.perf_counter()
    mesh, _, _ = displaced_reference(scene, 512, triangles)
    displaced_s = time.perf_counter() - start
    from pipeline.geometry.curvature import vertex_shape_operators

    start = time.perf_counter()
    vertex_shape_operators(scene.mesh.positions, scene.mesh.normals, scene.mesh.tangents, scene.mesh.faces)
    curvature_s = time.perf_counter() - start
    renderer = Renderer(ctx, scene, displaced_triangles=triangles)
    camera = scene.camera(60.0, 0.0, fit=True)
    try:
        frames = {
            name: frame_time_ms(renderer, technique, camera, (size, size), settings)
            for name, technique, settings in (
                ("normal", "normal", RenderSettings()),
                ("pom", "pom", RenderSettings()),
                ("pom_unclamped", "pom", RenderSettings(chart_clamp=False)),
                ("pom_flat", "pom", RenderSettings(curvature=False)),
            )
        }
    finally:
        renderer.release()
    res = max(scene.maps.depth.shape)
    inside = radius[radius > 0] * res
    return {
        "asset": str(folder),
        "faces": int(len(scene.mesh.faces)),
        "charts": int(len(np.unique(chart_ids(scene.mesh.uvs, scene.mesh.faces)))),
        "reference_depth": scene.reference_depth,
        "chart_map_s": chart_s,
        "chart_radius_texels_p50": float(np.median(inside)) if inside.size else 0.0,
        "displaced_triangles": int(len(mesh.faces)),
        "displaced_prepare_s": displaced_s,
        "curvature_s": curvature_s,
        "frame_ms": frames,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("assets", nargs="+")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--triangles", type=int, default=1 << 20)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "viewer-assets.json"))
    args = parser.parse_args(argv)
    from viewer.context import standalone_context

    ctx = standalone_context()
    rows = [measure(a, args.size, args.triangles, ctx) for a in args.assets]
    print(
        f"{'asset':40s} {'faces':>6s} {'charts':>6s} {'d0':>5s} {'chart s':>8s} {'r50 tx':>7s} "
        f"{'displ s':>8s} {'curv s':>7s} {'normal ms':>9s} {'pom ms':>7s} {'unclamped':>9s} {'flat':>6s}"
    )
    for r in rows:
        f = r["frame_ms"]
        print(
            f"{r['asset'][-40:]:40s} {r['faces']:6d} {r['charts']:6d} {r['reference_depth']:5.2f} "
            f"{r['chart_map_s']:8.3f} {r['chart_radius_texels_p50']:7.1f} {r['displaced_prepare_s']:8.2f} "
            f"{r['curvature_s']:7.3f} {f['normal']:9.2f} {f['pom']:7.2f} {f['pom_unclamped']:9.2f} {f['pom_flat']:6.2f}"
        )
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as out:
        json.dump({"gl": ctx.info.get("GL_RENDERER"), "size": args.size, "rows": rows}, out, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
