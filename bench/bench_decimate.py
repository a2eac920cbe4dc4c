"""Decimation backends side by side: time and Hausdorff distance to the high-poly. A script, not a test.

    python -m bench.bench_decimate                       # every case, to 3000 faces
    python -m bench.bench_decimate --cases sphere1m --target 3000 10000

    python -m bench.bench_decimate --decimators hybrid --intermediate 2 3 5 8 20   # choose the ratio

Each backend of ``pipeline.bake.lowpoly.decimate`` (pymeshlab, fast, hybrid; ``auto`` as it
resolves) runs in this process on the loaded high-poly (the bake's ``lowpoly`` stage: the same
call); the hybrid once per ``--intermediate`` ratio (intermediate faces = ratio x target, default
``INTERMEDIATE_RATIO``); wall and CPU time
(``time.process_time``) are both printed because the machine may be shared. Quality is the
Hausdorff distance between the low and the high, both ways (pymeshlab's ``get_hausdorff_distance``,
sampling vertices, edges and faces of one mesh against the surface of the other), as a fraction
of the high-poly's bounding-box diagonal: ``low->high`` says how far the low's surface strays from
the high, ``high->low`` how far the high's detail lies from the low (what the bake's rays must
bridge). Shape: the mean of the triangles' radius ratio 2r/R (1 equilateral), the fraction of
slivers (2r/R < 0.1) and the edges with more than two faces (non-manifold). The table goes to
stdout and JSON to ``bench/results/decimate.json``.

Cases: ``sphere1m`` (bench.cases, 1,310,720 faces), ``bumpy_cube`` (39,936 faces), ``igea``
(268k-face scan, shared data, triangle strips), ``bunny`` (shared ``stanford-bunny.obj``).
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bench import cases as cases_mod

DECIMATORS = ("pymeshlab", "fast", "hybrid", "auto")
DEFAULT_DECIMATORS = ("pymeshlab", "fast", "hybrid")
CASES = ("sphere1m", "igea", "bunny", "bumpy_cube")


def case_path(name):
    if name == "sphere1m":
        return cases_mod.build_case("sphere1m").high
    shared = cases_mod.SHARED_DATA / "meshes"
    return {
        "bumpy_cube": shared / "bumpy-cube.obj",
        "igea": shared / "igea.ply",
        "bunny": shared / "stanford-bunny.obj",
    }[name]


def hausdorff(high_p, high_f, low_p, low_f, samples):
    """(low->high max, mean, high->low max, mean) in object units (pymeshlab's sampled Hausdorff)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(high_p, np.float64), face_matrix=np.asarray(high_f, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(low_p, np.float64), face_matrix=np.asarray(low_f, np.int32)))
    out = []
    for sampled, target in ((1, 0), (0, 1)):
        r = ms.get_hausdorff_distance(
            sampledmesh=sampled,
            targetmesh=target,
            samplevert=True,
            sampleedge=True,
            sampleface=True,
            samplenum=samples,
            maxdist=pymeshlab.PercentageValue(50.0),
        )
        out += [float(r["max"]), float(r["mean"])]
    return out


def shape(positions, faces):
    """(mean radius ratio 2r/R, fraction of faces with 2r/R < 0.1, edges with more than two faces)."""
    t = np.asarray(positions, np.float64)[faces]
    a, b, c = (np.linalg.norm(t[:, i] - t[:, j], axis=1) for i, j in ((1, 2), (2, 0), (0, 1)))
    s = 0.5 * (a + b + c)
    # 2r/R = 8 (s-a)(s-b)(s-c) / (abc); 0 for a face with a zero-length edge
    ratio = 8 * (s - a) * (s - b) * (s - c) / np.maximum(a * b * c, 1e-300)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return float(ratio.mean()), float((ratio < 0.1).mean()), int((counts > 2).sum())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    p.add_argument("--target", nargs="+", type=int, default=[3000], help="face counts")
    p.add_argument("--decimators", nargs="+", default=list(DEFAULT_DECIMATORS), choices=DECIMATORS)
    p.add_argument(
        "--intermediate", nargs="+", type=int, default=None, help="hybrid: intermediate faces per target face"
    )
    p.add_argument("--samples", type=int, default=200_000, help="Hausdorff sample points per direction")
    p.add_argument("--out", default=str(cases_mod.RESULTS_DIR / "decimate.json"))
    args = p.parse_args(argv)

    from pipeline.bake.lowpoly import INTERMEDIATE_RATIO, decimate, resolve_decimator
    from pipeline.bake.meshio import load_mesh

    ratios = args.intermediate or [INTERMEDIATE_RATIO]
    rows = []
    for name in args.cases:
        mesh = load_mesh(case_path(name), role="high-poly")
        diag = float(np.linalg.norm(mesh.positions.max(axis=0) - mesh.positions.min(axis=0)))
        runs = []
        for target in args.target:
            for dec in args.decimators:
                resolved, mid = resolve_decimator(dec, len(mesh.faces), target)
                mids = [r * target for r in ratios] if resolved == "hybrid" and dec == "hybrid" else [mid]
                runs += [(target, dec, resolved, m) for m in mids]
        for target, dec, resolved, mid in runs:
            load = os.getloadavg()[0]
            c0, w0 = time.process_time(), time.perf_counter()
            lp, lf = decimate(mesh.positions, mesh.faces, target, resolved, intermediate_faces=mid)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            q_mean, slivers, non_manifold = shape(lp, lf)
            lh_max, lh_mean, hl_max, hl_mean = hausdorff(mesh.positions, mesh.faces, lp, lf, args.samples)
            row = {
                "case": name,
                "high_faces": int(len(mesh.faces)),
                "target": target,
                "decimator": dec,
                "resolved": resolved,
                "intermediate_faces": mid,
                "faces": int(len(lf)),
                "wall_s": wall,
                "cpu_s": cpu,
                "us_per_face": 1e6 * cpu / len(mesh.faces),
                "load_1min": load,
                "diagonal": diag,
                "hausdorff_low_to_high_max": lh_max / diag,
                "hausdorff_low_to_high_mean": lh_mean / diag,
                "hausdorff_high_to_low_max": hl_max / diag,
                "hausdorff_high_to_low_mean": hl_mean / diag,
                "radius_ratio_mean": q_mean,
                "sliver_fraction": slivers,
                "non_manifold_edges": non_manifold,
            }
            rows.append(row)
            print(
                f"{name:10s} {len(mesh.faces):>8d} -> {len(lf):>6d} {resolved:9s} {mid or '':>7} "
                f"wall {wall:6.2f} s  "
                f"cpu {cpu:6.2f} s ({row['us_per_face']:5.2f} us/face)  "
                f"low->high max {lh_max / diag:.2e} mean {lh_mean / diag:.2e}  "
                f"high->low max {hl_max / diag:.2e} mean {hl_mean / diag:.2e}  "
                f"2r/R {q_mean:.3f} slivers {100 * slivers:.2f} % non-manifold {non_manifold}  "
                f"(load {load:.2f})",
                flush=True,
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps(
            {
                "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                "cpus": os.cpu_count(),
                "note": "Hausdorff distances are fractions of the high-poly's bounding-box diagonal",
                "rows": rows,
            },
            indent=2,
        )
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
