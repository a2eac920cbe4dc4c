"""The compiled sample loop of :func:`pipeline.geometry.raster.rasterize` (numba): every span's samples,
their barycentrics and the owner of each sample, in one pass, with the numpy path's float32
arithmetic and its rule for samples several triangles cover (the one the sample is most inside,
then the lower face), so the output is the same to the bit (tests/test_raster_kernel.py).

Imported only by the bake's tiles; compiled once and cached next to this file (``__pycache__``).
"""

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False, error_model="numpy")
def fill_spans(span_face, span_y, xl, n, a1, a2, c1, c2, r0, width, owner, bary):
    """Write the samples of every span into the dense tile.

    span_face, span_y, xl, n : (s,) int64 — face, row, first column and sample count of each span
    a1, a2, c1, c2 : (s,) float32 — b_i = c_i + a_i * x along the span's row (i = 1, 2)
    r0 : int — the tile's first row; width : int — samples per row
    owner : ((r1 - r0) * width,) int64, -1 where free (updated); bary : (same, 3) float32 (updated)
    """
    one = np.float32(1.0)
    for s in range(len(n)):
        f = span_face[s]
        base = (span_y[s] - r0) * width
        for k in range(n[s]):
            x = xl[s] + k
            xf = np.float32(x)
            b1 = c1[s] + a1[s] * xf
            b2 = c2[s] + a2[s] * xf
            b0 = (one - b1) - b2
            i = base + x
            g = owner[i]
            if g >= 0:
                score = min(b0, min(b1, b2))
                held = min(bary[i, 0], min(bary[i, 1], bary[i, 2]))
                if not (score > held or (score == held and f < g)):
                    continue
            owner[i] = f
            bary[i, 0] = b0
            bary[i, 1] = b1
            bary[i, 2] = b2
