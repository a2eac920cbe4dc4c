"""Triangle meshes the viewer draws: the unit plane, a tessellated grid, subdivided copies.

Every mesh carries the full tangent frame (docs/CONVENTIONS.md): unit N, unit T along +u,
w = +-1 with B = w * cross(N, T) along +v, OpenGL UVs (v up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

VERTEX_FORMAT = "3f 3f 2f 4f"
VERTEX_ATTRIBUTES = ("in_position", "in_normal", "in_uv", "in_tangent")
#: the displaced reference's vertices: the same, then the welded depth and displacement direction
DISPLACED_FORMAT = VERTEX_FORMAT + " 1f 3f"
DISPLACED_ATTRIBUTES = VERTEX_ATTRIBUTES + ("in_depth", "in_displace_dir")


@dataclass(frozen=True)
class SurfaceMesh:
    """An indexed triangle mesh with a tangent frame per vertex.

    Attributes
    ----------
    positions : (n, 3) float32
        Object units.
    normals : (n, 3) float32
        Unit smooth normals.
    uvs : (n, 2) float32
        OpenGL convention: v up.
    tangents : (n, 4) float32
        xyz unit tangent along +u, w = +-1.
    faces : (m, 3) uint32
        Counter-clockwise seen from the normal side.
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray

    def interleaved(self) -> np.ndarray:
        """(n, 12) float32 vertex buffer in ``VERTEX_FORMAT`` order."""
        return np.ascontiguousarray(
            np.hstack([self.positions, self.normals, self.uvs, self.tangents]), dtype=np.float32
        )

    @property
    def bounds(self) -> tuple[np.ndarray, float]:
        """(centre (3,), radius) of the bounding box, object units."""
        lo, hi = self.positions.min(axis=0), self.positions.max(axis=0)
        return (lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0)

    def uv_per_object_unit(self) -> float:
        """sqrt(UV area / 3-D area): the manifest's ``parallax.uv_per_object_unit``."""
        p = self.positions[self.faces].astype(np.float64)
        t = self.uvs[self.faces].astype(np.float64)
        area3 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
        return float(np.sqrt(area2 / area3)) if area3 > 0 else 1.0


def plane_mesh() -> SurfaceMesh:
    """The lecture's plane: two triangles, 6 vertices, x, y in [-0.5, 0.5], z = 0, facing +Z.

    u = x + 0.5, v = y + 0.5, so one object unit is one UV unit; T = +X, B = +Y, w = +1.
    """
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]], dtype=np.float32)
    return _flat_patch(corners, np.arange(6, dtype=np.uint32).reshape(2, 3))


def grid_mesh(cells: int) -> SurfaceMesh:
    """The same plane as :func:`plane_mesh`, tessellated into ``cells`` x ``cells`` quads.

    Parameters
    ----------
    cells : int
        Quads per side; (cells + 1)^2 vertices, 2 cells^2 triangles.
    """
    cells = int(cells)
    if cells < 1:
        raise ValueError("a grid needs at least one cell")
    s = np.linspace(-0.5, 0.5, cells + 1, dtype=np.float32)
    x, y = np.meshgrid(s, s)  # row = y index
    corners = np.c_[x.ravel(), y.ravel()]
    i = np.arange(cells, dtype=np.uint32)
    r, c = np.meshgrid(i, i, indexing="ij")
    a = (r * (cells + 1) + c).ravel()
    b, d, e = a + 1, a + cells + 1, a + cells + 2
    faces = np.concatenate([np.c_[a, b, e], np.c_[a, e, d]]).astype(np.uint32)
    return _flat_patch(corners, faces)


def _flat_patch(xy, faces):
    n = len(xy)
    positions = np.c_[xy, np.zeros(n, dtype=np.float32)].astype(np.float32)
    normals = np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32), (n, 1))
    tangents = np.tile(np.array([1.0, 0.0, 0.0, 1.0], dtype=np.float32), (n, 1))
    uvs = (xy + 0.5).astype(np.float32)
    return SurfaceMesh(positions, normals, uvs, tangents, faces)


def barycentric_pattern(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric points and local triangles of a triangle split into ``level``^2 triangles.

    Points (i, j) with i + j <= level (weights (level - i - j, i, j) / level) are numbered row by
    row: index(i, j) = i (level + 1) - i (i - 1) / 2 + j. Counter-clockwise like the parent.
    """
    i, j = np.nonzero(np.add.outer(np.arange(level + 1), np.arange(level + 1)) <= level)
    bary = np.c_[level - i - j, i, j].astype(np.float64) / level

    def index(a, b):
        return a * (level + 1) - a * (a - 1) // 2 + b

    ui, uj = np.nonzero(np.add.outer(np.arange(level), np.arange(level)) <= level - 1)
    up = np.c_[index(ui, uj), index(ui + 1, uj), index(ui, uj + 1)]
    di, dj = np.nonzero(np.add.outer(np.arange(level), np.arange(level)) <= level - 2)
    down = np.c_[index(di + 1, dj), index(di + 1, dj + 1), index(di, dj + 1)]
    return bary, np.concatenate([up, down]).astype(np.int64)


def subdivide_mesh(mesh: SurfaceMesh, level: int) -> SurfaceMesh:
    """Split every triangle into ``level``^2 by a regular barycentric grid (for the displaced reference).

    Attributes are interpolated linearly; normals and tangent xyz renormalised; w taken from the
    first corner (all corners of a MikkTSpace triangle share w). Vertices on shared edges are
    duplicated per triangle; :mod:`viewer.displacement` welds them (and the two sides of a UV
    seam) so that every copy of a point is displaced alike.

    Parameters
    ----------
    mesh : SurfaceMesh
    level : int
        >= 1; 1 returns the mesh unchanged.

    Returns
    -------
    SurfaceMesh
        len(faces) * (level + 1) * (level + 2) / 2 vertices, len(faces) * level^2 faces.
    """
    level = int(level)
    if level <= 1:
        return mesh
    bary, local = barycentric_pattern(level)  # (p, 3), (q, 3)
    f = mesh.faces.astype(np.int64)

    def interp(attr):
        corners = attr[f].astype(np.float64)  # (m, 3, k)
        return np.einsum("pc,mck->mpk", bary, corners).reshape(-1, attr.shape[1])

    positions = interp(mesh.positions)
    normals = interp(mesh.normals)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    uvs = interp(mesh.uvs)
    txyz = interp(mesh.tangents[:, :3])
    txyz /= np.maximum(np.linalg.norm(txyz, axis=1, keepdims=True), 1e-12)
    w = np.repeat(np.where(mesh.tangents[f[:, 0], 3] < 0, -1.0, 1.0), len(bary))
    faces = (local[None, :, :] + (np.arange(len(f)) * len(bary))[:, None, None]).reshape(-1, 3)
    return SurfaceMesh(
        positions.astype(np.float32),
        normals.astype(np.float32),
        uvs.astype(np.float32),
        np.c_[txyz, w].astype(np.float32),
        faces.astype(np.uint32),
    )


def with_uv_scale(mesh: SurfaceMesh, scale: float) -> SurfaceMesh:
    """The same mesh with its UVs multiplied by ``scale`` (a texture repeated ``scale`` times)."""
    import dataclasses

    if scale == 1:
        return mesh
    return dataclasses.replace(mesh, uvs=(mesh.uvs * np.float32(scale)).astype(np.float32))


def sphere_mesh(
    centre: Sequence[float] | np.ndarray, radius: float, rings: int = 48, segments: int = 96
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A UV sphere: positions, outward unit normals and counter-clockwise faces.

    Parameters
    ----------
    centre : (3,) float
    radius : float
        Object units.
    rings, segments : int
        Latitude bands and longitude slices.

    Returns
    -------
    positions : (n, 3) float32
    normals : (n, 3) float32
    faces : (m, 3) uint32
    """
    theta = np.linspace(0.0, np.pi, rings + 1)  # from +Z down
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    normals = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    positions = np.asarray(centre, dtype=np.float64) + radius * normals
    r, c = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = (r * (segments + 1) + c).ravel()
    b, d, e = a + segments + 1, a + 1, a + segments + 2
    faces = np.concatenate([np.c_[a, b, e], np.c_[a, e, d]])
    return positions.astype(np.float32), normals.astype(np.float32), faces.astype(np.uint32)
