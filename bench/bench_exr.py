"""Write time and size of float EXRs: our encoder (pipeline/asset/exr_write.py) against OpenImageIO's
zip and uncompressed output. A script, not a test.

Usage (from the repository root)::

    python -m bench.bench_exr                        # 2048², 1 channel, three synthetic fields
    python -m bench.bench_exr --sizes 1024 4096 --channels 1 4 --repeat 3
    python -m bench.bench_exr --height /path/to/asset/height.exr     # a real bake's map as well

Fields (float32, built in float64 and rounded, as a bake computes them):

- ``smooth``: a sin/cos height, ``0.05 sin(6 pi u) cos(4 pi v) + 0.01 sin(34 pi u + 1.3)``;
- ``charts``: the same inside two charts (a disc and a rectangle), 0 outside, as a bake leaves the
  texels no chart covers;
- ``u16``: ``x = (smooth + 0.06) / 0.12`` quantized to 16 bits (``round(x * 65535) / 65535``), as
  an EXR written from a 16-bit depth map.

Extra channels are the field shifted by a quarter of the map per channel. Writers: ``ours`` (ISA-L
when installed, the JSON records which; default threads), ``ours-1t`` (one thread), ``oiio-zip``
(what ``write_exr`` did before: OpenImageIO, OpenEXR's zip) and ``oiio-none`` (OpenImageIO,
uncompressed: its floor). Every file is read back and compared bit for bit. The table gives the
best wall and CPU seconds of ``--repeat`` writes (OpenEXR compresses on several threads too: CPU
seconds show the whole cost), the bytes, and bytes as a ratio to ``oiio-zip``; then the 1-minute
load average (a shared machine: compare numbers taken together). JSON goes to
``bench/results/exr.json`` (gitignored).
"""

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def fields(size: int) -> dict:
    """The synthetic fields, ``name -> (size, size) float32``."""
    v, u = (np.mgrid[0:size, 0:size].astype(np.float64) + 0.5) / size
    smooth = 0.05 * np.sin(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v) + 0.01 * np.sin(2 * np.pi * 17 * u + 1.3)
    charts = (np.hypot(u - 0.3, v - 0.35) < 0.28) | ((abs(u - 0.75) < 0.2) & (abs(v - 0.6) < 0.35))
    return {
        "smooth": smooth.astype(np.float32),
        "charts": np.where(charts, smooth, 0.0).astype(np.float32),
        "u16": (np.round((smooth + 0.06) / 0.12 * 65535) / 65535).astype(np.float32),
    }


def with_channels(field: np.ndarray, channels: int) -> np.ndarray:
    """(H, W, channels) float32: channel k is ``field`` rolled by k quarters of its width."""
    w = field.shape[1]
    return np.stack([np.roll(field, k * w // 4, axis=1) for k in range(channels)], axis=2)


def oiio_writer(compression: str):
    """``write(path, pixels)`` through OpenImageIO, as ``write_exr`` did before our encoder
    (atomically, as ours writes)."""
    import OpenImageIO as oiio

    from pipeline.asset.files import atomic_path

    def write(path, pixels):
        h, w, c = pixels.shape
        spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
        spec.attribute("oiio:UnassociatedAlpha", 1)
        spec.attribute("compression", compression)
        spec.attribute("DateTime", "2000:01:01 00:00:00")
        with atomic_path(path) as tmp:
            out = oiio.ImageOutput.create(tmp)
            if out is None or not out.open(tmp, spec) or not out.write_image(pixels):
                raise RuntimeError(f"OpenImageIO cannot write {path}: {oiio.geterror()}")
            out.close()

    return write


def time_writer(write, path: str, pixels: np.ndarray, repeat: int) -> dict:
    """Best wall and CPU seconds of ``repeat`` writes, the file's size, and an exact read-back.

    Each write makes a new file, as a bake does (replacing an existing one adds the time the
    file system takes to free the old one's blocks)."""
    from pipeline.asset.images import read_image

    walls, cpus = [], []
    for _ in range(repeat):
        if os.path.exists(path):
            os.unlink(path)
        c0, t0 = time.process_time(), time.perf_counter()
        write(path, pixels)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    back = read_image(path)
    return {
        "wall_s": min(walls),
        "cpu_s": min(cpus),
        "bytes": os.path.getsize(path),
        "exact": bool(np.array_equal(back.view(np.uint32), pixels.view(np.uint32))),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048])
    parser.add_argument("--channels", type=int, nargs="+", default=[1])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--height", action="append", default=[], help="an EXR to time too (first channel)")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "exr.json"))
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from pipeline.asset.exr_write import exr_deflate, write_exr_zip
    from pipeline.asset.images import read_image

    writers = {
        "ours": write_exr_zip,
        "ours-1t": lambda path, pixels: write_exr_zip(path, pixels, threads=1),
        "oiio-zip": oiio_writer("zip"),
        "oiio-none": oiio_writer("none"),
    }
    cases = []
    for size in args.sizes:
        for name, field in fields(size).items():
            cases.extend((f"{name} {size}²", with_channels(field, c)) for c in args.channels)
    for path in args.height:
        field = read_image(path)[:, :, 0]
        cases.extend(
            (f"{Path(path).name} {field.shape[1]}x{field.shape[0]}", with_channels(field, c)) for c in args.channels
        )

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_exr_") as tmp:
        for label, pixels in cases:
            found = {
                name: time_writer(write, os.path.join(tmp, f"{name}.exr"), pixels, args.repeat)
                for name, write in writers.items()
            }
            for name, result in found.items():
                result["ratio_to_oiio_zip"] = result["bytes"] / found["oiio-zip"]["bytes"]
                rows.append({"case": label, "channels": pixels.shape[2], "writer": name, **result})

    print(f"{'case':<24} {'C':>2} {'writer':<10} {'wall s':>8} {'cpu s':>8} {'bytes':>11} {'/ zip':>6} exact")
    for r in rows:
        print(
            f"{r['case']:<24} {r['channels']:>2} {r['writer']:<10} {r['wall_s']:>8.4f} {r['cpu_s']:>8.4f} "
            f"{r['bytes']:>11} {r['ratio_to_oiio_zip']:>6.3f} {r['exact']}"
        )
    load = os.getloadavg()[0]
    print(f"load average (1 min): {load:.2f}; deflate: {exr_deflate()}; best of {args.repeat}")
    report = {
        "deflate": exr_deflate(),
        "repeat": args.repeat,
        "load_1min": load,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "results": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")
    return 0 if all(r["exact"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
