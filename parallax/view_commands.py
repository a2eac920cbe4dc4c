"""``parallax view``, ``parallax render`` and ``parallax compare``: arguments -> scene + settings.

SOURCE is a baked asset folder (with ``asset.json``); without it the texture-set flags
(``--albedo/--normal/--depth|--height``, each ``FILE`` or ``FILE:r|g|b|a``) go on the plane.
"""

import os
import sys
import warnings

from pipeline.errors import UserError

from viewer.settings import DEBUG_VIEWS, PROBES, RenderSettings
from viewer.techniques import TECHNIQUE_NAMES

SOURCE_EPILOG = ("SOURCE: a baked asset folder (asset.json). Without SOURCE, a texture set on the "
                 "6-vertex plane: --albedo A --normal N and --depth D (white = deep) or --height H "
                 "(white = high); FILE:r|g|b|a picks one channel, e.g. --normal pack.png --height pack.png:a. "
                 "Maps of different sizes: a warning, and the depth map is resampled to the normal map's size.")


def register(sub):
    """Add the ``view``, ``render`` and ``compare`` parsers to ``sub``."""
    view = sub.add_parser("view", help="interactive window: every technique, debug views, screenshots",
                          description="Open a window (moderngl-window) showing SOURCE with a parallax "
                                      "technique; keys 1-9 and 0 switch technique, S / F / O / B toggle "
                                      "shadows, LOD fade, depth offset and the probe sphere, F1 lists every key.",
                          epilog=SOURCE_EPILOG)
    _source_arguments(view)
    view.add_argument("--technique", default="pom", choices=TECHNIQUE_NAMES, help="start technique (default pom)")
    view.add_argument("--size", default="1100x800", help="window size WxH (default 1100x800)")
    view.add_argument("--window", default="pyglet",
                      help="moderngl-window backend: pyglet (default), glfw, sdl2, pyside2, tk, headless")
    _settings_arguments(view)
    view.set_defaults(func=run_view)

    render = sub.add_parser("render", help="one headless image (EGL; no display needed)",
                            description="Render SOURCE with one technique from an orbit camera at ANGLE "
                                        "degrees from the surface normal, looking at its centre, with a fixed "
                                        "light; headless through EGL.", epilog=SOURCE_EPILOG)
    _source_arguments(render)
    render.add_argument("--technique", default="pom", choices=TECHNIQUE_NAMES, help="default pom")
    render.add_argument("--size", type=int, default=512, help="image width = height in pixels (default 512)")
    render.add_argument("--angle", type=float, default=45.0,
                        help="camera polar angle from the surface normal, degrees (default 45)")
    render.add_argument("--azimuth", type=float, default=0.0,
                        help="camera azimuth about the normal, degrees; 0 = from the texture's bottom edge")
    render.add_argument("--out", required=True, help="output PNG (8-bit sRGB)")
    _settings_arguments(render)
    render.set_defaults(func=run_render)

    comp = sub.add_parser("compare", help="every technique vs the displaced reference: grid, table, plot",
                          description="Render every technique at several view angles plus the displaced "
                                      "reference; write DIR/compare.png (labelled grid), DIR/compare.json "
                                      "(SSIM, MAE, depth samples per pixel, frame time) and "
                                      "DIR/error_vs_cost.png, and print the table. A row may be a variant: "
                                      "TECHNIQUE+shadows, +lod-fade, +depth-offset (e.g. --techniques "
                                      "all,pom+shadows,cone+shadows); --shadows etc. turn a toggle on for "
                                      "every row.", epilog=SOURCE_EPILOG)
    _source_arguments(comp)
    comp.add_argument("--out", required=True, help="output folder")
    comp.add_argument("--angles", default="0,30,60,75", help="polar angles in degrees (default 0,30,60,75)")
    comp.add_argument("--azimuth", type=float, default=0.0, help="camera azimuth, degrees (default 0)")
    comp.add_argument("--size", type=int, default=256, help="image side in pixels (default 256)")
    comp.add_argument("--techniques", default="all",
                      help="comma-separated names or variants NAME+TOGGLE (toggles: shadows, lod-fade, "
                           "depth-offset); 'all' = every technique (default all)")
    comp.add_argument("--frames", type=int, default=3, help="timed frames per image (0 = no timing; default 3)")
    comp.add_argument("--grid", type=int, default=512, help="quads per side of the displaced plane (default 512)")
    comp.add_argument("--quiet", action="store_true", help="no table on stdout")
    _settings_arguments(comp, debug=False)
    comp.set_defaults(func=run_compare)


def _source_arguments(p):
    p.add_argument("source", nargs="?", help="baked asset folder (omit for a texture set on the plane)")
    p.add_argument("--albedo", help="colour texture (sRGB)")
    p.add_argument("--normal", help="tangent-space normal map (linear RGB)")
    grey = p.add_mutually_exclusive_group()
    grey.add_argument("--depth", help="depth map, white = deep")
    grey.add_argument("--height", help="height map, white = high (used as 1 - height)")
    p.add_argument("--normal-y", choices=("gl", "dx"),
                   help="normal map green: gl = +Y up (default for texture sets), dx = flipped; "
                        "for an asset the manifest's value unless given")
    p.add_argument("--height-scale", type=float,
                   help="depth range in UV units (default: the manifest's, or 0.05 on the plane)")
    p.add_argument("--tiles", type=int, default=1,
                   help="texture set only: repeats of the texture per side of the plane (default 1); "
                        "more shows it smaller, at higher mip levels (the LOD fade's case)")


def _settings_arguments(p, debug=True):
    d = RenderSettings()
    p.add_argument("--min-layers", type=int, default=d.min_layers, help=f"default {d.min_layers}")
    p.add_argument("--max-layers", type=int, default=d.max_layers, help=f"default {d.max_layers}")
    p.add_argument("--refine-steps", type=int, default=d.refine_steps,
                   help=f"relief binary-search steps (default {d.refine_steps})")
    clip = p.add_mutually_exclusive_group()
    clip.add_argument("--discard", dest="discard_outside", action="store_true", default=None,
                      help="discard fragments whose shifted uv leaves [0, 1] (default on for planes)")
    clip.add_argument("--no-discard", dest="discard_outside", action="store_false")
    p.add_argument("--no-normal-map", action="store_true", help="shade with the polygon normal")
    p.add_argument("--light-angle", type=float, default=d.light_polar_deg,
                   help=f"light polar angle from the normal, degrees (default {d.light_polar_deg:g})")
    p.add_argument("--light-azimuth", type=float, default=d.light_azimuth_deg,
                   help=f"light azimuth, degrees; 0 = from the texture's top edge (default {d.light_azimuth_deg:g})")
    p.add_argument("--search-anisotropy", type=float, default=d.search_anisotropy,
                   help="depth mip level in the search: 1 = from the pixel footprint's short axis (default), "
                        "large = isotropic (blurs at grazing angles)")
    p.add_argument("--anisotropy", type=float, default=d.anisotropy,
                   help="anisotropic filtering of albedo and normal maps (default 1 = off)")
    p.add_argument("--cone-steps", type=int, default=d.cone_steps,
                   help=f"cone: most relaxed cone steps (default {d.cone_steps}; it stops once converged)")
    p.add_argument("--cone-refine-steps", type=int, default=d.cone_refine_steps,
                   help=f"cone: most refinement steps after the crossing (default {d.cone_refine_steps})")
    p.add_argument("--cone-tolerance", type=float, default=d.cone_tolerance,
                   help=f"cone: texels of uv within which a hit counts as found (default {d.cone_tolerance:g})")
    p.add_argument("--cone-skip", type=float, default=d.cone_skip,
                   help=f"cone: texels a secant step may go beyond the cone (default {d.cone_skip:g}; 0 = off)")
    p.add_argument("--shadows", action="store_true",
                   help="soft self-shadows through the height field (parallax techniques)")
    p.add_argument("--shadow-strength", type=float, default=d.shadow_strength,
                   help=f"fraction of the direct light a full shadow removes (default {d.shadow_strength:g})")
    p.add_argument("--shadow-samples", type=int, default=d.shadow_samples,
                   help=f"height-field reads per shadow ray (default {d.shadow_samples})")
    p.add_argument("--shadow-softness", type=float, default=d.shadow_softness_deg,
                   help=f"light's angular radius in degrees: penumbra width (default {d.shadow_softness_deg:g}; 0 = hard)")
    p.add_argument("--lod-fade", action="store_true",
                   help="fade the parallax into normal mapping as the mip level rises")
    p.add_argument("--lod-fade-start", type=float, default=d.lod_fade_start,
                   help=f"mip level where the fade starts (default {d.lod_fade_start:g})")
    p.add_argument("--lod-fade-end", type=float, default=d.lod_fade_end,
                   help=f"mip level where the parallax is gone (default {d.lod_fade_end:g})")
    p.add_argument("--depth-offset", action="store_true",
                   help="pixel depth offset: write the parallax hit's depth (gl_FragDepth)")
    p.add_argument("--probe", choices=PROBES,
                   help="draw an object pushed into the surface (shows where geometry meets the relief)")
    if debug:
        p.add_argument("--debug-view", default="shaded", choices=DEBUG_VIEWS, help="default shaded")


def settings_from_args(args):
    """RenderSettings from parsed arguments."""
    return RenderSettings(
        height_scale=args.height_scale, min_layers=args.min_layers, max_layers=args.max_layers,
        refine_steps=args.refine_steps, discard_outside=args.discard_outside,
        normal_mapping=not args.no_normal_map, debug_view=getattr(args, "debug_view", "shaded"),
        light_polar_deg=args.light_angle, light_azimuth_deg=args.light_azimuth, search_anisotropy=args.search_anisotropy,
        anisotropy=args.anisotropy, cone_steps=args.cone_steps, cone_refine_steps=args.cone_refine_steps,
        cone_tolerance=args.cone_tolerance, cone_skip=args.cone_skip, shadows=args.shadows,
        shadow_strength=args.shadow_strength, shadow_samples=args.shadow_samples,
        shadow_softness_deg=args.shadow_softness, lod_fade=args.lod_fade, lod_fade_start=args.lod_fade_start,
        lod_fade_end=args.lod_fade_end, depth_offset=args.depth_offset, probe=args.probe)


def scene_from_args(args):
    """The Scene that SOURCE / the texture-set flags name."""
    from viewer.scene import load_scene

    return load_scene(args.source, albedo=args.albedo, normal=args.normal, depth=args.depth, height=args.height,
                      normal_y=args.normal_y, height_scale=args.height_scale, tiles=args.tiles)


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


def render_image(scene, technique, size, angle, azimuth=0.0, settings=None, ctx=None):
    """One headless frame with the guards of ``parallax render``.

    Returns
    -------
    RenderResult

    Raises
    ------
    UserError
        When the surface is out of view or the frame is black (never write a black image silently).
    """
    from viewer.context import standalone_context
    from viewer.renderer import Renderer, render_offscreen

    if not (8 <= size <= 8192):
        raise UserError(f"--size {size} is out of range: use 8 .. 8192 pixels")
    if scene.is_plane and not (-90.0 < angle < 90.0):
        raise UserError(f"--angle {angle:g}: a plane is seen from its front only; use -90 < angle < 90")
    own_ctx = ctx is None
    ctx = ctx or standalone_context()
    renderer = Renderer(ctx, scene)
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
        raise UserError("the rendered surface is black: check the maps (albedo all black? light behind "
                        "the surface: --light-angle < 90?)")
    return result


def run_render(args):
    from pipeline.asset.images import write_png

    with _PrintedWarnings():
        scene = scene_from_args(args)
        settings = settings_from_args(args)
        result = render_image(scene, args.technique, args.size, args.angle, args.azimuth, settings)
        folder = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(folder):
            raise UserError("output folder does not exist", folder)
        write_png(args.out, result.color, bits=8)
    toggles = "".join(f"+{name}" for name, on in (("shadows", settings.shadows), ("lod-fade", settings.lod_fade),
                                                   ("depth-offset", settings.depth_offset)) if on)
    print(f"wrote {args.out}: {args.technique}{toggles}, {args.size}x{args.size}, {args.angle:g} deg, "
          f"{result.coverage.mean() * 100:.0f} % covered, {result.mean_samples:.1f} depth samples/px")
    return 0


def parse_angles(text):
    """'0,30,60' -> (0.0, 30.0, 60.0)."""
    try:
        angles = tuple(float(a) for a in str(text).split(",") if a.strip())
    except ValueError:
        raise UserError(f"--angles {text!r}: give comma-separated degrees, e.g. 0,30,60,75") from None
    if not angles:
        raise UserError("--angles is empty")
    return angles


def run_compare(args):
    from viewer.compare import compare
    from viewer.techniques import technique_names

    with _PrintedWarnings():
        scene = scene_from_args(args)
        angles = parse_angles(args.angles)
        if scene.is_plane and any(not (-90.0 < a < 90.0) for a in angles):
            raise UserError("--angles: a plane is seen from its front only; use -90 < angle < 90")
        if not (16 <= args.size <= 4096):
            raise UserError(f"--size {args.size} is out of range: use 16 .. 4096")
        settings = settings_from_args(args)
        doc = compare(scene, args.out, angles=angles, size=args.size, techniques=technique_names(args.techniques),
                      settings=settings, azimuth=args.azimuth, frames=max(args.frames, 0), quiet=args.quiet,
                      displaced_grid=args.grid)
    print(f"wrote {doc['files']['grid']}, {doc['files']['table']}, {doc['files']['plot']}")
    return 0


def run_view(args):
    from viewer.app import run_viewer

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {args.size!r}: use WxH, e.g. 1100x800") from None
    with _PrintedWarnings():
        scene = scene_from_args(args)
        settings = settings_from_args(args)
    return run_viewer(scene, args.technique, settings, size=(w, h), window=args.window)
