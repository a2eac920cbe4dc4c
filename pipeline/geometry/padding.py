"""Edge padding (dilation) of baked maps: fill texels near charts from the nearest source texel."""

import numpy as np

ROWS_PER_PASS = 1024  # rows of the index maps turned into distances at a time (memory bound)


def nearest_source(source, padding, fill):
    """For every texel to fill, the flat index of its nearest source texel.

    One Euclidean feature transform (scipy) of the source texels gives every texel its nearest
    source; the texels to fill are those within ``padding`` of a covered texel. Covered texels are
    the sources and the misses, so "within ``padding`` of a covered texel" is "within ``padding``
    of a source" (read off the same transform) or "within ``padding`` of a miss" (a distance
    transform of the misses' bounding box grown by ``padding``, only when there are misses).

    Parameters
    ----------
    source : (H, W) bool
        Texels whose values are valid (covered and hit).
    padding : int
        Fill texels within this Euclidean distance (texels) of ``fill``'s covered texels.
    fill : (H, W) bool
        Covered texels (the chart interiors); texels within ``padding`` of them are filled, and
        covered texels that are not sources (ray misses) are filled too.

    Returns
    -------
    target : (k,) int64
        Flat indices of the texels to fill, ascending.
    nearest : (k,) int64
        Flat index of the nearest source texel for each (scipy's feature transform decides ties).
    """
    from scipy import ndimage

    h, w = source.shape
    empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if not source.any():
        return empty
    band = fill & ~source  # misses: always filled
    if padding > 0 and band.any():
        band |= _near(band, padding, ndimage)
    ir, ic = ndimage.distance_transform_edt(~source, return_distances=False, return_indices=True)
    if padding > 0:
        cols = np.arange(w, dtype=np.int32)
        for r0 in range(0, h, ROWS_PER_PASS):
            r1 = min(h, r0 + ROWS_PER_PASS)
            dr = ir[r0:r1] - np.arange(r0, r1, dtype=np.int32)[:, None]
            dc = ic[r0:r1] - cols
            band[r0:r1] |= (dr * dr + dc * dc) <= padding * padding
    band &= ~source
    target = np.flatnonzero(band)
    if len(target) == 0:
        return empty
    nearest = ir.reshape(-1)[target].astype(np.int64) * w + ic.reshape(-1)[target]
    return target, nearest


def _near(mask, padding, ndimage):
    """Texels within ``padding`` (Euclidean) of a ``mask`` texel, from a transform of its bounding box."""
    h, w = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    r0, r1 = max(0, rows[0] - padding), min(h, rows[-1] + padding + 1)
    c0, c1 = max(0, cols[0] - padding), min(w, cols[-1] + padding + 1)
    out = np.zeros_like(mask)
    out[r0:r1, c0:c1] = ndimage.distance_transform_edt(~mask[r0:r1, c0:c1]) <= padding
    return out


def pad(image, target, nearest):
    """Copy ``image``'s values from ``nearest`` into ``target`` (flat indices), in place.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
    target, nearest : (k,) int64
        From :func:`nearest_source`.
    """
    flat = image.reshape(image.shape[0] * image.shape[1], -1)
    flat[target] = flat[nearest]
    return image
