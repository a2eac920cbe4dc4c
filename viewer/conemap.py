"""The cone map the ``cone`` technique reads: an asset's ``cone.png``, or baked from the depth map.

What the shader gets (``shaders/parallax.glsl``, ``USE_CONE``) is one RG float texture, bilinear,
no mipmaps, read at LOD 0: R = depth (white = deep), G = ``e = sqrt(ratio)``, the value
``cone.png`` stores (``pipeline.geometry.cone.encode_cone``; the shader decodes ``ratio = e * e``),
min-filtered over 3 x 3 texels (:func:`cone_texture_pixels`), so that the bilinear blend at any
point is at most the ``e`` of the texel under it: the cone is never wider than the baked one,
while the depth is the bilinear surface the other techniques show. Ratios are UV units of
horizontal distance per unit of normalised depth, one per depth texel, row 0 = v = 1.

Sources, in order:

1. the asset's ``cone.png`` (manifest ``files["cone"]``, 16-bit grey), read by
   :func:`pipeline.asset.cone_png.read_cone_png`, when its size is the depth map's (else it is ignored with a
   :class:`~viewer.maps.ViewerWarning` and the map is baked from the depth the viewer shows);
2. otherwise :func:`pipeline.geometry.cone.relaxed_cone_map` of the depth map (``tile`` = the scene repeats),
   cached in memory for the process and on disk as a ``cone.png`` under
   ``$PARALLAX_CACHE_DIR/cone/<key>.png`` (default ``$XDG_CACHE_HOME/parallax``, else
   ``~/.cache/parallax``), ``key`` = sha256 of the
   depth's float32 bytes, its shape and the tile flag. ``PARALLAX_CONE_CACHE=0`` turns the disk
   cache off; a cache that cannot be written is skipped silently (it is only a cache).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import UserError
from viewer.maps import ViewerWarning

if TYPE_CHECKING:
    from viewer.maps import MaterialMaps

_MEMORY = {}


def cache_dir() -> str | None:
    """Folder of the on-disk cone cache, or None when it is off."""
    if os.environ.get("PARALLAX_CONE_CACHE", "1") == "0":
        return None
    root = os.environ.get("PARALLAX_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "parallax"
    )
    return os.path.join(root, "cone")


def depth_key(depth: np.ndarray, tile: bool) -> str:
    """sha256 hex digest naming a depth map's cone map: float32 bytes, shape and the tile flag."""
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    digest = hashlib.sha256()
    digest.update(f"cone tile={bool(tile)} shape={depth.shape[0]}x{depth.shape[1]};".encode())
    digest.update(depth.tobytes())
    return digest.hexdigest()


def baked_cone_values(depth: np.ndarray, tile: bool = True) -> np.ndarray:
    """Stored cone values ``e = sqrt(ratio)`` of a depth map, baked once and cached.

    Parameters
    ----------
    depth : (h, w) float32
        [0, 1], white = deep, row 0 = top.
    tile : bool
        The map repeats (texture sets on the plane) or stands alone (clamped asset atlases).

    Returns
    -------
    (h, w) float32
        ``encode_cone(relaxed_cone_map(depth, tile=tile))``: the 16-bit grid values in [0, 1].
    """
    from pipeline.asset.cone_png import read_cone_png, write_cone_png
    from pipeline.geometry.cone import encode_cone, relaxed_cone_map

    key = depth_key(depth, tile)
    if key in _MEMORY:
        return _MEMORY[key]
    folder = cache_dir()
    path = os.path.join(folder, key + ".png") if folder else None
    values = None
    if path and os.path.isfile(path):
        try:
            ratios = read_cone_png(path)
            if ratios.shape == np.shape(depth):
                values = np.sqrt(ratios).astype(np.float32)
        except (OSError, ValueError, UserError):  # a damaged cache file: bake again (it is only a cache)
            values = None
    if values is None:
        ratios = relaxed_cone_map(np.asarray(depth, dtype=np.float32), tile=bool(tile))
        values = encode_cone(ratios).astype(np.float32)
        if path:
            try:
                os.makedirs(folder, exist_ok=True)
                write_cone_png(path, ratios)  # atomic: a reader never sees half a file
            except OSError:
                pass
    _MEMORY[key] = values
    return values


def cone_values(maps: MaterialMaps, tile: bool = True) -> np.ndarray:
    """The G channel of the cone texture for a scene's maps: the asset's cone map, else baked.

    Parameters
    ----------
    maps : viewer.maps.MaterialMaps
        ``maps.cone`` (ratios, or None) and ``maps.depth``.
    tile : bool
        For a baked map.

    Returns
    -------
    (h, w) float32
        ``e = sqrt(ratio)``, the depth map's size.
    """
    if maps.cone is not None:
        if maps.cone.shape == maps.depth.shape:
            return np.sqrt(np.clip(maps.cone, 0.0, 1.0)).astype(np.float32)
        warnings.warn(
            f"cone map {maps.cone.shape[1]}x{maps.cone.shape[0]} does not match the depth map "
            f"{maps.depth.shape[1]}x{maps.depth.shape[0]}; baking one from the depth map",
            ViewerWarning,
            stacklevel=2,
        )
    return baked_cone_values(maps.depth, tile)


def cone_texture_pixels(maps: MaterialMaps, tile: bool = True) -> np.ndarray:
    """(h, w, 2) float32: R = depth, G = e min-filtered over 3 x 3 texels; row 0 = top (the renderer
    flips rows on upload)."""
    from scipy.ndimage import minimum_filter

    e = minimum_filter(cone_values(maps, tile), size=3, mode="wrap" if tile else "nearest")
    return np.ascontiguousarray(np.stack([maps.depth.astype(np.float32), e], axis=-1))
