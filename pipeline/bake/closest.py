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


def _outsized(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle indices split by ``size`` (m,): the outsized ones (above 4 x the 99th percentile,
    the largest ``BIG`` at most, never all) and the rest, each sorted."""
    order = np.argsort(-size, kind="stable")
    limit = 4.0 * float(np.percentile(size, 99)) if len(size) else 0.0
    n_big = min(BIG, int(np.count_nonzero(size > limit)), max(0, len(size) - 1))
    return np.sort(order[:n_big]), np.sort(order[n_big:])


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
        self.big, self.small = _outsized(r)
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


class SurfaceNear:
    """Whether a triangle mesh passes within given distances of points: a hashed grid, no k-d tree.

    Cells are cubes of side ``c`` with ``c`` at least the longest box side of the triangles, so
    that a triangle's box meets at most 2 cells along each axis; a query (point, radius) with
    ``2 radius <= c`` meets at most 2 as well, and measures exactly
    (:func:`closest_on_triangles`) the triangles listed in its cells whose boxes overlap its own.
    Queries with larger radii use a grid of twice (four times, ...) the side, built when first
    needed. The few outsized triangles (longest side above 4 x the 99th percentile, at most
    ``BIG``) are measured for every query instead, so that one long triangle does not coarsen the
    grid. No SciPy: cheap to build and to ask for a few thousand points.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    faces : (m, 3) int
    """

    def __init__(self, positions: np.ndarray, faces: np.ndarray) -> None:
        tri = np.asarray(positions, dtype=np.float64)[np.asarray(faces)]  # (m, 3, 3)
        self.tri, self.lo, self.hi = tri, tri.min(axis=1), tri.max(axis=1)
        extent = (self.hi - self.lo).max(axis=1)
        self.big, self.small = _outsized(extent)
        span = (self.hi.max(axis=0) - self.lo.min(axis=0)).max() if len(tri) else 1.0
        self.origin = self.lo.min(axis=0) if len(tri) else np.zeros(3)
        self.cell = max(float(extent[self.small].max()) if len(self.small) else 0.0, 1e-9 * span, 1e-300)
        self.grids: dict = {}

    def _grid(self, level: int) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cell side, cells per axis, and the sorted (cell key, triangle) lists of one level."""
        if level not in self.grids:
            c = self.cell * 2.0**level
            i0 = np.floor((self.lo[self.small] - self.origin) / c).astype(np.int64)
            i1 = np.floor((self.hi[self.small] - self.origin) / c).astype(np.int64)
            dims = np.maximum(i1.max(axis=0) + 1, 1) if len(i1) else np.ones(3, np.int64)
            keys, tris = [], []
            for b in np.ndindex(2, 2, 2):
                cell = i0 + np.asarray(b)
                ok = np.all(cell <= i1, axis=1)
                keys.append(cell[ok, 0] + dims[0] * (cell[ok, 1] + dims[1] * cell[ok, 2]))
                tris.append(self.small[ok])
            keys, tris = np.concatenate(keys), np.concatenate(tris)
            by_key = np.argsort(keys, kind="stable")
            keys, tris = keys[by_key], tris[by_key]
            first = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
            cells, ends = keys[first], np.append(first[1:], len(keys))
            self.grids[level] = (c, dims, cells, first, ends, tris)
        return self.grids[level]

    def within(self, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Whether some triangle lies nearer than ``radius`` to each point.

        Parameters
        ----------
        points : (q, 3) float
            Object units.
        radius : (q,) float
            Object units, >= 0.

        Returns
        -------
        (q,) bool
            The distance to the mesh is below the radius.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(points),))
        near = np.zeros(len(points), dtype=bool)
        if len(points) == 0 or len(self.tri) == 0:
            return near
        level = np.ceil(np.log2(np.maximum(2.0 * radius / self.cell, 1.0))).astype(np.int64)
        for lv in np.unique(level):
            group = np.flatnonzero(level == lv)
            qi, ti = [], []
            if len(self.small):
                c, dims, cells, first, ends, tris = self._grid(int(lv))
                j0 = np.floor((points[group] - radius[group, None] - self.origin) / c).astype(np.int64)
                j1 = np.floor((points[group] + radius[group, None] - self.origin) / c).astype(np.int64)
                for b in np.ndindex(2, 2, 2):
                    cell = j0 + np.asarray(b)
                    ok = np.all((cell <= j1) & (cell >= 0) & (cell < dims), axis=1)
                    key = cell[ok, 0] + dims[0] * (cell[ok, 1] + dims[1] * cell[ok, 2])
                    at = np.minimum(np.searchsorted(cells, key), len(cells) - 1)
                    found = cells[at] == key
                    q_ok, at = group[ok][found], at[found]
                    n = ends[at] - first[at]
                    qi.append(np.repeat(q_ok, n))
                    ti.append(tris[np.repeat(first[at] - np.cumsum(n) + n, n) + np.arange(int(n.sum()))])
            if len(self.big):
                qi.append(np.repeat(group, len(self.big)))
                ti.append(np.tile(self.big, len(group)))
            qi, ti = np.concatenate(qi), np.concatenate(ti)
            for s in range(0, len(qi), QUERY_BATCH):
                qb, tb = qi[s : s + QUERY_BATCH], ti[s : s + QUERY_BATCH]
                p, r = points[qb], radius[qb]
                boxed = np.all((self.lo[tb] < p + r[:, None]) & (self.hi[tb] > p - r[:, None]), axis=1)
                qb, tb, p, r = qb[boxed], tb[boxed], p[boxed], r[boxed]
                c_pt, _ = closest_on_triangles(p, self.tri[tb])
                near[qb[np.einsum("kj,kj->k", c_pt - p, c_pt - p) < r * r]] = True
        return near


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


def texel_barycentrics(
    low: LowPoly, face: np.ndarray, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]
) -> np.ndarray:
    """Barycentric coordinates of texel centres in the low-poly face under each (by its UVs).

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
    bary : (k, 3) float64
        Weights of the face's corners (sum 1; outside [0, 1] for a texel whose centre another face
        covers: the plane of ``face`` extended).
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
    return np.stack([1.0 - b1 - b2, b1, b2], axis=1)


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
        interpolated with the centre's barycentrics in ``face`` (:func:`texel_barycentrics`).
    w : (k,) float32
        Tangent sign of ``face``.
    """
    bary = texel_barycentrics(low, face, rows, cols, shape)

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
    on_surface: float = 0.0,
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
    on_surface : float
        Object units: a closest point this near is the answer whatever its direction (the point
        lies on the high-poly, up to rounding: the normal line meets it there).

    Returns
    -------
    height : (k,) float64
        Signed distance of the closest point along the low normal (+ outward), object units.
    normal : (k, 3) float64
        Unit high-poly normal interpolated at the closest point.
    ok : (k,) bool
        Closest point within ``max_distance`` and within ``MAX_ANGLE`` of the normal line, or
        within ``on_surface``.
    """
    finder = ClosestPoints(high_positions, high_faces)
    q, f, b = finder.query(points)
    off = q - points
    dist2 = np.einsum("kj,kj->k", off, off)
    height = np.einsum("kj,kj->k", off, normals)
    # within reach, and within MAX_ANGLE of the normal line: a closest point off to the side
    # means the texel lies beyond the high-poly's edge, where there is nothing to bake
    ok = (dist2 <= max_distance * max_distance) & (height * height >= np.cos(np.radians(MAX_ANGLE)) ** 2 * dist2)
    ok |= dist2 <= on_surface * on_surface
    hn = np.einsum("kc,kcj->kj", b, np.asarray(high_normals, np.float64)[np.asarray(high_faces)[f]])
    hn /= np.maximum(np.linalg.norm(hn, axis=1, keepdims=True), 1e-20)
    return height, hn, ok
