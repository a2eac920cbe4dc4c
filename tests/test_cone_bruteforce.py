"""The relaxed cone map bake against an O(N^2) brute force of its definition (pipeline/geometry/cone.py).

Definition (pipeline.geometry.cone, docs/CONE.md): depth texels are solid columns; a ray exits the
height field only through a wall from texel a to a deeper 4-neighbour b; the cone ratio of texel
s is min(max_ratio, min over walls with depth[a] < depth[s] and s's centre on a's side of
dist_uv(centre of s, wall segment) / (depth[s] - depth[a])), at least half a texel per unit depth.
"""

import numpy as np
import pytest
from scipy import ndimage

from pipeline.geometry.cone import decode_cone, encode_cone, relaxed_cone_map


def brute_cone(depth, max_ratio=1.0):
    """Every texel against every wall, borders clamped (no wrap)."""
    h, w = depth.shape
    walls = []  # (depth of a, wall endpoints p0, p1 in uv, unit normal pointing from the wall into a)
    for r in range(h):
        for c in range(w):
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                rr, cc = r + dr, c + dc
                if not (0 <= rr < h and 0 <= cc < w) or not depth[rr, cc] > depth[r, c]:
                    continue
                if dc:
                    u = (c + (dc > 0)) / w
                    p0, p1, side = (u, 1 - (r + 1) / h), (u, 1 - r / h), (-dc, 0)
                else:
                    v = 1 - (r + (dr > 0)) / h
                    p0, p1, side = (c / w, v), ((c + 1) / w, v), (0, dr)  # row +1 = lower v
                walls.append((depth[r, c], np.array(p0), np.array(p1), np.array(side, float)))
    out = np.empty((h, w))
    for r in range(h):
        for c in range(w):
            s = np.array([(c + 0.5) / w, 1 - (r + 0.5) / h])
            best = max_ratio
            for da, p0, p1, n in walls:
                if da < depth[r, c] and np.dot(s - p0, n) >= 0:
                    d = p1 - p0
                    t = np.clip(np.dot(s - p0, d) / np.dot(d, d), 0.0, 1.0)
                    best = min(best, np.linalg.norm(s - (p0 + t * d)) / (depth[r, c] - da))
            out[r, c] = max(best, 0.5 / max(h, w))
    return out


def smooth_random(shape, seed, sigma=1.5):
    d = ndimage.gaussian_filter(np.random.default_rng(seed).random(shape), sigma)
    return ((d - d.min()) / (d.max() - d.min())).astype(np.float32)


def pit(shape):
    d = np.zeros(shape, np.float32)
    d[shape[0] // 2, shape[1] // 2] = 1.0
    return d


def step(shape):
    d = np.zeros(shape, np.float32)
    d[:, shape[1] // 2 :] = 0.6
    return d


@pytest.mark.parametrize(
    "depth",
    [smooth_random((14, 11), 3), smooth_random((12, 12), 7, 0.8), pit((9, 13)), step((10, 10))],
    ids=["smooth-nonsquare", "rough", "pit", "step"],
)
def test_cone_map_equals_brute_force(depth):
    got = relaxed_cone_map(depth, tile=False)
    expect = brute_cone(depth.astype(np.float64))
    # exact up to float32 arithmetic in the vectorised bake
    assert np.abs(got - expect).max() < 1e-6


def test_flat_map_gets_the_widest_cone():
    assert np.all(relaxed_cone_map(np.full((8, 8), 0.3, np.float32), tile=False) == 1.0)


def test_encoding_rounds_down_and_round_trips():
    ratio = relaxed_cone_map(smooth_random((16, 16), 1), tile=False)
    back = decode_cone(encode_cone(ratio))
    assert np.all(back <= ratio + 1e-12)
    assert np.abs(np.sqrt(back) - np.sqrt(ratio)).max() <= 1.0 / 65535 + 1e-9
