"""Bake time of the relaxed cone map (pipeline/geometry/cone.py) on the demo's depth maps. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_cone                            # demo bakes at 512², 1024², 2048², 4096²
    python -m bench.bench_cone --sizes 512 1024 --old     # also the previous kernel (from git history)
    python -m bench.bench_cone --depth ../shared/data/textures/godot-material_testers/texture_bricks_depth.jpg

For each size the demo (``sample_assets/``: the analytic brick wall onto a plane, as ``parallax demo``)
is baked without a cone map; that wall time is "the rest of the bake", and its ``depth.png`` (read back
as the bake's cone stage reads it, ``uint16 / 65535``) is the cone map's input, baked with
``tile=False`` as the bake does. ``--depth PATH`` (repeatable) times other depth maps too (first
channel, resized to each size, both tile modes). The kernel column names the kernel that ran
(``cython``: the extension ``pipeline.geometry._cone``; ``numba``: the fallback where it is not built).
One warm-up bake first (numba loads its cached machine code; the first call after a source change
compiles, about 2-3 s: see the JSON's ``first_call_s``). ``--old`` also runs the previous numpy
branch-and-bound kernel, loaded from the commit that last had it (``git show``), and checks the new maps
equal the old ones bit for bit; it needs about 6 s at 1024² and 35 s at 2048², so it is off by default
and skipped above ``--old-max``. The table gives the best wall time of ``--repeat`` runs with the
1-minute load average (a shared machine: compare numbers taken together). Results go to
``bench/results/cone.json`` (gitignored).
"""

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OLD_KERNEL = ("b59689e", "pipeline/geometry/cone.py")  # the numpy branch-and-bound kernel before the numba one


def demo_bake(size, folder):
    """Bake the demo at ``size``² without a cone map: (wall seconds, depth (size, size) float32)."""
    from pipeline.asset.images import read_image
    from pipeline.bake import bake
    from pipeline.bake.config import BakeConfig
    from pipeline.bake.samples import ensure_sample_assets

    high, low = ensure_sample_assets(str(REPO / "sample_assets"))
    cfg = BakeConfig(
        high=high,
        low=low,
        out=os.path.join(folder, f"demo_{size}"),
        resolution=size,
        name="brick_wall",
        cone=False,
        quiet=True,
    )
    t0 = time.perf_counter()
    manifest = bake(cfg)
    wall = time.perf_counter() - t0
    raw = np.rint(read_image(os.path.join(manifest["_dir"], "depth.png"), channel=0)[:, :, 0] * 65535.0)
    return wall, raw.astype(np.float32) / np.float32(65535.0)  # exactly what the bake's cone stage reads


def file_depth(path, size):
    """A depth map file's first channel resized to ``size`` x ``size``, float32 in [0, 1]."""
    from skimage.transform import resize

    from pipeline.asset.images import read_image

    depth = read_image(path, channel=0)[:, :, 0]
    if depth.shape != (size, size):
        depth = resize(depth, (size, size), order=1, anti_aliasing=True, preserve_range=True)
    return np.clip(depth, 0.0, 1.0).astype(np.float32)


def old_kernel():
    """The previous kernel's module, from git history (None where git or the commit is missing)."""
    try:
        src = subprocess.run(
            ["git", "show", f"{OLD_KERNEL[0]}:{OLD_KERNEL[1]}"], cwd=REPO, check=True, capture_output=True, text=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    # its only import of the asset layer was for the PNG helpers the bench does not use
    src = src.replace("from pipeline.asset.images import read_image, write_png\n", "")
    path = Path(tempfile.mkdtemp(prefix="cone-old-")) / "cone_old.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("cone_old", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def best_time(fn, depth, tile, repeat):
    """Best of ``repeat`` calls: (wall s, CPU s of that call, cone map)."""
    best = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        cone = fn(depth, tile=tile)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu, cone)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024, 2048, 4096])
    parser.add_argument("--depth", action="append", default=[], help="also time this depth map file")
    parser.add_argument("--repeat", type=int, default=1, help="runs per cone bake; the best wall time is kept")
    parser.add_argument("--old", action="store_true", help="also time the previous (numpy) kernel")
    parser.add_argument("--old-max", type=int, default=2048, help="largest size the old kernel runs at")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "cone.json"))
    args = parser.parse_args(argv)
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from pipeline.geometry.cone import _kernel, relaxed_cone_map

    # the kernel cone.py runs: the Cython extension, or the numba fallback where it is not built
    kernel_name = "cython" if _kernel().__module__ == "pipeline.geometry._cone" else "numba"
    t0 = time.perf_counter()
    relaxed_cone_map(np.zeros((8, 8), np.float32))  # load (numba: or compile) the kernel
    first_call = time.perf_counter() - t0
    old = old_kernel() if args.old else None
    if args.old and old is None:
        print("note: the previous kernel is not in this checkout's git history; --old skipped")
    header = (
        f"{'input':<10} {'size':>9} {'mode':<6} {'kernel':<6} {'cone s':>8} {'cpu s':>8} "
        f"{'rest s':>8} {'cone/rest':>9} {'same':>5} {'median':>8} {'load':>5}"
    )
    print(header)
    print("-" * len(header))
    rows = []

    def record(name, size, tile, kernel, fn, depth, rest, reference=None):
        wall, cpu, cone = best_time(fn, depth, tile, args.repeat)
        same = None if reference is None else bool(np.array_equal(cone, reference))
        row = {
            "input": name,
            "width": size,
            "height": size,
            "tile": tile,
            "kernel": kernel,
            "cone_s": round(wall, 3),
            "cpu_s": round(cpu, 3),
            "rest_of_bake_s": rest,
            "cone_over_rest": None if rest is None else round(wall / rest, 3),
            "equal_to_new": same,
            "ratio_median": float(np.median(cone)),
            "ratio_min": float(cone.min()),
            "load_1min": round(os.getloadavg()[0], 2),
        }
        rows.append(row)
        print(
            f"{name:<10} {f'{size}x{size}':>9} {'tile' if tile else 'clamp':<6} {kernel:<6} {wall:8.2f} "
            f"{cpu:8.2f} {'' if rest is None else f'{rest:8.2f}':>8} "
            f"{'' if rest is None else f'{wall / rest:9.2f}':>9} {'' if same is None else str(same):>5} "
            f"{row['ratio_median']:8.4f} {row['load_1min']:5.2f}",
            flush=True,
        )
        return cone

    with tempfile.TemporaryDirectory(prefix="bench-cone-") as folder:
        for size in args.sizes:
            rest, depth = demo_bake(size, folder)
            cone = record("demo", size, False, kernel_name, relaxed_cone_map, depth, round(rest, 3))
            if old is not None and size <= args.old_max:
                record("demo", size, False, "numpy", old.relaxed_cone_map, depth, round(rest, 3), cone)
            for path in args.depth:
                depth = file_depth(path, size)
                for tile in (True, False):
                    cone = record(Path(path).stem[:10], size, tile, kernel_name, relaxed_cone_map, depth, None)
                    if old is not None and size <= args.old_max:
                        record(Path(path).stem[:10], size, tile, "numpy", old.relaxed_cone_map, depth, None, cone)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "benchmark": "relaxed cone map bake (pipeline/geometry/cone.py) vs the rest of the demo bake",
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "repeat": args.repeat,
        "first_call_s": round(first_call, 3),
        "depth_files": args.depth,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "results": rows,
    }
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
