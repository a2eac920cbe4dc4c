"""The depth range against the low-poly's fit: decimations of one high-poly side by side. A script,
not a test.

    python -m bench.bench_range --data ../shared/data/meshes                  # 1024² and 2048²
    python -m bench.bench_range --data DIR --meshes teapot fandisk --res 512 1024

Per mesh (bench.bench_assets' decimated cases, 2000 faces), three low-polys of the same face count:

* ``default``: what the bake makes (``pipeline.bake.lowpoly.decimate`` with the bake's decimator);
* ``error-weighted``: pymeshlab's collapse with the bake's options, run again with each high-poly
  vertex weighted by how far it lay from the previous pass's low-poly (weight
  ``1 + GAIN max(d / p99(d) - 1, 0)^2``, ``PASSES`` times): the collapse spends more faces where the
  fit was worst, a closer fit in its worst spots;
* ``planar-0.01``: pymeshlab's planar quadrics weighted 0.01 instead of 0.001 (rounder triangles in
  flat regions, a looser fit).

Where the bake's decimator resolves to the hybrid (igea), the two others vary its pymeshlab step
on the same fast intermediate mesh.

For each: the Hausdorff distances both ways (bench.bench_decimate's measure, thousandths of the
high-poly's bounding-box diagonal), and the baked depth range over its robust range
((max - min) / (p99.9 - p0.1) of the accepted heights, bench.bench_assets.range_ratio) at each
``--res``, with the robust range itself. The low-poly goes to the bake as a file (PLY, no normals:
the bake's smooth normals, its unwrap), so only the decimation differs. Table to stdout, JSON to
``bench/results/range.json``. Findings: docs/BAKING.md (section 1).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bench import cases as cases_mod
from bench.bench_assets import MESHES, range_ratio
from bench.bench_decimate import hausdorff
from bench.meshes import write_ply

VARIANTS = ("default", "error-weighted", "planar-0.01")
GAIN = 300.0  # weight gain of the error-weighted passes (the teapot's worst fit at 2 passes)
PASSES = 2
DECIMATED = [name for name, (_, low) in MESHES.items() if low is None]


def vertex_distances(positions, faces, low_p, low_f):
    """(n,) float64: each vertex of a mesh to the nearest point of another surface, object units
    (pymeshlab's per-vertex distance)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(vertex_matrix=np.asarray(positions, np.float64), face_matrix=np.asarray(faces, np.int32))
    )
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(low_p, np.float64), face_matrix=np.asarray(low_f, np.int32)))
    ms.compute_scalar_by_distance_from_another_mesh_per_vertex(measuremesh=0, refmesh=1, signeddist=False)
    return np.asarray(ms.mesh(0).vertex_scalar_array(), dtype=np.float64)


def low_poly(variant, positions, faces, target):
    """One variant's decimation: (positions (n, 3) float64, faces (m, 3) int64). Where the bake's
    decimator is the hybrid, every variant starts from its fast intermediate mesh and varies the
    pymeshlab step only."""
    from dataclasses import fields

    from pipeline.bake import BakeConfig
    from pipeline.bake.lowpoly import _fast, _pymeshlab, _weld_exact, decimate, resolve_decimator

    decimator = next(f.default for f in fields(BakeConfig) if f.name == "decimator")
    if variant == "default":
        return decimate(positions, faces, target, decimator)
    resolved, intermediate = resolve_decimator(decimator, len(faces), target)
    if resolved == "hybrid":
        positions, faces = _fast(positions, faces, intermediate)
    if variant == "planar-0.01":
        return _pymeshlab(positions, faces, target, planar_weight=0.01)
    # one weight per position: pymeshlab merges a seam's copies and keeps one copy's weight
    positions, faces = _weld_exact(np.asarray(positions, np.float64), np.asarray(faces, np.int64))
    weights = np.ones(len(positions))
    low = _pymeshlab(positions, faces, target)
    for _ in range(PASSES):
        d = vertex_distances(positions, faces, *low)
        weights = weights * (1.0 + GAIN * np.maximum(d / max(float(np.percentile(d, 99)), 1e-30) - 1.0, 0.0) ** 2)
        low = _pymeshlab(positions, faces, target, vertex_weights=weights)
    return low


def measure(name, data, variant, target, resolutions, samples, folder):
    """One mesh and variant: its row."""
    from pipeline.bake import BakeConfig, bake
    from pipeline.bake.meshio import load_mesh

    high_path = os.path.join(data, MESHES[name][0])
    high = load_mesh(high_path, role="high-poly")
    diag = float(np.linalg.norm(high.positions.max(axis=0) - high.positions.min(axis=0)))
    t0 = time.perf_counter()
    lp, lf = low_poly(variant, high.positions, high.faces, target)
    decimate_s = time.perf_counter() - t0
    lh_max, lh_mean, hl_max, hl_mean = (v / diag * 1000 for v in hausdorff(high.positions, high.faces, lp, lf, samples))
    low_path = os.path.join(folder, f"{name}-{variant}.ply")
    write_ply(low_path, lp, lf)
    ratios, robust = {}, {}
    for res in resolutions:
        m = bake(
            BakeConfig(
                high=high_path,
                low=low_path,
                out=os.path.join(folder, f"{name}-{res}"),
                resolution=res,
                quiet=True,
                force=True,
            )
        )
        ratio, lo, hi = range_ratio(m)
        ratios[str(res)], robust[str(res)] = ratio, (hi - lo) / diag * 1000
    return {
        "mesh": name,
        "variant": variant,
        "faces": int(len(lf)),
        "decimate_s": round(decimate_s, 3),
        "hausdorff_low_to_high_max": lh_max,
        "hausdorff_low_to_high_mean": lh_mean,
        "hausdorff_high_to_low_max": hl_max,
        "hausdorff_high_to_low_mean": hl_mean,
        "robust_range": robust,
        "range_ratio": ratios,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="folder holding the meshes (e.g. ../shared/data/meshes)")
    p.add_argument("--meshes", nargs="*", default=DECIMATED, choices=DECIMATED)
    p.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--res", nargs="+", type=int, default=[1024, 2048])
    p.add_argument("--faces", type=int, default=2000, help="decimation target (default 2000)")
    p.add_argument("--samples", type=int, default=200_000, help="Hausdorff sample points per direction")
    p.add_argument("--out", default=str(cases_mod.RESULTS_DIR / "range.json"))
    args = p.parse_args(argv)
    rows = []
    res_head = " ".join(f"{'ratio ' + str(r):>10}" for r in args.res)
    print(
        f"{'mesh':<15} {'variant':<15} {'faces':>6} {'l->h max':>9} {'mean':>6} {'h->l max':>9} {'mean':>6} "
        f"{'robust':>7} {res_head}"
    )
    with tempfile.TemporaryDirectory() as folder:
        for name in args.meshes:
            for variant in args.variants:
                r = measure(name, args.data, variant, args.faces, args.res, args.samples, folder)
                rows.append(r)
                ratios = " ".join(f"{r['range_ratio'][str(res)]:>10.2f}" for res in args.res)
                print(
                    f"{name:<15} {variant:<15} {r['faces']:>6} {r['hausdorff_low_to_high_max']:>9.3f} "
                    f"{r['hausdorff_low_to_high_mean']:>6.3f} {r['hausdorff_high_to_low_max']:>9.3f} "
                    f"{r['hausdorff_high_to_low_mean']:>6.3f} {r['robust_range'][str(args.res[-1])]:>7.3f} {ratios}",
                    flush=True,
                )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    note = (
        "Hausdorff distances and the robust range (p99.9 - p0.1 of the accepted heights, at the last "
        "resolution) are thousandths of the high-poly's bounding-box diagonal"
    )
    out.write_text(json.dumps({"rows": rows, "args": vars(args), "note": note}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
