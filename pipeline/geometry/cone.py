"""Relaxed cone step maps (Policarpo and Oliveira, "Relaxed Cone Stepping for Relief Mapping",
GPU Gems 3, ch. 18), baked exactly from a depth map on the CPU.

Contract: the depth map is a field of texel columns (texel (r, c) of an ``(H, W)`` map is solid for
z in [depth[r, c], 1], nearest sampling; z = normalised depth, 0 = highest). The relaxed cone of a
texel has its apex at the texel centre's surface point and is the widest one that no ray starting on
its axis above the apex leaves the height field inside: a ray leaves only through the side from a
texel ``a`` into a deeper 4-neighbour, so

    ratio(s) = min(max_ratio, min over descending sides of texels a with depth[a] < depth[s] and the
               centre of s on a's side of dist_uv(centre of s, side) / (depth[s] - depth[a])).

Units: UV units of horizontal travel per unit of normalised depth (a texel is 1/W by 1/H; the ratio
does not depend on ``height_scale_uv``); every ratio is at least half a texel per unit depth. Row 0
is v = 1, as in ``depth.png``. Sample the cone map at LOD 0, NEAREST.

Encoding (``cone.png``, written by :mod:`pipeline.asset.cone_png`): ``e = sqrt(ratio)`` on the
16-bit grid, rounded down, so the decoded ``e * e`` is never wider than the baked cone.

The kernel (a branch-and-bound search per texel over a pyramid of the shallowest descending side
per direction, one walk for each 4 texels of a row, compiled with Cython (``_cone.pyx``; the numba
``cone_kernel.py`` where the extension is not built), rows spread over threads),
its proof of exactness, the shader loop and measurements are in ``docs/CONE.md``.
"""

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: the largest ratio the 16-bit sqrt encoding stores (UV units per unit depth)
CONE_RATIO_MAX = 1.0

_NONE = np.float32(4.0)  # side depth meaning "no descending side here": deeper than any texel
_PLUS_C, _MINUS_C, _PLUS_R, _MINUS_R = 1, 2, 4, 8  # side bits of descending_sides
_BAND_ROWS = 16  # rows one thread bakes in order (each texel starts from its neighbours' answers)
_PRUNE_SLACK = 1.0 + 1e-9  # a block is dropped only when its bound beats the best by more than rounding
# the compiled kernel's float32 bounds hold for texel coordinates exact in float32 and squared
# limits far above float32's underflow (_cone_simd.h)
_SIDE_MAX = 1 << 22
_RATIO_MIN = 2.0**-20


def _check_depth(depth):
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape[0] < 1 or depth.shape[1] < 1:
        raise ValueError(f"depth must be a 2-D (H, W) array, not shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating) and not np.issubdtype(depth.dtype, np.integer):
        raise ValueError(f"depth must be a float array, not {depth.dtype}")
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    if not np.all(np.isfinite(depth)) or depth.min() < 0.0 or depth.max() > 1.0:
        raise ValueError("depth must be finite and in [0, 1] (0 = highest, 1 = deepest)")
    return depth


def descending_sides(depth: np.ndarray, tile: bool = True) -> np.ndarray:
    """Which sides of each texel column descend (the 4-neighbour across the side is deeper).

    Parameters
    ----------
    depth : (H, W) float32
        Normalised depth, 0 = highest, 1 = deepest; row 0 is v = 1.
    tile : bool
        Neighbours across the map's border wrap (True) or are the edge texel itself (False: no side
        on the border descends).

    Returns
    -------
    sides : (H, W) uint8
        Bit mask: 1 = the +column side (towards +u), 2 = -column (-u), 4 = +row (-v),
        8 = -row (+v), set where the neighbour across that side is strictly deeper. A ray leaves
        the height field only through such a side, from this texel's column into the neighbour's.
    """
    if tile:
        neighbours = (
            np.roll(depth, -1, axis=1),
            np.roll(depth, 1, axis=1),
            np.roll(depth, -1, axis=0),
            np.roll(depth, 1, axis=0),
        )
    else:
        p = np.pad(depth, 1, mode="edge")
        neighbours = (p[1:-1, 2:], p[1:-1, :-2], p[2:, 1:-1], p[:-2, 1:-1])
    sides = np.zeros(depth.shape, dtype=np.uint8)
    for bit, nb in zip((_PLUS_C, _MINUS_C, _PLUS_R, _MINUS_R), neighbours):
        sides |= np.where(nb > depth, bit, 0).astype(np.uint8)
    return sides


def _side_pyramid(depth, sides):
    """Per 2**l x 2**l block (l = 1 .. top) and direction (+c, -c, +r, -r), the shallowest depth of a
    texel in the block with a descending side that way (``_NONE``: none).

    Returns
    -------
    pyramid : (n,) float32
        Levels 1 .. top one after another, each ``(ceil(H / 2**l), ceil(W / 2**l), 4)`` C-order.
    offsets, rows, cols : (top + 1,) int64
        Where level l starts in ``pyramid`` and its block counts (level 0: the texels, not stored).
    """
    h, w = depth.shape
    top = max(1, math.ceil(math.log2(max(h, w))))
    offsets, rows, cols = [0], [h], [w]
    planes = []
    for bit in (_PLUS_C, _MINUS_C, _PLUS_R, _MINUS_R):
        a = np.where(sides & bit, depth, _NONE)
        levels = []
        for _ in range(top):
            if a.shape[0] % 2 or a.shape[1] % 2:
                a = np.pad(a, ((0, a.shape[0] % 2), (0, a.shape[1] % 2)), constant_values=_NONE)
            a = np.minimum(np.minimum(a[0::2, 0::2], a[0::2, 1::2]), np.minimum(a[1::2, 0::2], a[1::2, 1::2]))
            levels.append(a)
        planes.append(levels)
    pieces, start = [], 0
    for level in range(top):
        # (blocks, blocks, 4): a block's four directions share a cache line
        stacked = np.stack([planes[d][level] for d in range(4)], axis=-1)
        offsets.append(start)
        rows.append(stacked.shape[0])
        cols.append(stacked.shape[1])
        pieces.append(stacked.ravel())
        start += stacked.size
    return (np.concatenate(pieces), np.array(offsets, np.int64), np.array(rows, np.int64), np.array(cols, np.int64))


def _distance_tables(h, w):
    """Squared UV distances from a texel centre to the column sides (``c_across`` by |dc|, ``c_along``
    by |dr|) and row sides (``r_across`` by |dr|, ``r_along`` by |dc|) of a texel |dr| rows and |dc|
    columns away, for offsets within two periods (float64: the exact minimum is taken over these)."""
    a_r = np.arange(2 * h + 2, dtype=np.float64)
    a_c = np.arange(2 * w + 2, dtype=np.float64)
    # a +-column side is |dc| + 1/2 columns across and max(|dr| - 1/2, 0) rows along; rows alike
    return (
        ((a_c + 0.5) / w) ** 2,
        (np.maximum(a_r - 0.5, 0.0) / h) ** 2,
        ((a_r + 0.5) / h) ** 2,
        (np.maximum(a_c - 0.5, 0.0) / w) ** 2,
    )


def _kernel():
    """The compiled band kernel: the Cython extension ``pipeline.geometry._cone`` (built at install),
    else the numba kernel ``cone_kernel`` it was ported from (the same ratios to the bit). Imported
    here so that importing this module stays cheap, and numba only where the extension is not built."""
    try:
        from pipeline.geometry._cone import band
    except ImportError:
        pass
    else:
        return band
    try:
        from pipeline.geometry.cone_kernel import band
    except ImportError as exc:  # numba is a declared dependency; the hint is for a broken environment
        raise ImportError(f"the cone map bake needs numba (pip install numba) or the built extension: {exc}") from exc
    return band


def _threads():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # (not on every platform)
        return max(1, os.cpu_count() or 1)


def relaxed_cone_map(depth: np.ndarray, *, tile: bool = True, max_ratio: float = CONE_RATIO_MAX) -> np.ndarray:
    """Bake the relaxed cone map of a depth map.

    Parameters
    ----------
    depth : (H, W) float
        Normalised depth in [0, 1], white (1) = deepest (``depth.png``); row 0 is v = 1. Converted to
        float32 first.
    tile : bool
        True: the map repeats (rays leaving one side re-enter the other, sides wrap). False: the
        map is alone (clamp): only sides between texels of the map count; what lies outside
        [0, 1]^2 is not part of the height field.
    max_ratio : float
        Cap on the ratio, in [2**-20, 1] (the sqrt encoding stores at most 1). H and W must be under
        2**22.

    Returns
    -------
    cone : (H, W) float32
        Relaxed cone ratio per texel, UV units of horizontal distance per unit of normalised depth,
        in [min(max_ratio, 0.5 / max(H, W)), max_ratio]; exact for the texel-column height field of
        the module docstring (the minimum is taken in float64 and rounded once). Same row order as
        ``depth``.
    """
    depth = _check_depth(depth)
    if not (_RATIO_MIN <= float(max_ratio) <= CONE_RATIO_MAX):
        raise ValueError(f"max_ratio must be in [2**-20, {CONE_RATIO_MAX}], not {max_ratio}")
    h, w = depth.shape
    if max(h, w) >= _SIDE_MAX:
        raise ValueError(f"a cone map is at most {_SIDE_MAX - 1} texels a side, not {h} x {w}")
    sides = descending_sides(depth, bool(tile))
    pyramid, offsets, rows, cols = _side_pyramid(depth, sides)
    tables = _distance_tables(h, w)
    band = _kernel()
    out = np.empty((h, w), np.float64)
    starts = range(0, h, _BAND_ROWS)

    def run(r0):
        band(
            depth,
            sides,
            pyramid,
            offsets,
            rows,
            cols,
            bool(tile),
            float(max_ratio),
            _PRUNE_SLACK,
            r0,
            min(h, r0 + _BAND_ROWS),
            *tables,
            out,
        )

    threads = min(_threads(), len(starts))
    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(run, starts))  # (list: re-raises a band's error)
    else:
        for r0 in starts:
            run(r0)
    return out.astype(np.float32)


def encode_cone_codes(cone: np.ndarray) -> np.ndarray:
    """Cone ratios -> the stored 16-bit codes ``k = floor(sqrt(ratio) * 65535)``.

    Parameters
    ----------
    cone : (H, W) float
        Ratios in [0, 1] (UV units per unit depth), e.g. from :func:`relaxed_cone_map`.

    Returns
    -------
    codes : (H, W) uint16
        The largest k with ``(k / 65535) ** 2 <= ratio`` in float64 (rounded down, so a decoded
        cone is never wider than the baked one): ``cone.png``'s pixels.
    """
    c = np.asarray(cone, dtype=np.float64)
    lo, hi = (float(c.min()), float(c.max())) if c.size else (0.0, 0.0)
    if not (0.0 <= lo and hi <= CONE_RATIO_MAX):  # (NaN fails both)
        raise ValueError(f"cone ratios must be finite and in [0, {CONE_RATIO_MAX}]")
    # in place over one float64 buffer: the map is 32 MB at 2048²
    k = np.sqrt(c)
    k *= 65535.0
    np.floor(k, out=k)
    back = k / 65535.0
    back *= back
    k -= back > c  # (rounding in the product could have gone up)
    return k.astype(np.uint16)


def encode_cone(cone: np.ndarray) -> np.ndarray:
    """Cone ratios (as :func:`encode_cone_codes` takes them) -> the stored texture value
    ``e = sqrt(ratio)`` on the 16-bit grid: (H, W) float64 ``floor(sqrt(ratio) * 65535) / 65535``
    in [0, 1], the codes over 65535, exactly representable in a 16-bit PNG, with
    ``decode_cone(encoded) <= ratio``."""
    return encode_cone_codes(cone) / 65535.0


def decode_cone(encoded: np.ndarray) -> np.ndarray:
    """Stored texture value (normalised [0, 1]) -> cone ratio: ``ratio = e * e`` (float64)."""
    e = np.asarray(encoded, dtype=np.float64)
    return e * e
