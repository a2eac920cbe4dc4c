"""``parallax export``: a baked asset folder -> the files each game engine loads directly."""

from __future__ import annotations

import argparse

from pipeline.export.registry import ENGINE_NAMES


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export`` parser to ``sub``."""
    p = sub.add_parser(
        "export",
        help="export an asset for Godot, Unity, Unreal, Bevy, three.js or Blender",
        description="Write what an engine loads directly (materials, converted scales, maps in "
        "its conventions, scripts), check every file written, and print a table. "
        "--engine all writes OUT/<engine>/ for each. Conversions: docs/ENGINES.md.",
    )
    p.add_argument("asset", help="baked asset folder (asset.json)")
    p.add_argument("--engine", required=True, choices=ENGINE_NAMES + ("all",), help="target engine, or all")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no table on stdout")
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    import sys

    from pipeline.export.registry import export
    from pipeline.export.verify import table, verify

    results = export(args.asset, args.engine, args.out)
    findings = verify(args.asset, results)
    if not args.quiet:
        print(table(findings))
    for f in findings:
        if f.kind == "note":
            print(f"warning: {f.engine}: {f.detail}", file=sys.stderr)
    failed = [f for f in findings if not f.ok]
    if failed:
        print(f"error: {len(failed)} check(s) of the exported files failed", file=sys.stderr)
        return 1
    return 0
