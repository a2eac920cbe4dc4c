"""Stray-hit rejection, closest points and the robust probe distance: the pure kernels against
generated data with known answers (pipeline/geometry/outliers.py, pipeline/bake/closest.py,
pipeline/bake/distances.py).
"""

import numpy as np
import pytest

from pipeline.bake.closest import ClosestPoints, closest_on_triangles
from pipeline.bake.distances import surface_extent
from pipeline.geometry.outliers import robust_range, stray_hits

N = 512


def relief(n=N):
    """A smooth relief of amplitude 1 over an n x n map (two periods each way)."""
    y, x = np.mgrid[0:n, 0:n] / n
    return (np.sin(4 * np.pi * x) * np.cos(4 * np.pi * y)).astype(np.float32)


def cone(h, r0, c0, radius, height):
    """Add a cone (linear slopes) of ``radius`` texels rising ``height`` at (r0, c0); its texels."""
    r, c = np.mgrid[0 : h.shape[0], 0 : h.shape[1]]
    d = np.hypot(r - r0, c - c0)
    inside = d < radius
    h[inside] += (height * (1 - d / radius))[inside]
    return inside


def ratio(h, valid):
    lo, hi = robust_range(h, valid)
    return (h[valid].max() - h[valid].min()) / (hi - lo)


def test_tall_thin_spikes_keep_their_true_maximum():
    """Three cones 5 texels in radius, 8 x the relief's amplitude: < 0.1 % of the texels, far
    outside the bulk, but entered by slopes: nothing of them is rejected, the maximum is kept."""
    h = relief()
    spikes = np.zeros_like(h, dtype=bool)
    for r0, c0 in ((100, 100), (300, 257), (420, 60)):
        spikes |= cone(h, r0, c0, 5.0, 8.0)
    assert spikes.mean() < 0.001
    valid = np.ones_like(spikes)
    rejected, info = stray_hits(h, valid)
    assert info["candidates"] > 0  # they do lie beyond the fences
    assert not rejected.any(), np.argwhere(rejected)[:5]
    kept = h[valid & ~rejected]
    assert kept.max() == pytest.approx(h.max(), rel=0.01)


def test_strays_are_rejected_and_the_range_shrinks():
    """A patch of another surface (6 x 6 at +12), specks (+-5 .. 30) and a one-texel streak that
    climbs to 6 (a ray grazing a crease): all rejected, nothing of the relief."""
    rng = np.random.default_rng(1)
    h = relief()
    stray = np.zeros_like(h, dtype=bool)
    h[200:206, 200:206] = 12.0 + 0.01 * rng.standard_normal((6, 6))
    stray[200:206, 200:206] = True
    rr, cc = rng.integers(10, N - 10, 30), rng.integers(10, N - 10, 30)
    h[rr, cc] = rng.choice([-1, 1], 30) * rng.uniform(5, 30, 30)
    stray[rr, cc] = True
    for k, value in enumerate((2.5, 3.5, 4.5, 6.0, 4.0)):  # the streak, along a diagonal
        h[400 + k, 300 + k] = value
        stray[400 + k, 300 + k] = True
    valid = np.ones_like(stray)
    assert ratio(h, valid) > 10
    rejected, info = stray_hits(h, valid)
    assert rejected[stray].all(), np.argwhere(stray & ~rejected)
    assert not rejected[~stray].any(), np.argwhere(rejected & ~stray)[:5]
    assert ratio(h, valid & ~rejected) <= 2.0
    assert info["rejected_local"] + info["rejected_regions"] == stray.sum()


def test_bimodal_relief_is_untouched():
    """Bricks and mortar (two levels 1 apart, 3-texel grooves) with noise: all inside the fences."""
    rng = np.random.default_rng(2)
    r, c = np.mgrid[0:256, 0:256]
    groove = (r % 32 < 3) | ((c + 16 * ((r // 32) % 2)) % 64 < 3)
    h = np.where(groove, -1.0, 0.0) + 0.02 * rng.standard_normal((256, 256))
    rejected, info = stray_hits(h.astype(np.float32), np.ones((256, 256), bool))
    assert not rejected.any() and info["candidates"] == 0


def test_rule_is_unit_free_and_orientation_free():
    """Scaling the heights or mirroring the map changes nothing but the scale / the mirror."""
    rng = np.random.default_rng(3)
    h = relief(256)
    rr, cc = rng.integers(0, 256, 40), rng.integers(0, 256, 40)
    h[rr, cc] = rng.uniform(3, 9, 40)
    cone(h, 128, 128, 6, 7.0)
    valid = rng.random((256, 256)) > 0.05  # with misses among the hits
    base, _ = stray_hits(h, valid)
    assert base.any()
    assert np.array_equal(stray_hits(h * 1e-3, valid)[0], base)
    assert np.array_equal(stray_hits(-h, valid)[0], base)
    assert np.array_equal(stray_hits(h[::-1, ::-1].copy(), valid[::-1, ::-1].copy())[0], base[::-1, ::-1])
    assert np.array_equal(stray_hits(h.T.copy(), valid.T.copy())[0], base.T)


def test_rejected_are_hits_only():
    h = relief(64)
    valid = np.zeros((64, 64), bool)
    valid[10:50, 10:50] = True
    h[~valid] = 1e6  # values under misses are never looked at
    rejected, info = stray_hits(h, valid)
    assert not rejected.any() and info["candidates"] == 0
    assert stray_hits(h, np.zeros((64, 64), bool))[0].sum() == 0


def sphere_mesh(subdiv=3):
    """An icosphere of radius 1 (outward CCW faces)."""
    t = (1 + 5**0.5) / 2
    v = [
        [-1, t, 0],
        [1, t, 0],
        [-1, -t, 0],
        [1, -t, 0],
        [0, -1, t],
        [0, 1, t],
        [0, -1, -t],
        [0, 1, -t],
        [t, 0, -1],
        [t, 0, 1],
        [-t, 0, -1],
        [-t, 0, 1],
    ]
    f = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ]
    v = np.array(v, float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array(f)
    for _ in range(subdiv):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(f)
        a, b, c = (inv[:m] + len(v), inv[m : 2 * m] + len(v), inv[2 * m :] + len(v))
        f = np.concatenate(
            [
                np.stack([f[:, 0], a, c], 1),
                np.stack([f[:, 1], b, a], 1),
                np.stack([f[:, 2], c, b], 1),
                np.stack([a, b, c], 1),
            ]
        )
        v = np.concatenate([v, mid])
    return v, f


def test_closest_points_match_brute_force():
    """Against every triangle measured: same distance (exact), barycentrics reproduce the point."""
    v, f = sphere_mesh(3)
    rng = np.random.default_rng(4)
    d = rng.standard_normal((800, 3))
    q = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.7, 1.3, (800, 1))
    c, face, bary = ClosestPoints(v, f).query(q)
    allc, _ = closest_on_triangles(q[:, None, :], v[f][None])
    best = np.linalg.norm(allc - q[:, None], axis=2).min(axis=1)
    assert np.abs(np.linalg.norm(c - q, axis=1) - best).max() < 1e-12
    assert np.abs(np.einsum("kc,kcj->kj", bary, v[f[face]]) - c).max() < 1e-12
    assert bary.min() >= -1e-12 and np.abs(bary.sum(axis=1) - 1).max() < 1e-12
    # the sphere's tessellation error bounds the distance to the unit sphere
    assert np.abs(best - np.abs(np.linalg.norm(q, axis=1) - 1)).max() < 0.02


def test_closest_on_triangle_regions():
    """Points in each Voronoi region of one triangle: corner, edge and face answers."""
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    p = np.array([[-1, -1, 0], [2, -0.5, 0], [-0.5, 2, 0.3], [0.5, -1, 0], [-1, 0.5, 0], [1, 1, 0], [0.2, 0.2, 5]])
    want = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0, 0], [0, 0.5, 0], [0.5, 0.5, 0], [0.2, 0.2, 0]])
    c, _ = closest_on_triangles(p, np.broadcast_to(tri, (len(p), 3, 3)))
    assert np.abs(c - want).max() < 1e-12


def test_surface_extent_cuts_at_the_first_jump():
    rng = np.random.default_rng(5)
    d = rng.uniform(0, 1, 10000)
    assert surface_extent(d) == pytest.approx(d.max())
    with_strays = np.concatenate([d, [9.0, 30.0]])  # two probes that saw something else
    assert surface_extent(with_strays) == pytest.approx(d.max())
    graded = np.concatenate([d, np.linspace(1.0, 3.0, 40)])  # a peak the probes climb
    assert surface_extent(graded) == pytest.approx(3.0)
