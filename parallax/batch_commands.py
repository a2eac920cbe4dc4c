"""``parallax batch``: arguments -> Library + RunOptions -> parallax.batch.run_batch (docs/BATCH.md).

Exit codes: 0 every asset baked (or up to date) and passed its checks, 1 an asset failed or
failed its checks, 2 it could not run (bad library file or arguments; nothing baked).
"""

from __future__ import annotations

import argparse
import sys

EPILOG = """library file (TOML):
  [defaults]              # any `parallax bake` option, underscores for dashes
  resolution = 1024
  [[asset]]
  name = "cow"            # folder OUT/cow/
  high = "meshes/cow.obj" # relative to the library file
  target_faces = 1000     # or low = "..."; overrides the defaults
Assets whose inputs, options and tool versions are unchanged and whose folders pass their hashes
are skipped (up-to-date); --all bakes them again. Writes OUT/library.json, OUT/junit.xml and
OUT/report.html. See docs/BATCH.md.
exit status: 0 all baked and checked, 1 an asset failed or failed its checks, 2 could not run."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``batch`` subcommand."""
    import argparse

    p = sub.add_parser(
        "batch",
        help="bake and check a library of assets (incremental, on Dask)",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Bake every asset of LIBRARY.toml into OUT/NAME/ as `parallax bake` would, "
        "check each as `parallax check` would, on a local Dask cluster or an "
        "existing one; skip assets that are up to date.",
    )
    p.add_argument("library", metavar="LIBRARY.toml", help="library file: [defaults] and [[asset]] entries")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: one asset folder per entry, reports")
    p.add_argument(
        "--workers",
        type=int,
        help="local worker processes (default: the cores, at most one per "
        "asset to bake); each bake gets cores / workers threads",
    )
    p.add_argument(
        "--memory-limit",
        metavar="SIZE",
        help="memory per local worker, e.g. 4GB (default: total "
        "memory / workers); a worker over it is restarted and "
        "its asset retried once",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on an existing Dask cluster (tcp://host:8786); its workers must see the library's and OUT's paths",
    )
    p.add_argument("--threads", type=int, help="threads per bake (default: cores / workers)")
    p.add_argument("--all", dest="rebake_all", action="store_true", help="bake every asset, up to date or not")
    p.add_argument("--no-thumbnails", action="store_true", help="no renders in report.html (no OpenGL needed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run_batch_command)


class _Progress:
    """A rich progress bar over assets, then over thumbnails."""

    def __init__(self, total, quiet):
        self.quiet = quiet
        if quiet:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[last]}"),
            transient=False,
        )
        self.assets = self.bar.add_task("assets", total=total, last="")
        self.thumbs = None
        self.bar.start()

    def asset(self, result):
        if not self.quiet:
            self.bar.update(self.assets, advance=1, last=f"{result['name']}: {result['status']}")

    def thumbnail(self, name, total):
        if self.quiet:
            return
        if self.thumbs is None:
            self.thumbs = self.bar.add_task("thumbnails", total=total, last="")
        self.bar.update(self.thumbs, advance=1, last=name)

    def close(self):
        if not self.quiet:
            self.bar.stop()


def run_batch_command(args: argparse.Namespace) -> int:
    """``parallax batch``: returns the exit code."""
    from parallax.batch import RunOptions, load_library, run_batch

    library = load_library(args.library)  # every entry validated before anything runs
    options = RunOptions(
        out=args.out,
        workers=args.workers,
        memory_limit=args.memory_limit,
        scheduler=args.scheduler,
        rebake_all=args.rebake_all,
        threads=args.threads,
    )
    if args.memory_limit is not None:
        from parallax.batch.runner import memory_bytes

        memory_bytes(args.memory_limit, 1)
    progress = _Progress(len(library.assets), args.quiet)
    try:
        run = run_batch(library, options, progress=progress, thumbnails=not args.no_thumbnails)
    finally:
        progress.close()
    if not args.quiet:
        _print_summary(run)
    else:
        for a in run["assets"]:
            if a["status"] == "failed":
                print(f"FAILED {a['name']}: {a['message']}", file=sys.stderr)
    return run["exit_code"]


def _print_summary(run):
    from parallax.batch.report import totals

    for a in run["assets"]:
        if a["status"] == "failed":
            print(f"FAILED {a['name']}: {a['message']}")
        elif (a.get("check") or {}).get("exit_code"):
            print(f"CHECK FAILED {a['name']}: {', '.join(a['check']['failed'])}")
    t = totals(run["assets"])
    where = "local cluster" if run["scheduler"] == "local" else f"scheduler {run['scheduler']}"
    print(
        f"{t['assets']} assets: {t['baked']} baked, {t['up-to-date']} up to date, {t['failed']} failed, "
        f"{t['check_failed']} failed checks; {run['workers']} workers ({where}), {run['seconds']:.1f} s"
    )
    print("wrote " + ", ".join(run["paths"].values()))
