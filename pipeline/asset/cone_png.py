"""``cone.png``: a relaxed cone map (:mod:`pipeline.geometry.cone`) as a 16-bit grey PNG.

The stored value is ``e = sqrt(ratio)`` on the 16-bit grid, rounded down
(:func:`pipeline.geometry.cone.encode_cone_codes`), row 0 = v = 1; a shader decodes ``ratio = e * e``.
"""

from __future__ import annotations

import os

import numpy as np

from pipeline.asset.images import read_image, write_png_rows
from pipeline.geometry.cone import decode_cone, encode_cone_codes


def write_cone_png(path: str | os.PathLike, cone: np.ndarray) -> str:
    """Write cone ratios as ``cone.png``.

    Parameters
    ----------
    path : str or os.PathLike
        The PNG to write.
    cone : (H, W) float
        Ratios in [0, 1], UV units per unit of normalised depth; row 0 = v = 1.

    Returns
    -------
    path
        The path written (through :func:`pipeline.asset.images.write_png_rows`, the bake's own
        encoder: no OpenImageIO on the cone stage's path).
    """
    q = encode_cone_codes(cone)
    h, w = q.shape
    write_png_rows(path, h, w, 1, 16, lambda r0, r1: q[r0:r1])
    return os.fspath(path)


def read_cone_png(path: str | os.PathLike) -> np.ndarray:
    """Read a ``cone.png`` back to ratios.

    Returns
    -------
    cone : (H, W) float64
        ``e * e`` of the first channel's 16-bit values ``e``; row 0 = v = 1.
    """
    e = read_image(path, channel=0)[:, :, 0].astype(np.float64)
    return decode_cone(np.rint(e * 65535.0) / 65535.0)
