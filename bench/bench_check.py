"""Memory and wall time of ``parallax check`` on large assets. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_check                          # 2048², 8192², 16384²
    python -m bench.bench_check --sizes 8192 16384 --work /tmp/bench_check --label before

A real bake at 16384² takes minutes and tens of GB, so the large assets are synthetic: the bumpy
cube (tests/data) is baked onto the scaled cube at 512² once, then every map is upscaled by
nearest neighbour (each texel repeated f x f times) to the target size with streaming writers
(``write_png_rows``; the EXR by scanlines), the GLB's embedded ``normal_depth`` image is replaced
by the upscaled one, and ``asset.json`` gets the new resolution, padding (x f), stats (x f²) and
the files' sizes and hashes. Peak memory of a map check therefore scales as for a real asset of
that size; only the compressed file sizes are smaller (upscaled maps compress well).

Each ``parallax check`` runs as its own process; its peak RSS is that child's ``ru_maxrss``
(``os.wait4``). The table gives resolution, wall seconds, peak RSS, the exit code and the 1-minute
load average (a shared machine: compare numbers taken together). JSON goes to
``bench/results/check[-LABEL].json``. The synthetic folders are deleted afterwards unless
``--keep``.
"""

import argparse
import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BASE_SIZE = 512


def bake_base(folder: Path) -> Path:
    """The bumpy cube baked onto the scaled cube at 512² (as the check tests bake it, larger)."""
    sys.path.insert(0, str(REPO / "tests"))
    from helpers.data import mesh_file
    from helpers.meshes import scaled_cube_obj
    from pipeline.bake import bake
    from pipeline.bake.config import BakeConfig

    out = folder / f"base_{BASE_SIZE}"
    if not (out / "asset.json").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        low = scaled_cube_obj(folder)
        bake(
            BakeConfig(
                high=str(mesh_file("bumpy-cube.obj")),
                low=low,
                out=str(out),
                resolution=BASE_SIZE,
                padding=8,
                front=2.5,
                back=0.5,
                quiet=True,
            )
        )
    return out


def _native(path):
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # normal_depth's alpha is depth, not opacity
    inp = oiio.ImageInput.open(str(path), config)
    spec = inp.spec()
    pixels = inp.read_image(0, 0, 0, spec.nchannels, spec.format)
    inp.close()
    return np.asarray(pixels).reshape(spec.height, spec.width, spec.nchannels)


def _digest(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 24), b""):
            h.update(block)
    return h.hexdigest(), os.path.getsize(path)


def _upscale_rows(src, f):
    def rows(r0, r1):
        block = src[r0 // f : (r1 - 1) // f + 1]
        block = np.repeat(np.repeat(block, f, axis=0), f, axis=1)
        off = r0 - (r0 // f) * f
        return block[off : off + r1 - r0]

    return rows


def _write_exr(path, src, f):
    import OpenImageIO as oiio

    h, w = src.shape[0] * f, src.shape[1] * f
    spec = oiio.ImageSpec(w, h, src.shape[2], oiio.FLOAT)
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    rows = _upscale_rows(src, f)
    for r0 in range(0, h, 256):
        r1 = min(h, r0 + 256)
        out.write_scanlines(r0, r1, 0, np.ascontiguousarray(rows(r0, r1), np.float32))
    out.close()


def _replace_glb_image(path, png_path):
    """Rewrite the GLB with its (only) embedded image's bytes replaced by ``png_path``'s."""
    data = Path(path).read_bytes()
    jlen = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20 : 20 + jlen])
    blen = struct.unpack("<I", data[20 + jlen : 24 + jlen])[0]
    binary = data[28 + jlen : 28 + jlen + blen]
    image_views = {img["bufferView"] for img in gltf.get("images", []) if "bufferView" in img}
    png = Path(png_path).read_bytes()
    parts, offset = [], 0
    for i, view in enumerate(gltf["bufferViews"]):
        start = view.get("byteOffset", 0)
        chunk = png if i in image_views else binary[start : start + view["byteLength"]]
        pad = (-offset) % 4
        parts.append(b"\0" * pad)
        offset += pad
        view["byteOffset"], view["byteLength"] = offset, len(chunk)
        parts.append(chunk)
        offset += len(chunk)
    parts.append(b"\0" * ((-offset) % 4))
    new_bin = b"".join(parts)
    gltf["buffers"][0]["byteLength"] = len(new_bin)
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * ((-len(text)) % 4)
    total = 12 + 8 + len(text) + 8 + len(new_bin)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<I4s", len(text), b"JSON") + text)
        f.write(struct.pack("<I4s", len(new_bin), b"BIN\0"))
        f.write(new_bin)


def synthesize(base: Path, size: int, out: Path) -> Path:
    """The 512² asset ``base`` upscaled to ``size``² (nearest neighbour) in folder ``out``."""
    from pipeline.asset.images import write_png_rows

    f = size // BASE_SIZE
    if (out / "asset.json").is_file():
        return out
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(base, tmp)
    manifest = json.loads((tmp / "asset.json").read_text())
    for key, entry in manifest["files"].items():
        if key == "mesh" or entry is None:
            continue
        path = tmp / entry["path"]
        src = _native(path)
        if entry["format"] == "exr":
            _write_exr(path, src, f)
        else:
            write_png_rows(path, size, size, src.shape[2], entry["bits"], _upscale_rows(src, f))
        entry["width"] = entry["height"] = size
    glb = tmp / manifest["files"]["mesh"]["path"]
    _replace_glb_image(glb, tmp / manifest["files"]["normal_depth"]["path"])
    for entry in manifest["files"].values():
        if entry is not None:
            entry["sha256"], entry["bytes"] = _digest(tmp / entry["path"])
    manifest["resolution"] = [size, size]
    manifest["padding"] = int(manifest["padding"]) * f
    stats = manifest["stats"]
    for key in ("texels", "covered", "misses"):
        stats[key] = int(stats[key]) * f * f
    (tmp / "asset.json").write_text(json.dumps(manifest, indent=2))
    tmp.rename(out)
    return out


def run_check(folder: Path, cap_gb=None) -> dict:
    """``parallax check FOLDER --json F`` as a child process: wall s, peak RSS, exit code, rows.

    ``cap_gb`` limits the child's address space (RLIMIT_AS), so a check that needs more memory than
    the machine has fails with MemoryError instead of waking the kernel's OOM killer.
    """
    report = folder.with_suffix(".check.json")
    cmd = [sys.executable, "-m", "parallax.cli", "check", str(folder), "--json", str(report)]
    load = os.getloadavg()[0]

    def limit():
        if cap_gb:
            import resource

            cap = int(cap_gb * (1 << 30))
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=limit)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    rows = []
    if report.is_file():
        doc = json.loads(report.read_text())
        for asset in doc.get("reports", [doc]):
            rows += [
                {
                    "name": r.get("name"),
                    "file": r.get("file"),
                    "status": r.get("status"),
                    "measured": r.get("measured"),
                    "value": r.get("value"),
                    "seconds": r.get("seconds"),
                }
                for r in asset.get("results", [])
            ]
        report.unlink()
    return {
        "wall_s": wall,
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
        "exit": proc.returncode,
        "load_1min": load,
        "rows": rows,
        "stderr": proc.stderr.read().decode(errors="replace")[-2000:],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048, 8192, 16384])
    parser.add_argument("--work", default="/tmp/bench_check", help="folder for the synthetic assets")
    parser.add_argument("--label", default="", help="suffix of the JSON file (e.g. before / after)")
    parser.add_argument("--keep", action="store_true", help="keep the synthetic assets")
    parser.add_argument(
        "--cap-gb", type=float, default=None, help="address-space limit of each check process, GB (a shared machine)"
    )
    args = parser.parse_args(argv)
    work = Path(args.work)
    base = bake_base(work)
    table = []
    for size in args.sizes:
        if size % BASE_SIZE:
            parser.error(f"--sizes must be multiples of {BASE_SIZE}")
        t0 = time.perf_counter()
        folder = synthesize(base, size, work / f"cube_{size}")
        made = time.perf_counter() - t0
        row = {"resolution": size, "synthesis_s": made, "cap_gb": args.cap_gb, **run_check(folder, args.cap_gb)}
        table.append(row)
        counts = {}
        for r in row["rows"]:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        row["status_counts"] = counts
        print(
            f"{size:>6}²  wall {row['wall_s']:7.1f} s  peak RSS {row['peak_rss_mb']:8.0f} MB  exit {row['exit']}  "
            f"load {row['load_1min']:.2f}  rows {counts}",
            flush=True,
        )
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
        out = REPO / "bench" / "results" / (f"check-{args.label}.json" if args.label else "check.json")
        out.parent.mkdir(parents=True, exist_ok=True)  # written after every size: a long run keeps what it measured
        out.write_text(json.dumps({"label": args.label, "cpus": os.cpu_count(), "runs": table}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
