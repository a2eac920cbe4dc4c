"""Thumbnails for the batch report: each asset rendered headless with the viewer, as PNG bytes.

Rendering needs OpenGL, so it runs in the driver after the bakes, on one context (moderngl cannot
switch between standalone contexts of one process), never on the Dask workers. A thumbnail is
kept in the asset's ``batch.json`` with the SHA-256 of the ``asset.json`` it shows, so an
up-to-date asset is not rendered again.
"""

from __future__ import annotations

import base64
import os
import tempfile
import warnings
from typing import TYPE_CHECKING, Any

from pipeline.errors import UserError

if TYPE_CHECKING:
    import moderngl

# (label, technique, polar_deg, azimuth_deg): the camera of the golden "front" views
VIEWS = (("normal", "normal", 35.0, 25.0), ("pom", "pom", 35.0, 25.0))
THUMBNAIL_SIZE = 128


_CONTEXT = []


def gl_context() -> moderngl.Context:
    """The driver's headless OpenGL context: made on first use, kept for the process (moderngl
    cannot switch between standalone contexts, and releasing one can invalidate others).

    Raises
    ------
    UserError
        No OpenGL 3.3 context can be made (``viewer.context.standalone_context`` says why).
    """
    if not _CONTEXT:
        from viewer.context import standalone_context

        _CONTEXT.append(standalone_context())
    return _CONTEXT[0]


def render_thumbnails(folder: str, size: int = THUMBNAIL_SIZE, ctx: moderngl.Context | None = None) -> dict[str, bytes]:
    """Render :data:`VIEWS` of one asset folder.

    Parameters
    ----------
    folder : str
        A baked asset folder.
    size : int
        Width = height in pixels.
    ctx : moderngl.Context, optional
        Default :func:`gl_context`.

    Returns
    -------
    dict
        label -> PNG bytes (8-bit sRGB RGB).

    Raises
    ------
    UserError
        The asset cannot be loaded or a view is empty or black (``parallax render``'s guards).
    """
    from parallax.view_commands import render_image
    from pipeline.asset.images import write_png
    from viewer.scene import asset_scene

    ctx = ctx or gl_context()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a resampled map is not the report's business
        scene = asset_scene(folder)
    out = {}
    with tempfile.TemporaryDirectory(prefix="parallax-thumb-") as tmp:
        for label, technique, polar, azimuth in VIEWS:
            result = render_image(scene, technique, size, polar, azimuth, ctx=ctx)
            path = os.path.join(tmp, f"{label}.png")
            write_png(path, result.color, bits=8)
            with open(path, "rb") as f:
                out[label] = f.read()
    return out


def thumbnails_for(
    result: dict[str, Any],
    folder: str,
    manifest_sha256: str,
    record: dict[str, Any] | None,
    size: int = THUMBNAIL_SIZE,
    ctx: moderngl.Context | None = None,
) -> tuple[dict[str, str], str, bool]:
    """Thumbnails of one asset as base64 strings, reusing those in its record when still valid.

    Parameters
    ----------
    result : dict
        The asset's batch result (its status decides whether there is anything to show).
    folder : str
    manifest_sha256 : str
        SHA-256 of the folder's ``asset.json`` now.
    record : dict or None
        Its ``batch.json``.

    Returns
    -------
    (dict, str, bool)
        label -> base64 PNG (empty when there are none), a message ('' or why there are none),
        and whether they were rendered now (so the record needs writing).
    """
    cached = (record or {}).get("thumbnails") or {}
    if cached.get("manifest_sha256") == manifest_sha256 and cached.get("size") == size and cached.get("images"):
        return cached["images"], cached.get("message", ""), False
    try:
        images = {k: base64.b64encode(v).decode("ascii") for k, v in render_thumbnails(folder, size, ctx).items()}
        message = ""
    except UserError as exc:
        images, message = {}, f"no thumbnail: {exc}"
    return images, message, True
