"""The gallery: real meshes baked and rendered with every main technique next to the high-poly.

Usage (from the repository root; the meshes are read by path, nothing is downloaded)::

    python docs/gallery.py --data ../shared/data/meshes              # docs/images/gallery*.png + table
    python docs/gallery.py --data DIR --res 1024 --size 256 --meshes spot_cage teapot

For each mesh: bake (the high-poly onto its decimation to 2000 faces, or spot onto its control
mesh), then render normal mapping, parallax occlusion mapping, cone stepping and the high-poly
itself from the same camera, and score each technique by SSIM against the high-poly render over
the pixels either covers. Writes ``docs/images/gallery_<mesh>.png`` (one row: normal | pom |
cone | high-poly) and ``docs/images/gallery.md`` (the markdown table pasted into README.md).
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MESHES = {  # name -> (high-poly under --data, low-poly or None = decimate to 2000 faces, title)
    "spot_cage": ("spot/spot_triangulated.obj", "spot/spot_control_mesh.obj", "spot onto its control mesh"),
    "teapot": ("teapot.obj", None, "Utah teapot, 2000 faces"),
    "fandisk": ("fandisk.obj", None, "fandisk, 2000 faces"),
    "bunny": ("bunny.off", None, "Stanford bunny, 2000 faces"),
}
TECHNIQUES = ("normal", "pom", "cone")


def covered_ssim(a, b):
    """Mean SSIM of two RenderResults over the pixels either covers."""
    from skimage.metrics import structural_similarity

    _, full = structural_similarity(a.color, b.color, channel_axis=2, data_range=1.0, full=True)
    mask = a.coverage | b.coverage
    return float(full.mean(axis=2)[mask].mean())


def gallery_row(name, data, res, size, angle, azimuth, folder, ctx):
    """Bake one mesh and render it; (row image (size, 4 size, 3) float, its numbers)."""
    from parallax.view_commands import render_image
    from pipeline.bake import BakeConfig, bake
    from viewer.highpoly import load_high
    from viewer.scene import load_scene

    high_rel, low_rel, title = MESHES[name]
    high = os.path.join(data, high_rel)
    low = os.path.join(data, low_rel) if low_rel else None
    m = bake(
        BakeConfig(
            high=high, low=low, out=os.path.join(folder, name), resolution=res, cone=True, quiet=True, force=True
        )
    )
    scene = load_scene(m["_dir"])
    reference = load_high(high, scene.manifest)
    ref = render_image(scene, "high", size, angle, azimuth, ctx=ctx, high=reference.mesh)
    images, scores = [], {}
    for technique in TECHNIQUES:
        result = render_image(scene, technique, size, angle, azimuth, ctx=ctx)
        images.append(result.color)
        scores[technique] = covered_ssim(result, ref)
    images.append(ref.color)
    st = m["stats"]
    return np.concatenate(images, axis=1), {
        "mesh": name,
        "title": title,
        "covered": st["coverage"],
        "miss_rate": st["miss_rate"],
        "rejected": st["rejected_strays"],
        "fallback": st["fallback_closest"],
        "height_scale_uv": m["parallax"]["height_scale_uv"],
        **{f"ssim_{k}": v for k, v in scores.items()},
    }


def markdown(rows, res, size, angle):
    lines = [
        f"Baked at {res}², rendered at {size}² from {angle:g}° (left to right: normal mapping, parallax "
        "occlusion mapping, cone stepping, the high-poly itself). SSIM against the high-poly render over "
        "the covered pixels (1 = identical); written by `python docs/gallery.py`.",
        "",
        "| mesh | covered texels | misses | strays rejected | SSIM normal | SSIM pom | SSIM cone |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['title']} | {r['covered']:.1%} | {r['miss_rate']:.2%} | {r['rejected']} | "
            f"{r['ssim_normal']:.3f} | {r['ssim_pom']:.3f} | {r['ssim_cone']:.3f} |"
        )
    lines.append("")
    lines.append(
        "With a cage (spot onto its 188-vertex control mesh) the error is the silhouette: the cage's "
        "outline lies outside the high-poly's. Normal mapping keeps it; pom and cone march below the "
        "curved surface and drop the pixels whose ray leaves the relief without meeting it, so their "
        "outline comes close to the high-poly's ([docs/TECHNIQUES.md](docs/TECHNIQUES.md), the curved "
        "reference)."
    )
    lines.append("")
    for r in rows:
        lines.append(f"![{r['title']}](docs/images/gallery_{r['mesh']}.png)")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="folder holding the meshes (e.g. ../shared/data/meshes)")
    p.add_argument("--meshes", nargs="*", default=list(MESHES), choices=list(MESHES))
    p.add_argument("--res", type=int, default=1024, help="bake resolution (default 1024)")
    p.add_argument("--size", type=int, default=256, help="render size per image (default 256)")
    p.add_argument("--angle", type=float, default=50.0, help="camera angle from the normal (default 50)")
    p.add_argument("--azimuth", type=float, default=90.0, help="camera azimuth (default 90)")
    p.add_argument("--out", default=str(REPO / "docs" / "images"), help="output folder (default docs/images)")
    args = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from pipeline.asset.images import write_png
    from viewer.context import standalone_context

    os.makedirs(args.out, exist_ok=True)
    ctx = standalone_context()
    rows = []
    try:
        with tempfile.TemporaryDirectory() as folder:
            for name in args.meshes:
                image, row = gallery_row(name, args.data, args.res, args.size, args.angle, args.azimuth, folder, ctx)
                write_png(os.path.join(args.out, f"gallery_{name}.png"), image, bits=8)
                rows.append(row)
                print(
                    f"{name:<10} ssim normal {row['ssim_normal']:.3f} pom {row['ssim_pom']:.3f} "
                    f"cone {row['ssim_cone']:.3f}  covered {row['covered']:.1%}",
                    flush=True,
                )
    finally:
        ctx.release()
    text = markdown(rows, args.res, args.size, args.angle)
    Path(args.out, "gallery.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
