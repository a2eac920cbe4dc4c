"""The bake benchmark driver: our baker, Blender (Cycles) and pymeshlab on the same cases.

    python bench/run.py --cases sphere --res 1024 2048 --tools ours blender meshlab

Each tool runs in its own child process (so peak RSS is per run: ``os.wait4`` rusage); the driver
computes the ground truth (bench/ground_truth.py) once per case and resolution, reads back every
tool's maps and scores them (bench/evaluate.py). Output: a table on stdout,
``bench/results/bench-<time>.json`` (+ ``latest.json``) and ``bench/results/bench-<time>.png``
(time against resolution per tool and case; + ``latest.png``).

Machine load is recorded per run: the 1-minute load average before it, and ``others_cpu``, the CPU
seconds per wall second that processes other than the tool used while it ran (from /proc/stat).
"""

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from bench import cases as cases_mod
from bench import evaluate, ground_truth

TOOLS = ("ours", "blender", "meshlab")
RESOLUTIONS = (512, 1024, 2048, 4096)
SCALE_RESOLUTION = 8192
BENCH_DIR = Path(__file__).resolve().parent


# ------------------------------------------------------------------------------------ processes


def _cpu_jiffies():
    """(busy, total) jiffies of the whole machine from /proc/stat (None where unavailable)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except OSError:
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return sum(fields) - idle, sum(fields)


def _vm_hwm_kb(pid):
    """Peak resident set (kB) of a running process from /proc (0 where unavailable)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def run_measured(cmd, log_path, timeout=None, env=None):
    """Run ``cmd`` as a child; its wall time, CPU time and peak RSS (this child and its children).

    Returns
    -------
    dict — ``rc``, ``wall_s``, ``cpu_s``, ``peak_rss_mb``, ``load_1min`` (before), ``others_cpu``
    (CPU seconds per second used by every other process meanwhile), ``timed_out``
    """
    load = os.getloadavg()[0]
    jiffies0 = _cpu_jiffies()
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        timed_out = False
        deadline = None if timeout is None else t0 + timeout
        hwm = 0
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            hwm = max(hwm, _vm_hwm_kb(proc.pid))
            if deadline is not None and time.perf_counter() > deadline:
                proc.kill()
                timed_out = True
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.02)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    cpu = usage.ru_utime + usage.ru_stime
    others = None
    jiffies1 = _cpu_jiffies()
    if jiffies0 and jiffies1:
        hz = os.sysconf("SC_CLK_TCK")
        busy = (jiffies1[0] - jiffies0[0]) / hz
        others = max(0.0, busy - cpu) / wall
    # the child's own peak after exec (VmHWM); ru_maxrss also counts the pages it shared with this
    # driver between fork and exec (the driver holds the ground truth: up to 0.5 GB at 2048²)
    peak_kb = hwm if hwm else usage.ru_maxrss
    return {
        "rc": proc.returncode,
        "wall_s": wall,
        "cpu_s": cpu,
        "peak_rss_mb": peak_kb / 1024.0,
        "load_1min": load,
        "others_cpu": others,
        "timed_out": timed_out,
    }


def find_blender_python(explicit=None):
    """A Python that imports bpy: ``--blender-python``, $BENCH_BPY_PYTHON, ~/.venvs/bpy, this one."""
    candidates = [
        explicit,
        os.environ.get("BENCH_BPY_PYTHON"),
        str(Path.home() / ".venvs" / "bpy" / "bin" / "python"),
        sys.executable,
    ]
    for exe in candidates:
        if not exe or not Path(exe).exists():
            continue
        probe = subprocess.run([exe, "-c", "import bpy"], capture_output=True, text=True)
        if probe.returncode == 0 and "compiled using NumPy 1.x" not in probe.stderr:
            return exe
    return None


# ------------------------------------------------------------------------------------ the tools


def tool_command(tool, case, res, out, args):
    """The command line that bakes ``case`` at ``res`` with ``tool`` into ``out``."""
    common = ["--front", repr(case.front), "--back", repr(case.back), "--padding", str(args.padding)]
    if tool == "ours":
        cmd = cases_mod.ours_command(case, res, out) + ["--padding", str(args.padding)]
        if args.supersample > 1:
            cmd += ["--supersample", str(args.supersample)]
        return cmd
    if tool == "blender":
        return [
            args.blender_python,
            str(BENCH_DIR / "blender_bake.py"),
            "--high",
            str(case.high),
            "--low",
            str(case.low),
            "--out",
            str(out),
            "--resolution",
            str(res),
            "--diagnostics",
        ] + common
    if tool == "meshlab":
        return [
            sys.executable,
            str(BENCH_DIR / "meshlab_peer.py"),
            "--high",
            str(case.high),
            "--low",
            str(case.low),
            "--out",
            str(out),
            "--resolution",
            str(res),
        ] + common
    raise ValueError(tool)


def _at(image, texels):
    """Values of an (H, W, C) image (row 0 = top) at flat texel indices: (n, C) float64."""
    h, w = image.shape[:2]
    return image.reshape(h * w, -1)[texels].astype(np.float64)


def score_ours(out, truth):
    from pipeline.asset.images import read_image

    manifest = json.loads((out / "asset.json").read_text())
    st = manifest["stats"]
    timings = dict(st["timings_s"])
    height = _at(read_image(out / "height.exr"), truth.texels)[:, 0]
    encoded = _at(read_image(out / "normal.png"), truth.texels)[:, :3] * 2 - 1
    if manifest["conventions"]["normal_y"] == "dx":
        encoded[:, 1] = -encoded[:, 1]
    mask = _at(read_image(out / "mask.png"), truth.texels)[:, 0] > 0.5
    missed = _at(read_image(out / "misses.png"), truth.texels)[:, 0] > 0.5
    frame = evaluate.read_glb_frame(out / manifest["mesh"])
    T, N, w = frame.at_texels(truth.texels, truth.resolution)
    normals = evaluate.decode_tangent(encoded, T, N, w)
    # ours takes the hit nearest the low surface: judge it by that rule (= h_mesh on single crossings)
    acc = evaluate.accuracy(_nearest(truth), height, normals, missed)
    acc["coverage_mismatch"] = int((~mask).sum() + (st["covered"] - mask.sum()))
    rays_s = timings.get("rays")
    return {
        "stages_s": timings,
        "rays": st["rays"],
        "mrays_per_s": st["rays"] / rays_s / 1e6 if rays_s else None,
        "ray_rule": "nearest hit to the low surface",
        **acc,
    }


def _nearest(truth):
    import dataclasses

    return dataclasses.replace(truth, h_mesh=truth.h_nearest)


def texel_size(low, resolution):
    """Object units per texel of ``low``'s atlas at ``resolution``: ``1 / (uv_per_object_unit * res)``."""
    uv = low.corner_uvs
    p = low.corner_positions
    a, b = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    return 1.0 / (np.sqrt(uv_area / area) * resolution)


def _subset(truth, keep):
    import dataclasses

    fields = {f.name: getattr(truth, f.name) for f in dataclasses.fields(truth)}
    return dataclasses.replace(truth, **{k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in fields.items()})


def score_blender(out, truth, case, low, high):
    from pipeline.asset.images import read_image

    info = json.loads((out / "timings.json").read_text())
    timings = {k: v for k, v in info["timings_s"].items() if k != "total"}
    height = _at(read_image(out / "height.exr"), truth.texels)[:, 0]
    encoded = _at(read_image(out / "normal.exr"), truth.texels)[:, :3] * 2 - 1
    frame = evaluate.TangentFrame.from_npz(out / "frame.npz")
    T, N, w = frame.at_texels(truth.texels, truth.resolution)
    normals = evaluate.decode_tangent(encoded, T, N, w)
    # Blender's own sample point and ray: its hit must lie on that ray, else the texel was missed
    # (and filled by the margin) - Blender reports no misses itself
    p_low = _at(np.load(out / "P_low.npy"), truth.texels)
    n_low = _at(np.load(out / "N_low.npy"), truth.texels)
    p_high = _at(np.load(out / "P_high.npy"), truth.texels)
    n_unit = n_low / np.maximum(np.linalg.norm(n_low, axis=1, keepdims=True), 1e-30)
    offset = p_high - p_low
    along = np.einsum("ij,ij->i", offset, n_unit)
    lateral = np.linalg.norm(offset - along[:, None] * n_unit, axis=1)
    scale = float(np.linalg.norm(high[0].max(axis=0) - high[0].min(axis=0)))
    # texels Blender's rasteriser left out (centre within ~0.001 texel of a chart edge) hold
    # margin-filled values: a coverage difference, not a miss; left out of the scores
    shift = np.linalg.norm(p_low - truth.P, axis=1)
    unsampled = shift > 0.1 * texel_size(low, truth.resolution)
    missed = ~unsampled & (
        (lateral > 1e-5 * scale) | (along > case.front * (1 + 1e-5)) | (along < -case.back * (1 + 1e-5))
    )
    keep = ~unsampled
    acc = evaluate.accuracy(_subset(truth, keep), height[keep], normals[keep], missed[keep])
    acc["coverage_mismatch"] = int(unsampled.sum())
    # the bake itself, apart from where Blender samples: the exact ray from its own P_low, N_low
    own = ground_truth.rays_truth(high[0], high[1], p_low, n_unit, case.front, case.back, None, high[2])
    err = np.abs(height - own["h_mesh"])[keep & ~missed]
    err = err[np.isfinite(err)]
    acc["height_err_own_samples_mean"] = float(err.mean()) if err.size else None
    acc["height_err_own_samples_p99"] = float(np.percentile(err, 99)) if err.size else None
    # where Blender samples, compared with the texel centres of docs/CONVENTIONS.md (texels)
    acc["sample_shift_texels_p50"] = float(np.percentile(shift[keep], 50) / texel_size(low, truth.resolution))
    covered = int(2 * len(truth.texels))  # two selected-to-active bakes: normal, position
    ray_time = timings["bake_normal"] + timings["bake_position_high"]
    return {
        "stages_s": timings,
        "rays": covered,
        "mrays_per_s": covered / ray_time / 1e6,
        "diagnostics_s": info.get("diagnostics_s", 0.0),
        "ray_rule": "first hit from P + front N (cage_extrusion), within front + back",
        **acc,
    }


def score_meshlab(out, truth):
    from pipeline.asset.images import read_image

    info = json.loads((out / "timings.json").read_text())
    timings = {k: v for k, v in info["timings_s"].items() if k != "total"}
    height = _at(read_image(out / "height.exr"), truth.texels)[:, 0]
    encoded = _at(read_image(out / "normal.exr"), truth.texels)[:, :3] * 2 - 1
    missed = _at(read_image(out / "misses.png"), truth.texels)[:, 0] > 0.5
    frame = evaluate.TangentFrame.from_npz(out / "frame.npz")
    T, N, w = frame.at_texels(truth.texels, truth.resolution)
    normals = evaluate.decode_tangent(encoded, T, N, w)
    acc = evaluate.accuracy(truth, height, normals, missed)
    q_time = timings["closest_point"]
    return {
        "stages_s": timings,
        "rays": info["queries"],
        "mrays_per_s": info["queries"] / q_time / 1e6,
        "ray_rule": "closest point within front + back (not a ray)",
        **acc,
    }


def timings_only(tool, out):
    """Stage times and ray counts without scoring (``--no-truth``)."""
    if tool == "ours":
        st = json.loads((out / "asset.json").read_text())["stats"]
        rays_s = st["timings_s"].get("rays")
        return {
            "stages_s": dict(st["timings_s"]),
            "rays": st["rays"],
            "miss_rate": st["miss_rate"],
            "mrays_per_s": st["rays"] / rays_s / 1e6 if rays_s else None,
        }
    info = json.loads((out / "timings.json").read_text())
    timings = {k: v for k, v in info["timings_s"].items() if k != "total"}
    return {"stages_s": timings, "diagnostics_s": info.get("diagnostics_s", 0.0)}


def _add_ceiling(row, case_name, res, ray_rates=()):
    """Embree's ceiling for the case's rays on this machine, measured now (bench/bench_rays.py), and
    ours' ray stage as a fraction of it: the best ray stage of the repeats (``ray_rates``, Mrays/s;
    the row's own where empty), as the ceiling is the best of its repeats. The row is the repeat with
    the best whole command, whose ray stage need not be the best one."""
    from bench import bench_rays
    from pipeline.bake.rays import available_cpus

    threads = available_cpus()
    m = bench_rays.measure(case_name, res, threads, repeat=2, bake=False)
    row["ray_ceiling"] = {
        k: m[k]
        for k in (
            "embree_1_cpu",
            "embree_n_wall",
            "trivial_1_cpu",
            "ours_1_cpu",
            "ours_n_wall",
            "ceiling",
            "ideal",
            "rays",
            "threads",
        )
    }
    row["ray_ceiling_mrays_per_s"] = m["ceiling"] / 1e6
    row["ray_ideal_mrays_per_s"] = m["ideal"] / 1e6
    rates = [r for r in ray_rates if r] or ([row["mrays_per_s"]] if row.get("mrays_per_s") else [])
    if rates:
        row["ray_stage_best_mrays_per_s"] = max(rates)
        row["ray_stage_mrays_per_s_repeats"] = list(rates)
        row["ray_fraction"] = max(rates) / row["ray_ceiling_mrays_per_s"]
        row["ray_fraction_of_ideal"] = max(rates) / row["ray_ideal_mrays_per_s"]
    print(
        f"  ceiling: Embree on {threads} cores {m['ceiling'] / 1e6:.2f} Mrays/s (ideal: "
        f"{m['embree_1_cpu'] / 1e6:.2f} per core x {threads} = {m['ideal'] / 1e6:.2f}); ours' best ray stage "
        f"{row.get('ray_stage_best_mrays_per_s') or 0:.2f} = {row.get('ray_fraction', 0):.0%} "
        f"({row.get('ray_fraction_of_ideal', 0):.0%} of the ideal)",
        flush=True,
    )


# ----------------------------------------------------------------------------------- reporting


def _fmt(value, spec):
    return "-" if value is None or (isinstance(value, float) and not np.isfinite(value)) else format(value, spec)


def print_table(rows):
    head = (
        "case",
        "res",
        "tool",
        "wall s",
        "bake s",
        "Mrays/s",
        "of ceiling",
        "peak MB",
        "h err mean",
        "h err p99",
        "n p50 deg",
        "n p99 deg",
        "miss %",
        "others cpu",
    )
    lines = [head]
    for r in rows:
        if r.get("error"):
            lines.append((r["case"], str(r["resolution"]), r["tool"], "error: " + r["error"]) + ("",) * 10)
            continue
        frac = r.get("ray_fraction")
        lines.append(
            (
                r["case"],
                str(r["resolution"]),
                r["tool"],
                _fmt(r["wall_s"], ".2f"),
                _fmt(r.get("stages_total_s"), ".2f"),
                _fmt(r.get("mrays_per_s"), ".2f"),
                "-" if frac is None else f"{frac:.0%}",
                _fmt(r["peak_rss_mb"], ".0f"),
                _fmt(r.get("height_err_mean"), ".2e"),
                _fmt(r.get("height_err_p99"), ".2e"),
                _fmt(r.get("normal_err_deg_p50"), ".3f"),
                _fmt(r.get("normal_err_deg_p99"), ".3f"),
                _fmt(None if r.get("miss_rate") is None else 100 * r["miss_rate"], ".3f"),
                _fmt(r.get("others_cpu"), ".2f"),
            )
        )
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(head))]
    for k, line in enumerate(lines):
        print("  ".join(str(c).rjust(w) if i >= 3 else str(c).ljust(w) for i, (c, w) in enumerate(zip(line, widths))))
        if k == 0:
            print("  ".join("-" * w for w in widths))


def print_stages(rows):
    for r in rows:
        if r.get("stages_s"):
            parts = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_s"].items())
            print(f"{r['case']} {r['resolution']} {r['tool']}: {parts}")


def markdown_table(rows):
    """The README's speed table: one line a (case, resolution, tool)."""
    lines = [
        "| case | map | tool | whole command, s | peak RSS, MB | Mrays/s | "
        "best ray stage, of Embree's ceiling (ideal) | height error, mean | normal error p50 / p99, deg | load |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.get("error"):
            continue
        frac, ideal = r.get("ray_fraction"), r.get("ray_fraction_of_ideal")
        lines.append(
            f"| {r['case']} | {r['resolution']}² | {r['tool']} | {r['wall_s']:.2f} | {r['peak_rss_mb']:.0f} | "
            f"{_fmt(r.get('mrays_per_s'), '.2f')} | {'-' if frac is None else f'{frac:.0%} ({ideal:.0%})'} | "
            f"{_fmt(r.get('height_err_mean'), '.1e')} | {_fmt(r.get('normal_err_deg_p50'), '.3f')} / "
            f"{_fmt(r.get('normal_err_deg_p99'), '.3f')} | {r['load_1min']:.2f} |"
        )
    return "\n".join(lines)


def speedups(rows):
    """(case, res, tool, wall ratio tool / ours, load) for every peer that ran beside ours."""
    ours = {(r["case"], r["resolution"]): r for r in rows if r["tool"] == "ours" and not r.get("error")}
    out = []
    for r in rows:
        base = ours.get((r["case"], r["resolution"]))
        if r["tool"] != "ours" and base and not r.get("error"):
            out.append(
                (
                    r["case"],
                    r["resolution"],
                    r["tool"],
                    r["wall_s"] / base["wall_s"],
                    max(r["load_1min"], base["load_1min"]),
                )
            )
    return out


def print_speedups(rows):
    for case, res, tool, ratio, load in speedups(rows):
        print(f"{case} {res}: ours is {ratio:.1f}x faster than {tool} (whole command; load up to {load:.2f})")


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if not r.get("error")]
    case_names = sorted({r["case"] for r in good}, key=lambda c: cases_mod.CASE_NAMES.index(c))
    if not case_names:
        return None
    fig, axes = plt.subplots(2, len(case_names), figsize=(5.5 * len(case_names), 8), squeeze=False)
    for j, name in enumerate(case_names):
        for tool in TOOLS:
            pts = sorted(
                (r["resolution"], r["wall_s"], r["peak_rss_mb"])
                for r in good
                if r["case"] == name and r["tool"] == tool
            )
            if not pts:
                continue
            res, wall, mem = zip(*pts)
            axes[0, j].plot(res, wall, "o-", label=tool)
            axes[1, j].plot(res, mem, "o-", label=tool)
        for i, label in enumerate(("whole command, wall s", "peak RSS, MB")):
            ax = axes[i, j]
            ax.set_xscale("log", base=2)
            ticks = sorted({r["resolution"] for r in good})
            ax.set_xticks(ticks, [str(t) for t in ticks])
            ax.minorticks_off()
            ax.set_yscale("log")
            ax.set_xlabel("resolution (texels per side)")
            ax.set_ylabel(label)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        axes[0, j].set_title(f"{name}")
    fig.suptitle(f"bake benchmark, {os.cpu_count()} cores ({platform.processor() or platform.machine()})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------------------- main


def _parse(argv):
    p = argparse.ArgumentParser(description="Bake benchmark: ours vs Blender (Cycles) vs pymeshlab.")
    p.add_argument("--cases", nargs="+", default=["sphere"], choices=cases_mod.CASE_NAMES)
    p.add_argument("--res", nargs="+", type=int, default=list(RESOLUTIONS), help="resolutions")
    p.add_argument("--tools", nargs="+", default=list(TOOLS), choices=TOOLS)
    p.add_argument("--scale", action="store_true", help=f"also bake {SCALE_RESOLUTION}² (ours only)")
    p.add_argument("--padding", type=int, default=16)
    p.add_argument("--supersample", type=int, default=1, help="ours: --supersample N")
    p.add_argument("--repeat", type=int, default=1, help="runs per tool; the fastest is reported")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    p.add_argument("--blender-python", help="a Python with bpy (default: $BENCH_BPY_PYTHON, ~/.venvs/bpy)")
    p.add_argument("--results", default=str(cases_mod.RESULTS_DIR), help="output folder")
    p.add_argument("--keep", action="store_true", help="keep every tool's output maps")
    p.add_argument("--no-truth", action="store_true", help="time only: no ground truth, no scores")
    p.add_argument(
        "--no-ceiling",
        action="store_true",
        help="skip measuring Embree's ceiling for ours' rays (bench/bench_rays.py, ~10 s a case)",
    )
    return p.parse_args(argv)


def main(argv=None):
    args = _parse(argv)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    tools = list(dict.fromkeys(args.tools))
    if "blender" in tools:
        args.blender_python = find_blender_python(args.blender_python)
        if args.blender_python is None:
            print(
                "blender: no Python with a working bpy found (pip install bpy==5.0.1 into a venv with "
                "numpy < 2 and pass --blender-python); skipping Blender",
                file=sys.stderr,
            )
            tools.remove("blender")
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    work = results / "runs" / stamp
    rows = []
    plan = [(c, r) for c in args.cases for r in sorted(set(args.res))]
    if args.scale and "ours" in tools:
        plan += [(c, SCALE_RESOLUTION) for c in args.cases]
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join(
            [str(cases_mod.REPO_ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
        ),
    )
    loaded = {}
    for case_name, res in plan:
        case = cases_mod.build_case(case_name)
        if case_name not in loaded:
            high_v, high_f = cases_mod.read_high(case.high)
            loaded[case_name] = (
                cases_mod.read_obj_low(case.low),
                (high_v, high_f, cases_mod.smooth_normals(high_v, high_f)),
            )
        low, high = loaded[case_name]
        t0 = time.perf_counter()
        truth = None
        if not args.no_truth:
            truth = ground_truth.texel_truth(case, res, low=low, high=high[:2], high_normals=high[2])
        truth_s = time.perf_counter() - t0
        print(
            f"[{case_name} {res}] ground truth: "
            + ("skipped" if truth is None else f"{len(truth.texels)} texels, {truth_s:.1f} s"),
            flush=True,
        )
        run_tools = ["ours"] if res == SCALE_RESOLUTION and res not in args.res else tools
        for tool in run_tools:
            best = None
            ray_rates = []  # (ours: every successful repeat's ray stage, Mrays/s)
            for attempt in range(args.repeat):
                out = work / f"{case_name}-{res}-{tool}"
                if out.exists():
                    shutil.rmtree(out)
                out.mkdir(parents=True)
                cmd = tool_command(tool, case, res, out, args)
                m = run_measured(cmd, work / f"{case_name}-{res}-{tool}.log", args.timeout, env)
                row = {
                    "case": case_name,
                    "resolution": res,
                    "tool": tool,
                    "attempt": attempt,
                    "command": cmd,
                    "truth_s": truth_s,
                    **m,
                }
                if m["rc"] != 0:
                    tail = (work / f"{case_name}-{res}-{tool}.log").read_text()[-400:].strip()
                    last = tail.splitlines()[-1] if tail else ""
                    row["error"] = "timed out" if m["timed_out"] else f"exit {m['rc']}: {last}"
                else:
                    try:
                        if truth is None:
                            row.update(timings_only(tool, out))
                            if tool == "blender":
                                row["wall_s"] -= row.get("diagnostics_s", 0.0)
                        elif tool == "ours":
                            row.update(score_ours(out, truth))
                        elif tool == "blender":
                            row.update(score_blender(out, truth, case, low, high))
                            row["wall_s"] -= row.get("diagnostics_s", 0.0)
                        else:
                            row.update(score_meshlab(out, truth))
                        row["stages_total_s"] = float(sum(row["stages_s"].values()))
                    except Exception as exc:  # a tool's unreadable output is a result, not a crash
                        row["error"] = f"scoring failed: {type(exc).__name__}: {exc}"
                print(
                    f"  {tool}: "
                    + (
                        row["error"]
                        if row.get("error")
                        else f"{row['wall_s']:.2f} s, peak {row['peak_rss_mb']:.0f} MB, load {row['load_1min']:.2f}"
                    ),
                    flush=True,
                )
                if not row.get("error") and row.get("mrays_per_s"):
                    ray_rates.append(row["mrays_per_s"])
                if best is None or (not row.get("error") and (best.get("error") or row["wall_s"] < best["wall_s"])):
                    best = row
                if not args.keep:
                    shutil.rmtree(out, ignore_errors=True)
            if tool == "ours" and not args.no_ceiling and not best.get("error"):
                _add_ceiling(best, case_name, res, ray_rates)
            rows.append(best)
        reference = evaluate.reference_accuracy(truth) if truth is not None else {}
        if reference:
            rows.append(
                {
                    "case": case_name,
                    "resolution": res,
                    "tool": "reference",
                    "reference": reference,
                    "note": "the exact ray cast + the high-poly's vertex normals, vs the analytic surface",
                }
            )

    table_rows = [r for r in rows if r["tool"] != "reference"]
    print()
    print_table(table_rows)
    print()
    print_stages(table_rows)
    print_speedups(table_rows)
    for r in rows:
        if r["tool"] == "reference":
            ref = r["reference"]
            print(
                f"{r['case']} {r['resolution']} high-poly vs analytic: height mean "
                f"{ref['height_err_analytic_mean']:.2e} p99 {ref['height_err_analytic_p99']:.2e}; "
                f"vertex normals p50 {ref['normal_err_deg_p50']:.3f} p99 {ref['normal_err_deg_p99']:.3f} deg"
            )
    report = {
        "created": stamp,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "processor": platform.processor(),
            "python": platform.python_version(),
        },
        "args": {k: v for k, v in vars(args).items()},
        "cases": {c: cases_mod.build_case(c).to_dict() for c in args.cases},
        "rows": rows,
        "speedups": [dict(zip(("case", "resolution", "tool", "ratio", "load_1min"), s)) for s in speedups(table_rows)],
    }
    (results / f"bench-{stamp}.md").write_text(markdown_table(table_rows) + "\n")
    json_path = results / f"bench-{stamp}.json"
    json_path.write_text(json.dumps(report, indent=2, default=str))
    shutil.copyfile(json_path, results / "latest.json")
    png = plot(table_rows, results / f"bench-{stamp}.png")
    if png:
        shutil.copyfile(png, results / "latest.png")
    print(f"\nwrote {json_path}" + (f" and {png}" if png else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
