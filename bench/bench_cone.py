"""Bake time of the relaxed cone map (pipeline/cone.py) on real depth maps. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_cone                           # bricks and bevy at 256², 512², 1024²
    python -m bench.bench_cone --sizes 512 1024 2048 --maps bricks --repeat 3
    python -m bench.bench_cone --clamp                   # tile=False as well

Each depth map is one of the shared real texture sets (``../shared/data/textures``), resized with
``skimage.transform.resize`` (bilinear, anti-aliased) to each size. Every bake runs in this process
after one warm-up bake; the table gives the best wall time of ``--repeat`` runs, the CPU time of
that run and the peak memory numpy allocated (tracemalloc), with the machine's 1-minute load
average (a shared machine: compare numbers taken together). Results go to
``bench/results/cone.json`` (gitignored).
"""

import argparse
import json
import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TEXTURES = REPO.parent / "shared" / "data" / "textures"
MAPS = {
    "bricks": TEXTURES / "godot-material_testers" / "texture_bricks_depth.jpg",  # 1000², 8-bit JPEG
    "bevy": TEXTURES / "bevy-parallax_example" / "cube_depth.png",  # 348², 8-bit grey PNG
    "rock": TEXTURES / "godot-material_testers" / "texture_rock_depth.png",  # 1024 x 666, palettised
}


def load_depth(name, size):
    """The named depth map's first channel resized to ``size`` x ``size``, float32 in [0, 1]."""
    from skimage.transform import resize

    from pipeline.asset.images import read_image

    depth = read_image(MAPS[name], channel=0)[:, :, 0]
    if depth.shape != (size, size):
        depth = resize(depth, (size, size), order=1, anti_aliasing=True, preserve_range=True)
    return np.clip(depth, 0.0, 1.0).astype(np.float32)


def time_bake(depth, tile, repeat):
    """Best of ``repeat`` bakes: (wall s, CPU s of that bake, peak traced MiB, cone map)."""
    from pipeline.geometry.cone import relaxed_cone_map

    best = None
    for _ in range(repeat):
        tracemalloc.start()
        t0, c0 = time.perf_counter(), time.process_time()
        cone = relaxed_cone_map(depth, tile=tile)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
        if best is None or wall < best[0]:
            best = (wall, cpu, peak, cone)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--maps", nargs="+", default=["bricks", "bevy"], choices=sorted(MAPS))
    parser.add_argument("--repeat", type=int, default=1, help="runs per bake; the best wall time is kept")
    parser.add_argument("--clamp", action="store_true", help="also bake with tile=False")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "cone.json"))
    args = parser.parse_args(argv)
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from pipeline.geometry.cone import relaxed_cone_map

    relaxed_cone_map(load_depth(args.maps[0], 64))  # warm-up (imports, first allocations)
    rows = []
    header = f"{'map':<8} {'size':>9} {'mode':<6} {'wall s':>8} {'cpu s':>8} {'Mtexel/s':>9} {'peak MiB':>9} " \
             f"{'median':>8} {'min':>8} {'load':>5}"
    print(header)
    print("-" * len(header))
    for name in args.maps:
        for size in args.sizes:
            depth = load_depth(name, size)
            for tile in (True, False) if args.clamp else (True,):
                wall, cpu, peak, cone = time_bake(depth, tile, args.repeat)
                row = {"map": name, "source": str(MAPS[name].relative_to(REPO.parent)), "width": size,
                       "height": size, "tile": tile, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                       "mtexels_per_s": round(size * size / wall / 1e6, 3), "peak_mib": round(peak, 1),
                       "ratio_median": float(np.median(cone)), "ratio_min": float(cone.min()),
                       "ratio_max": float(cone.max()), "load_1min": round(os.getloadavg()[0], 2)}
                rows.append(row)
                print(f"{name:<8} {f'{size}x{size}':>9} {'tile' if tile else 'clamp':<6} {wall:8.2f} {cpu:8.2f} "
                      f"{row['mtexels_per_s']:9.3f} {peak:9.1f} {row['ratio_median']:8.4f} "
                      f"{row['ratio_min']:8.5f} {row['load_1min']:5.2f}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {"benchmark": "relaxed cone map bake (pipeline/cone.py)", "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "repeat": args.repeat, "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                                   "python": platform.python_version(), "numpy": np.__version__},
              "results": rows}
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
