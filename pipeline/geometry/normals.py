"""Face and vertex normals of triangle meshes, and position welding: pure numpy kernels, with
compiled twins for the passes a million-face high-poly spends most on (face cross products, the
welding of equal positions and the normals' sums; :mod:`pipeline.geometry._kernels`, the same values
to the bit, tests/test_geometry_kernels.py).

Counter-clockwise faces have outward normals. Vertex normals are sums of face normals over the
faces around a vertex, weighted by face area (the face cross product's length is twice the area)
or by the corner angle, then normalised; a vertex whose sum vanishes gets +Z (never NaN).
"""

from typing import Literal

import numpy as np


def _kernels():
    """The compiled twins, or None where the extension was not built."""
    try:
        from pipeline.geometry import _kernels
    except ImportError:
        return None
    return _kernels


def face_cross(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(p1 - p0) x (p2 - p0)`` per face, along the counter-clockwise normal.

    Same values as ``numpy.cross``, several times faster on big meshes.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    faces : (m, 3) int
        Triangle vertex indices.

    Returns
    -------
    (m, 3) float64
        Length twice the face area (object units squared).
    """
    positions = np.asarray(positions, dtype=np.float64)
    kernel = _kernels()
    if kernel is not None:
        out = np.empty((len(faces), 3), dtype=np.float64)
        kernel.face_cross(positions, np.asarray(faces, dtype=np.int64), out)
        return out
    # np.take of one corner column at a time: 1.5-2x faster than fancy indexing rows on a
    # million faces (the same values)
    corners = np.ascontiguousarray(np.asarray(faces).T)
    p0 = np.take(positions, corners[0], axis=0)
    e1 = np.take(positions, corners[1], axis=0)
    e1 -= p0
    e2 = np.take(positions, corners[2], axis=0)
    e2 -= p0
    x1, y1, z1 = e1.T
    x2, y2, z2 = e2.T
    out = np.empty_like(e1)
    np.subtract(y1 * z2, z1 * y2, out=out[:, 0])
    np.subtract(z1 * x2, x1 * z2, out=out[:, 1])
    np.subtract(x1 * y2, y1 * x2, out=out[:, 2])
    return out


def weld_positions(positions: np.ndarray, decimals: int = 6) -> np.ndarray:
    """Group vertices with equal positions (rounded relative to the bounding box).

    Parameters
    ----------
    positions : (n, k) float
        Any number of coordinates per vertex (``k = 3`` for positions; UVs padded to 3 work too).
    decimals : int
        Digits kept of each coordinate after scaling the bounding box's largest side to 1.

    Returns
    -------
    group : (n,) int64
        Index of each vertex's group, 0 .. g-1, numbered in lexicographic order of the rounded
        coordinates.
    """
    positions = np.asarray(positions, dtype=np.float64)
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    unit = (positions - positions.min(axis=0)) / scale  # in [0, 1]
    step = 10.0**decimals
    if decimals <= 6 and positions.shape[1] == 3:
        # rounding to `decimals` digits = rounding unit * 10**decimals to an integer (numpy.round
        # does exactly that): pack the three integers (< 2**21 each) into one sortable key
        q = np.rint(unit * step).astype(np.int64)
        key = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
        _, group = np.unique(key, return_inverse=True)
    else:
        _, group = np.unique(np.round(unit, decimals), axis=0, return_inverse=True)
    return group.reshape(-1).astype(np.int64)


def smooth_normals(
    positions: np.ndarray,
    faces: np.ndarray,
    weld: bool = True,
    weighting: Literal["area", "angle"] = "area",
    cross: np.ndarray | None = None,
) -> np.ndarray:
    """Smooth unit vertex normals.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    faces : (m, 3) int
        Counter-clockwise triangles.
    weld : bool
        Average over vertices at the same position (so UV-split copies get one normal and rays
        do not jump across seams).
    weighting : {'area', 'angle'}
        'area': each face counts with its area. 'angle': each face's unit normal counts with the
        corner angle (radians) at the vertex (less sensitive to how a surface is triangulated).
    cross : (m, 3) float64, optional
        ``face_cross(positions, faces)`` when the caller has it already (not modified).

    Returns
    -------
    normals : (n, 3) float64
        Unit length; (0, 0, 1) where the weighted sum vanishes.
    """
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces)
    fn = face_cross(positions, faces) if cross is None else cross  # length = 2 * area
    if weighting == "angle":
        fn = fn / np.linalg.norm(fn, axis=1, keepdims=True)
        tri = positions[faces]
        angles = []
        for k in range(3):
            a = tri[:, (k + 1) % 3] - tri[:, k]
            b = tri[:, (k + 2) % 3] - tri[:, k]
            cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
            angles.append(np.arccos(np.clip(cos, -1.0, 1.0)))
        weight = np.concatenate(angles)
    elif weighting == "area":
        weight = None
    else:
        raise ValueError(f"weighting must be 'area' or 'angle', not {weighting!r}")
    kernel = _kernels()
    if not weld:
        group = np.arange(len(positions))
    elif kernel is not None and len(positions):
        # the same groups as weld_positions, numbered differently (only the sums over them matter)
        group = np.empty(len(positions), dtype=np.int64)
        kernel.weld_groups(positions, group)
    else:
        group = weld_positions(positions)
    k = int(group.max()) + 1
    # every face's normal added to its three corners' groups, corner 0 of all faces first
    if kernel is not None and weight is None:
        sums = np.zeros((k, 3), dtype=np.float64)
        kernel.accumulate_corners(np.asarray(faces, dtype=np.int64), group, np.asarray(fn, dtype=np.float64), sums)
    else:
        corner_group = group[faces.T.reshape(-1)]
        columns = []
        for j in range(3):
            w = np.tile(fn[:, j], 3)
            columns.append(np.bincount(corner_group, weights=w if weight is None else w * weight, minlength=k))
        sums = np.stack(columns, axis=1)
    normals = sums[group]
    # np.linalg.norm(normals, axis=1) in its order, without the slow row reduction
    length = np.sqrt(normals[:, 0] * normals[:, 0] + normals[:, 1] * normals[:, 1] + normals[:, 2] * normals[:, 2])
    fallback = ~(length > 1e-20)
    normals[fallback] = (0.0, 0.0, 1.0)
    length[fallback] = 1.0
    return normals / length[:, None]
