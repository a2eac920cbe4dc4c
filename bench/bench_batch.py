"""Library throughput of ``parallax batch`` against a shell loop of ``parallax bake``. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_batch                      # 6 assets at 256², workers 1 and 2
    python -m bench.bench_batch --assets 12 --resolution 512 --workers 1 2 4

The library is generated: ``--assets`` displaced planes (an ``n x n`` grid, ``--grid``, each with its
own relief ``a sin(f pi x) cos(f pi y)``) baked onto the 2-triangle quad. Every run is a fresh
process timed from start to exit, as a user would see it:

- ``loop bake``: one ``parallax bake`` process per asset, one after another (``bash`` ``for`` loop);
- ``loop bake+check``: the same plus one ``parallax check`` per asset (what the batch does per asset);
- ``batch wN``: ``parallax batch --workers N`` into an empty folder (bake, check, thumbnails, reports);
- ``rerun``: the last ``batch`` again with nothing changed: every asset must be up to date and it
  must take under 25 % of the first run.

Assets per minute = assets / wall seconds. The 1-minute load average is recorded (a shared machine:
compare numbers taken together). Results go to ``bench/results/batch.json`` (gitignored).
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RERUN_LIMIT = 0.25


def write_library(folder, assets, resolution, grid):
    """Meshes and ``library.toml`` under ``folder``; returns the TOML path and the asset names."""
    from pipeline.bake.samples import grid_mesh

    meshes = folder / "meshes"
    meshes.mkdir(parents=True, exist_ok=True)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    _obj(meshes / "quad.obj", quad, np.array([[0, 1, 2], [0, 2, 3]]), (quad[:, :2] + 1) / 2)
    lines = ["[defaults]", f"resolution = {resolution}", 'low = "meshes/quad.obj"', ""]
    names = []
    for k in range(assets):
        amp, freq = 0.03 + 0.01 * (k % 5), 1 + k % 4
        pos, faces = grid_mesh(grid, lambda x, y, a=amp, f=freq: a * np.sin(f * np.pi * x) * np.cos(f * np.pi * y))
        name = f"plane{k:02d}"
        _obj(meshes / f"{name}.obj", pos, faces)
        lines += ["[[asset]]", f'name = "{name}"', f'high = "meshes/{name}.obj"', ""]
        names.append(name)
    path = folder / "library.toml"
    path.write_text("\n".join(lines))
    return path, names


def _obj(path, positions, faces, uvs=None):
    with open(path, "w") as f:
        np.savetxt(f, positions, fmt="v %.9g %.9g %.9g")
        if uvs is not None:
            np.savetxt(f, uvs, fmt="vt %.9g %.9g")
            np.savetxt(f, np.repeat(np.asarray(faces) + 1, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
        else:
            np.savetxt(f, np.asarray(faces) + 1, fmt="f %d %d %d")


def timed(cmd, **kwargs):
    """Wall seconds of a command; raises with its output when it fails."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(
            f"failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
        )
    return wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", type=int, default=6)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--grid", type=int, default=161, help="high-poly grid vertices per side (default 161: 51k faces)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "batch.json"))
    args = ap.parse_args(argv)

    parallax = str(Path(sys.executable).with_name("parallax"))
    work = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        library, names = write_library(work, args.assets, args.resolution, args.grid)
        rows = []

        def row(label, wall, **extra):
            rows.append(
                {
                    "run": label,
                    "seconds": round(wall, 3),
                    "assets": len(names),
                    "assets_per_min": round(60.0 * len(names) / wall, 2),
                    **extra,
                }
            )
            print(f"  {label:<18} {wall:8.2f} s", flush=True)

        print(f"{len(names)} assets, {args.resolution}², high-poly {2 * (args.grid - 1) ** 2} faces")
        bake = " ".join(
            f'"{parallax}" bake "{work}/meshes/{n}.obj" --low "{work}/meshes/quad.obj" '
            f'--out "{work}/loop/{n}" --resolution {args.resolution} --name {n} --quiet;'
            for n in names
        )
        row("loop bake", timed(["bash", "-ec", bake]))
        check = " ".join(f'"{parallax}" check "{work}/loop/{n}" --quiet;' for n in names)
        row("loop bake+check", rows[-1]["seconds"] + timed(["bash", "-ec", check]))
        first = None
        for n in args.workers:
            out = work / f"batch-w{n}"
            row(
                f"batch w{n}",
                timed([parallax, "batch", str(library), "--out", str(out), "--workers", str(n), "--quiet"]),
                workers=n,
            )
            first = (out, n, rows[-1]["seconds"])
        out, n, first_s = first
        rerun_s = timed([parallax, "batch", str(library), "--out", str(out), "--workers", str(n), "--quiet"])
        doc = json.loads((out / "library.json").read_text())
        up = doc["totals"]["up-to-date"]
        row("rerun", rerun_s, workers=n, up_to_date=up, fraction_of_first=round(rerun_s / first_s, 3))
    finally:
        shutil.rmtree(work, ignore_errors=True)

    loop = rows[0]["seconds"]
    print(f"\n{'run':<18} {'seconds':>8} {'assets/min':>11} {'vs loop bake':>13}")
    for r in rows:
        print(f"{r['run']:<18} {r['seconds']:8.2f} {r['assets_per_min']:11.1f} {loop / r['seconds']:12.2f}x")
    ratio = rows[-1]["fraction_of_first"]
    ok = ratio < RERUN_LIMIT and rows[-1]["up_to_date"] == len(names)
    print(
        f"rerun: {rows[-1]['up_to_date']}/{len(names)} up to date, {ratio:.1%} of the first run "
        f"({'under' if ok else 'NOT under'} {RERUN_LIMIT:.0%})"
    )
    result = {
        "bench": "batch",
        "assets": len(names),
        "resolution": args.resolution,
        "high_faces": 2 * (args.grid - 1) ** 2,
        "cpus": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "python": platform.python_version(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "rows": rows,
        "rerun_under_limit": ok,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
