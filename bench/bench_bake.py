"""Per-stage profile of our baker alone (no peers): whole-command wall time, stage times, peak RSS,
and a direct ray-throughput probe. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_bake                          # bumpy cube and sphere at 2048²
    python -m bench.bench_bake --cases cube --res 2048 --supersample 1 2
    python -m bench.bench_bake --cases sphere --res 8192 # peak memory at 8192²
    python -m bench.bench_bake --rays                   # Mrays/s on the 1M-face sphere
    python -m bench.bench_bake --code /tmp/old          # profile another checkout (before/after)

Every bake runs ``python -m parallax.cli bake ... --quiet`` in a child process, as a user would run
it (imports included); wall time, CPU time and peak RSS come from ``os.wait4``. Stage times are read
from the manifest (``stats.timings_s``; raster, rays and shading run interleaved on every core, and
the bake shares that section's wall time out by the CPU time spent in each). The machine's 1-minute
load average is printed with each row: on a shared machine, wall times taken under load are noisy
(compare runs taken together, and CPU times). ``PYTHONPATH`` is passed on to the child (e.g. to try
an optional package such as ``isal``).

Cases
-----
cube
    The shared ``bumpy-cube.obj`` (39,936 faces) onto ``cube.obj`` scaled by 4.16, default ray
    distances (measured from the meshes).
sphere, bumpy_cube, sphere1m
    ``bench.cases`` (the comparison benchmark's cases, written under ``--cases-dir``), with their
    fixed ``front``/``back``.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STAGES = (
    "load",
    "lowpoly",
    "unwrap",
    "tangents",
    "bvh",
    "probes",
    "raster",
    "rays",
    "shading",
    "hits",
    "padding",
    "export",
)


def _cube_case(folder):
    """The bumpy cube onto its cube scaled 4.16 (bench.cases.cube_low, the auto ray window)."""
    sys.path.insert(0, str(REPO))
    from bench.cases import SHARED_DATA, cube_low, write_obj_low

    shared = SHARED_DATA / "meshes"
    low = Path(folder) / "cube416.obj"
    if not low.exists():
        write_obj_low(low, cube_low(4.16, shared / "cube.obj"))
    return str(shared / "bumpy-cube.obj"), str(low), []


def case_inputs(name, folder):
    """(high, low, extra CLI arguments) of a case."""
    if name == "cube":
        return _cube_case(folder)
    sys.path.insert(0, str(REPO))
    from bench.cases import build_case

    case = build_case(name, folder=folder)
    return str(case.high), str(case.low), ["--front", repr(case.front), "--back", repr(case.back)]


def load_average():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def run_bake(code, high, low, extra, res, out, supersample=1, tile=None, timeout=1800):
    """Run one bake as a child process; wall time, peak RSS and the manifest's stage times."""
    cmd = [
        sys.executable,
        "-m",
        "parallax.cli",
        "bake",
        high,
        "--low",
        low,
        "--out",
        out,
        "--resolution",
        str(res),
        "--quiet",
    ] + extra
    if supersample > 1:
        cmd += ["--supersample", str(supersample)]
    if tile:
        cmd += ["--tile", str(tile)]
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(code)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])),
    )
    load = load_average()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=str(code), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    output = proc.stdout.read().decode(errors="replace")
    proc.stdout.close()
    rc = os.waitstatus_to_exitcode(status)
    row = {
        "res": res,
        "supersample": supersample,
        "wall_s": wall,
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "load_1min": load,
        "rc": rc,
    }
    if rc != 0:
        row["error"] = output.strip().splitlines()[-1] if output.strip() else f"exit {rc}"
        return row
    manifest = json.loads((Path(out) / "asset.json").read_text())
    st = manifest["stats"]
    row.update(
        stages=st["timings_s"],
        total_s=st.get("total_s"),
        rays=st["rays"],
        sha256={k: v["sha256"] for k, v in manifest["files"].items()},
    )
    row["import_s"] = wall - (st.get("total_s") or 0.0)
    return row


def ray_probe_child(code, case, res, folder, batches):
    """:func:`ray_probe` in a child process whose ``pipeline`` is ``code``'s."""
    script = (
        "import json, sys; from bench.bench_bake import ray_probe; "
        f"print(json.dumps(ray_probe({str(code)!r}, {case!r}, {res}, {str(folder)!r}, {list(batches)!r})))"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(code), str(REPO)]))
    out = subprocess.run([sys.executable, "-c", script], cwd=str(code), env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "ray probe failed")
    return json.loads(out.stdout.strip().splitlines()[-1])


def ray_probe(code, case, res, folder, batches=(None,)):
    """Trace the bake's own rays (2 per covered texel: out along N to ``front``, in to ``back``)
    against a case's high-poly, in this process, with ``code``'s ``pipeline`` on the path.

    Returns Mrays/s of the traversal alone and of the whole ray stage (BVH build included).
    """
    import numpy as np

    from pipeline.bake.meshio import load_mesh
    from pipeline.bake.rays import RayScene
    from pipeline.geometry import maps
    from pipeline.geometry.raster import rasterize

    high_path, low_path, extra = case_inputs(case, folder)
    t0 = time.perf_counter()
    high = load_mesh(high_path)
    load = time.perf_counter() - t0
    low = load_mesh(low_path)
    front = float(extra[1]) if extra else 0.5
    back = float(extra[3]) if extra else 0.5
    t0 = time.perf_counter()
    scene = RayScene(high.positions, high.faces)
    build = time.perf_counter() - t0
    _, face, bary = rasterize(low.uvs[low.faces], res, res)
    p = maps.interpolate(low.positions, low.faces, face, bary)
    n = maps.normalize(maps.interpolate(low.normals, low.faces, face, bary)).astype(np.float32)
    rows = []
    for batch in batches:
        if batch:
            scene.batch = batch
        t0, c0 = time.perf_counter(), time.process_time()
        scene.intersect(p, n, front)
        scene.intersect(p, -n, back)
        trace, cpu = time.perf_counter() - t0, time.process_time() - c0
        k = 2 * len(p)
        rows.append(
            {
                "case": case,
                "res": res,
                "faces": int(len(high.faces)),
                "rays": k,
                "batch": scene.batch,
                "threads": scene.threads,
                "load_s": load,
                "build_s": build,
                "trace_s": trace,
                "backend": getattr(scene, "backend", "embreex"),
                "cpu_s": cpu,
                "mrays_per_cpu_s": k / cpu / 1e6,
                "mrays_trace": k / trace / 1e6,
                "mrays_stage": k / (trace + build) / 1e6,
                "load_1min": load_average(),
            }
        )
    return rows


def _fmt_stages(stages):
    return " ".join(f"{k} {stages[k]:.2f}" for k in STAGES if k in stages)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--cases", nargs="+", default=["cube", "sphere"], choices=("cube", "sphere", "bumpy_cube", "sphere1m")
    )
    p.add_argument("--res", nargs="+", type=int, default=[2048])
    p.add_argument("--supersample", nargs="+", type=int, default=[1])
    p.add_argument("--tile", type=int, help="--tile passed to the bake")
    p.add_argument("--repeat", type=int, default=1, help="runs per setting; the fastest is kept")
    p.add_argument("--rays", action="store_true", help="the ray-throughput probe (sphere1m at --res)")
    p.add_argument("--batch", nargs="+", type=int, default=[0], help="ray batch sizes for --rays (0 = default)")
    p.add_argument("--code", default=str(REPO), help="checkout whose pipeline/ is profiled")
    p.add_argument("--cases-dir", default=os.path.join(tempfile.gettempdir(), "parallax-bench-cases"))
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    os.makedirs(args.cases_dir, exist_ok=True)
    rows = []
    if args.rays:
        for res in args.res:
            for row in ray_probe_child(
                args.code, "sphere1m", res, args.cases_dir, batches=[b or None for b in args.batch]
            ):
                rows.append(row)
                print(
                    f"rays {row['case']} {row['res']}² {row['faces']} faces ({row['backend']}): {row['rays']} rays, "
                    f"batch {row['batch']}, {row['threads']} threads: load {row['load_s']:.2f} s, "
                    f"build {row['build_s']:.2f} s, "
                    f"trace {row['trace_s']:.2f} s = {row['mrays_trace']:.1f} Mrays/s "
                    f"({row['mrays_stage']:.1f} with the build; {row['mrays_per_cpu_s']:.1f} per CPU second); "
                    f"load {row['load_1min']:.2f}",
                    flush=True,
                )
    else:
        with tempfile.TemporaryDirectory(prefix="bench-bake-") as tmp:
            for case in args.cases:
                high, low, extra = case_inputs(case, args.cases_dir)
                for res in args.res:
                    for ss in args.supersample:
                        best = None
                        for k in range(args.repeat):
                            out = os.path.join(tmp, f"{case}-{res}-{ss}-{k}")
                            row = run_bake(args.code, high, low, extra, res, out, ss, args.tile)
                            row["case"] = case
                            if best is None or (not row.get("error") and row["wall_s"] < best["wall_s"]):
                                best = row
                        rows.append(best)
                        r = best
                        if r.get("error"):
                            print(f"{case} {res}² ss{ss}: error: {r['error']}", flush=True)
                            continue
                        print(
                            f"{case} {res}² ss{ss}: wall {r['wall_s']:.2f} s (imports+startup "
                            f"{r['import_s']:.2f}), peak {r['peak_rss_mb']:.0f} MB, cpu {r['cpu_s']:.1f} s, "
                            f"{r['rays'] / max(r['stages'].get('rays', 0), 1e-9) / 1e6:.1f} Mrays/s (stage); "
                            f"load {r['load_1min']:.2f}\n    {_fmt_stages(r['stages'])}",
                            flush=True,
                        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
