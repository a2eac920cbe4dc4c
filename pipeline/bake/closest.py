"""Closest points on a triangle mesh: the fallback for texels whose rays miss the high-poly.

xNormal and Substance answer a ray that misses a thin part (a tail, an ear tip past the cage)
with the closest surface point; so does the bake (``--miss-fallback closest``). Embree's point
queries need a callback per query (a Python call per texel through ``ctypes``), so the search is
vectorised instead: a k-d tree (scipy) over the triangles' centroids proposes candidate
triangles, and the exact point-triangle distance
(Ericson, *Real-Time Collision Detection*, 5.1.5) of each candidate picks the closest.

Candidates are the triangles with the nearest centroids, measured exactly, in rounds of more
candidates until no unmeasured triangle can be closer (its centroid would have to lie within
the best distance plus the largest triangle radius), up to ``MAX_CANDIDATES``. Ties go to the
lowest triangle index, so the answer depends on each query point alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly

CANDIDATES = 8  # candidate triangles per query in the first round
QUERY_BATCH = 1 << 16  # query points x candidates per block (bounds the temporaries)
MAX_CANDIDATES = 32  # the last round: the best of this many (exact when settled before)
MAX_ANGLE = 60.0  # degrees: the fallback's closest point lies at most this far off the normal line
BIG = 64  # at most this many outsized triangles are measured for every query


class ClosestPoints:
    """Closest-point queries against a static triangle mesh.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    faces : (m, 3) int
    """

    def __init__(self, positions: np.ndarray, faces: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        tri = np.asarray(positions, dtype=np.float64)[np.asarray(faces)]  # (m, 3, 3)
        centroid = tri.mean(axis=1)
        # every point of a triangle lies within its radius of its centroid; the few largest
        # triangles (radius above 4 x the 99th percentile, at most BIG) are measured for every
        # query instead, so that one huge triangle does not widen every search
        r = np.sqrt(np.einsum("mkj,mkj->mk", tri - centroid[:, None], tri - centroid[:, None]).max(axis=1))
        order = np.argsort(-r, kind="stable")
        limit = 4.0 * float(np.percentile(r, 99)) if len(r) else 0.0
        n_big = min(BIG, int(np.count_nonzero(r > limit)), max(0, len(r) - 1))
        self.big = np.sort(order[:n_big])
        self.small = np.sort(order[n_big:])
        self.tri = tri
        self.radius = float(r[self.small].max()) if len(self.small) else 0.0
        self.tree = cKDTree(centroid[self.small], balanced_tree=False, compact_nodes=False)

    def query(self, points: np.ndarray, k: int = CANDIDATES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The closest mesh point to each query point (exact, ties to the lowest triangle index).

        The ``k`` triangles with the nearest centroids are measured exactly; a query is settled
        when the ``k``-th centroid is further than the best distance plus the largest triangle
        radius (no other triangle can be closer), else it is asked again with 4 ``k``, up to
        ``MAX_CANDIDATES`` (then the best of those: far from a finely tessellated surface the
        proof would take thousands of candidates, and the nearest centroids' triangles are the
        closest ones there but for fractions of a triangle).

        Parameters
        ----------
        points : (q, 3) float
            Object units.
        k : int
            Candidate triangles per query in the first round.

        Returns
        -------
        closest : (q, 3) float64
            The closest point, object units.
        face : (q,) int64
            Its triangle.
        bary : (q, 3) float64
            Its barycentric coordinates in that triangle (sum 1, each in [0, 1]).
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        q = len(points)
        closest = np.zeros((q, 3))
        face = np.zeros(q, dtype=np.int64)
        bary = np.zeros((q, 3))
        todo = np.arange(q)
        k = int(min(max(1, k), self.tree.n))
        while len(todo):
            settled = []
            step = max(1, QUERY_BATCH // (k + len(self.big)))
            for s in range(0, len(todo), step):
                sel = todo[s : s + step]
                p = points[sel]
                dist, cand = self.tree.query(p, k=k)
                dist, cand = dist.reshape(len(p), k), self.small[cand.reshape(len(p), k)]
                if len(self.big):
                    cand = np.concatenate([cand, np.broadcast_to(self.big, (len(p), len(self.big)))], axis=1)
                c, w = closest_on_triangles(np.broadcast_to(p[:, None, :], cand.shape + (3,)), self.tri[cand])
                d2 = np.einsum("bkj,bkj->bk", c - p[:, None, :], c - p[:, None, :])
                order = np.lexsort((cand, d2), axis=1)[:, 0]
                rows = np.arange(len(p))
                closest[sel], face[sel], bary[sel] = c[rows, order], cand[rows, order], w[rows, order]
                best = np.sqrt(d2[rows, order])
                settled.append((dist[:, -1] > best + self.radius) | (k >= min(self.tree.n, MAX_CANDIDATES)))
            todo = todo[~np.concatenate(settled)] if settled else todo[:0]
            k = min(4 * k, self.tree.n)
        return closest, face, bary


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on each triangle to each point (Ericson's Voronoi-region test).

    Parameters
    ----------
    p : (..., 3) float
        Query points.
    tri : (..., 3, 3) float
        Triangles (corners a, b, c), broadcast against ``p``.

    Returns
    -------
    closest : (..., 3) float64
    bary : (..., 3) float64
        Barycentric weights of a, b, c (closest = wa a + wb b + wc c).
    """
    p = np.asarray(p, dtype=np.float64)
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]

    def dot(x, y):
        return np.einsum("...j,...j->...", x, y)

    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    shape = d1.shape
    v = np.zeros(shape)
    w = np.zeros(shape)
    done = np.zeros(shape, dtype=bool)

    def take(cond, vv, ww):
        nonlocal done
        sel = cond & ~done
        v[sel], w[sel] = vv[sel] if np.ndim(vv) else vv, ww[sel] if np.ndim(ww) else ww
        done |= sel

    with np.errstate(divide="ignore", invalid="ignore"):
        take((d1 <= 0) & (d2 <= 0), 0.0, 0.0)  # corner a
        take((d3 >= 0) & (d4 <= d3), 1.0, 0.0)  # corner b
        take((d6 >= 0) & (d5 <= d6), 0.0, 1.0)  # corner c
        take((vc <= 0) & (d1 >= 0) & (d3 <= 0), d1 / (d1 - d3), 0.0)  # edge ab
        take((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0.0, d2 / (d2 - d6))  # edge ac
        e_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        take((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), 1.0 - e_bc, e_bc)  # edge bc
        denom = va + vb + vc
        inside_v, inside_w = vb / denom, vc / denom
        take(np.ones(shape, dtype=bool), inside_v, inside_w)  # face interior
    bad = ~(np.isfinite(v) & np.isfinite(w))  # degenerate triangles: their first corner
    v[bad], w[bad] = 0.0, 0.0
    u = 1.0 - v - w
    closest = a + v[..., None] * ab + w[..., None] * ac
    return closest, np.stack([u, v, w], axis=-1)


def texel_surface(
    low: LowPoly, face: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The low-poly surface at texel centres: position, normal, tangent and tangent sign.

    Parameters
    ----------
    low : pipeline.bake.prepare.LowPoly
    face : (k,) int
        The low-poly face under each texel.
    rows, cols : (k,) int
        Texel indices (row 0 = top, v = 1).
    shape : (H, W)

    Returns
    -------
    p, n, t : (k, 3) float64
        Position (object units), normal (unit), tangent (MikkTSpace xyz) at the texel centre,
        interpolated with the centre's barycentrics in ``face`` (outside it for a texel whose
        centre another face covers: the plane of ``face`` extended).
    w : (k,) float32
        Tangent sign of ``face``.
    """
    H, W = shape
    u = (cols + 0.5) / W
    v = 1.0 - (rows + 0.5) / H
    tri = low.uvs[low.faces[face]]  # (k, 3, 2)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = np.stack([u, v], axis=1) - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-30, det, 1e-30)
    b1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
    b2 = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
    bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)

    def at(values):
        return np.einsum("kc,kcj->kj", bary, np.asarray(values, np.float64)[low.faces[face]])

    n = at(low.normals)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    return at(low.positions), n, at(low.tangents[:, :3]), low.tangents[low.faces[face, 0], 3].astype(np.float32)


def closest_fallback(
    points: np.ndarray,
    normals: np.ndarray,
    high_positions: np.ndarray,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    max_distance: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height and world normal of the closest high-poly point, for texels whose rays missed.

    Parameters
    ----------
    points, normals : (k, 3) float
        Low-poly surface points (object units) and unit normals.
    high_positions : (n, 3) float
    high_faces : (m, 3) int
    high_normals : (n, 3) float
        Unit vertex normals of the high-poly.
    max_distance : float
        Object units: a closest point further away is no answer (the texel stays a miss).

    Returns
    -------
    height : (k,) float64
        Signed distance of the closest point along the low normal (+ outward), object units.
    normal : (k, 3) float64
        Unit high-poly normal interpolated at the closest point.
    ok : (k,) bool
        Closest point within ``max_distance`` and within ``MAX_ANGLE`` of the normal line.
    """
    finder = ClosestPoints(high_positions, high_faces)
    q, f, b = finder.query(points)
    off = q - points
    dist2 = np.einsum("kj,kj->k", off, off)
    height = np.einsum("kj,kj->k", off, normals)
    # within reach, and within MAX_ANGLE of the normal line: a closest point off to the side
    # means the texel lies beyond the high-poly's edge, where there is nothing to bake
    ok = (dist2 <= max_distance * max_distance) & (height * height >= np.cos(np.radians(MAX_ANGLE)) ** 2 * dist2)
    hn = np.einsum("kc,kcj->kj", b, np.asarray(high_normals, np.float64)[np.asarray(high_faces)[f]])
    hn /= np.maximum(np.linalg.norm(hn, axis=1, keepdims=True), 1e-20)
    return height, hn, ok
