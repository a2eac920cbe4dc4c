"""The ``displaced`` reference's vertex data: welded depth and direction, so UV seams stay closed.

A subdivided asset has its vertices duplicated along every edge of the low-poly (one copy per
triangle) and, at UV seams, the two sides read the depth map in two different charts: texels
that agree only to within the bake's sampling, so each side moves by its own amount and the
surface cracks open along the seam. Here every vertex is keyed by the point of the low-poly it
lies on — the low-poly corners welded by position and the vertex's integer barycentric weights
on them — which is the same key on both sides of a seam, exactly (no tolerance along the
subdivided edges). Depth (sampled bilinearly on the CPU, as the GPU's level 0) and the
displacement direction (the unit smooth normal) are averaged over each key, so every copy of a
point moves to the same place.

Conventions: depth maps row 0 = top (v = 1), texel (r, c) centred at u = (c + 0.5) / w,
v = 1 - (r + 0.5) / h (docs/CONVENTIONS.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from viewer.geometry import SurfaceMesh, barycentric_pattern

if TYPE_CHECKING:
    from viewer.scene import Scene

#: decimals of the object-unit positions (relative to the mesh size) that count as one point
WELD_DECIMALS = 6


def weld_corners(positions: np.ndarray) -> np.ndarray:
    """Group ids of vertices at the same position.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.

    Returns
    -------
    (n,) int64
        Equal ids for positions equal after rounding to ``WELD_DECIMALS`` digits of the mesh's size.
    """
    p = np.asarray(positions, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    size = float(np.ptp(p, axis=0).max()) or 1.0
    keys = np.round((p - p.min(axis=0)) / size * 10.0**WELD_DECIMALS).astype(np.int64)
    return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def subdivided_weld_keys(corner_group: np.ndarray, faces: np.ndarray, level: int) -> np.ndarray:
    """Weld ids of the vertices of :func:`viewer.geometry.subdivide_mesh` (same vertex order).

    A pattern point is a corner of its face (weld id: the corner's group), a point on one of its
    edges (the edge is named by its two corner groups, lower first, and the point by its weight on
    the higher one: the same from both faces of the edge, whichever way each walks it) or an
    interior point (its own id). Exact integer keys: no tolerance along the subdivided edges.

    Parameters
    ----------
    corner_group : (n,) int
        Welded id of each low-poly vertex (:func:`weld_corners`).
    faces : (m, 3) int
        Low-poly faces.
    level : int
        Subdivision level (>= 1).

    Returns
    -------
    (m * p,) int64
        p = (level + 1) (level + 2) / 2 vertices per face; equal ids for the same point of the
        welded low-poly, numbered 0 .. k-1.
    """
    level = max(int(level), 1)
    f = np.asarray(faces, dtype=np.int64)
    groups = np.asarray(corner_group, dtype=np.int64)
    if level == 1:
        return groups[f].reshape(-1) if len(f) else np.zeros(0, np.int64)
    bary, _ = barycentric_pattern(level)
    weights = np.rint(bary * level).astype(np.int64)  # (p, 3)
    m, p = len(f), len(weights)
    g = groups[f]  # (m, 3)
    nonzero = (weights > 0).sum(axis=1)
    keys = np.empty((m, p), np.int64)
    n_groups = int(groups.max()) + 1 if len(groups) else 0

    corner = np.nonzero(nonzero == 1)[0]
    keys[:, corner] = g[:, np.argmax(weights[corner], axis=1)]

    edge_points = np.nonzero(nonzero == 2)[0]
    # the two corners of each edge point, and its weight on each
    ends = np.sort(np.argsort(weights[edge_points] == 0, axis=1, kind="stable")[:, :2], axis=1)  # (e, 2)
    ga, gb = g[:, ends[:, 0]], g[:, ends[:, 1]]  # (m, e)
    wb = weights[edge_points, ends[:, 1]][None, :]  # weight on corner b
    lo, hi = np.minimum(ga, gb), np.maximum(ga, gb)
    w_hi = np.where(gb >= ga, wb, level - wb)
    pair = lo * n_groups + hi
    edge_id = np.unique(pair, return_inverse=True)[1].reshape(pair.shape)
    edge_key = n_groups + edge_id * (level - 1) + (w_hi - 1)
    keys[:, edge_points] = np.where(lo == hi, lo, edge_key)  # an edge welded to a point is that point

    inner = np.nonzero(nonzero == 3)[0]
    n_edges = int(edge_id.max()) + 1 if edge_id.size else 0
    base = n_groups + n_edges * (level - 1)
    keys[:, inner] = base + np.arange(m)[:, None] * len(inner) + np.arange(len(inner))[None, :]
    return np.unique(keys.reshape(-1), return_inverse=True)[1].reshape(-1).astype(np.int64)


def sample_bilinear(image: np.ndarray, uvs: np.ndarray, repeat: bool = False) -> np.ndarray:
    """Bilinear samples of a map at uvs, as GL's LINEAR filter at level 0.

    Parameters
    ----------
    image : (h, w) float
        Row 0 = top (v = 1).
    uvs : (n, 2) float
        OpenGL UVs (v up).
    repeat : bool
        Wrap (tiling texture) or clamp to the edge texels.

    Returns
    -------
    (n,) float64
    """
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape
    uv = np.asarray(uvs, dtype=np.float64)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5  # row coordinate, row 0 at the top
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)

    def index(i, n):
        return np.mod(i, n) if repeat else np.clip(i, 0, n - 1)

    c0, c1, r0, r1 = index(x0, w), index(x0 + 1, w), index(y0, h), index(y0 + 1, h)
    top = img[r0, c0] * (1.0 - fx) + img[r0, c1] * fx
    bottom = img[r1, c0] * (1.0 - fx) + img[r1, c1] * fx
    return top * (1.0 - fy) + bottom * fy


def group_mean(values: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Mean of ``values`` ((n,) or (n, k)) over each group id, broadcast back to (n[, k])."""
    values = np.asarray(values, dtype=np.float64)
    count = np.bincount(group).astype(np.float64)
    if values.ndim == 1:
        return (np.bincount(group, weights=values) / count)[group]
    sums = np.stack(
        [np.bincount(group, weights=values[:, k], minlength=len(count)) for k in range(values.shape[1])], axis=1
    )
    return (sums / count[:, None])[group]


def displacement_attributes(
    mesh: SurfaceMesh, depth: np.ndarray, weld: np.ndarray | None, repeat: bool = False
) -> np.ndarray:
    """Per-vertex depth and displacement direction of the displaced reference, welded.

    Parameters
    ----------
    mesh : SurfaceMesh
        The dense mesh (:meth:`viewer.scene.Scene.displaced_mesh`).
    depth : (h, w) float
        The depth map (white = deep), row 0 = top.
    weld : (n,) int or None
        Weld id per vertex of ``mesh`` (None: no welding, each vertex alone).
    repeat : bool
        Wrap the depth map (tiling texture sets).

    Returns
    -------
    (n, 4) float32
        Columns: depth (the map's units, [0, 1]), then the unit displacement direction xyz (the
        smooth normal, averaged over the weld and renormalised).
    """
    d = sample_bilinear(depth, mesh.uvs, repeat)
    n = mesh.normals.astype(np.float64)
    if weld is not None:
        d = group_mean(d, weld)
        n = group_mean(n, weld)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        # opposite normals meeting at one point (a sheet's two sides) cancel: keep the vertex's own
        n = np.where(length > 1e-6, n / np.maximum(length, 1e-12), mesh.normals)
    return np.c_[d, n].astype(np.float32)


def boundary_edges(faces: np.ndarray, vertex_group: np.ndarray | None = None) -> np.ndarray:
    """Edges used by exactly one face: the open boundary (and every crack) of a mesh.

    Parameters
    ----------
    faces : (m, 3) int
    vertex_group : (n,) int, optional
        Weld id per vertex: edges are counted between groups (default: between vertex indices).

    Returns
    -------
    (k, 2) int64
        Sorted (group, group) pairs, each used once.
    """
    f = np.asarray(faces, dtype=np.int64)
    if vertex_group is not None:
        f = np.asarray(vertex_group, dtype=np.int64)[f]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]  # collapsed by the weld
    unique, count = np.unique(edges, axis=0, return_counts=True)
    return unique[count == 1]


def displaced_positions(
    mesh: SurfaceMesh, attributes: np.ndarray, displace_scale: float, reference_depth: float = 0.0
) -> np.ndarray:
    """Where the vertex shader puts each vertex (for tests and checks): (n, 3) float64.

    ``position - direction * (depth - reference_depth) * displace_scale`` (shaders/surface.vert).
    """
    a = np.asarray(attributes, dtype=np.float64)
    return mesh.positions.astype(np.float64) - a[:, 1:4] * ((a[:, 0] - reference_depth) * displace_scale)[:, None]


def displaced_vertex_data(mesh: SurfaceMesh, attributes: np.ndarray) -> np.ndarray:
    """(n, 16) float32 buffer: ``VERTEX_FORMAT`` columns, then depth and direction."""
    return np.ascontiguousarray(np.hstack([mesh.interleaved(), attributes]), dtype=np.float32)


def displaced_reference(
    scene: Scene, grid: int, budget: int | None = None, weld_seams: bool = True
) -> tuple[SurfaceMesh, np.ndarray, np.ndarray | None]:
    """The displaced reference of a scene: dense mesh, welded vertex attributes and weld ids.

    Parameters
    ----------
    scene : viewer.scene.Scene
    grid : int
        Quads per side on the plane.
    budget : int, optional
        Triangle budget of an asset (default ``viewer.scene.DISPLACED_TRIANGLES``).
    weld_seams : bool
        False: every vertex on its own (the cracks of the unwelded reference, for comparison).

    Returns
    -------
    mesh : SurfaceMesh
    attributes : (n, 4) float32
        :func:`displacement_attributes`.
    weld : (n,) int64 or None
        Weld id per vertex (None on the plane's grid, whose vertices are already shared).
    """
    from viewer.scene import DISPLACED_TRIANGLES

    budget = budget or DISPLACED_TRIANGLES
    mesh = scene.displaced_mesh(grid, budget)
    weld = None
    if not scene.is_plane and weld_seams:
        low = scene.mesh
        weld = subdivided_weld_keys(weld_corners(low.positions), low.faces, scene.displaced_level(budget))
    return mesh, displacement_attributes(mesh, scene.maps.depth, weld, scene.repeat), weld
