"""``parallax bake`` and ``parallax demo``: arguments -> BakeConfig -> pipeline.bake.bake."""

from __future__ import annotations

import argparse
import os

from pipeline.bake.config import LOW_NORMALS, BakeConfig
from pipeline.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bake",
        help="bake height/depth/normal maps from a high-poly onto a low-poly",
        description="Bake HIGH onto a low-poly (LOW, or HIGH decimated) and write a packed "
        "asset folder: GLB with tangents, 16-bit maps, asset.json.",
    )
    p.add_argument("high", help="high-poly mesh (OBJ, PLY, STL, OFF, glTF/GLB)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--low", help="low-poly mesh to bake onto")
    src.add_argument(
        "--target-faces", type=int, default=2000, help="decimate HIGH to this many faces when no --low (default 2000)"
    )
    p.add_argument(
        "--decimator",
        choices=("auto", "hybrid", "pymeshlab", "fast"),
        default="auto",
        help="decimation backend when no --low: auto (default: hybrid above 100k faces, else "
        "pymeshlab), hybrid (fast-simplification to 8x the target, then pymeshlab: 2 s instead of "
        "25 s for 1.3M faces), pymeshlab, or fast (fast-simplification alone)",
    )
    p.add_argument(
        "--out",
        required=True,
        help="output asset folder: new, empty, or an earlier asset (its files are replaced, "
        "anything else in it is kept); swapped in whole at the end",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="let --out be a folder that is not a parallax asset: its entries are DELETED",
    )
    add_bake_options(p)
    p.set_defaults(func=run_bake)

    d = sub.add_parser(
        "demo",
        help="bake (and render) the sample brick wall: no arguments needed",
        description="Bake sample_assets' brick wall (320k faces) onto the 6-vertex plane "
        "and, when the viewer is available, render a technique comparison.",
    )
    d.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    d.add_argument("--resolution", type=int, default=1024, help="map size (default 1024)")
    d.add_argument("--no-compare", action="store_true", help="skip the rendered comparison")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=run_demo)


def add_bake_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resolution", type=int, default=1024, help="map width = height in texels (default 1024)")
    p.add_argument(
        "--padding", type=int, help="texels filled beyond chart edges (default 16, at most half the resolution)"
    )
    p.add_argument(
        "--front",
        type=float,
        help="ray distance outside the low surface (object units; default from the bounding boxes)",
    )
    p.add_argument("--back", type=float, help="ray distance inside the low surface (object units)")
    p.add_argument(
        "--normal-y",
        choices=("gl", "dx"),
        default="gl",
        help="green channel: gl = +Y up (OpenGL/glTF, default), dx = flipped (DirectX)",
    )
    p.add_argument(
        "--low-normals",
        choices=LOW_NORMALS,
        default="auto",
        help="low-poly normals from the file (auto: when present), else smooth (area-weighted) or minimax "
        "(least largest angle to the faces around a vertex: the least ray tilt at creases)",
    )
    p.add_argument(
        "--unwrap",
        choices=("auto", "keep", "force"),
        default="auto",
        help="keep the low-poly's UVs, force xatlas, or auto (keep when valid)",
    )
    p.add_argument(
        "--max-chart-area",
        type=float,
        default=None,
        help="xatlas chart area cap as a fraction of the surface (0 = none; default: none up to 20k faces, 0.02 above)",
    )
    p.add_argument(
        "--uv-quality",
        choices=("fast", "best"),
        default="fast",
        help="xatlas: fast (3 chartings x 8 packings, default) or best (6 x 8); most covered texels kept",
    )
    p.add_argument(
        "--miss-fallback",
        choices=("closest", "none"),
        default="closest",
        help="texels whose rays miss take the closest high-poly point (closest, default) or stay "
        "misses filled from neighbours (none)",
    )
    p.add_argument(
        "--no-reject-strays",
        dest="reject_strays",
        action="store_false",
        help="keep hits whose height is far outside their neighbourhood's (default: rejected)",
    )
    p.add_argument(
        "--reference",
        action="store_true",
        help="also store the high-poly decimated to --reference-faces as reference.glb",
    )
    p.add_argument("--reference-faces", type=int, default=200000, help="face budget of reference.glb (default 200000)")
    p.add_argument("--supersample", type=int, default=1, help="N: N x N ray samples per texel (default 1)")
    p.add_argument("--cage", help="cage mesh: the low-poly with vertices pushed out; rays start on it")
    p.add_argument(
        "--tile",
        type=int,
        default=512,
        help="at most this many texel rows per tile (tiles also hold at most ~64k samples; default 512)",
    )
    p.add_argument(
        "--cone",
        action="store_true",
        help="also bake cone.png, the relaxed cone step map (for the viewer's cone technique)",
    )
    p.add_argument("--name", help="asset name (default: HIGH's file stem)")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def config_from_args(args: argparse.Namespace) -> BakeConfig:
    if args.cage and not args.low:
        raise UserError("--cage needs --low (a cage is the low-poly with its vertices moved)")
    return BakeConfig(
        high=args.high,
        out=args.out,
        low=args.low,
        target_faces=args.target_faces,
        decimator=getattr(args, "decimator", "auto"),
        resolution=args.resolution,
        padding=args.padding,
        front=args.front,
        back=args.back,
        normal_y=args.normal_y,
        low_normals=args.low_normals,
        unwrap=args.unwrap,
        max_chart_area=args.max_chart_area,
        uv_quality=args.uv_quality,
        miss_fallback=args.miss_fallback,
        reject_strays=args.reject_strays,
        reference=args.reference,
        reference_faces=args.reference_faces,
        supersample=args.supersample,
        cage=args.cage,
        tile=args.tile,
        cone=args.cone,
        name=args.name,
        quiet=args.quiet,
        force=getattr(args, "force", False),
    )


def print_outputs(manifest: dict, quiet: bool = False) -> None:
    if quiet:
        return
    folder = manifest["_dir"]
    print(f"wrote {folder}/")
    for key, entry in sorted(manifest["files"].items()):
        print(f"  {entry['path']:<20} {entry['bytes']:>10} bytes  ({key})")
    print(f"  {'asset.json':<20} manifest")
    st = manifest["stats"]
    print(
        f"coverage {st['coverage']:.1%}  miss rate {st['miss_rate']:.2%}  charts {st['charts']}  "
        f"height {manifest['height']['min']:.4g} .. {manifest['height']['max']:.4g}  "
        f"parallax scale {manifest['parallax']['height_scale_uv']:.4g} uv  total {st['total_s']:.2f} s"
    )
    print("time per stage: " + ", ".join(f"{k} {v:.2f}s" for k, v in st["timings_s"].items()))


def run_bake(args: argparse.Namespace) -> int:
    from pipeline.asset.output import check_output
    from pipeline.bake import bake

    cfg = config_from_args(args)
    check_output(cfg.out, force=cfg.force, inputs=(cfg.high, cfg.low, cfg.cage))  # before the work
    manifest = bake(cfg)
    print_outputs(manifest, args.quiet)
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from pipeline.bake import bake
    from pipeline.bake.samples import ensure_sample_assets

    high, low = ensure_sample_assets()
    out = os.path.abspath(args.out)
    cfg = BakeConfig(
        high=high,
        low=low,
        out=os.path.join(out, "brick_wall"),
        resolution=args.resolution,
        name="brick_wall",
        cone=True,
        quiet=args.quiet,
    )
    from pipeline.asset.output import check_output

    check_output(cfg.out, inputs=(high, low))  # before the work
    manifest = bake(cfg)
    print_outputs(manifest, args.quiet)
    if not args.no_compare:
        try:
            from viewer.compare import compare
        except ImportError:
            compare = None
        if compare is not None:
            result = compare(manifest["_dir"], os.path.join(out, "compare"))
            if not args.quiet:
                for key in ("grid", "table", "plot"):
                    if result.get(key):
                        print(f"wrote {result[key]}")
    return 0
