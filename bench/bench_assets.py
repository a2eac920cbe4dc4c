"""Real assets: how the bake does on scanned and modelled meshes decimated to a low-poly. A script,
not a test.

Usage (from the repository root)::

    python -m bench.bench_assets --data ../shared/data/meshes            # 2048², every mesh
    python -m bench.bench_assets --data DIR --res 512 --meshes teapot spot
    python -m bench.bench_assets --data DIR --uv-quality best --json bench/results/assets.json
    python -m bench.bench_assets --data DIR --faces 3000 --unwrap-only     # the atlas alone
    python -m bench.bench_assets --data DIR --decimator fast --low-normals minimax

Per mesh (the high-poly read from ``--data``, the low-poly its decimation to ``--faces`` faces, or
for ``spot_cage`` the control mesh): covered texels (fraction of the map whose centre a face
covers), xatlas' utilisation of its own atlas, the unwrap time, the height range over the robust
range ((max - min) / (p99.9 - p0.1) of the accepted heights, or over the bake's noise floor where
that is larger; 1 is ideal, the stray hits made it 7-14000 before), the ray miss rate and the
miss rate left after the closest-point fallback, the texels rejected as strays and the bake's wall
time. ``--unwrap-only`` decimates and unwraps without baking: covered texels, charts, the least
gap between charts (texels of the map) the packing guarantees, the unwrap time. Prints a table and
writes JSON.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MESHES = {  # name -> (high-poly path under --data, low-poly path or None = decimate)
    "bunny": ("bunny.off", None),
    "stanford-bunny": ("stanford-bunny.obj", None),
    "suzanne": ("suzanne.obj", None),
    "igea": ("igea.ply", None),
    "teapot": ("teapot.obj", None),
    "spot": ("spot/spot_triangulated.obj", None),
    "spot_cage": ("spot/spot_triangulated.obj", "spot/spot_control_mesh.obj"),
    "fandisk": ("fandisk.obj", None),
    "bumpy-cube": ("bumpy-cube.obj", None),
}


def range_ratio(manifest):
    """``(max - min) / (p99.9 - p0.1)`` of a baked asset's accepted heights, and the two
    percentiles (object units): the robust range counts as at least the bake's noise floor, where
    it is rounding (a low-poly equal to its high-poly: suzanne; pipeline/bake/hits.py
    height_noise). Accepted: covered (mask.png) and not a miss (misses.png)."""
    from pipeline.asset.images import read_image

    d = manifest["_dir"]
    h = read_image(os.path.join(d, "height.exr"))[:, :, 0]
    mask = read_image(os.path.join(d, "mask.png"))[:, :, 0] > 0.5
    miss = read_image(os.path.join(d, "misses.png"))[:, :, 0] > 0.5
    acc = h[mask & ~miss]
    lo, hi = np.percentile(acc, [0.1, 99.9])
    noise = manifest["stats"]["stray_test"].get("noise", 0.0)
    return float((acc.max() - acc.min()) / max(hi - lo, noise, 1e-30)), float(lo), float(hi)


def measure(name, data, res, faces, uv_quality, folder, decimator="auto", low_normals="auto"):
    """Bake one mesh; its row."""
    from pipeline.bake import BakeConfig, bake

    high_rel, low_rel = MESHES[name]
    high = os.path.join(data, high_rel)
    low = os.path.join(data, low_rel) if low_rel else None
    t0 = time.perf_counter()
    m = bake(
        BakeConfig(
            high=high,
            low=low,
            target_faces=faces,
            out=os.path.join(folder, name),
            resolution=res,
            uv_quality=uv_quality,
            decimator=decimator,
            low_normals=low_normals,
            quiet=True,
            force=True,
        )
    )
    wall = time.perf_counter() - t0
    ratio, lo, hi = range_ratio(m)
    st, low_info = m["stats"], m["inputs"]["low"]
    return {
        "mesh": name,
        "resolution": res,
        "low_faces": low_info.get("faces"),
        "covered": st["coverage"],
        "utilisation": st.get("xatlas_utilization"),
        "unwrap_s": st.get("unwrap_s"),
        "range_ratio": ratio,
        "robust_range": float(hi - lo),
        "noise": st["stray_test"].get("noise", 0.0),
        "ray_miss_rate": st["ray_miss_rate"],
        "miss_rate": st["miss_rate"],
        "rejected": st["rejected_strays"],
        "backfacing": st["backfacing_samples"],
        "fallback": st["fallback_closest"],
        "front": st["front"],
        "back": st["back"],
        "height_scale_uv": m["parallax"]["height_scale_uv"],
        "warnings": [w["code"] for w in m["warnings"]],
        "bake_s": round(wall, 2),
    }


def measure_unwrap(name, data, res, faces, uv_quality):
    """Decimate (or read the low-poly) and unwrap one mesh, as the bake's prepare stage does with
    its default options; its row (``unwrap_cpu_s``: the process's CPU time, less noisy than the
    wall time on a shared machine)."""
    from dataclasses import fields

    from pipeline.bake import BakeConfig
    from pipeline.bake.lowpoly import decimate
    from pipeline.bake.meshio import load_mesh
    from pipeline.bake.unwrap import covered_fraction, unwrap
    from pipeline.geometry.normals import smooth_normals

    high_rel, low_rel = MESHES[name]
    if low_rel:
        low = load_mesh(os.path.join(data, low_rel))
        pos, tri = low.positions, low.faces
    else:
        high = load_mesh(os.path.join(data, high_rel))
        decimator = next(f.default for f in fields(BakeConfig) if f.name == "decimator")
        pos, tri = decimate(high.positions, high.faces, faces, decimator)
    normals = smooth_normals(pos, tri)
    t0, c0 = time.perf_counter(), time.process_time()
    vmap, new_faces, uvs, st = unwrap(pos, tri, normals, res, quality=uv_quality)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "mesh": name,
        "resolution": res,
        "low_faces": int(len(tri)),
        "covered": covered_fraction(uvs, new_faces, res),
        "utilisation": st["atlas_utilization"],
        "charts": st["charts"],
        "pack_padding": st["pack_padding"],
        "charting": st["charting"],
        "candidates": st["candidates"],
        "unwrap_s": round(wall, 3),
        "unwrap_cpu_s": round(cpu, 3),
    }


def main_unwrap(args):
    """The ``--unwrap-only`` table; its rows."""
    rows = []
    print(
        f"{'mesh':<15} {'faces':>6} {'covered':>8} {'util':>6} {'charts':>7} {'gap tx':>7} {'unwrap s':>9} "
        f"{'cpu s':>6}  charting"
    )
    for name in args.meshes:
        r = measure_unwrap(name, args.data, args.res, args.faces, args.uv_quality)
        rows.append(r)
        print(
            f"{r['mesh']:<15} {r['low_faces']:>6} {r['covered']:>8.3f} {r['utilisation']:>6.3f} {r['charts']:>7} "
            f"{r['pack_padding']:>7.2f} {r['unwrap_s']:>9.2f} {r['unwrap_cpu_s']:>6.2f}  "
            f"{r['charting'] or 'xatlas defaults'}",
            flush=True,
        )
    return rows


def main(argv=None):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from pipeline.bake.config import LOW_NORMALS
    from pipeline.bake.lowpoly import DECIMATORS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="folder holding the meshes (e.g. ../shared/data/meshes)")
    p.add_argument("--meshes", nargs="*", default=list(MESHES), choices=list(MESHES))
    p.add_argument("--res", type=int, default=2048)
    p.add_argument("--faces", type=int, default=2000, help="decimation target (default 2000)")
    p.add_argument("--uv-quality", choices=("fast", "best"), default="fast")
    p.add_argument("--decimator", choices=DECIMATORS, default="auto")
    p.add_argument("--low-normals", choices=LOW_NORMALS, default="auto")
    p.add_argument("--unwrap-only", action="store_true", help="decimate and unwrap only, no bake")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    if args.unwrap_only:
        rows = main_unwrap(args)
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({"rows": rows, "args": vars(args)}, indent=1))
            print(f"wrote {args.json}")
        return 0
    rows = []
    head = (
        f"{'mesh':<15} {'faces':>6} {'covered':>8} {'util':>6} {'unwrap s':>9} {'range/robust':>13} "
        f"{'ray miss':>9} {'miss':>7} {'rejected':>9} {'fallback':>9} {'bake s':>7}  warnings"
    )
    print(head)
    with tempfile.TemporaryDirectory() as folder:
        for name in args.meshes:
            r = measure(
                name, args.data, args.res, args.faces, args.uv_quality, folder, args.decimator, args.low_normals
            )
            rows.append(r)
            util = f"{r['utilisation']:.3f}" if r["utilisation"] is not None else "-"
            unwrap = f"{r['unwrap_s']:.2f}" if r["unwrap_s"] is not None else "-"
            print(
                f"{r['mesh']:<15} {r['low_faces']:>6} {r['covered']:>8.3f} {util:>6} {unwrap:>9} "
                f"{r['range_ratio']:>13.2f} {r['ray_miss_rate']:>9.2%} {r['miss_rate']:>7.2%} {r['rejected']:>9} "
                f"{r['fallback']:>9} {r['bake_s']:>7.1f}  {','.join(r['warnings']) or '-'}",
                flush=True,
            )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows, "args": vars(args)}, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
