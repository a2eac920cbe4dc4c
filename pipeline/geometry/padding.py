"""Edge padding (dilation) of baked maps: fill texels near charts from the nearest source texel.

The nearest source is SciPy's exact Euclidean feature transform (``distance_transform_edt`` with
``return_indices=True``), computed by a compiled port of it (``column_features`` / ``row_features`` of
:mod:`pipeline.geometry._kernels`, Cython) that makes the same decisions, ties included, in about a
quarter of the CPU time and on every core (SciPy's own where the extension was not built).
"""

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

COLUMN_BLOCK = 256  # columns per task of the column pass (whole-row sweeps over a block stay in cache)
ROW_BLOCK = 64  # rows per task of the row pass


def _kernels():
    """The compiled kernels, or None where the extension was not built: then SciPy's own
    transform gives the same features."""
    try:
        from pipeline.geometry import _kernels
    except ImportError:
        return None
    return _kernels


def _scipy_transform(source, fill, p2):
    from scipy import ndimage

    h, w = source.shape
    if not source.any():
        return np.full((h, w), -1, dtype=np.int32)
    ir, ic = ndimage.distance_transform_edt(~source, return_distances=False, return_indices=True)
    if p2 >= 0:
        rows = np.arange(h, dtype=np.int64)[:, None]
        fill |= (ir - rows) ** 2 + (ic - np.arange(w, dtype=np.int64)) ** 2 <= p2
    return (ir * w + ic).astype(np.int32)


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def feature_transform(
    source: np.ndarray, fill: np.ndarray | None = None, radius: int = -1, threads: int | None = None
) -> np.ndarray:
    """The nearest ``source`` texel of every texel, as SciPy's feature transform finds it.

    Parameters
    ----------
    source : (H, W) bool
    fill : (H, W) bool, optional
        Or-ed in place with "the nearest source is within ``radius`` texels" (Euclidean).
    radius : int
        For ``fill``; negative: ``fill`` is left alone.
    threads : int, optional
        Default: the cores this process may run on. The result never depends on it.

    Returns
    -------
    nearest : (H, W) int32
        Flat index ``row * W + col`` of the nearest source: ``ir * W + ic`` for SciPy's
        ``ir, ic = distance_transform_edt(~source, return_distances=False, return_indices=True)``.
        -1 everywhere when ``source`` has no texel.
    """
    kernel = _kernels()
    source = np.ascontiguousarray(source, dtype=bool)
    h, w = source.shape
    if h * w >= 1 << 31:
        raise ValueError(f"a {h} x {w} map is too large for int32 texel indices")
    if fill is None:
        fill, radius = np.zeros((1, 1), bool), -1
    p2 = radius * radius if radius >= 0 else -1
    if kernel is None:
        return _scipy_transform(source, fill, p2)
    near = np.empty((h, w), dtype=np.int32)  # column features first, then overwritten row by row
    threads = threads or _default_threads()
    col_jobs = [(c, min(w, c + COLUMN_BLOCK)) for c in range(0, w, COLUMN_BLOCK)]
    row_jobs = [(r, min(h, r + ROW_BLOCK)) for r in range(0, h, ROW_BLOCK)]
    if threads > 1 and h * w > 1 << 16:
        with ThreadPoolExecutor(threads) as pool:  # the kernels release the GIL
            list(pool.map(lambda j: kernel.column_features(source, near, *j), col_jobs))
            list(pool.map(lambda j: kernel.row_features(near, j[0], j[1], near, fill, p2), row_jobs))
    else:
        for c0, c1 in col_jobs:
            kernel.column_features(source, near, c0, c1)
        for r0, r1 in row_jobs:
            kernel.row_features(near, r0, r1, near, fill, p2)
    return near


def nearest_source(
    source: np.ndarray, padding: int, fill: np.ndarray, threads: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For every texel to fill, the flat index of its nearest source texel.

    One Euclidean feature transform of the source texels gives every texel its nearest source;
    the texels to fill are those within ``padding`` of a covered texel. Covered texels are the
    sources and the misses, so "within ``padding`` of a covered texel" is "within ``padding`` of a
    source" (read off the same transform) or "within ``padding`` of a miss" (a transform of the
    misses' bounding box grown by ``padding``, only when there are misses).

    Parameters
    ----------
    source : (H, W) bool
        Texels whose values are valid (covered and hit).
    padding : int
        Fill texels within this Euclidean distance (texels) of ``fill``'s covered texels.
    fill : (H, W) bool
        Covered texels (the chart interiors); texels within ``padding`` of them are filled, and
        covered texels that are not sources (ray misses) are filled too.
    threads : int, optional
        Default: the cores this process may run on. The result never depends on it.

    Returns
    -------
    target : (k,) int32
        Flat indices of the texels to fill, ascending (int32: half the memory of int64 on big maps).
    nearest : (k,) int32
        Flat index of the nearest source texel for each (SciPy's feature transform's, ties included).
    """
    h, w = source.shape
    empty = np.zeros(0, np.int32), np.zeros(0, np.int32)
    if not source.any():
        return empty
    band = fill & ~source  # misses: always filled
    if padding > 0 and band.any():
        _near_misses(band, padding, threads)
    near = feature_transform(source, band, padding if padding > 0 else -1, threads)
    band &= ~source
    target = np.flatnonzero(band).astype(np.int32)
    if len(target) == 0:
        return empty
    return target, near.reshape(-1)[target]


def _near_misses(band, padding, threads):
    """Or into ``band`` (in place) the texels within ``padding`` of a ``band`` texel, from a
    transform of its bounding box grown by ``padding``."""
    h, w = band.shape
    rows = np.flatnonzero(band.any(axis=1))
    cols = np.flatnonzero(band.any(axis=0))
    r0, r1 = max(0, rows[0] - padding), min(h, rows[-1] + padding + 1)
    c0, c1 = max(0, cols[0] - padding), min(w, cols[-1] + padding + 1)
    crop = np.ascontiguousarray(band[r0:r1, c0:c1])
    grown = crop.copy()
    feature_transform(crop, grown, padding, threads)
    band[r0:r1, c0:c1] = grown


def pad(image: np.ndarray, target: np.ndarray, nearest: np.ndarray) -> np.ndarray:
    """Copy ``image``'s values from ``nearest`` into ``target`` (flat indices), in place.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
    target, nearest : (k,) int
        From :func:`nearest_source`.
    """
    flat = image.reshape(image.shape[0] * image.shape[1], -1)
    flat[target] = flat[nearest]
    return image
