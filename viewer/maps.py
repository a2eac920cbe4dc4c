"""Material maps for the viewer: albedo, normal and depth, loaded, checked and made consistent.

Arrays keep the file convention (row 0 = top = v 1); the renderer flips rows on upload.

Rules (docs/CONVENTIONS.md and the viewer's documented fallbacks):

- A map may be ``FILE`` or ``FILE:r|g|b|a`` (one channel of the file), e.g. ``pack.png:a``.
- Depth: white = deep. A ``--height`` map (white = high) becomes ``depth = 1 - height``; a float
  file (EXR) with values outside [0, 1] is normalised by its own range first
  (``depth = (max - h) / (max - min)``).
- A grey map with several channels and no selector is read as the Rec. 709 luminance of its RGB
  (alpha ignored); name the channel (``FILE:a``) to read alpha.
- Normal maps are linear RGB, rgb = n * 0.5 + 0.5; ``normal_y`` 'gl' = green is +v, 'dx' = flipped.
  The green sign is applied in the shader (``u_green_sign``), so the array is stored as read.
- Albedo is sRGB and decoded to linear here (grey files are replicated, alpha dropped).
- Sizes that differ between the depth and normal maps: a :class:`ViewerWarning`, and the depth map
  is resampled (bilinear, anti-aliased when shrinking) to the normal map's size, so the parallax
  search and the shading read one texel grid. The albedo keeps its own size (it is only ever
  sampled by uv); an albedo of another aspect ratio is warned about as a likely mix-up.
- A missing map is a constant: albedo 0.75 grey, normal (0, 0, 1), depth 0 (a flat surface);
  a missing or unreadable *file* is a :class:`~pipeline.errors.UserError`.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from pipeline.asset.images import image_info, read_image
from pipeline.conventions import NORMAL_Y
from pipeline.errors import UserError

CHANNELS = ("r", "g", "b", "a")
DEFAULT_ALBEDO = 0.75
LUMA_709 = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


class ViewerWarning(UserWarning):
    """A documented fallback was taken (resampled map, generated tangents, odd-looking input)."""


@dataclass(frozen=True)
class MapSpec:
    """A map on the command line: a file and optionally one of its channels.

    Attributes
    ----------
    path : str
    channel : {None, 'r', 'g', 'b', 'a'}
    """

    path: str
    channel: object = None

    @classmethod
    def parse(cls, text: str | MapSpec) -> MapSpec:
        """``'pack.png:a'`` -> MapSpec('pack.png', 'a'); ``'C:/x.png'`` stays a path."""
        if isinstance(text, MapSpec):
            return text
        text = str(text)
        head, sep, tail = text.rpartition(":")
        if sep and head and tail.lower() in CHANNELS:
            return cls(head, tail.lower())
        return cls(text, None)

    def __str__(self):
        return f"{self.path}:{self.channel}" if self.channel else self.path


@dataclass(frozen=True)
class MaterialMaps:
    """The three maps a technique reads.

    Attributes
    ----------
    albedo : (ha, wa, 3) float32
        Linear RGB (decoded from sRGB), row 0 = top.
    normal : (h, w, 3) float32
        Encoded tangent-space normal, rgb = n * 0.5 + 0.5, green per ``normal_y``, row 0 = top.
    depth : (h, w) float32
        [0, 1], white (1) = deepest, row 0 = top; same size as ``normal`` unless that is missing.
    normal_y : {'gl', 'dx'}
    sources : dict
        'albedo' / 'normal' / 'depth' -> where each came from (a file spec or 'constant').
    cone : (h, w) float or None
        Relaxed cone ratios of ``depth`` (UV units per unit depth, ``pipeline.cone``) when the source
        has them (an asset's ``cone.png``); None = bake on first use (:mod:`viewer.conemap`).
    """

    albedo: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    normal_y: str = "gl"
    sources: dict = field(default_factory=dict)
    cone: object = None

    @property
    def green_sign(self) -> float:
        """+1 for 'gl', -1 for 'dx': the shader's ``u_green_sign``."""
        return 1.0 if self.normal_y == "gl" else -1.0


def srgb_to_linear(c: float | np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 decode, encoded [0, 1] -> linear, same shape, float32."""
    c = np.clip(np.asarray(c, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _read(spec, what):
    spec = MapSpec.parse(spec)
    head, sep, tail = spec.path.rpartition(":")
    if spec.channel is None and sep and head and not os.path.exists(spec.path) and os.path.isfile(head):
        raise UserError(f"--{what}: unknown channel {tail!r} after ':': use FILE:r, FILE:g, FILE:b or FILE:a", head)
    pixels = read_image(spec.path, channel=spec.channel)
    if not np.all(np.isfinite(pixels)):
        raise UserError(f"{what} map has NaN or infinite values", spec.path)
    return spec, pixels


def read_grey(spec: str | MapSpec, what: str = "depth") -> tuple[np.ndarray, bool]:
    """One grey channel of a file: the selected channel, the only one, or the RGB luminance.

    Returns
    -------
    (h, w) float32, and whether the file holds float data (EXR, TIFF float)
    """
    spec, pixels = _read(spec, what)
    if pixels.shape[2] == 1 or spec.channel or pixels.shape[2] == 2:
        grey = pixels[:, :, 0]
    else:
        grey = pixels[:, :, :3] @ LUMA_709
    return np.ascontiguousarray(grey, dtype=np.float32), image_info(spec.path).is_float


def read_normal(spec: str | MapSpec) -> np.ndarray:
    """An RGB tangent-space normal map, encoded [0, 1]; checks it looks like one.

    Returns
    -------
    (h, w, 3) float32
    """
    spec = MapSpec.parse(spec)
    if spec.channel:
        raise UserError(f"a normal map needs three channels; drop the ':{spec.channel}' selector", spec.path)
    spec, pixels = _read(spec, "normal")
    return normal_from_pixels(pixels, spec.path, stacklevel=3)


def normal_from_pixels(pixels: np.ndarray, where: str, stacklevel: int = 2) -> np.ndarray:
    """The checks of :func:`read_normal` on decoded pixels (an embedded texture's).

    Parameters
    ----------
    pixels : (h, w, c) float32
    where : str
        Names the image in messages.

    Returns
    -------
    (h, w, 3) float32
    """
    if pixels.shape[2] < 3:
        raise UserError(
            f"has {pixels.shape[2]} channel(s); a tangent-space normal map needs RGB (is this a height or depth map?)",
            where,
        )
    rgb = np.ascontiguousarray(pixels[:, :, :3], dtype=np.float32)
    if float(rgb[:, :, 2].mean()) < 0.55:
        warnings.warn(
            f"{where}: mean blue {rgb[:, :, 2].mean():.2f} is low for a tangent-space "
            "normal map (expected mostly > 0.5: z points out of the surface)",
            ViewerWarning,
            stacklevel=stacklevel,
        )
    return rgb


def read_albedo(spec: str | MapSpec) -> np.ndarray:
    """An sRGB colour image decoded to linear RGB.

    Returns
    -------
    (h, w, 3) float32
    """
    spec, pixels = _read(spec, "albedo")
    return albedo_from_pixels(pixels, grey=bool(spec.channel))


def albedo_from_pixels(pixels: np.ndarray, grey: bool = False) -> np.ndarray:
    """Decoded sRGB pixels ``(h, w, c)`` -> linear RGB ``(h, w, 3)`` float32; grey (one or two
    channels, or ``grey``) replicated from the first channel, alpha dropped."""
    if grey or pixels.shape[2] < 3:
        pixels = np.repeat(pixels[:, :, :1], 3, axis=2)
    return srgb_to_linear(pixels[:, :, :3])


def height_to_depth(height: np.ndarray, is_float: bool = False) -> np.ndarray:
    """White-is-high height -> white-is-deep depth.

    Parameters
    ----------
    height : (h, w) float32
        [0, 1] image values, or any range for float files.
    is_float : bool
        Float data outside [0, 1] is first normalised by its own min and max.

    Returns
    -------
    (h, w) float32 in [0, 1]
    """
    h = np.asarray(height, dtype=np.float32)
    lo, hi = float(h.min()), float(h.max())
    if is_float and (lo < 0.0 or hi > 1.0):
        return ((hi - h) / (hi - lo) if hi > lo else np.zeros_like(h)).astype(np.float32)
    return (1.0 - np.clip(h, 0.0, 1.0)).astype(np.float32)


def resample(pixels: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of ``(h, w[, c])`` to ``shape = (H, W)``, anti-aliased when shrinking."""
    from skimage.transform import resize

    shrink = shape[0] < pixels.shape[0] or shape[1] < pixels.shape[1]
    out = resize(
        pixels, tuple(shape) + pixels.shape[2:], order=1, mode="edge", anti_aliasing=shrink, preserve_range=True
    )
    return out.astype(np.float32)


def _match_sizes(albedo, normal, depth, sources):
    """The size fallback: warn when sizes differ, resample depth to the normal map's size.

    An albedo at another resolution but the same aspect ratio is normal practice (colour is often
    authored larger) and passes silently; another aspect ratio suggests maps of different sets.
    """
    given = {
        k: v.shape[:2]
        for k, v in (("albedo", albedo), ("normal", normal), ("depth", depth))
        if sources[k] != "constant"
    }
    notes = []
    if "normal" in given and "depth" in given and given["normal"] != given["depth"]:
        depth = resample(depth, given["normal"])
        notes.append(f"depth resampled to the normal map's {given['normal'][1]}x{given['normal'][0]}")
    base = given.get("normal", given.get("depth"))
    if (
        "albedo" in given
        and base is not None
        and abs(given["albedo"][1] / given["albedo"][0] - base[1] / base[0]) > 0.01
    ):
        notes.append("the albedo keeps its own size but its aspect ratio differs: are these maps of one set?")
    if notes:
        sizes = ", ".join(f"{k} {s[1]}x{s[0]}" for k, s in given.items())
        warnings.warn(f"map sizes differ ({sizes}); {'; '.join(notes)}", ViewerWarning, stacklevel=3)
    return depth


def load_texture_set(
    albedo: str | MapSpec | None = None,
    normal: str | MapSpec | None = None,
    depth: str | MapSpec | None = None,
    height: str | MapSpec | None = None,
    normal_y: str = "gl",
) -> MaterialMaps:
    """Load a texture set from files (see the module docstring for the rules).

    Parameters
    ----------
    albedo, normal : str or MapSpec, optional
    depth : str or MapSpec, optional
        White = deep.
    height : str or MapSpec, optional
        White = high (exclusive with ``depth``).
    normal_y : {'gl', 'dx'}

    Returns
    -------
    MaterialMaps
    """
    if normal_y not in NORMAL_Y:
        raise UserError(f"--normal-y must be one of {', '.join(NORMAL_Y)}, not {normal_y!r}")
    if depth is not None and height is not None:
        raise UserError("give either a depth map (white = deep) or a height map (white = high), not both")
    if albedo is None and normal is None and depth is None and height is None:
        raise UserError("no maps given: name at least one of --albedo, --normal, --depth, --height")
    sources = {}
    if albedo is not None:
        albedo_px, sources["albedo"] = read_albedo(albedo), str(albedo)
    else:
        albedo_px, sources["albedo"] = np.full((1, 1, 3), srgb_to_linear(DEFAULT_ALBEDO), np.float32), "constant"
    if normal is not None:
        normal_px, sources["normal"] = read_normal(normal), str(normal)
    else:
        normal_px, sources["normal"] = np.array([[[0.5, 0.5, 1.0]]], np.float32), "constant"
    if depth is not None:
        depth_px, _ = read_grey(depth, "depth")
        depth_px = np.clip(depth_px, 0.0, 1.0)
        sources["depth"] = str(depth)
    elif height is not None:
        grey, is_float = read_grey(height, "height")
        depth_px, sources["depth"] = height_to_depth(grey, is_float), f"1 - height({height})"
    else:
        depth_px, sources["depth"] = np.zeros((1, 1), np.float32), "constant"

    depth_px = _match_sizes(albedo_px, normal_px, depth_px, sources)
    return MaterialMaps(albedo_px, normal_px, np.ascontiguousarray(depth_px, dtype=np.float32), normal_y, sources)
