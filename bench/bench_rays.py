"""Our ray stage against Embree's own ceiling, measured on this machine in the same run. A script, not a test.

    python -m bench.bench_rays                          # sphere at 2048², sphere1m at 2048²
    python -m bench.bench_rays --cases sphere1m --res 4096 --no-bake

The ceiling is Embree's throughput for the very rays the bake casts, with no Python in the way: the
rays are packed once into ``RTCRayHit16`` packets (the layout ``pipeline.bake.rays`` uses) and a
compiled loop (``pipeline.bake._kernels.intersect_packets``, calling ``rtcIntersect16`` through its
C address without the GIL) traces them, on one thread (per-core rate) and on every core at once
(the machine's rate; the packets in 8 equal chunks a thread, each taken by the next free thread).
Beside it, the same loop on a trivial scene (two triangles, a coherent grid of rays
straight down: Embree's best case) bounds what packets of 16 can do at all.

Our figures, for the same rays:

* ``trace``: ``RayScene.intersect`` (packing, one ``ctypes`` call per packet, unpacking) on one
  thread, and on every core;
* ``bake``: the bake's ``rays`` stage (``stats.rays / stats.timings_s.rays`` of a real
  ``parallax bake`` run as a child process): its tiles' share of the wall while they trace, which
  also holds the inward rays' dependence on the outward ones and the tiles' numpy work's share of
  the GIL.

Each is reported as a fraction of the ceiling: Embree alone on these rays and this scene, on every
core at once (its wall rate), and of the ideal beside it, Embree's per-core rate times the cores
(which Embree itself does not reach: two threads on two cores run at 82-84 % of it here). The
bake's ``rays`` stage is the tiles' tracing only: the BVH build it waits for (stage ``bvh``) and the
distance probes (stage ``probes``) are stages of their own, as the ceiling is measured on a built
scene.
The rays: texel centres of the case's low-poly at the resolution (bench.texels), origin on the low,
direction its interpolated unit normal; out to ``front``, then in to ``min(back, t_out)``, as the
bake casts them, sample rows starting packets. CPU time is measured with ``time.thread_time`` (one
thread) so a shared machine inflates it less than wall time; the 1-minute load is printed.
JSON in ``bench/results/rays.json``.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bench import cases as cases_mod

REPO = Path(__file__).resolve().parents[1]


def case_rays(name, res):
    """(origins, directions) float32 (k, 3), the sample rows (k,), front, back, high (v, f), as the bake casts."""
    from bench import texels as texels_mod

    case = cases_mod.build_case(name)
    low = cases_mod.read_obj_low(case.low)
    high_v, high_f = cases_mod.read_high(case.high)
    texels, faces, bary = texels_mod.rasterize(low.corner_uvs, res)
    p = texels_mod.interpolate(low.corner_positions, faces, bary).astype(np.float32)
    n = texels_mod.interpolate(low.corner_normals, faces, bary)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rows = texels // res
    return p, n.astype(np.float32), rows, case.front, case.back, (high_v, high_f)


def _tracer():
    """A compiled loop over prepacked 16-ray packets (Embree through its C address, no Python per packet)."""
    from pipeline.bake import rays
    from pipeline.bake._kernels import intersect_packets

    lib = rays._direct_library()
    if lib is None:
        raise SystemExit("the direct Embree library is unavailable: nothing to measure")

    def trace(valid, scene, base, first, count, stride):
        intersect_packets(lib.intersect16_address, valid, scene, base + first * stride, count, stride)

    return lib, trace


def _packed(scene, o, d, tfar):
    """The packets ``_DirectScene.trace`` builds for these rays (a pristine copy is kept for reruns)."""
    from pipeline.bake import rays

    k = len(tfar)
    npk = (k + 15) // 16
    buf = rays._aligned(npk * rays._PACKET_BYTES).view(np.float32).reshape(npk, rays._ROWS, 16)
    ints = buf.view(np.uint32)
    full = k // 16
    rows = buf.transpose(1, 0, 2)
    buf[:] = 0.0
    rows[rays._DIR_Z] = 1.0
    rows[rays._TFAR] = -1.0
    lanes = np.zeros((7, npk * 16), np.float32)
    lanes[5] = 1.0
    lanes[6] = -1.0
    lanes[0:3, :k], lanes[3:6, :k], lanes[6, :k] = o.T, d.T, tfar
    rows[rays._ORG_X : rays._ORG_Z + 1] = lanes[0:3].reshape(3, npk, 16)
    rows[rays._DIR_X : rays._DIR_Z + 1] = lanes[3:6].reshape(3, npk, 16)
    rows[rays._TFAR] = lanes[6].reshape(npk, 16)
    ints[:, rays._MASK, :] = rays._INVALID
    ints[:, rays._GEOM, :] = rays._INVALID
    ints[:, rays._INST, :] = rays._INVALID
    del full
    return buf, buf.copy()


def embree_rate(trace, scene_impl, buf, pristine, threads, repeat):
    """Rays per second (all lanes with tfar >= 0) of the compiled loop on ``threads`` threads; best of ``repeat``."""
    npk = buf.shape[0]
    n_rays = int(np.count_nonzero(pristine[:, 8, :] >= 0))  # the tfar row
    valid, scene = scene_impl._valid.ctypes.data, scene_impl.scene
    stride = buf.shape[1] * 64
    trace(valid, scene, buf.ctypes.data, 0, min(npk, 16), stride)  # compile, warm
    best_wall, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        np.copyto(buf, pristine)
        # 8 chunks a thread, taken as threads come free (as the bake's tiles are): the outward legs
        # come first and cost more than the inward ones, so halves would leave one thread idle
        shares = np.linspace(0, npk, (8 if threads > 1 else 1) * threads + 1).astype(np.int64)

        def run(j, shares=shares):
            c0 = time.thread_time()
            trace(valid, scene, buf.ctypes.data, int(shares[j]), int(shares[j + 1] - shares[j]), stride)
            return time.thread_time() - c0

        w0 = time.perf_counter()
        if threads == 1:
            cpu = [run(0)]
        else:
            with ThreadPoolExecutor(threads) as pool:
                cpu = list(pool.map(run, range(len(shares) - 1)))
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, sum(cpu))
    return n_rays / best_wall, n_rays / best_cpu


def ours_rate(scene, o, d, tfar, rows, threads, repeat):
    """Rays per second of ``RayScene.intersect`` (our whole trace path) on ``threads`` threads."""
    best_wall, best_cpu = np.inf, np.inf
    n_rays = int(np.count_nonzero(tfar >= 0))
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        if threads == 1:
            scene.intersect(o, d, tfar, groups=rows, threads=1)
        else:
            # as the bake: each thread traces its own tiles (whole sample rows)
            cuts = np.searchsorted(rows, np.linspace(rows[0], rows[-1] + 1, 8 * threads + 1))

            def part(j, cuts=cuts):
                a, b = cuts[j], cuts[j + 1]
                scene.intersect(o[a:b], d[a:b], tfar[a:b], groups=rows[a:b], threads=1)

            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(part, range(len(cuts) - 1)))
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return n_rays / best_wall, n_rays / best_cpu


def trivial_scene_rays(k):
    """Two triangles (the square [0, 1]² at z = 0) and a coherent k-ray grid straight down onto it."""
    side = int(np.ceil(np.sqrt(k)))
    g = (np.arange(side, dtype=np.float32) + 0.5) / side
    x, y = np.meshgrid(g, g)
    o = np.stack([x.ravel(), y.ravel(), np.ones(side * side, np.float32)], axis=1)[:k]
    d = np.zeros_like(o)
    d[:, 2] = -1.0
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    return o, d, np.full(k, 2.0, np.float32), (verts, faces)


def bake_rate(name, res, timeout=600):
    """The bake's rays stage: (Mrays/s of the stage, stage seconds, rays) from a real CLI run."""
    case = cases_mod.build_case(name)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "asset")
        cmd = cases_mod.ours_command(case, res, out)
        subprocess.run(cmd, check=True, cwd=REPO, timeout=timeout)
        st = json.loads(Path(out, "asset.json").read_text())["stats"]
    return st["rays"] / st["timings_s"]["rays"], st["timings_s"]["rays"], st["rays"]


def measure(name, res, threads, repeat, bake):
    from pipeline.bake.rays import RayScene

    lib, trace = _tracer()
    p, n, rows, front, back, (hv, hf) = case_rays(name, res)
    scene = RayScene(hv, hf, threads=threads)
    t_out, _, _ = scene.intersect(p, n, np.full(len(p), front, np.float32), groups=rows, threads=threads)
    # both legs of the bake's rays, one after the other: out to front, in to min(back, t_out)
    o = np.concatenate([p, p])
    d = np.concatenate([n, -n])
    tfar = np.concatenate([np.full(len(p), front, np.float32), np.minimum(np.float32(back), t_out)]).astype(np.float32)
    rws = np.concatenate([rows, rows + rows[-1] + 1])
    buf, pristine = _packed(scene._impl, o, d, tfar)
    row = {
        "case": name,
        "resolution": res,
        "threads": threads,
        "rays": int(len(tfar)),
        "high_faces": int(len(hf)),
        "load_1min_before": os.getloadavg()[0],
    }
    row["embree_1_wall"], row["embree_1_cpu"] = embree_rate(trace, scene._impl, buf, pristine, 1, repeat)
    row["embree_n_wall"], row["embree_n_cpu"] = embree_rate(trace, scene._impl, buf, pristine, threads, repeat)
    row["ours_1_wall"], row["ours_1_cpu"] = ours_rate(scene, o, d, tfar, rws, 1, repeat)
    row["ours_n_wall"], row["ours_n_cpu"] = ours_rate(scene, o, d, tfar, rws, threads, repeat)
    to, td, ttf, (tv, tf) = trivial_scene_rays(len(tfar))
    trivial = RayScene(tv, tf, threads=threads)
    tbuf, tpristine = _packed(trivial._impl, to, td, ttf)
    row["trivial_1_wall"], row["trivial_1_cpu"] = embree_rate(trace, trivial._impl, tbuf, tpristine, 1, repeat)
    # the ceiling: Embree alone on these rays and this scene, on every core at once (wall);
    # beside it the ideal it falls short of, its per-core rate (CPU time of one thread) x cores
    row["ceiling"] = row["embree_n_wall"]
    row["ideal"] = row["embree_1_cpu"] * threads
    row["ours_trace_fraction"] = row["ours_n_wall"] / row["ceiling"]
    if bake:
        row["bake_rays_per_s"], row["bake_rays_s"], row["bake_rays"] = bake_rate(name, res)
        row["bake_fraction"] = row["bake_rays_per_s"] / row["ceiling"]
        row["bake_fraction_of_ideal"] = row["bake_rays_per_s"] / row["ideal"]
    row["load_1min_after"] = os.getloadavg()[0]
    del lib
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["sphere", "sphere1m"], choices=cases_mod.CASE_NAMES)
    ap.add_argument("--res", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=None, help="default: the cores this process may use")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-bake", action="store_true", help="skip the CLI bake (its rays stage)")
    ap.add_argument("--out", default=str(cases_mod.RESULTS_DIR / "rays.json"))
    args = ap.parse_args(argv)
    from pipeline.bake.rays import available_cpus

    threads = args.threads or available_cpus()
    rows = []
    head = (
        f"{'case':9s} {'res':>5s} {'Mrays':>6s} | {'Embree/core':>11s} {'Embree x' + str(threads):>10s} "
        f"{'trivial/core':>12s} {'ideal':>6s} | {'ours/core':>9s} {'ours x' + str(threads):>8s} "
        f"{'frac':>5s} | {'bake':>6s} {'frac':>5s} {'ideal':>5s}  load"
    )
    print(
        "Mrays/s (per core: per CPU-second of one thread; x N: wall, N threads). The ceiling is "
        f"Embree x {threads}; frac = of it; ideal = Embree/core x {threads}"
    )
    print(head)
    for name in args.cases:
        r = measure(name, args.res, threads, args.repeat, not args.no_bake)
        rows.append(r)
        m = 1e-6
        bake = (
            f"{r['bake_rays_per_s'] * m:6.2f} {r['bake_fraction']:5.0%} {r['bake_fraction_of_ideal']:5.0%}"
            if "bake_fraction" in r
            else f"{'-':>6s} {'-':>5s} {'-':>5s}"
        )
        print(
            f"{name:9s} {args.res:5d} {r['rays'] * m:6.2f} | {r['embree_1_cpu'] * m:11.2f} "
            f"{r['embree_n_wall'] * m:10.2f} "
            f"{r['trivial_1_cpu'] * m:12.2f} {r['ideal'] * m:6.2f} | {r['ours_1_cpu'] * m:9.2f} "
            f"{r['ours_n_wall'] * m:8.2f} {r['ours_trace_fraction']:5.0%} | {bake}  "
            f"{r['load_1min_before']:.2f}-{r['load_1min_after']:.2f}",
            flush=True,
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps(
            {"created": time.strftime("%Y-%m-%d %H:%M:%S"), "cpus": os.cpu_count(), "threads": threads, "rows": rows},
            indent=2,
        )
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
