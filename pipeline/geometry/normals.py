"""Face and vertex normals of triangle meshes, and position welding: pure numpy kernels, with
compiled twins for the passes a million-face high-poly spends most on (face cross products, the
welding of equal positions and the normals' sums; :mod:`pipeline.geometry._kernels`, the same values
to the bit, tests/test_geometry_kernels.py).

Counter-clockwise faces have outward normals. Vertex normals are sums of face normals over the
faces around a vertex, weighted by face area (the face cross product's length is twice the area)
or by the corner angle, then normalised; a vertex whose sum vanishes gets +Z (never NaN). The
minimax rule instead takes the direction whose largest angle to the faces around the vertex is
least (:func:`minimax_directions`; derivation in docs/BAKING.md).
"""

from itertools import combinations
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
    weighting: Literal["area", "angle", "minimax"] = "area",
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
    weighting : {'area', 'angle', 'minimax'}
        'area': each face counts with its area. 'angle': each face's unit normal counts with the
        corner angle (radians) at the vertex (less sensitive to how a surface is triangulated).
        'minimax': the direction of least largest angle to the faces around the vertex (over the
        welded group with ``weld``), whatever their areas: the least tilt of any ray against its
        face, where a bake casts rays along the normals; the area-weighted normal where no
        direction lies within 90° of every face (a folded fan).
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
    elif weighting in ("area", "minimax"):
        weight = None
    else:
        raise ValueError(f"weighting must be 'area', 'angle' or 'minimax', not {weighting!r}")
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
    if weighting == "minimax":
        sums = _minimax_groups(fn, faces, group, k, sums)
    normals = sums[group]
    # np.linalg.norm(normals, axis=1) in its order, without the slow row reduction
    length = np.sqrt(normals[:, 0] * normals[:, 0] + normals[:, 1] * normals[:, 1] + normals[:, 2] * normals[:, 2])
    fallback = ~(length > 1e-20)
    normals[fallback] = (0.0, 0.0, 1.0)
    length[fallback] = 1.0
    return normals / length[:, None]


# The exact search runs over at most this many normals of a vertex at once: C(10, 3) + C(10, 2) + 10
# candidate directions, each against the 10.
MINIMAX_SUBSET = 10
MINIMAX_ROUNDS = 16  # rounds of the active-set search for fans of more normals


def _minimax_groups(
    face_cross_: np.ndarray, faces: np.ndarray, group: np.ndarray, k: int, sums: np.ndarray
) -> np.ndarray:
    """Per welded group, the minimax direction of its faces' unit normals; ``sums`` (the area
    sums, (k, 3)) where it does not exist (a folded fan) or no face has an area."""
    length = np.linalg.norm(face_cross_, axis=1)
    ok = length > 0
    unit = np.zeros_like(face_cross_)
    unit[ok] = face_cross_[ok] / length[ok, None]
    # (group, face) pairs once each: a face touches a group at one corner unless it is degenerate
    pair_group = group[np.asarray(faces).T.reshape(-1)]
    pair_face = np.tile(np.arange(len(faces)), 3)
    keep = ok[pair_face]
    key = np.sort(pair_group[keep] * np.int64(len(faces)) + pair_face[keep])
    key = key[np.concatenate([[True], key[1:] != key[:-1]])] if len(key) else key
    pair_group, pair_face = key // len(faces), key % len(faces)
    count = np.bincount(pair_group, minlength=k)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    out = np.array(sums, dtype=np.float64)
    for valence in np.unique(count[count > 0]):
        members = np.flatnonzero(count == valence)
        idx = start[members][:, None] + np.arange(valence)
        direction, cover = minimax_directions(unit[pair_face[idx]])
        good = cover > 0
        out[members[good]] = direction[good]
    return out


def minimax_directions(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unit direction of least largest angle to each set of unit vectors, exactly.

    For each row, ``c`` maximises ``min_i c . n_i``: the centre of the smallest spherical cap
    holding the vectors. The optimum is a vector itself, the normalised mean of two, or the
    direction equidistant from three (the cap's boundary passes through at most three of them),
    so it is the best of those candidates. Sets of more than ``MINIMAX_SUBSET`` vectors are
    searched over subsets: the last subset's support (the 3 vectors nearest its cap's boundary)
    plus the vectors furthest from its centre, until a subset's cap holds every vector (it is then
    the whole set's: a cap holding them all is no smaller than any subset's). Each round keeps the
    support, so the caps only grow.

    Parameters
    ----------
    normals : (v, k, 3) float
        Unit vectors, ``k >= 1``.

    Returns
    -------
    direction : (v, 3) float64
        Unit length where ``cover > 0``.
    cover : (v,) float64
        ``min_i direction . n_i``, the cosine of the cap's radius; <= 0 where no direction lies
        within 90° of every vector (a folded fan: ``direction`` is then not meaningful), -inf where
        the search did not settle in ``MINIMAX_ROUNDS`` rounds.
    """
    normals = np.asarray(normals, dtype=np.float64)
    v, k, _ = normals.shape
    if k <= MINIMAX_SUBSET:
        return _exact_caps(normals)
    direction = np.zeros((v, 3))
    cover = np.full(v, -np.inf)
    centre = normals.mean(axis=1)
    support = None  # (v, 3) indices of each set's last cap boundary, after the first round
    todo = np.arange(v)
    for _ in range(MINIMAX_ROUNDS):
        vecs = normals[todo]
        furthest = np.argsort(np.einsum("vkj,vj->vk", vecs, centre[todo]), axis=1, kind="stable")
        if support is None:
            subset = furthest[:, :MINIMAX_SUBSET]
        else:  # repeats of a support vector among the furthest only waste a slot of the search
            subset = np.concatenate([support[todo], furthest[:, : MINIMAX_SUBSET - 3]], axis=1)
        sub = np.take_along_axis(vecs, subset[:, :, None], axis=1)
        d, c = _exact_caps(sub)
        whole = np.einsum("vkj,vj->vk", vecs, d).min(axis=1)
        done = whole >= c - 1e-12
        direction[todo[done]], cover[todo[done]] = d[done], whole[done]
        if support is None:
            support = np.zeros((v, 3), dtype=np.int64)
        nearest = np.argsort(np.einsum("vkj,vj->vk", sub, d), axis=1, kind="stable")[:, :3]
        support[todo] = np.take_along_axis(subset, nearest, axis=1)
        centre[todo] = d
        todo = todo[~done]
        if len(todo) == 0:
            break
    return direction, cover


def _exact_caps(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`minimax_directions` by trying every candidate: (v, k, 3) -> (v, 3), (v,)."""
    v, k, _ = normals.shape
    pairs = np.array(list(combinations(range(k), 2)), dtype=np.int64).reshape(-1, 2)
    triples = np.array(list(combinations(range(k), 3)), dtype=np.int64).reshape(-1, 3)
    n_cand = k + len(pairs) + len(triples)
    best = np.zeros((v, 3))
    cover = np.full(v, -np.inf)
    # candidates x vectors per vertex: chunks of about 4M dot products
    step = max(1, (1 << 22) // max(1, n_cand * k))
    for lo in range(0, v, step):
        n = normals[lo : lo + step]
        a = n[:, triples[:, 0]]
        # equidistant from three: the normal of the plane through their tips, on their side
        c = np.cross(n[:, triples[:, 1]] - a, n[:, triples[:, 2]] - a)
        c *= np.where(np.einsum("vtj,vtj->vt", c, a) < 0, -1.0, 1.0)[:, :, None]
        cand = np.concatenate([n, n[:, pairs[:, 0]] + n[:, pairs[:, 1]], c], axis=1)
        length = np.sqrt((cand * cand).sum(axis=2))
        valid = length > 1e-12
        cand /= np.where(valid, length, 1.0)[:, :, None]
        x, y, z = cand[:, :, 0], cand[:, :, 1], cand[:, :, 2]
        score = np.full(x.shape, np.inf)
        for i in range(k):  # the least dot product over the vectors, one vector at a time
            np.minimum(score, x * n[:, i, None, 0] + y * n[:, i, None, 1] + z * n[:, i, None, 2], out=score)
        score[~valid] = -np.inf
        pick = score.argmax(axis=1)  # the first of equal scores: the order above
        rows = np.arange(len(n))
        best[lo : lo + step] = cand[rows, pick]
        cover[lo : lo + step] = score[rows, pick]
    return best, cover
