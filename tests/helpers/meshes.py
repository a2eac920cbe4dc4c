"""Test meshes: tiny hand-written ones with analytic tangent frames, an OBJ writer, the scaled cube.

Every mesh is a ``Mesh`` (positions, normals, uvs, faces) in the project's conventions: UVs with
v up (OpenGL), triangles counter-clockwise seen from outside, unit normals. Import from tests as
``from helpers.meshes import quad``.
"""

from pathlib import Path
from typing import NamedTuple

import numpy as np

from helpers.data import mesh_file

# bumpy-cube.obj's base level is libigl's unit cube (faces at +-0.5) scaled by 4.16 (faces at
# +-2.08; the bumps rise to +-4.34): tests/data/SOURCES.md
CUBE_SCALE = 4.16


class Mesh(NamedTuple):
    """positions (n, 3) float64, normals (n, 3) float64 unit, uvs (n, 2) float64 (v up),
    faces (m, 3) int64 counter-clockwise."""

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray


def quad():
    """Unit square in z = 0 facing +z with uv = (x, y).

    Analytic frame: T = (1, 0, 0), B = (0, 1, 0), N = (0, 0, 1), w = +1 at all 4 vertices.
    """
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    return Mesh(positions, normals, positions[:, :2].copy(), np.array([[0, 1, 2], [0, 2, 3]], np.int64))


def mirrored_quad():
    """The unit quad with u mirrored: uv = (1 - x, y).

    Analytic frame: T = dP/du direction = (-1, 0, 0), w = -1, so B = w * cross(N, T) = (0, 1, 0)
    still points along +v.
    """
    mesh = quad()
    uvs = np.column_stack([1.0 - mesh.positions[:, 0], mesh.positions[:, 1]])
    return mesh._replace(uvs=uvs)


def mirrored_strip():
    """Two unit quads side by side (x in [-1, 1], y in [0, 1], z = 0, facing +z), uv = (|x|, y).

    The left half mirrors the right one (a symmetric character's UV layout); the two middle
    vertices (x = 0, uv = (0, y)) are shared by both halves. Analytic frame: right half
    T = (1, 0, 0), w = +1; left half T = (-1, 0, 0), w = -1; the 2 middle vertices must be split,
    6 vertices in, 8 out.
    """
    x = np.array([-1.0, 0.0, 1.0])
    gx, gy = np.meshgrid(x, [0.0, 1.0])  # vertex i = row * 3 + column
    positions = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(6)])
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    uvs = np.column_stack([np.abs(positions[:, 0]), positions[:, 1]])
    faces = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]], np.int64)
    return Mesh(positions, normals, uvs, faces)


def uv_sphere(n_lon=32, n_lat=16, radius=1.0):
    """Latitude-longitude sphere about the z axis, u = longitude / 2 pi, v = latitude / pi + 1/2.

    The seam (u = 0 and u = 1) is split; each pole is a row of n_lon vertices with their own u,
    touched by one triangle each. Analytic frame at a vertex of longitude phi:
    T = (-sin phi, cos phi, 0) (east), N = outward, w = +1, B = north.

    Returns
    -------
    Mesh
        (n_lat + 1) * (n_lon + 1) vertices, 2 * n_lon * (n_lat - 1) faces.
    """
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat + 1)
    glon, glat = np.meshgrid(lon, lat)  # vertex = row (lat) * (n_lon + 1) + column (lon)
    normals = np.column_stack(
        [(np.cos(glat) * np.cos(glon)).ravel(), (np.cos(glat) * np.sin(glon)).ravel(), np.sin(glat).ravel()]
    )
    normals[: n_lon + 1] = (0.0, 0.0, -1.0)  # exact poles
    normals[-(n_lon + 1) :] = (0.0, 0.0, 1.0)
    uvs = np.column_stack([(glon / (2.0 * np.pi)).ravel(), (glat / np.pi + 0.5).ravel()])
    # pole vertices: u at the middle of their one triangle so the pole UV triangles stay well shaped
    uvs[: n_lon + 1, 0] += 0.5 / n_lon  # south pole vertex j serves cell j
    uvs[-(n_lon + 1) :, 0] -= 0.5 / n_lon  # north pole vertex j serves cell j - 1
    row, col = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a = row * (n_lon + 1) + col  # lower-left of each cell
    b, c, d = a + 1, a + n_lon + 2, a + n_lon + 1  # lower-right, upper-right, upper-left
    lower = np.stack([a, b, c], axis=-1)  # counter-clockwise seen from outside
    upper = np.stack([a, c, d], axis=-1)
    faces = np.concatenate([lower[1:].reshape(-1, 3), upper[:-1].reshape(-1, 3)])
    return Mesh(radius * normals, normals, uvs, faces.astype(np.int64))


def icosphere_uv(subdivisions=3):
    """trimesh icosphere with spherical UVs (u = longitude about z / 2 pi, v = latitude / pi + 1/2).

    Faces straddling the u = 0 / 1 seam get copies of their u < 1/2 vertices at u + 1, so the UV
    map is continuous within each face. 20 * 4**subdivisions faces (subdivisions=6: 81,920).
    """
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    positions = np.asarray(sphere.vertices, np.float64)
    faces = np.asarray(sphere.faces, np.int64)
    u = (np.arctan2(positions[:, 1], positions[:, 0]) / (2.0 * np.pi)) % 1.0
    v = np.arcsin(np.clip(positions[:, 2], -1.0, 1.0)) / np.pi + 0.5
    uf = u[faces]
    straddle = (uf.max(axis=1) - uf.min(axis=1)) > 0.5
    low = straddle[:, None] & (uf < 0.5)
    moved, new_index = np.unique(faces[low], return_inverse=True)
    faces = faces.copy()
    faces[low] = len(positions) + new_index
    positions = np.concatenate([positions, positions[moved]])
    uvs = np.column_stack([np.concatenate([u, u[moved] + 1.0]), np.concatenate([v, v[moved]])])
    return Mesh(positions, positions.copy(), uvs, faces)


def random_rotation(rng, reflect=False):
    """A uniformly random 3 x 3 rotation (det +1), or a rotation times a reflection (det -1)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    if reflect:
        q[:, 2] = -q[:, 2]
    return q


def write_obj(path, positions, faces, uvs=None, normals=None):
    """A plain OBJ (1-based indices, 9 significant digits); UVs v up; optional per-vertex normals.

    Returns
    -------
    str
        ``path``.
    """
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in positions]
    if uvs is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in uvs]
    if normals is not None:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in normals]
    for a, b, c in np.asarray(faces) + 1:
        if uvs is not None and normals is not None:
            lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")
        elif uvs is not None:
            lines.append(f"f {a}/{a} {b}/{b} {c}/{c}")
        else:
            lines.append(f"f {a} {b} {c}")
    Path(path).write_text("\n".join(lines) + "\n")
    return str(path)


def scaled_cube_obj(folder, scale=CUBE_SCALE):
    """Write ``cube.obj`` (tests/data) with its vertices scaled by ``scale`` to ``folder/cube416.obj``.

    Only the ``v`` lines change: the file's UVs (cross layout, six charts of (1/4)^2) and faces
    stay as they are, so this is the low-poly that ``bumpy-cube.obj`` was built on.

    Returns
    -------
    str
        Path of the written OBJ.
    """
    lines = []
    for line in mesh_file("cube.obj").read_text().splitlines():
        if line.startswith("v "):
            line = "v " + " ".join(f"{float(t) * scale:.9g}" for t in line.split()[1:4])
        lines.append(line)
    path = Path(folder) / "cube416.obj"
    path.write_text("\n".join(lines) + "\n")
    return str(path)
