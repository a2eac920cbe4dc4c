"""The compiled kernel of :func:`pipeline.asset.png_decode.decode_png`: the PNG row filters AVERAGE and
PAETH, whose bytes depend on the reconstructed byte to their left (numba; imported only when a file
uses them, compiled once and cached next to this file, ``__pycache__``).
"""

import numpy as np

from pipeline.geometry.jit import numba


@numba.njit(cache=True, nogil=True, boundscheck=False)
def unfilter_average_paeth(block: np.ndarray, above: np.ndarray, out: np.ndarray, kind: int, bpp: int) -> None:
    """Undo filter ``kind`` (3 = AVERAGE, 4 = PAETH; PNG spec section 9) on rows that all use it.

    Parameters
    ----------
    block : (n, rowbytes) uint8
        The filtered bytes of ``n`` consecutive rows (filter type bytes removed).
    above : (rowbytes,) uint8
        The reconstructed row above the first (zeros for the image's first row).
    out : (n, rowbytes) uint8
        Written: the reconstructed rows.
    kind : {3, 4}
    bpp : int
        Bytes per complete pixel (at least 1).
    """
    n, m = block.shape
    for y in range(n):
        for x in range(m):
            a = np.int32(out[y, x - bpp]) if x >= bpp else np.int32(0)
            b = np.int32(above[x]) if y == 0 else np.int32(out[y - 1, x])
            if kind == 3:
                predict = (a + b) >> 1
            else:
                if x >= bpp:
                    c = np.int32(above[x - bpp]) if y == 0 else np.int32(out[y - 1, x - bpp])
                else:
                    c = np.int32(0)
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                predict = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            out[y, x] = np.uint8((np.int32(block[y, x]) + predict) & 0xFF)
