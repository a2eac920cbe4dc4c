"""The project's own sample assets: a deterministic brick-wall relief and the lecture's plane.

The relief is an analytic height field, so tests can compare a bake against ground truth.
Wall: x, y in [-1, 1] (object units), relief along +z, low-poly plane at z = 0 with
u = (x + 1) / 2, v = (y + 1) / 2.
"""

import os
from collections.abc import Callable

import numpy as np

from pipeline.asset.files import atomic_open, atomic_write

BRICK_W, BRICK_H = 0.25, 0.125  # brick pitch (object units): 8 columns x 16 courses
MORTAR = 0.012  # half-width of the mortar joint
GROOVE = 0.035  # mortar depth below the brick faces
BEVEL = 0.02  # width of the rounded brick edge


def brick_wall_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height (object units, + towards the viewer, z) of the brick wall at (x, y).

    Bricks in running bond: faces at height 0 with a gentle deterministic undulation
    (amplitude 3e-3), smooth bevels of width ``BEVEL`` into mortar joints ``GROOVE`` deep.

    Parameters
    ----------
    x, y : ndarray float
        Object units in [-1, 1].

    Returns
    -------
    ndarray float64, same shape, in [-GROOVE, 0.003].
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    course = np.floor((y + 1.0) / BRICK_H)
    shift = np.where(course % 2 == 1, 0.5 * BRICK_W, 0.0)
    fx = np.mod(x + 1.0 + shift, BRICK_W)
    fy = np.mod(y + 1.0, BRICK_H)
    # distance from the nearest joint centre line, minus the joint half-width
    dx = np.minimum(fx, BRICK_W - fx) - MORTAR
    dy = np.minimum(fy, BRICK_H - fy) - MORTAR
    d = np.clip(np.minimum(dx, dy) / BEVEL, 0.0, 1.0)
    profile = d * d * (3.0 - 2.0 * d)  # smoothstep: 0 in the joint, 1 on the face
    brick = np.floor((x + 1.0 + shift) / BRICK_W) + 17.0 * course
    undulation = 0.003 * np.sin(9.0 * x + 2.0 * np.sin(brick)) * np.sin(7.0 * y + brick)
    return -GROOVE + profile * (GROOVE + undulation)


def grid_mesh(n: int, height_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A displaced (n x n)-vertex grid over [-1, 1]², 2 (n-1)² faces, CCW seen from +z.

    Returns
    -------
    positions : (n*n, 3) float64
    faces : (2*(n-1)**2, 3) int64
    """
    t = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(t, t)  # row = y
    z = height_fn(x, y)
    positions = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()  # lower-left of each cell
    b, c, d = a + 1, a + n + 1, a + n
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return positions, faces.astype(np.int64)


def plane_obj_text() -> str:
    """The lecture's low-poly: a 2 x 2 plane of 6 vertices (two unshared triangles) with UVs."""
    corners = [(-1, -1), (1, -1), (1, 1), (-1, -1), (1, 1), (-1, 1)]
    lines = ["# parallax sample: 6-vertex plane, z = 0, u = (x+1)/2, v = (y+1)/2, normal +z"]
    lines += [f"v {x:.1f} {y:.1f} 0.0" for x, y in corners]
    lines += [f"vt {(x + 1) / 2:.1f} {(y + 1) / 2:.1f}" for x, y in corners]
    lines += ["vn 0.0 0.0 1.0"]
    lines += ["f 1/1/1 2/2/1 3/3/1", "f 4/4/1 5/5/1 6/6/1"]
    return "\n".join(lines) + "\n"


def write_ply(path: str, positions: np.ndarray, faces: np.ndarray) -> str:
    """Binary little-endian PLY (float32 xyz, uint8 count + int32 indices), deterministic, atomic."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment parallax sample asset\n"
        f"element vertex {len(positions)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = faces
    with atomic_open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.asarray(positions, dtype="<f4").tobytes())
        f.write(rec.tobytes())
    return path


def sample_dir() -> str:
    """``sample_assets/`` at the top of the checkout (this file is ``pipeline/bake/samples.py``)."""
    return os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "sample_assets")


def ensure_sample_assets(folder: str | None = None, n: int = 401) -> tuple[str, str]:
    """Make (if missing) ``brick_wall_high.ply`` (n x n grid, 2 (n-1)² faces: 320,000 for n = 401)
    and ``plane_low.obj`` in ``folder``. Deterministic: same bytes every time.

    Returns
    -------
    high, low : str
        Paths.
    """
    folder = folder or sample_dir()
    os.makedirs(folder, exist_ok=True)
    high = os.path.join(folder, "brick_wall_high.ply")
    low = os.path.join(folder, "plane_low.obj")
    if not os.path.exists(high):
        positions, faces = grid_mesh(n, brick_wall_height)
        write_ply(high, positions, faces)
    if not os.path.exists(low):
        atomic_write(low, plane_obj_text().encode("ascii"))
    return high, low
