"""Every technique against a reference: a labelled grid, a table, JSON and a plot.

The reference is the high-poly mesh the asset was baked from when there is one (``--high HIGH``,
checked against the manifest's sha256, or a ``reference`` mesh stored in the asset folder;
:mod:`viewer.highpoly`), drawn with the same camera and light; every row (``displaced`` among
them) is then measured against it, all with a flat albedo (the high-poly has no UVs of the maps),
and the reference has no shadows (rows with shadows are measured against the unshadowed mesh).
Otherwise it is ``displaced``: the low-poly subdivided and displaced by the depth map, which
shows how well each technique draws the *maps*, not how close the bake is to the high-poly.

Error metrics (both over the pixels either image covers, on display-encoded sRGB in [0, 1]):

- ``ssim``: mean structural similarity (``skimage.metrics.structural_similarity``, 7 x 7 window,
  per RGB channel), 1 = identical;
- ``mae``: mean absolute error over RGB.

Cost: ``samples_per_pixel`` = mean depth-map reads per covered pixel, counted in the fragment shader
(second colour attachment; a ``cone`` step is one fetch of depth and cone ratio together, shadow
rays add theirs); for ``displaced`` the vertex shader's reads per covered pixel
(``vertices / covered pixels``) are reported instead, flagged by ``samples_in = 'vertex'``.
``frame_ms`` = median wall time of a frame with ``glFinish`` on the current GL (llvmpipe: CPU).

Rows are techniques or variants (``pom+shadows``, :func:`viewer.techniques.variant`): a variant
turns its toggles on for that row only; the settings' own toggles apply to every row, the
reference included. The reference has real geometry and depth (so a probe object meets it where
it really does) and, for rows with shadows, real shadows: the displaced surface shadow-mapped with
percentage-closer soft shadows for the same light disc (shaders/shadow_map.glsl).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.asset.files import atomic_path, atomic_write
from pipeline.errors import UserError
from viewer.context import standalone_context
from viewer.offscreen import OffscreenTarget, frame_time_ms, render_offscreen
from viewer.renderer import Renderer
from viewer.scene import Scene, load_scene
from viewer.settings import RenderSettings
from viewer.techniques import HIGH, REFERENCE, TECHNIQUE_NAMES, variant

if TYPE_CHECKING:
    import moderngl

    from viewer.geometry import SurfaceMesh
    from viewer.offscreen import RenderResult

DEFAULT_ANGLES = (0.0, 30.0, 60.0, 75.0)
GRID_NAME, TABLE_NAME, PLOT_NAME = "compare.png", "compare.json", "error_vs_cost.png"


def image_metrics(image: RenderResult, reference: RenderResult) -> dict[str, float]:
    """SSIM and MAE of one render against the reference, over the union of their coverage.

    Parameters
    ----------
    image, reference : RenderResult

    Returns
    -------
    dict
        ``ssim`` (float, 1 = identical), ``mae`` (float, sRGB units in [0, 1]), ``pixels`` (int).
    """
    from skimage.metrics import structural_similarity

    mask = image.coverage | reference.coverage
    if not mask.any():
        raise UserError("neither image covers a pixel: the camera does not see the surface")
    _, ssim_map = structural_similarity(image.color, reference.color, channel_axis=2, data_range=1.0, full=True)
    mae = np.abs(image.color - reference.color).mean(axis=2)
    return {
        "ssim": float(ssim_map.mean(axis=2)[mask].mean()),
        "mae": float(mae[mask].mean()),
        "pixels": int(mask.sum()),
    }


def compare_scene(
    ctx: moderngl.Context,
    scene: Scene,
    angles: Sequence[float] = DEFAULT_ANGLES,
    size: int = 256,
    techniques: Sequence[str] = TECHNIQUE_NAMES,
    settings: RenderSettings | None = None,
    azimuth: float = 0.0,
    frames: int = 3,
    displaced_grid: int = 512,
    high: SurfaceMesh | None = None,
    displaced_triangles: int | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple[str, float], RenderResult]]:
    """Render every technique at every angle and measure it against the reference (``high`` when
    a high-poly mesh is given, else ``displaced``).

    Parameters
    ----------
    ctx : moderngl.Context
    scene : Scene
    angles : sequence of float
        Polar angles from the surface normal, degrees.
    size : int
        Square image side, pixels.
    techniques : sequence of str
        Technique names or variants (``'pom+shadows'``); the reference is added when missing.
    settings : RenderSettings, optional
    azimuth : float
        Degrees.
    frames : int
        Timed frames per technique and angle (0 = no timing).
    displaced_grid : int
        Quads per side of the reference plane.
    high : viewer.geometry.SurfaceMesh, optional
        The high-poly mesh: the reference (technique ``high``, no shadows) instead of ``displaced``.
    displaced_triangles : int, optional
        Triangle budget of an asset's displaced mesh (default ``viewer.scene.DISPLACED_TRIANGLES``).

    Returns
    -------
    rows : list of dict
        One per (technique or variant, angle): technique (the row's name as given), base (the
        technique), toggles (list), angle, ssim, mae, samples_per_pixel, samples_in, frame_ms,
        coverage (fraction of the image), reference (True for the reference's own row).
    images : dict
        (technique, angle) -> RenderResult.
    """
    settings = settings or RenderSettings()
    names = list(dict.fromkeys(str(t).strip() if not hasattr(t, "name") else t.name for t in techniques))
    reference_name = HIGH.name if high is not None else REFERENCE
    variants = {name: variant(name) for name in names}
    if reference_name not in names:
        names.append(reference_name)
        variants[reference_name] = variant(reference_name)
    renderer = Renderer(ctx, scene, displaced_grid=displaced_grid, high=high, displaced_triangles=displaced_triangles)
    target = OffscreenTarget(ctx, (size, size))
    rows, images = [], {}
    try:
        for angle in angles:
            camera = scene.camera(float(angle), azimuth, fit=True)
            references = {}  # shadows on / off -> the reference rendered so
            for name in names:
                base, toggles = variants[name]
                row_settings = settings.replace(**toggles) if toggles else settings
                shadows = row_settings.shadows and high is None  # the high-poly has no shadow pass
                if shadows not in references:
                    references[shadows] = render_offscreen(
                        renderer, reference_name, camera, (size, size), settings.replace(shadows=shadows), target
                    )
                reference = references[shadows]
                result = (
                    reference
                    if name == reference_name
                    else render_offscreen(renderer, base, camera, (size, size), row_settings, target)
                )
                images[name, float(angle)] = result
                metrics = image_metrics(result, reference)
                covered = max(int(result.surface.sum()), 1)
                if base.displaced or base.high:
                    samples, where = renderer.vertex_count(base) / covered, "vertex"
                else:
                    samples, where = result.mean_samples, "fragment"
                rows.append(
                    {
                        "technique": name,
                        "base": base.name,
                        "toggles": sorted(toggles),
                        "angle": float(angle),
                        "ssim": metrics["ssim"],
                        "mae": metrics["mae"],
                        "samples_per_pixel": float(samples),
                        "samples_in": where,
                        "frame_ms": frame_time_ms(renderer, base, camera, (size, size), row_settings, frames, target)
                        if frames
                        else None,
                        "coverage": float(result.coverage.mean()),
                        "reference": name == reference_name,
                    }
                )
    finally:
        target.release()
        renderer.release()
    return rows, images


def compare(
    source: str | os.PathLike | Scene | None,
    out_dir: str | os.PathLike,
    angles: Sequence[float] = DEFAULT_ANGLES,
    size: int = 256,
    techniques: Sequence[str] = TECHNIQUE_NAMES,
    settings: RenderSettings | None = None,
    azimuth: float = 0.0,
    frames: int = 3,
    ctx: moderngl.Context | None = None,
    quiet: bool = False,
    displaced_grid: int = 512,
    high: SurfaceMesh | None = None,
    displaced_triangles: int | None = None,
    **scene_options: Any,
) -> dict[str, Any]:
    """The ``parallax compare`` command as a library function (``parallax demo`` calls it).

    Parameters
    ----------
    source : str, os.PathLike, Scene or None
        An asset folder, a ready :class:`Scene`, or None with texture-set ``scene_options``
        (``albedo``, ``normal``, ``depth``, ``height``, ``normal_y``, ``height_scale``).
    out_dir : str or os.PathLike
        Created if needed; receives ``compare.png``, ``compare.json``, ``error_vs_cost.png``.
    angles, size, techniques, settings, azimuth, frames, displaced_grid, displaced_triangles
        See :func:`compare_scene`.
    ctx : moderngl.Context, optional
        Default: a new standalone context.
    quiet : bool
        No table on stdout.
    high : str or os.PathLike, optional
        The high-poly file the asset was baked from (checked against ``inputs.high.sha256``): the
        reference. Without it, a ``reference`` mesh stored in the asset folder, else ``displaced``
        (a line on stdout says which, unless ``quiet``; ``metrics.reference`` records it).

    Returns
    -------
    dict
        The JSON document written: ``source``, ``size``, ``angles``, ``settings``, ``gl``,
        ``metrics`` (doc of the metrics), ``results`` (rows), ``summary`` (per technique, means
        over the angles), ``files`` (paths written; also as top-level ``grid``, ``table``, ``plot``).
    """
    from viewer.highpoly import resolve_reference

    scene = source if isinstance(source, Scene) else load_scene(source, **scene_options)
    reference = resolve_reference(scene, high)
    if reference is not None:
        scene = flat_albedo_scene(scene)
        reference_text = f"high: {reference.description}, smooth normals, flat albedo, no shadows"
    else:
        reference_text = (
            "displaced (no --high given and no stored reference mesh in the asset): real "
            "geometry and depth; with shadows, shadow-mapped (PCSS)"
        )
    if not quiet:
        print(f"reference: {reference_text}")
    os.makedirs(out_dir, exist_ok=True)
    settings = settings or RenderSettings()
    own_ctx = ctx is None
    ctx = ctx or standalone_context()
    try:
        rows, images = compare_scene(
            ctx,
            scene,
            angles,
            size,
            techniques,
            settings,
            azimuth,
            frames,
            displaced_grid,
            high=reference.mesh if reference is not None else None,
            displaced_triangles=displaced_triangles,
        )
        gl_info = {"renderer": ctx.info.get("GL_RENDERER"), "version": ctx.info.get("GL_VERSION")}
    finally:
        if own_ctx:
            ctx.release()
    names = list(dict.fromkeys(r["technique"] for r in rows))
    files = {
        "grid": os.path.join(out_dir, GRID_NAME),
        "table": os.path.join(out_dir, TABLE_NAME),
        "plot": os.path.join(out_dir, PLOT_NAME),
    }
    reference_name = HIGH.name if reference is not None else REFERENCE
    write_grid(files["grid"], images, rows, names, [float(a) for a in angles], scene.name, reference_name)
    plot_error_vs_cost(files["plot"], rows, scene.name)
    doc = {
        "source": str(source) if not isinstance(source, Scene) and source is not None else scene.name,
        "maps": scene.maps.sources,
        "height_scale_uv": scene.height_scale if settings.height_scale is None else settings.height_scale,
        "size": int(size),
        "angles": [float(a) for a in angles],
        "azimuth": float(azimuth),
        "settings": asdict(settings),
        "gl": gl_info,
        "reference": reference_name,
        "metrics": {
            "ssim": f"mean SSIM vs {reference_name} over covered pixels (1 = identical)",
            "mae": "mean |rgb - reference| (sRGB, [0, 1]) over covered pixels",
            "samples_per_pixel": "depth-map reads per covered pixel (a cone step: one fetch of depth "
            "and cone ratio; shadow rays included)",
            "reference": reference_text,
            "frame_ms": "median frame time with glFinish",
        },
        "results": rows,
        "summary": summarize(rows),
        "files": files,
        **files,  # also top level: doc["grid"], doc["table"], doc["plot"]
    }
    atomic_write(files["table"], (json.dumps(doc, indent=2) + "\n").encode("utf-8"))
    if not quiet:
        print_table(rows, names, [float(a) for a in angles], doc["gl"]["renderer"], reference_name)
    return doc


def flat_albedo_scene(scene: Scene) -> Scene:
    """The scene with the default grey albedo (what the high-poly reference is drawn with)."""
    import dataclasses

    from viewer.maps import DEFAULT_ALBEDO, srgb_to_linear

    albedo = np.full((1, 1, 3), srgb_to_linear(DEFAULT_ALBEDO), np.float32)
    sources = {**scene.maps.sources, "albedo": "constant (flat, as the high-poly reference)"}
    return dataclasses.replace(scene, maps=dataclasses.replace(scene.maps, albedo=albedo, sources=sources))


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per technique: means over the angles of ssim, mae, samples_per_pixel, frame_ms."""
    out = {}
    for name in dict.fromkeys(r["technique"] for r in rows):
        mine = [r for r in rows if r["technique"] == name]
        out[name] = {
            k: float(np.mean([r[k] for r in mine])) if all(r[k] is not None for r in mine) else None
            for k in ("ssim", "mae", "samples_per_pixel", "frame_ms")
        }
    return out


def print_table(
    rows: Sequence[dict[str, Any]],
    names: Sequence[str],
    angles: Sequence[float],
    renderer_name: str | None = None,
    reference: str = REFERENCE,
) -> None:
    """The comparison as a rich table on stdout: SSIM / MAE per angle, mean cost."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"techniques vs {reference} ({renderer_name or 'GL'})")
    table.add_column("technique")
    for angle in angles:
        table.add_column(f"{angle:g}° SSIM / MAE", justify="right")
    table.add_column("samples/px", justify="right")
    table.add_column("ms/frame", justify="right")
    by = {(r["technique"], r["angle"]): r for r in rows}
    for name in names:
        cells = [f"{by[name, a]['ssim']:.3f} / {by[name, a]['mae']:.4f}" for a in angles]
        mine = [by[name, a] for a in angles]
        spp = np.mean([r["samples_per_pixel"] for r in mine])
        ms = [r["frame_ms"] for r in mine if r["frame_ms"] is not None]
        tag = " (vertex)" if mine[0]["samples_in"] == "vertex" else ""
        table.add_row(name, *cells, f"{spp:.1f}{tag}", f"{np.mean(ms):.1f}" if ms else "-")
    console = Console()
    if not console.is_terminal:
        console = Console(width=160)  # a pipe or file: rich would wrap at 80 columns
    console.print(table)


def _font(size):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def write_grid(
    path: str,
    images: dict[tuple[str, float], RenderResult],
    rows: Sequence[dict[str, Any]],
    names: Sequence[str],
    angles: Sequence[float],
    title: str = "",
    reference: str = REFERENCE,
) -> str:
    """A labelled grid: one row per technique, one column per angle, metrics under each cell.

    Parameters
    ----------
    path : str
        PNG file (8-bit RGB).
    images : dict
        (technique, angle) -> RenderResult.
    rows : list of dict
        From :func:`compare_scene` (for the captions).
    names : list of str
    angles : list of float
    """
    from PIL import Image, ImageDraw

    size = next(iter(images.values())).color.shape[0]
    label_w, head_h, cap_h, pad = max(130, 9 * max(len(n) for n in names) + 12), 44, 18, 4
    cell_w, cell_h = size + pad, size + cap_h + pad
    canvas = Image.new("RGB", (label_w + cell_w * len(angles), head_h + cell_h * len(names)), (24, 24, 26))
    draw = ImageDraw.Draw(canvas)
    big, small = _font(16), _font(12)
    draw.text((6, 4), f"{title}: techniques vs {reference}", fill=(235, 235, 235), font=big)
    by = {(r["technique"], r["angle"]): r for r in rows}
    for j, angle in enumerate(angles):
        draw.text((label_w + j * cell_w + 4, 24), f"{angle:g}° from normal", fill=(220, 220, 220), font=big)
    for i, name in enumerate(names):
        y = head_h + i * cell_h
        draw.text((6, y + size // 2 - 8), name, fill=(235, 235, 235), font=big)
        for j, angle in enumerate(angles):
            x = label_w + j * cell_w
            pixels = np.clip(images[name, angle].color * 255.0 + 0.5, 0, 255).astype(np.uint8)
            canvas.paste(Image.fromarray(pixels, "RGB"), (x, y))
            r = by[name, angle]
            caption = "reference" if name == reference else f"SSIM {r['ssim']:.3f}  MAE {r['mae']:.3f}"
            draw.text((x + 2, y + size + 2), caption, fill=(200, 200, 200), font=small)
    with atomic_path(path) as tmp:
        canvas.save(tmp)
    return path


def plot_error_vs_cost(path: str, rows: Sequence[dict[str, Any]], title: str = "") -> str:
    """Mean absolute error against depth samples per pixel: one panel per view angle, one point
    per technique or variant (the reference left out); a variant has its technique's colour and
    a marker per toggle set, joined to its plain row when that is in the plot too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    angles = list(dict.fromkeys(r["angle"] for r in rows))
    names = [
        n
        for n in dict.fromkeys(r["technique"] for r in rows)
        if not any(r["technique"] == n and r.get("reference", n == REFERENCE) for r in rows)
    ]
    reference = next((r["technique"] for r in rows if r.get("reference")), REFERENCE)
    fig, axes = plt.subplots(1, len(angles), figsize=(3.6 * len(angles), 3.8), sharey=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    by = {(r["technique"], r["angle"]): r for r in rows}
    bases = list(dict.fromkeys(by[n, angles[0]].get("base", n) for n in names))
    toggle_sets = list(dict.fromkeys(tuple(by[n, angles[0]].get("toggles", ())) for n in names))
    markers = "osD^vP*X"
    for ax, angle in zip(axes[0], angles):
        for name in names:
            r = by[name, angle]
            base, toggles = r.get("base", name), tuple(r.get("toggles", ()))
            color = colors[bases.index(base) % len(colors)]
            ax.scatter(
                r["samples_per_pixel"],
                r["mae"],
                color=color,
                marker=markers[toggle_sets.index(toggles) % len(markers)],
                label=name,
                zorder=3,
            )
            ax.annotate(name, (r["samples_per_pixel"], r["mae"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
            plain = by.get((base, angle))
            if toggles and plain is not None:
                ax.plot(
                    [plain["samples_per_pixel"], r["samples_per_pixel"]],
                    [plain["mae"], r["mae"]],
                    color=color,
                    alpha=0.4,
                    linewidth=1,
                    zorder=2,
                )
        ax.set_title(f"{angle:g}° from the normal", fontsize=10)
        ax.set_xlabel("depth samples per pixel")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"MAE vs {reference} (sRGB)")
    fig.suptitle(f"{title}: error vs cost", fontsize=11)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path
