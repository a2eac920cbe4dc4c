"""Ground truth per texel: an exact ray cast against the high-poly triangles, and the analytic surface.

For a texel centre on the low-poly (position ``P``, unit smooth normal ``N`` interpolated from the
OBJ's ``vn`` and normalised) the ray is ``P + h N`` for ``h`` from ``+front`` down to ``-back``; the
first surface met coming from outside (largest ``h``) defines the height ``h`` (object units,
+ outward; docs/CONVENTIONS.md). Two ground truths:

- ``h_mesh``: that ray cast exactly (float64 Moller-Trumbore on the triangle Embree reports) against
  the high-poly *triangles* - what a perfect baker of this triangle mesh produces;
- ``h_analytic`` and ``n_analytic`` (bumped spheres only): the same ray against the smooth surface
  ``|p| = r(p / |p|)``, ``r(u) = 1 + A sin(f u_x) sin(f u_y) sin(f u_z)``, and its exact unit normal.
  ``h_mesh - h_analytic`` is the high-poly's own discretisation error, reported separately.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from bench import texels as texels_mod
from bench.meshes import read_high, read_obj_low, smooth_normals

_RAY_CHUNK = 1 << 21


# ------------------------------------------------------------------------------ analytic surface


def bump_radius(u, amplitude, frequency):
    """``r(u) = 1 + amplitude * sin(f u_x) sin(f u_y) sin(f u_z)``.

    Parameters
    ----------
    u : (n, 3) float — unit directions
    amplitude, frequency : float

    Returns
    -------
    (n,) float64 — object units
    """
    s = np.sin(frequency * np.asarray(u, dtype=np.float64))
    return 1.0 + amplitude * s[:, 0] * s[:, 1] * s[:, 2]


def _bump_gradient(u, amplitude, frequency):
    """Ambient gradient of ``amplitude * g(x)``, ``g = sin(f x) sin(f y) sin(f z)``, at ``u``: (n, 3)."""
    s = np.sin(frequency * u)
    c = np.cos(frequency * u)
    k = amplitude * frequency
    return k * np.stack([c[:, 0] * s[:, 1] * s[:, 2], s[:, 0] * c[:, 1] * s[:, 2], s[:, 0] * s[:, 1] * c[:, 2]], axis=1)


def _implicit(p, amplitude, frequency):
    """``F(p) = |p| - r(p / |p|)`` and its gradient (zero set = the bumped surface, F > 0 outside)."""
    length = np.linalg.norm(p, axis=1)
    u = p / length[:, None]
    value = length - bump_radius(u, amplitude, frequency)
    grad_g = _bump_gradient(u, amplitude, frequency)
    tangential = grad_g - np.einsum("ij,ij->i", grad_g, u)[:, None] * u
    return value, u - tangential / length[:, None]


def bump_normal(points, amplitude, frequency):
    """Exact outward unit normal of the bumped surface through ``points``.

    Parameters
    ----------
    points : (n, 3) float — points on the surface (or any point: the normal of the level set of F)

    Returns
    -------
    (n, 3) float64 — unit
    """
    _, grad = _implicit(np.asarray(points, dtype=np.float64), amplitude, frequency)
    return grad / np.linalg.norm(grad, axis=1, keepdims=True)


def intersect_bump(origins, directions, h_guess, h_min, h_max, amplitude, frequency, iterations=60):
    """Solve ``F(origins + h directions) = 0`` for ``h`` in ``[h_min, h_max]``.

    Safeguarded Newton from ``h_guess`` (e.g. the triangle-mesh hit), keeping a bracket
    ``F(lo) < 0 < F(hi)`` and bisecting whenever a Newton step leaves it. Takes the root nearest
    the guess; with a guess from the first-hit mesh ray cast that is the first hit from outside.

    Parameters
    ----------
    origins, directions : (n, 3) float64 — ``directions`` unit
    h_guess : (n,) float64 — NaN where no guess (then the bracket midpoint)
    h_min, h_max : float

    Returns
    -------
    h : (n,) float64 — NaN where ``[h_min, h_max]`` holds no sign change
    """
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    n = len(origins)
    lo = np.full(n, float(h_min))
    hi = np.full(n, float(h_max))
    f_lo, _ = _implicit(origins + lo[:, None] * directions, amplitude, frequency)
    f_hi, _ = _implicit(origins + hi[:, None] * directions, amplitude, frequency)
    valid = (f_lo < 0) & (f_hi > 0)
    h = np.where(np.isfinite(h_guess), h_guess, 0.5 * (lo + hi))
    h = np.clip(h, lo, hi)
    # a guess near the root: shrink the bracket around it so Newton cannot wander to another root
    width = 1e-3
    f_a, _ = _implicit(origins + np.maximum(h - width, lo)[:, None] * directions, amplitude, frequency)
    f_b, _ = _implicit(origins + np.minimum(h + width, hi)[:, None] * directions, amplitude, frequency)
    tight = (f_a < 0) & (f_b > 0)
    lo = np.where(tight, np.maximum(h - width, lo), lo)
    hi = np.where(tight, np.minimum(h + width, hi), hi)
    active = valid.copy()
    for _ in range(iterations):
        if not active.any():
            break
        idx = np.nonzero(active)[0]
        f, grad = _implicit(origins[idx] + h[idx, None] * directions[idx], amplitude, frequency)
        converged = np.abs(f) <= 4e-16
        active[idx[converged]] = False
        idx, f, grad = idx[~converged], f[~converged], grad[~converged]
        below = f < 0
        lo[idx] = np.where(below, h[idx], lo[idx])
        hi[idx] = np.where(below, hi[idx], h[idx])
        slope = np.einsum("ij,ij->i", grad, directions[idx])
        with np.errstate(divide="ignore", invalid="ignore"):
            step = h[idx] - f / slope
        inside = np.isfinite(step) & (step >= lo[idx]) & (step <= hi[idx])
        new = np.where(inside, step, 0.5 * (lo[idx] + hi[idx]))
        done = (new == h[idx]) | (hi[idx] - lo[idx] <= 1e-15)
        h[idx] = new
        active[idx[done]] = False
    h[~valid] = np.nan
    return h


# ---------------------------------------------------------------------------- triangle ray cast


def cast_first_hit(vertices, faces, origins, directions, t_max):
    """First hit of each ray on a triangle mesh, exact in float64.

    Embree (float32, on vertices shifted to their centroid) picks the triangle; the distance is then
    recomputed in float64 against that triangle's plane (Moller-Trumbore).

    Parameters
    ----------
    vertices : (nv, 3) float64
    faces : (nf, 3) int
    origins, directions : (n, 3) float64 — ``directions`` unit
    t_max : float or (n,) float — longest distance along the ray

    Returns
    -------
    t : (n,) float64 — distance to the hit, NaN on a miss
    face : (n,) int64 — hit triangle, -1 on a miss
    bary : (n, 3) float64 — barycentric coordinates of the hit in that triangle
    """
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    centre = vertices.mean(axis=0)
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=(vertices - centre).astype(np.float32), indices=faces.astype(np.int32))
    n = len(origins)
    t_max = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (n,))
    face = np.empty(n, dtype=np.int64)
    for s in range(0, n, _RAY_CHUNK):
        e = min(n, s + _RAY_CHUNK)
        result = scene.run(
            (origins[s:e] - centre).astype(np.float32),
            directions[s:e].astype(np.float32),
            dists=(t_max[s:e] * (1 + 1e-6)).astype(np.float32),
            output=1,
        )
        face[s:e] = result["primID"]
    t = np.full(n, np.nan)
    bary = np.zeros((n, 3))
    hit = np.nonzero(face >= 0)[0]
    tri = vertices[faces[face[hit]]]
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    d = directions[hit]
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    tvec = origins[hit] - tri[:, 0]
    b1 = np.einsum("ij,ij->i", tvec, pvec) / det
    qvec = np.cross(tvec, e1)
    b2 = np.einsum("ij,ij->i", d, qvec) / det
    t[hit] = np.einsum("ij,ij->i", e2, qvec) / det
    bary[hit] = np.stack([1 - b1 - b2, b1, b2], axis=1)
    return t, face, bary


# -------------------------------------------------------------------------------- per texel


@dataclass(frozen=True)
class TexelTruth:
    """Ground truth at the covered texel centres of one case at one resolution.

    Attributes
    ----------
    resolution : int
    texels : (n,) int64 — flat indices ``row * W + col``, row 0 = top (v = 1)
    faces : (n,) int64 — covering low-poly face
    bary : (n, 3) float64
    P : (n, 3) float64 — texel centre on the low-poly, object units
    N : (n, 3) float64 — unit interpolated smooth normal of the low-poly
    h_mesh : (n,) float64 — exact ray-cast height on the high-poly triangles, first surface met
        coming from ``P + front N`` (Blender's rule); NaN = miss
    h_nearest : (n,) float64 — the same window, the hit nearest to ``P`` (ours); equal to
        ``h_mesh`` wherever the ray crosses the high surface once
    n_mesh : (n, 3) float64 — high-poly angle-weighted vertex normals interpolated at the hit
    h_analytic, n_analytic : (n,) and (n, 3) float64 or None — analytic surface (bumped spheres)
    """

    resolution: int
    texels: np.ndarray
    faces: np.ndarray
    bary: np.ndarray
    P: np.ndarray
    N: np.ndarray
    h_mesh: np.ndarray
    h_nearest: np.ndarray
    n_mesh: np.ndarray
    h_analytic: Optional[np.ndarray] = None
    n_analytic: Optional[np.ndarray] = None

    @property
    def hit(self):
        return np.isfinite(self.h_mesh)


def low_samples(low, points_faces, bary):
    """Position and unit smooth normal on a :class:`bench.meshes.LowMesh` at barycentric samples.

    Returns
    -------
    P : (n, 3) float64
    N : (n, 3) float64 — unit
    """
    P = texels_mod.interpolate(low.corner_positions, points_faces, bary)
    N = texels_mod.interpolate(low.corner_normals, points_faces, bary)
    return P, N / np.linalg.norm(N, axis=1, keepdims=True)


def rays_truth(high_vertices, high_faces, P, N, front, back, bump=None, high_normals=None):
    """Exact (and analytic) heights and normals along the rays ``P + h N``, h from front to -back.

    Parameters
    ----------
    high_vertices : (nv, 3) float64
    high_faces : (nf, 3) int
    P, N : (n, 3) float64 — ray anchors on the low and unit directions (outward)
    front, back : float
    bump : bench.cases.Bump or None
    high_normals : (nv, 3) float64, optional — vertex normals (default angle-weighted)

    Returns
    -------
    dict with ``h_mesh``, ``h_nearest``, ``n_mesh`` and (with ``bump``) ``h_analytic``, ``n_analytic``
    """
    t, face, bary = cast_first_hit(high_vertices, high_faces, P + front * N, -N, front + back)
    h_mesh = front - t
    t_out, _, _ = cast_first_hit(high_vertices, high_faces, P, N, front)
    t_in, _, _ = cast_first_hit(high_vertices, high_faces, P, -N, back)
    h_nearest = np.where(np.nan_to_num(t_out, nan=np.inf) <= np.nan_to_num(t_in, nan=np.inf), t_out, -t_in)
    if high_normals is None:
        high_normals = smooth_normals(high_vertices, high_faces)
    n_mesh = np.full(P.shape, np.nan)
    hit = face >= 0
    n_mesh[hit] = texels_mod.interpolate(high_normals[high_faces], face[hit], bary[hit])
    n_mesh[hit] /= np.linalg.norm(n_mesh[hit], axis=1, keepdims=True)
    out = {"h_mesh": h_mesh, "h_nearest": h_nearest, "n_mesh": n_mesh, "h_analytic": None, "n_analytic": None}
    if bump is not None:
        h = intersect_bump(P, N, h_mesh, -back, front, bump.amplitude, bump.frequency)
        normal = np.full(P.shape, np.nan)
        ok = np.isfinite(h)
        normal[ok] = bump_normal(P[ok] + h[ok, None] * N[ok], bump.amplitude, bump.frequency)
        out["h_analytic"], out["n_analytic"] = h, normal
    return out


def texel_truth(case, resolution, low=None, high=None, high_normals=None, chunk=1 << 20):
    """Ground truth for every covered texel of ``case`` at ``resolution`` x ``resolution``.

    Parameters
    ----------
    case : bench.cases.Case
    resolution : int
    low : LowMesh, optional — ``read_obj_low(case.low)`` when omitted
    high : ((nv, 3), (nf, 3)) arrays, optional — ``read_high(case.high)`` when omitted
    high_normals : (nv, 3) float64, optional — angle-weighted vertex normals of ``high``
    chunk : int
        Texels per batch (bounds memory).

    Returns
    -------
    TexelTruth
    """
    low = read_obj_low(case.low) if low is None else low
    high_v, high_f = read_high(case.high) if high is None else high
    if high_normals is None:
        high_normals = smooth_normals(high_v, high_f)
    texels, faces, bary = texels_mod.rasterize(low.corner_uvs, resolution)
    P, N = low_samples(low, faces, bary)
    parts = [
        rays_truth(high_v, high_f, P[s : s + chunk], N[s : s + chunk], case.front, case.back, case.bump, high_normals)
        for s in range(0, len(P), chunk)
    ]
    if not parts:
        parts = [rays_truth(high_v, high_f, P, N, case.front, case.back, case.bump, high_normals)]
    merged = {key: (None if parts[0][key] is None else np.concatenate([p[key] for p in parts])) for key in parts[0]}
    return TexelTruth(resolution, texels, faces, bary, P, N, **merged)
