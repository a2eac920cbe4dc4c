"""The compiled kernels of :mod:`pipeline.geometry.padding` (numba): SciPy's exact Euclidean feature
transform, line for line, split so that threads share it.

``scipy.ndimage.distance_transform_edt(~source, return_indices=True)`` (``ni_morphology.c``,
``_ComputeFT`` / ``_VoronoiFT``; Maurer, Qi & Raghavan, IEEE PAMI 25, 2003) runs two passes:

1. down every column, each texel takes the nearest source in its column (ties: the lower row);
2. along every row, the Voronoi diagram of those column features (a lower envelope of parabolas)
   gives each texel its nearest source (ties: the site met first, the lower column).

Every quantity is an integer below 2**53 (squared texel distances times texel distances for maps up
to 2**17 texels a side), so SciPy's float64 arithmetic is exact and the int64 arithmetic here makes
the very same decisions: the features are identical, ties included (tests/test_padding.py checks it
against SciPy). Pass 1 is done as two sweeps over whole rows (cache-friendly) on a block of columns,
pass 2 per row; a block's output depends on its own inputs only, so the thread count never shows.

Imported only when a map is padded; compiled once and cached next to this file (``__pycache__``).
"""

import numba
import numpy as np

njit = numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False, error_model="numpy")


@njit
def column_features(source, feat, c0, c1):
    """Pass 1 on columns ``c0 <= c < c1``: ``feat[r, c]`` = row of the nearest ``source`` texel in
    column ``c`` (ties to the lower row), -1 where the column has none.

    source : (H, W) bool; feat : (H, W) int32, written.
    """
    h = source.shape[0]
    # downwards: the last source at or above each texel
    for c in range(c0, c1):
        feat[0, c] = 0 if source[0, c] else -1
    for r in range(1, h):
        for c in range(c0, c1):
            feat[r, c] = r if source[r, c] else feat[r - 1, c]
    # upwards: the first source at or below, where it is strictly nearer than the one above
    below = np.full(c1 - c0, -1, np.int64)
    for r in range(h - 1, -1, -1):
        for c in range(c0, c1):
            if source[r, c]:
                below[c - c0] = r
            else:
                b = below[c - c0]
                if b >= 0:
                    a = feat[r, c]
                    if a < 0 or b - r < r - a:
                        feat[r, c] = b


@njit
def row_features(feat, r0, r1, near, fill, p2):
    """Pass 2 on rows ``r0 <= r < r1``: the nearest source of every texel, as SciPy's _VoronoiFT.

    feat : (H, W) int32
        Column features from :func:`column_features` (row of the column's nearest source, or -1).
    near : (H, W) int32, written
        Flat index ``row * W + col`` of the nearest source (may be ``feat`` itself: each row is
        read whole before it is written).
    fill : (H, W) bool
        Or-ed with "the nearest source is within sqrt(p2) texels" (p2 < 0: left alone).
    """
    w = feat.shape[1]
    g = np.empty(w, np.int64)
    fr = np.empty(w, np.int64)
    for r in range(r0, r1):
        for i in range(w):
            fr[i] = feat[r, i]
        # the sites still on the lower envelope, in column order
        top = -1
        for i in range(w):
            if fr[i] < 0:
                continue
            wr = (fr[i] - r) * (fr[i] - r)
            while top >= 1:
                i1, i2 = g[top], g[top - 1]
                a = i1 - i2
                b = i - i1
                c = a + b
                u = (fr[i2] - r) * (fr[i2] - r)
                v = (fr[i1] - r) * (fr[i1] - r)
                if c * v - b * u - a * wr - a * b * c <= 0:
                    break
                top -= 1
            top += 1
            g[top] = i
        if top < 0:  # no source in any column: SciPy leaves -1 (only for an empty source)
            for i in range(w):
                near[r, i] = -1
            continue
        k = 0
        for i in range(w):
            s = g[k]
            d1 = (fr[s] - r) * (fr[s] - r) + (s - i) * (s - i)
            while k < top:
                s2 = g[k + 1]
                d2 = (fr[s2] - r) * (fr[s2] - r) + (s2 - i) * (s2 - i)
                if d1 <= d2:
                    break
                d1 = d2
                k += 1
            s = g[k]
            near[r, i] = fr[s] * w + s
            if p2 >= 0 and d1 <= p2:
                fill[r, i] = True
