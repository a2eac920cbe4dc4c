"""``parallax view``, ``parallax render`` and ``parallax compare``: arguments -> scene + settings.

SOURCE is a baked asset folder (with ``asset.json``); without it the texture-set flags
(``--albedo/--normal/--depth|--height``, each ``FILE`` or ``FILE:r|g|b|a``) go on the plane.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings
from typing import TYPE_CHECKING

from pipeline.errors import UserError
from viewer.settings import RenderSettings, flag_fields
from viewer.techniques import HIGH, TECHNIQUE_NAMES

if TYPE_CHECKING:
    import moderngl

    from viewer.geometry import SurfaceMesh
    from viewer.highpoly import HighReference
    from viewer.offscreen import RenderResult
    from viewer.scene import Scene

SOURCE_EPILOG = (
    "SOURCE: a baked asset folder (asset.json), or a .glb / .gltf file on its own (ours, even after "
    "glTF tools, keeps its depth in the normal texture's alpha and renders every technique; any other "
    "GLB with a normal map falls back to normal mapping for the parallax techniques, with a warning). "
    "Without SOURCE, a texture set on the "
    "6-vertex plane: --albedo A --normal N and --depth D (white = deep) or --height H "
    "(white = high); FILE:r|g|b|a picks one channel, e.g. --normal pack.png --height pack.png:a. "
    "Maps of different sizes: a warning, and the depth map is resampled to the normal map's size."
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``view``, ``render`` and ``compare`` parsers to ``sub``."""
    view = sub.add_parser(
        "view",
        help="interactive window: every technique, debug views, screenshots",
        description="Open a window (moderngl-window) showing SOURCE with a parallax "
        "technique; keys 1-9 and 0 switch technique, S / F / O / B toggle "
        "shadows, LOD fade, depth offset and the probe sphere, F1 lists every key.",
        epilog=SOURCE_EPILOG,
    )
    _source_arguments(view)
    view.add_argument("--technique", default="pom", choices=TECHNIQUE_NAMES, help="start technique (default pom)")
    view.add_argument("--size", default="1100x800", help="window size WxH (default 1100x800)")
    _high_argument(view, "H toggles between the technique and the high-poly mesh itself")
    view.add_argument(
        "--window",
        default="pyglet",
        choices=WINDOWS,
        help="moderngl-window backend: pyglet (default), glfw, sdl2, pyside2, pyqt5, tk "
        "(for no display, use render or compare)",
    )
    _settings_arguments(view)
    view.set_defaults(func=run_view)

    render = sub.add_parser(
        "render",
        help="one headless image (EGL; no display needed)",
        description="Render SOURCE with one technique from an orbit camera at ANGLE "
        "degrees from the surface normal, looking at its centre, with a fixed "
        "light; headless through EGL.",
        epilog=SOURCE_EPILOG,
    )
    _source_arguments(render)
    render.add_argument(
        "--technique",
        default="pom",
        choices=TECHNIQUE_NAMES + (HIGH.name,),
        help="default pom; 'high' draws the --high mesh itself",
    )
    _high_argument(render, "drawn by --technique high")
    render.add_argument("--size", type=int, default=512, help="image width = height in pixels (default 512)")
    render.add_argument(
        "--angle", type=float, default=45.0, help="camera polar angle from the surface normal, degrees (default 45)"
    )
    render.add_argument(
        "--azimuth",
        type=float,
        default=0.0,
        help="camera azimuth about the normal, degrees; 0 = from the texture's bottom edge",
    )
    render.add_argument("--out", required=True, help="output PNG (8-bit sRGB)")
    _settings_arguments(render)
    render.set_defaults(func=run_render)

    comp = sub.add_parser(
        "compare",
        help="every technique vs the displaced reference: grid, table, plot",
        description="Render every technique at several view angles plus the displaced "
        "reference; write DIR/compare.png (labelled grid), DIR/compare.json "
        "(SSIM, MAE, depth samples per pixel, frame time) and "
        "DIR/error_vs_cost.png, and print the table. A row may be a variant: "
        "TECHNIQUE+shadows, +lod-fade, +depth-offset (e.g. --techniques "
        "all,pom+shadows,cone+shadows); --shadows etc. turn a toggle on for "
        "every row.",
        epilog=SOURCE_EPILOG,
    )
    _source_arguments(comp)
    comp.add_argument("--out", required=True, help="output folder")
    comp.add_argument("--angles", default="0,30,60,75", help="polar angles in degrees (default 0,30,60,75)")
    comp.add_argument("--azimuth", type=float, default=0.0, help="camera azimuth, degrees (default 0)")
    comp.add_argument("--size", type=int, default=256, help="image side in pixels (default 256)")
    comp.add_argument(
        "--techniques",
        default="all",
        help="comma-separated names or variants NAME+TOGGLE (toggles: shadows, lod-fade, "
        "depth-offset); 'all' = every technique (default all)",
    )
    comp.add_argument("--frames", type=int, default=3, help="timed frames per image (0 = no timing; default 3)")
    comp.add_argument("--grid", type=int, default=512, help="quads per side of the displaced plane (default 512)")
    comp.add_argument("--quiet", action="store_true", help="no table on stdout")
    _high_argument(
        comp, "the reference instead of displaced (default: the asset's stored reference mesh, else displaced)"
    )
    _settings_arguments(comp, debug=False)
    comp.set_defaults(func=run_compare)


def _high_argument(p, what):
    p.add_argument(
        "--high",
        metavar="HIGH",
        help=f"the high-poly mesh the asset was baked from (checked against the manifest's sha256): {what}",
    )


def load_high_arg(args: argparse.Namespace, scene: Scene) -> HighReference | None:
    """The --high mesh (a HighReference) checked against the scene's manifest, or None."""
    if getattr(args, "high", None) is None:
        return None
    from viewer.highpoly import load_high

    return load_high(args.high, scene.manifest)


def _source_arguments(p):
    p.add_argument("source", nargs="?", help="baked asset folder or .glb file (omit for a texture set on the plane)")
    p.add_argument("--albedo", help="colour texture (sRGB)")
    p.add_argument("--normal", help="tangent-space normal map (linear RGB)")
    grey = p.add_mutually_exclusive_group()
    grey.add_argument("--depth", help="depth map, white = deep")
    grey.add_argument("--height", help="height map, white = high (used as 1 - height)")
    p.add_argument(
        "--normal-y",
        choices=("gl", "dx"),
        help="normal map green: gl = +Y up (default for texture sets), dx = flipped; "
        "for an asset the manifest's value unless given",
    )
    p.add_argument(
        "--tiles",
        type=int,
        default=1,
        help="texture set only: repeats of the texture per side of the plane (default 1); "
        "more shows it smaller, at higher mip levels (the LOD fade's case)",
    )


def _settings_arguments(p, debug=True):
    """One flag per :class:`RenderSettings` field that has one, generated from the field's metadata."""
    for f in flag_fields(debug):
        meta, default = f.metadata, f.default
        flag, kind = meta["flag"], meta.get("kind", "value")
        text = meta.get("help")
        text = text.format(default=default) if text else None
        if kind == "either":  # --flag / --no-flag, unset = None (the scene decides)
            group = p.add_mutually_exclusive_group()
            group.add_argument(flag, dest=f.name, action="store_true", default=None, help=text)
            group.add_argument("--no-" + flag[2:], dest=f.name, action="store_false")
        elif kind in ("on", "off"):  # the flag sets True / False; the field's default otherwise
            p.add_argument(flag, dest=f.name, action="store_const", const=kind == "on", default=default, help=text)
        else:
            value_type = type(default) if default is not None else _optional_type(f)
            p.add_argument(
                flag,
                dest=f.name,
                type=None if meta.get("choices") else value_type,
                default=default,
                choices=meta.get("choices"),
                help=text,
            )


def _optional_type(f):
    """``float`` for a ``float | None`` field, ``str`` for ``str | None``."""
    return next(t for t in getattr(f.type, "__args__", (f.type,)) if t is not type(None))


def settings_from_args(args: argparse.Namespace) -> RenderSettings:
    """RenderSettings from parsed arguments: every field with a flag (absent flags keep the default)."""
    return RenderSettings(**{f.name: getattr(args, f.name) for f in flag_fields() if hasattr(args, f.name)})


def scene_from_args(args: argparse.Namespace) -> Scene:
    """The Scene that SOURCE / the texture-set flags name."""
    from viewer.scene import load_scene

    return load_scene(
        args.source,
        albedo=args.albedo,
        normal=args.normal,
        depth=args.depth,
        height=args.height,
        normal_y=args.normal_y,
        height_scale=args.height_scale,
        tiles=args.tiles,
    )


class _PrintedWarnings:
    """Show ViewerWarnings (and other warnings) as one ``warning: ...`` line each on stderr."""

    def __enter__(self):
        self._catch = warnings.catch_warnings()
        self._catch.__enter__()
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, *a, **k: print(f"warning: {message}", file=sys.stderr)
        return self

    def __exit__(self, *exc):
        return self._catch.__exit__(*exc)


def render_image(
    scene: Scene,
    technique: str,
    size: int,
    angle: float,
    azimuth: float = 0.0,
    settings: RenderSettings | None = None,
    ctx: moderngl.Context | None = None,
    high: SurfaceMesh | None = None,
) -> RenderResult:
    """One headless frame with the guards of ``parallax render``.

    ``high`` (a SurfaceMesh) is the mesh the technique ``high`` draws.

    Returns
    -------
    RenderResult

    Raises
    ------
    UserError
        When the surface is out of view or the frame is black (never write a black image silently).
    """
    from viewer.context import standalone_context
    from viewer.offscreen import render_offscreen
    from viewer.renderer import Renderer

    if not (8 <= size <= 8192):
        raise UserError(f"--size {size} is out of range: use 8 .. 8192 pixels")
    if scene.is_plane and not (-90.0 < angle < 90.0):
        raise UserError(f"--angle {angle:g}: a plane is seen from its front only; use -90 < angle < 90")
    own_ctx = ctx is None
    ctx = ctx or standalone_context()
    renderer = Renderer(ctx, scene, high=high)
    try:
        result = render_offscreen(renderer, technique, scene.camera(angle, azimuth, fit=True), (size, size), settings)
    finally:
        renderer.release()
        if own_ctx:
            ctx.release()
    if not result.coverage.any():
        raise UserError(f"the surface is not in view at angle {angle:g}, azimuth {azimuth:g}")
    covered = result.color[result.coverage]
    if float(covered.max()) < 1.0 / 255.0:
        raise UserError(
            "the rendered surface is black: check the maps (albedo all black? light behind "
            "the surface: --light-angle < 90?)"
        )
    return result


WINDOWS = ("pyglet", "glfw", "sdl2", "pyside2", "pyqt5", "tk")
# the package each window backend imports, for the install hint
WINDOW_PACKAGES = {
    "pyglet": "pyglet",
    "glfw": "glfw",
    "sdl2": "pysdl2",
    "pyside2": "PySide2",
    "pyqt5": "PyQt5",
    "tk": "pyopengltk",
}
POLAR_RANGE = "0 <= angle < 90 (degrees from the surface normal; --azimuth turns the view around it)"
MAX_GRID = 2048


def check_polar(value: float, flag: str) -> float:
    """A camera polar angle as ``render`` and ``compare`` both take it: 0 <= angle < 90 degrees."""
    if not (math.isfinite(value) and 0.0 <= value < 90.0):
        raise UserError(f"{flag} {value:g} is out of range: use {POLAR_RANGE}")
    return value


def check_int_range(value: int, flag: str, lo: int, hi: int, unit: str = "") -> int:
    """``lo <= value <= hi`` or a UserError in the options' common style."""
    if not (lo <= value <= hi):
        raise UserError(f"{flag} {value} is out of range: use {lo} .. {hi}{unit}")
    return value


def check_finite(value: float, flag: str) -> float:
    if not math.isfinite(value):
        raise UserError(f"{flag} {value} is not a finite number of degrees")
    return value


def check_output_file(path: str, flag: str = "--out") -> None:
    """An image to write: not empty, not a folder, in an existing writable folder."""
    if not str(path).strip():
        raise UserError(f"{flag} is empty: give the PNG file to write, e.g. {flag} render.png")
    if os.path.isdir(path):
        raise UserError(
            f"{flag} is a folder: give the PNG file to write inside it, e.g. {flag} {os.path.join(path, 'render.png')}",
            path,
        )
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UserError("output folder does not exist", folder)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError("output folder is read-only or not writable: choose another " + flag, folder)


def check_output_folder(path: str, flag: str = "--out") -> None:
    """A folder to write into (created): not empty, not an existing file, not under a file."""
    if not str(path).strip():
        raise UserError(f"{flag} is empty: give the folder to write, e.g. {flag} compare_out")
    path = os.path.abspath(path)
    if os.path.lexists(path) and not os.path.isdir(path):
        raise UserError(f"{flag} exists and is not a folder: give a folder path", path)
    probe = path
    while not os.path.lexists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise UserError(f"{flag} lies under {probe!r}, which is a file, not a folder", path)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UserError(f"output folder is read-only or not writable: choose another {flag}", probe)


def run_render(args: argparse.Namespace) -> int:
    from pipeline.asset.images import write_png

    check_polar(args.angle, "--angle")
    check_finite(args.azimuth, "--azimuth")
    check_int_range(args.size, "--size", 8, 8192, " pixels")
    check_output_file(args.out)
    with _PrintedWarnings():
        scene = scene_from_args(args)
        settings = settings_from_args(args)
        high = load_high_arg(args, scene)
        if args.technique == HIGH.name and high is None:
            raise UserError("--technique high draws the high-poly mesh: pass --high HIGH")
        result = render_image(
            scene,
            args.technique,
            args.size,
            args.angle,
            args.azimuth,
            settings,
            high=high.mesh if high is not None else None,
        )
        folder = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(folder):
            raise UserError("output folder does not exist", folder)
        write_png(args.out, result.color, bits=8)
    toggles = "".join(
        f"+{name}"
        for name, on in (
            ("shadows", settings.shadows),
            ("lod-fade", settings.lod_fade),
            ("depth-offset", settings.depth_offset),
        )
        if on
    )
    print(
        f"wrote {args.out}: {args.technique}{toggles}, {args.size}x{args.size}, {args.angle:g} deg, "
        f"{result.coverage.mean() * 100:.0f} % covered, {result.mean_samples:.1f} depth samples/px"
    )
    return 0


def parse_angles(text: str) -> tuple[float, ...]:
    """'0,30,60' -> (0.0, 30.0, 60.0)."""
    try:
        angles = tuple(float(a) for a in str(text).split(",") if a.strip())
    except ValueError:
        raise UserError(f"--angles {text!r}: give comma-separated degrees, e.g. 0,30,60,75") from None
    if not angles:
        raise UserError("--angles is empty")
    return angles


def run_compare(args: argparse.Namespace) -> int:
    from viewer.compare import compare
    from viewer.techniques import technique_names

    angles = parse_angles(args.angles)
    for angle in angles:
        check_polar(angle, "--angles: angle")
    check_finite(args.azimuth, "--azimuth")
    check_int_range(args.size, "--size", 16, 4096, " pixels")
    check_int_range(args.frames, "--frames", 0, 1000, " timed frames (0 = no timing)")
    check_int_range(args.grid, "--grid", 1, MAX_GRID, " quads per side")
    check_output_folder(args.out)
    with _PrintedWarnings():
        scene = scene_from_args(args)
        settings = settings_from_args(args)
        doc = compare(
            scene,
            args.out,
            angles=angles,
            size=args.size,
            techniques=technique_names(args.techniques),
            settings=settings,
            azimuth=args.azimuth,
            frames=args.frames,
            quiet=args.quiet,
            displaced_grid=args.grid,
            high=args.high,
        )
    print(f"wrote {doc['files']['grid']}, {doc['files']['table']}, {doc['files']['plot']}")
    return 0


def run_view(args: argparse.Namespace) -> int:
    from viewer.app import run_viewer

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {args.size!r}: use WxH, e.g. 1100x800") from None
    check_int_range(w, "--size width", 64, 16384, " pixels")
    check_int_range(h, "--size height", 64, 16384, " pixels")
    check_display(args.window)
    with _PrintedWarnings():
        scene = scene_from_args(args)
        settings = settings_from_args(args)
        high = load_high_arg(args, scene)
    return run_viewer(
        scene, args.technique, settings, size=(w, h), window=args.window, high=high.mesh if high is not None else None
    )


def check_display(window: str) -> None:
    """Before opening a window: its toolkit is installed and (on X11 / Wayland systems) a display
    is reachable, each with a message saying what to do.
    """
    import importlib.util

    package = WINDOW_PACKAGES.get(window, window)
    module = {"pysdl2": "sdl2", "PySide2": "PySide2", "PyQt5": "PyQt5"}.get(package, package)
    if importlib.util.find_spec(module) is None:
        raise UserError(
            f"--window {window}: its toolkit is not installed: pip install {package} "
            "(or use --window pyglet, the default)"
        )
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError(
            "no display: DISPLAY (and WAYLAND_DISPLAY) are not set, so no window can open; run it "
            "on a desktop session, or without one use `parallax render` or `parallax compare`"
        )
    display = os.environ.get("DISPLAY", "")
    if sys.platform.startswith("linux") and display and not os.environ.get("WAYLAND_DISPLAY"):
        number = display.rpartition(":")[2].split(".")[0]
        host = display.rpartition(":")[0]
        if not host and number.isdigit() and not os.path.exists(f"/tmp/.X11-unix/X{number}"):
            raise UserError(
                f"cannot connect to the X display DISPLAY={display!r}: no X server listens there; "
                "set DISPLAY to a running display (e.g. :0), or use `parallax render` / `parallax compare`"
            )
