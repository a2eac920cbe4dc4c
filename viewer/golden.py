"""Render regression for ``parallax check --golden``: headless renders of a baked asset at fixed
cameras compared with golden images by SSIM (docs/CHECKS.md, ``golden``).

It renders with the viewer, so it lives here, above ``pipeline.check``: the command line passes
:func:`check_golden` to :func:`pipeline.check.runner.check_asset` as an extra check.
"""

import os
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Union

import numpy as np

from pipeline.check.asset import CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, make_result, one_line
from pipeline.errors import UserError

if TYPE_CHECKING:
    import moderngl

# (name, technique, polar_deg, azimuth_deg): fixed cameras around the asset's centre
GOLDEN_VIEWS = (
    ("normal-front", "normal", 35.0, 25.0),
    ("pom-front", "pom", 35.0, 25.0),
    ("pom-side", "pom", 70.0, 150.0),
    ("pom-below", "pom", 120.0, 260.0),
)
GOLDEN_DIFF_FOLDER = "_diff"


_GL_CONTEXT = []


def golden_context() -> "moderngl.Context":
    """The OpenGL context golden renders use: one per process, made on first use, never released.

    moderngl / glcontext cannot switch between standalone EGL contexts of one process, and releasing
    one can invalidate the others, so every render of ``parallax check`` shares this one (tests
    substitute their session context for it).

    Returns
    -------
    moderngl.Context
    """
    if not _GL_CONTEXT:
        from viewer.context import standalone_context

        _GL_CONTEXT.append(standalone_context())
    return _GL_CONTEXT[0]


def render_golden_views(folder: Union[str, os.PathLike], size: int, ctx: Optional["moderngl.Context"] = None) -> dict:
    """Render an asset headless at :data:`GOLDEN_VIEWS` with the viewer.

    Parameters
    ----------
    folder : str or os.PathLike
        Asset folder.
    size : int
        Width = height, pixels.
    ctx : moderngl.Context, optional
        Default :func:`golden_context`.

    Returns
    -------
    dict
        view name -> ``(size, size, 4)`` float32 RGBA in [0, 1], row 0 = top: display (sRGB)
        colour and alpha = 1 where the surface covers the pixel.
    """
    from viewer.loaders.asset import asset_scene
    from viewer.offscreen import render_offscreen
    from viewer.renderer import Renderer

    ctx = ctx or golden_context()
    scene = asset_scene(folder)
    renderer = Renderer(ctx, scene)
    out = {}
    try:
        for name, technique, polar, azimuth in GOLDEN_VIEWS:
            result = render_offscreen(renderer, technique, scene.camera(polar, azimuth), (size, size))
            out[name] = np.dstack([result.color, result.coverage.astype(np.float32)])
    finally:
        renderer.release()
    return out


def golden_ssim(image: np.ndarray, golden: np.ndarray) -> float:
    """Mean SSIM of two RGBA renders over the pixels either covers.

    Parameters
    ----------
    image, golden : (h, w, 4) float
        RGB in [0, 1]; alpha > 0.5 = covered.

    Returns
    -------
    float
        1 = identical; 0 when neither covers a pixel differently from the other's background.
    """
    from skimage.metrics import structural_similarity

    mask = (image[:, :, 3] > 0.5) | (golden[:, :, 3] > 0.5)
    if not mask.any():
        return 1.0 if np.array_equal(image, golden) else 0.0
    _, full = structural_similarity(image[:, :, :3], golden[:, :, :3], channel_axis=2, data_range=1.0, full=True)
    return float(full.mean(axis=2)[mask].mean())


def check_golden(
    asset: CheckedAsset, config: CheckConfig, golden: Union[str, os.PathLike], update: bool = False
) -> list:
    """Render regression: headless renders at fixed cameras against golden images.

    Golden images live in ``GOLDEN/<asset name>/<view>.png`` (8-bit RGBA, alpha = coverage). Each
    view must reach ``golden_min_ssim``; on failure ``GOLDEN/<asset name>/_diff/<view>.png`` shows
    golden | render | 4 x |difference| side by side.

    Parameters
    ----------
    asset : CheckedAsset
        With its manifest accepted.
    config : CheckConfig
        ``golden_size`` and ``golden_min_ssim``.
    golden : str or os.PathLike
        The folder of golden images.
    update : bool
        Write the renders as the new goldens instead of comparing. Nothing is compared then (a
        render compared with the image just written from it proves nothing): the row says what
        was written and carries no SSIM.

    Returns
    -------
    list of CheckResult
        One ``golden`` row per view (``update``: one row for the folder written).
    """
    from pipeline.asset.images import read_image, write_png

    name = asset.need_manifest().get("name") or asset.folder.name
    folder = Path(golden) / name
    size = config.golden_size
    try:
        renders = render_golden_views(asset.folder, size)
    except UserError as exc:
        return [
            CheckResult(
                "golden",
                "error",
                f"cannot render: {exc}",
                advice="install an OpenGL 3.3 driver (Mesa llvmpipe works), or drop --golden",
            )
        ]
    if update:
        folder.mkdir(parents=True, exist_ok=True)
        for view, image in renders.items():
            write_png(folder / f"{view}.png", image, 8)
        return [
            CheckResult(
                "golden",
                "pass",
                f"{folder}: wrote {len(renders)} golden images ({size}x{size}); nothing compared",
                file=f"{name}/",
                details={"views": list(renders), "updated": True},
            )
        ]
    results = []
    advice = (
        "the asset renders differently from its golden images: look at the _diff images; when the "
        "change is intended, run again with --update-golden and commit the new images"
    )
    for view, image in renders.items():
        rel = f"{name}/{view}.png"
        path = folder / f"{view}.png"
        if not path.is_file():
            results.append(
                make_result(
                    "golden",
                    False,
                    f"{rel}: no golden image in {folder}",
                    file=rel,
                    advice="create the golden images with --update-golden",
                )
            )
            continue
        try:
            reference = read_image(path)
        except UserError as exc:
            results.append(
                make_result(
                    "golden",
                    False,
                    f"{rel}: cannot read the golden image ({one_line(exc.message)})",
                    file=rel,
                    advice="re-create it with --update-golden",
                )
            )
            continue
        if reference.shape != image.shape:
            results.append(
                make_result(
                    "golden",
                    False,
                    f"{rel}: golden is {reference.shape[1]}x{reference.shape[0]}x"
                    f"{reference.shape[2]}, the render {size}x{size}x4",
                    file=rel,
                    advice="use the golden_size the goldens were made with, or update them",
                )
            )
            continue
        ssim = golden_ssim(image, reference)
        ok = ssim >= config.golden_min_ssim
        msg = f"{rel}: SSIM {ssim:.4f}"
        if not ok:
            diff_dir = folder / GOLDEN_DIFF_FOLDER
            diff_dir.mkdir(parents=True, exist_ok=True)
            delta = np.clip(np.abs(image - reference) * 4.0, 0.0, 1.0)
            delta[:, :, 3] = 1.0
            strip = np.concatenate([reference, image, delta], axis=1)
            strip[:, :, 3] = 1.0
            write_png(diff_dir / f"{view}.png", strip, 8)
            msg += f" below {config.golden_min_ssim}; diff image {diff_dir / (view + '.png')}"
        results.append(make_result("golden", ok, msg, f"{ssim:.4f}", f">= {config.golden_min_ssim}", advice, rel, ssim))
    return results
