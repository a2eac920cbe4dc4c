"""``parallax batch``: bake and check a library of assets, incrementally, on Dask (docs/BATCH.md).

``library`` parses and validates the TOML file, ``incremental`` decides what is up to date,
``runner`` bakes and checks on a Dask cluster, ``thumbnails`` renders the report's pictures in
this process (OpenGL), ``report`` writes ``library.json``, ``junit.xml`` and ``report.html``.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from parallax.batch.library import AssetEntry, Library, load_library, parse_library
from parallax.batch.runner import RunOptions, run_library

if TYPE_CHECKING:
    import moderngl

__all__ = ["AssetEntry", "Library", "RunOptions", "load_library", "parse_library", "run_batch"]


def run_batch(
    library: Library,
    options: RunOptions,
    progress: object | None = None,
    thumbnails: bool = True,
    gl_context: moderngl.Context | None = None,
    thumbnail_size: int = 128,
) -> dict[str, Any]:
    """Bake, check, render thumbnails and write the reports of a library.

    Parameters
    ----------
    library : Library
    options : RunOptions
    progress : object, optional
        With ``asset(result)`` (called per asset as it is known) and ``thumbnail(name, total)``
        (per asset rendered, of ``total``); both optional.
    thumbnails : bool
        Render the report's thumbnails (needs OpenGL; without a context the report has none).
    gl_context : moderngl.Context, optional
        Default: the process's one headless context.
    thumbnail_size : int
        Pixels per side.

    Returns
    -------
    dict
        :func:`parallax.batch.runner.run_library`'s result, each asset with ``thumbnails``
        (label -> base64 PNG), plus ``paths`` (the written reports) and ``exit_code`` (1 when
        an asset failed or failed its checks, else 0).
    """
    from parallax.batch import incremental, report

    on_asset = getattr(progress, "asset", None)
    on_thumb = getattr(progress, "thumbnail", None) or (lambda name, total: None)
    run = run_library(library, options, on_asset)
    out = os.path.abspath(options.out)
    ctx, ctx_message = gl_context, ""
    if thumbnails and ctx is None and any(a["status"] != "failed" for a in run["assets"]):
        from parallax.batch.thumbnails import gl_context as default_context
        from pipeline.errors import UserError

        try:
            ctx = default_context()
        except UserError as exc:
            ctx_message = f"no thumbnails: {exc}"
    for a in run["assets"]:
        a["thumbnails"] = {}
        if a["status"] == "failed":
            continue
        if not thumbnails or ctx is None:
            a["thumbnail_message"] = ctx_message
            continue
        _add_thumbnails(a, os.path.join(out, a["name"]), ctx, thumbnail_size, incremental)
        on_thumb(a["name"], sum(b["status"] != "failed" for b in run["assets"]))
    run["paths"] = report.write_reports(run, out, library.path)
    run["exit_code"] = report.totals(run["assets"])["exit_code"]
    return run


def _add_thumbnails(result, folder, ctx, size, incremental):
    from parallax.batch.thumbnails import thumbnails_for
    from pipeline.asset.files import file_sha256

    record = incremental.read_record(folder)
    manifest_sha = file_sha256(os.path.join(folder, "asset.json"))
    images, message, rendered = thumbnails_for(result, folder, manifest_sha, record, size, ctx)
    result["thumbnails"] = images
    if message:
        result["thumbnail_message"] = message
    if rendered and record is not None:
        record["thumbnails"] = {"manifest_sha256": manifest_sha, "size": size, "images": images, "message": message}
        incremental.write_record(folder, record)
