"""Render settings: the shader tunables, the light and the debug view, as one frozen dataclass.

Each field's metadata says how it reaches the user and the GPU, so that a new tunable is a
two-place change (the field here, the uniform in the shader):

``flag``
    The command-line flag (``parallax view / render / compare``); ``help`` its text, formatted
    with ``default``. ``kind`` says how the flag maps to the value: ``value`` (``--flag X``, the
    default), ``on`` (``--flag`` sets True), ``off`` (``--flag`` sets False), ``either``
    (``--flag`` / ``--no-flag``, unset = None). ``debug_only``: only where the debug views exist.
``uniform``
    The GLSL uniform it sets (``to_uniform`` converts the value; default: the field's type).
``range``
    ``(lo, hi)``, inclusive, checked in ``__post_init__``; ``unit`` ends the message.
``choices``
    Allowed values (None is allowed too where the default is None).
"""

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pipeline.errors import UserError

DEBUG_VIEWS = ("shaded", "depth", "normals", "uv", "tangent", "bitangent", "samples", "shadow", "lod")
PROBES = ("sphere",)


def tunable(
    default: Any,
    *,
    flag: str | None = None,
    help: str | None = None,
    kind: str = "value",
    uniform: str | None = None,
    to_uniform: Callable | None = None,
    range: tuple | None = None,
    unit: str = "",
    label: str | None = None,
    choices: tuple | None = None,
    debug_only: bool = False,
) -> Any:
    """A :class:`RenderSettings` field with its flag, uniform and validation (see the module docstring)."""
    meta = {
        "flag": flag,
        "help": help,
        "kind": kind,
        "uniform": uniform,
        "to_uniform": to_uniform,
        "range": range,
        "unit": unit,
        "label": label,
        "choices": choices,
        "debug_only": debug_only,
    }
    return field(default=default, metadata={k: v for k, v in meta.items() if v not in (None, "", False)})


@dataclass(frozen=True)
class RenderSettings:
    """What a frame depends on besides the scene, the technique and the camera.

    Attributes
    ----------
    height_scale : float or None
        Depth range in UV units (the parallax scale); None = the scene's (manifest or --height-scale).
    reference_depth : float or None
        Normalised depth of the polygon (the reference plane, height 0) in [0, 1]; None = the
        scene's (the manifest's ``parallax.depth_of_zero_height``, 0 for a texture set).
    min_layers, max_layers : int
        Layer counts of the layered techniques; ``steep`` uses ``max_layers``; the adaptive ones
        use ``mix(max, min, |N.V|)``.
    refine_steps : int
        Binary-search halvings of ``relief``.
    discard_outside : bool or None
        Discard fragments whose shifted uv leaves [0, 1]; None = the scene's default (on for planes).
    normal_mapping : bool
        Shade with the normal map (``flat`` always shades without).
    debug_view : str
        One of ``DEBUG_VIEWS``.
    light_polar_deg, light_azimuth_deg : float
        Light direction from the centre: angle from the polar axis (+Z) and azimuth; 0 azimuth
        is towards +v (the top of the texture), 90 towards -u.
    light_distance : float
        In units of the scene radius.
    ambient, specular, shininess : float
        Blinn-Phong constants.
    search_anisotropy : float
        Mip level of the depth reads in the parallax search: from the pixel footprint's short axis
        (1, the default) up to this many times it; large (e.g. 64) = plain isotropic textureGrad,
        which blurs the map at grazing angles (see shaders/parallax.glsl, "search footprint").
    anisotropy : float
        Anisotropic filtering of the albedo and normal maps (1 = off, the default: Mesa llvmpipe 22
        returns wrong texels for anisotropic ``textureGrad``; the depth map never uses it).
    cone_steps : int
        Most relaxed cone steps of ``cone`` (the loop stops earlier once converged).
    cone_refine_steps : int
        Most refinement steps (false position) of ``cone``'s last step; it stops once within
        ``cone_tolerance``.
    cone_tolerance : float
        Texels of uv travel: ``cone`` stops when its hit is known this closely.
    cone_skip : float
        Texels of uv travel a secant step of ``cone`` may go beyond the cone (0 = plain cone steps).
    shadows : bool
        Soft self-shadows through the height field (shaders/shadow.glsl), parallax techniques only.
    shadow_strength : float
        0 .. 1: fraction of the direct light a full shadow removes.
    shadow_samples : int
        Height-field reads along each shadow ray.
    shadow_softness_deg : float
        Angular radius of the light in degrees: the penumbra's width (0 = hard shadows).
    lod_fade : bool
        Fade the parallax into plain normal mapping as the search's mip level rises (shaders/lod.glsl).
    lod_fade_start, lod_fade_end : float
        Mip levels (log2 texels per pixel, the footprint's short axis) where the fade starts and
        where the parallax is gone (and no search runs).
    depth_offset : bool
        Pixel depth offset: write the depth of the parallax hit (gl_FragDepth).
    chart_clamp : bool
        Keep the parallax march inside the UV chart it starts in (atlases only; tiling texture
        sets never clamp): shaders/parallax.glsl, viewer/charts.py.
    curvature : bool
        March below the low-poly's curved reference surface (its per-vertex shape operator,
        pipeline/geometry/curvature.py) instead of the flat tangent plane, and discard rays that
        leave the relief through its top (the silhouette): steep, pom, relief, cone. No effect on a
        plane (curvature 0).
    probe : str or None
        An object pushed into the surface to show where geometry meets it: None or 'sphere'
        (:meth:`viewer.scene.Scene.probe_mesh`).
    """

    height_scale: float | None = tunable(
        None, flag="--height-scale", help="depth range in UV units (default: the manifest's, or 0.05 on the plane)"
    )
    reference_depth: float | None = tunable(
        None,
        flag="--reference-depth",
        range=(0.0, 1.0),
        unit=" (normalised depth)",
        help="depth of the polygon (height 0) in [0, 1] (default: the manifest's parallax.depth_of_zero_height; "
        "0 for a texture set)",
    )
    min_layers: int = tunable(
        8, flag="--min-layers", help="default {default}", uniform="u_min_layers", to_uniform=float
    )
    max_layers: int = tunable(
        32, flag="--max-layers", help="default {default}", uniform="u_max_layers", to_uniform=float
    )
    refine_steps: int = tunable(
        5,
        flag="--refine-steps",
        help="relief binary-search steps (default {default})",
        uniform="u_refine_steps",
        range=(0, 32),
    )
    discard_outside: bool | None = tunable(
        None,
        flag="--discard",
        kind="either",
        help="discard fragments whose shifted uv leaves [0, 1] (default on for planes)",
    )
    normal_mapping: bool = tunable(True, flag="--no-normal-map", kind="off", help="shade with the polygon normal")
    debug_view: str = tunable(
        "shaded", flag="--debug-view", help="default shaded", choices=DEBUG_VIEWS, debug_only=True
    )
    light_polar_deg: float = tunable(
        50.0, flag="--light-angle", help="light polar angle from the normal, degrees (default {default:g})"
    )
    light_azimuth_deg: float = tunable(
        30.0,
        flag="--light-azimuth",
        help="light azimuth, degrees; 0 = from the texture's top edge (default {default:g})",
    )
    light_distance: float = 3.0
    ambient: float = tunable(0.12, uniform="u_ambient")
    specular: float = tunable(0.35, uniform="u_specular")
    shininess: float = tunable(48.0, uniform="u_shininess")
    search_anisotropy: float = tunable(
        1.0,
        flag="--search-anisotropy",
        uniform="u_search_anisotropy",
        range=(1.0, 1024.0),
        help="depth mip level in the search: 1 = from the pixel footprint's short axis (default), "
        "large = isotropic (blurs at grazing angles)",
    )
    anisotropy: float = tunable(
        1.0,
        flag="--anisotropy",
        range=(1.0, 16.0),
        help="anisotropic filtering of albedo and normal maps (default 1 = off)",
    )
    cone_steps: int = tunable(
        32,
        flag="--cone-steps",
        uniform="u_cone_steps",
        help="cone: most relaxed cone steps (default {default}; it stops once converged)",
    )
    cone_refine_steps: int = tunable(
        8,
        flag="--cone-refine-steps",
        uniform="u_cone_refine_steps",
        help="cone: most refinement steps after the crossing (default {default})",
    )
    cone_tolerance: float = tunable(
        0.5,
        flag="--cone-tolerance",
        uniform="u_cone_tolerance",
        range=(0.01, 64.0),
        unit=" texels",
        help="cone: texels of uv within which a hit counts as found (default {default:g})",
    )
    cone_skip: float = tunable(
        8.0,
        flag="--cone-skip",
        uniform="u_cone_skip",
        range=(0.0, 1024.0),
        unit=" texels",
        help="cone: texels a secant step may go beyond the cone (default {default:g}; 0 = off)",
    )
    shadows: bool = tunable(
        False,
        flag="--shadows",
        kind="on",
        uniform="u_shadows",
        help="soft self-shadows through the height field (parallax techniques)",
    )
    shadow_strength: float = tunable(
        0.85,
        flag="--shadow-strength",
        uniform="u_shadow_strength",
        range=(0.0, 1.0),
        help="fraction of the direct light a full shadow removes (default {default:g})",
    )
    shadow_samples: int = tunable(
        16,
        flag="--shadow-samples",
        uniform="u_shadow_samples",
        range=(1, 256),
        help="height-field reads per shadow ray (default {default})",
    )
    shadow_softness_deg: float = tunable(
        4.0,
        flag="--shadow-softness",
        uniform="u_shadow_softness",
        to_uniform=math.radians,
        range=(0.0, 45.0),
        unit=" degrees",
        label="shadow softness",
        help="light's angular radius in degrees: penumbra width (default {default:g}; 0 = hard)",
    )
    lod_fade: bool = tunable(
        False,
        flag="--lod-fade",
        kind="on",
        uniform="u_lod_fade",
        help="fade the parallax into normal mapping as the mip level rises",
    )
    lod_fade_start: float = tunable(
        3.0,
        flag="--lod-fade-start",
        uniform="u_lod_fade_start",
        help="mip level where the fade starts (default {default:g})",
    )
    lod_fade_end: float = tunable(
        5.0,
        flag="--lod-fade-end",
        uniform="u_lod_fade_end",
        help="mip level where the parallax is gone (default {default:g})",
    )
    depth_offset: bool = tunable(
        False,
        flag="--depth-offset",
        kind="on",
        help="pixel depth offset: write the parallax hit's depth (gl_FragDepth)",
    )
    chart_clamp: bool = tunable(
        True, flag="--no-chart-clamp", kind="off", help="let the parallax march read across UV chart borders (assets)"
    )
    curvature: bool = tunable(
        True,
        flag="--no-curvature",
        kind="off",
        uniform="u_curvature",
        help="march below the flat tangent plane, not the curved surface (no silhouettes)",
    )
    probe: str | None = tunable(
        None,
        flag="--probe",
        choices=PROBES,
        help="draw an object pushed into the surface (shows where geometry meets the relief)",
    )

    def __post_init__(self) -> None:
        if self.height_scale is not None and not (0.0 <= self.height_scale < 1.0):
            raise UserError(f"height scale {self.height_scale} is out of range: use 0 <= scale < 1 (UV units)")
        if not (1 <= self.min_layers <= self.max_layers <= 256):
            raise UserError(f"layers min {self.min_layers} / max {self.max_layers}: need 1 <= min <= max <= 256")
        if not (1 <= self.cone_steps <= 256) or not (0 <= self.cone_refine_steps <= 32):
            raise UserError(
                f"cone steps {self.cone_steps} / refine steps {self.cone_refine_steps}: need 1 .. 256 and 0 .. 32"
            )
        if self.light_distance <= 0:
            raise UserError("light distance must be > 0")
        if not (self.lod_fade_start < self.lod_fade_end):
            raise UserError(f"LOD fade start {self.lod_fade_start} must be below its end {self.lod_fade_end}")
        for f in dataclasses.fields(self):
            value, meta = getattr(self, f.name), f.metadata
            label = meta.get("label", f.name.replace("_", " "))
            if "range" in meta and value is not None:
                lo, hi = meta["range"]
                if not (lo <= value <= hi):
                    raise UserError(f"{label} {value} is out of range: use {lo:g} .. {hi:g}{meta.get('unit', '')}")
            if "choices" in meta and value is not None and value not in meta["choices"]:
                raise UserError(f"unknown {label} {value!r}: use one of {', '.join(meta['choices'])}")

    @property
    def debug_index(self) -> int:
        """The shader's ``u_debug_view`` value (``DEBUG_*`` in shaders/common/debug.glsl)."""
        return DEBUG_VIEWS.index(self.debug_view)

    def uniforms(self) -> dict[str, Any]:
        """The uniforms set straight from fields (metadata ``uniform``): name -> value for moderngl."""
        out = {}
        for f in dataclasses.fields(self):
            name = f.metadata.get("uniform")
            if name:
                convert = f.metadata.get("to_uniform") or type(f.default)  # int, float or bool
                out[name] = convert(getattr(self, f.name))
        return out

    def replace(self, **changes: Any) -> "RenderSettings":
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)


def flag_fields(debug: bool = True) -> list[dataclasses.Field]:
    """The :class:`RenderSettings` fields that have a command-line flag, in field order."""
    return [
        f
        for f in dataclasses.fields(RenderSettings)
        if "flag" in f.metadata and (debug or not f.metadata.get("debug_only"))
    ]
