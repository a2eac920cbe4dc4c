"""Relaxed cone maps (pipeline/geometry/cone.py) against brute force, analytic shapes and ray marching.

The height field is the one pipeline/geometry/cone.py and docs/CONE.md document: texel columns
(nearest depth), a ray leaves it only through a side of a texel whose 4-neighbour is deeper. Three
references, written independently of the kernel:

- ``_brute_cone``: every texel against every descending side as a segment in UV (texel centres
  from the documented row convention), O(N^2);
- ``_traced_cone``: 2-D rays from each texel centre through the texel grid (exact crossings),
  aimed just either side of every grid vertex and along the axes, which is where the nearest exit
  of each side lies: the smallest crossing distance / depth difference over exits;
- ray marching: 3-D rays stepped with the cone map (the shader's rule and a texel-exact variant)
  against a fine linear search.
"""

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from helpers.data import GODOT
from pipeline.asset.cone_png import read_cone_png, write_cone_png
from pipeline.asset.images import image_info, read_image
from pipeline.geometry import cone as cone_mod
from pipeline.geometry.cone import (
    CONE_RATIO_MAX,
    decode_cone,
    descending_sides,
    encode_cone,
    encode_cone_codes,
    relaxed_cone_map,
)

BRICKS = GODOT / "texture_bricks_depth.jpg"


def _smooth(shape, sigma, seed, levels=None):
    """Random smooth depth in [0, 1] (tileable); ``levels`` quantises it (terraces, ties, flats)."""
    x = gaussian_filter(np.random.default_rng(seed).random(shape), sigma, mode="wrap")
    x = (x - x.min()) / (x.max() - x.min())
    if levels:
        x = np.round(x * levels) / levels
    return x.astype(np.float32)


# --- reference 1: brute force over side segments --------------------------------------------------


def _side_segments(depth, tile):
    """Every descending side as a UV segment: (u0, v0, u1, v1), the shallow texel's depth, and the
    side's outward normal (nu, nv) (from the shallow texel towards the deeper neighbour)."""
    h, w = depth.shape
    segs, depths, normals = [], [], []
    for r in range(h):
        for c in range(w):
            # texel (r, c) covers u in [c/w, (c+1)/w], v in [1 - (r+1)/h, 1 - r/h]
            u0, u1, v0, v1 = c / w, (c + 1) / w, 1 - (r + 1) / h, 1 - r / h
            for (nr, nc), seg, normal in (
                ((r, c + 1), (u1, v0, u1, v1), (1, 0)),
                ((r, c - 1), (u0, v0, u0, v1), (-1, 0)),
                ((r + 1, c), (u0, v0, u1, v0), (0, -1)),
                ((r - 1, c), (u0, v1, u1, v1), (0, 1)),
            ):
                if tile:
                    nr, nc = nr % h, nc % w
                elif not (0 <= nr < h and 0 <= nc < w):
                    continue
                if depth[nr, nc] > depth[r, c]:
                    segs.append(seg)
                    depths.append(depth[r, c])
                    normals.append(normal)
    return np.array(segs, float).reshape(-1, 4), np.array(depths, float), np.array(normals, float).reshape(-1, 2)


def _brute_cone(depth, tile=True, max_ratio=1.0, texels=None):
    """The definition, texel by texel (all of them, or the (row, column) pairs in ``texels``)."""
    depth = np.asarray(depth, np.float32)
    h, w = depth.shape
    segs, seg_depth, normals = _side_segments(depth, tile)
    shifts = [(su, sv) for su in (-1, 0, 1) for sv in (-1, 0, 1)] if tile else [(0, 0)]
    segs = np.concatenate([segs + [su, sv, su, sv] for su, sv in shifts])
    seg_depth = np.tile(seg_depth, len(shifts))
    normals = np.tile(normals, (len(shifts), 1))
    a, b = segs[:, :2], segs[:, 2:]
    whole = texels is None
    if whole:
        texels = [(r, c) for r in range(h) for c in range(w)]
    out = []
    for r, c in texels:
        p = np.array([(c + 0.5) / w, 1 - (r + 0.5) / h])
        d = float(depth[r, c])
        # a ray from p leaves through the side only going outwards: p behind the side's line
        behind = ((a - p) * normals).sum(axis=1) > 0
        t = np.clip(((p - a) * (b - a)).sum(axis=1) / ((b - a) ** 2).sum(axis=1), 0, 1)
        dist = np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)
        ok = behind & (seg_depth < d)
        out.append(min(max_ratio, (dist[ok] / (d - seg_depth[ok])).min(initial=np.inf)))
    return np.array(out).reshape(depth.shape) if whole else np.array(out)


# --- reference 2: 2-D rays through the texel grid -------------------------------------------------


def _traced_cone(depth, tile=True, max_ratio=1.0, eps=1e-7):
    """Smallest exit distance / depth difference over rays from each texel centre (texel units
    as (x = column, y = row) with a square map), aimed eps either side of every grid vertex
    within reach and along the 4 axes."""
    depth = np.asarray(depth, np.float64)
    n = depth.shape[0]
    assert depth.shape == (n, n)
    reach = n * max_ratio + 2  # texels: sides farther than this cannot beat max_ratio
    k = np.arange(-math.ceil(reach), math.ceil(reach) + 1)
    vx, vy = np.meshgrid(k - 0.5, k - 0.5)  # grid vertices relative to a texel centre
    keep = np.hypot(vx, vy) <= reach
    angles = np.arctan2(vy[keep], vx[keep])
    angles = np.concatenate([angles - eps, angles + eps, np.arange(4) * np.pi / 2])
    dx, dy = np.cos(angles), np.sin(angles)
    # crossing parameters (texel-units distance) of vertical lines x = x0 + 0.5 + j, horizontal alike
    steps = np.arange(math.ceil(reach) + 1) + 0.5
    with np.errstate(divide="ignore"):
        tx = steps[None, :] / np.abs(dx)[:, None]
        ty = steps[None, :] / np.abs(dy)[:, None]
    t = np.concatenate([tx, ty], axis=1)
    t = np.sort(np.where(t <= reach, t, np.inf), axis=1)
    # parameters just before / after each crossing: halfway to the neighbouring crossings
    t_next = np.concatenate([t[:, 1:], np.full((len(angles), 1), np.inf)], axis=1)
    mid = np.concatenate([np.zeros((len(angles), 1)), (t[:, :-1] + t[:, 1:]) / 2], axis=1)
    mid_after = np.where(np.isfinite(t_next), (t + t_next) / 2, t + 1e-3)

    def texel(r, c, tt):
        """Texel (row, column, on the map) at distance tt along each ray from texel (r, c)'s centre."""
        x = np.floor(c + 0.5 + tt * dx[:, None]).astype(int)
        y = np.floor(r + 0.5 + tt * dy[:, None]).astype(int)
        if tile:
            return y % n, x % n, np.ones(x.shape, bool)
        inside = (x >= 0) & (x < n) & (y >= 0) & (y < n)
        return np.clip(y, 0, n - 1), np.clip(x, 0, n - 1), inside

    out = np.full((n, n), float(max_ratio))
    for r in range(n):
        for c in range(n):
            d_s = depth[r, c]
            ya, xa, ina = texel(r, c, np.where(np.isfinite(t), mid, 0.0))
            yb, xb, inb = texel(r, c, np.where(np.isfinite(t), mid_after, 0.0))
            if not tile:  # the ray is followed only while it stays on the map
                gone = np.cumsum(~(ina & inb), axis=1) > 0
            else:
                gone = np.zeros(t.shape, bool)
            da, db = depth[ya, xa], depth[yb, xb]
            exit_ = np.isfinite(t) & ~gone & (db > da) & (da < d_s)
            ratio = np.where(exit_, t / n / np.where(exit_, d_s - da, 1.0), np.inf)
            out[r, c] = min(max_ratio, ratio.min())
    return out


# --- the kernel against the references ------------------------------------------------------------


def _noise(shape, seed):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


CASES = [  # name, depth, tile, most cones constrained
    ("smooth 24x24", lambda: _smooth((24, 24), 2.0, 1), True, True),
    ("smooth 24x24 clamp", lambda: _smooth((24, 24), 2.0, 1), False, True),
    ("terraced 24x24", lambda: _smooth((24, 24), 3.0, 2, levels=12), True, True),
    ("terraced 24x24 clamp", lambda: _smooth((24, 24), 3.0, 2, levels=12), False, True),
    ("non-square 20x28", lambda: _smooth((20, 28), 2.0, 3, levels=40), True, True),
    ("non-square 9x17 clamp", lambda: _smooth((9, 17), 1.5, 4), False, True),
    ("noise 16x16", lambda: _noise((16, 16), 5), True, True),
    # the kernel searches texels of a row in groups of 4: a last group of 3 (23 = 5 * 4 + 3)
    ("groups 11x23", lambda: _smooth((11, 23), 1.5, 8, levels=30), True, True),
    ("one row 1x7", lambda: _noise((1, 7), 6), True, False),
    ("tiny 3x2 clamp", lambda: _noise((3, 2), 7), False, False),
    ("one texel", lambda: np.full((1, 1), 0.5, np.float32), True, False),
]


@pytest.mark.parametrize("name,make,tile,constrained", CASES, ids=[c[0] for c in CASES])
def test_matches_brute_force(name, make, tile, constrained):
    depth = make()
    got = relaxed_cone_map(depth, tile=tile)
    assert got.dtype == np.float32 and got.shape == depth.shape
    want = _brute_cone(depth, tile)
    # the kernel evaluates the same minimum in float64 and rounds once to float32
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=0)
    assert got.min() >= 0.5 / min(depth.shape) * (1 - 1e-6)  # half a texel per unit depth at least
    if constrained:
        assert (got < 1).mean() > 0.5  # the case does constrain most cones


_SEARCH_PATHS_WANT = {}


@pytest.mark.parametrize("band_rows", [1, 3])
@pytest.mark.parametrize("tile", [True, False])
def test_search_paths_match_brute_force(monkeypatch, tile, band_rows):
    # bands of 1 and 3 rows (a texel starts from the answers of the texels before it in its band;
    # threads take whole bands), a non-power-of-two map (partial blocks at every level), narrow
    # capped cones (the search starts low in the pyramid) and wide ones (from its top)
    monkeypatch.setattr(cone_mod, "_BAND_ROWS", band_rows)
    depth = _smooth((26, 30), 2.5, 7, levels=30)
    if tile not in _SEARCH_PATHS_WANT:  # (the same for every band size)
        _SEARCH_PATHS_WANT[tile] = _brute_cone(depth, tile)
    for max_ratio in (1.0, 0.05):  # (the definition caps the minimum: brute(cap) = min(cap, brute(1)))
        np.testing.assert_allclose(
            relaxed_cone_map(depth, tile=tile, max_ratio=max_ratio),
            np.minimum(max_ratio, _SEARCH_PATHS_WANT[tile]),
            rtol=1e-6,
        )


def test_threads_do_not_change_the_map(monkeypatch):
    depth = _smooth((70, 45), 2.0, 15, levels=50)
    threaded = relaxed_cone_map(depth)
    monkeypatch.setattr(cone_mod, "_threads", lambda: 1)
    assert np.array_equal(relaxed_cone_map(depth), threaded)


@pytest.mark.parametrize("tile", [True, False])
def test_deep_pyramid_matches_brute_force_on_samples(tile):
    # 7 pyramid levels, blocks cut by the map's edges (120 x 100), pits that see far: texels
    # checked against the definition, spread over the map and over the range of ratios
    depth = _smooth((120, 100), 5.0, 16, levels=400)
    depth[np.random.default_rng(17).random(depth.shape) < 0.003] = 1.0
    cone = relaxed_cone_map(depth, tile=tile)
    order = np.argsort(cone, axis=None, kind="stable")
    picks = np.concatenate([order[:: order.size // 30], np.random.default_rng(18).choice(order.size, 10)])
    texels = [divmod(int(i), depth.shape[1]) for i in picks]
    want = _brute_cone(depth, tile, texels=texels)
    np.testing.assert_allclose([cone[r, c] for r, c in texels], want, rtol=1e-6)
    assert (cone < 1).mean() > 0.5 and (want < 0.1).any() and (want > 0.3).any()


def test_max_ratio_caps_and_matches_brute_force():
    depth = _smooth((20, 20), 2.0, 8)
    got = relaxed_cone_map(depth, max_ratio=0.3)
    np.testing.assert_allclose(got, _brute_cone(depth, True, 0.3), rtol=1e-6)
    assert got.max() == np.float32(0.3) and (got == np.float32(0.3)).mean() > 0.05


@pytest.mark.parametrize("tile", [True, False])
def test_matches_traced_rays(tile):
    # the definition itself: no ray from the axis exits inside the cone (kernel <= traced), and the
    # cone is as wide as that allows (traced rays aimed at the nearest exits find it)
    depth = _smooth((12, 12), 1.5, 9, levels=20)
    got = relaxed_cone_map(depth, tile=tile).astype(np.float64)
    traced = _traced_cone(depth, tile)
    assert np.all(got <= traced * (1 + 1e-6))
    np.testing.assert_allclose(got, traced, rtol=1e-5)


# --- analytic shapes -------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [0.0, 0.37, 1.0])
@pytest.mark.parametrize("tile", [True, False])
def test_flat_map_has_the_widest_cones(value, tile):
    got = relaxed_cone_map(np.full((16, 24), value, np.float32), tile=tile)
    assert np.all(got == np.float32(CONE_RATIO_MAX))


def test_single_pit_is_limited_only_by_its_copies():
    # a deep pit (depth 1) in a high plane (depth 0), 16 x 16: rays from the pit enter its walls
    # and, on a lone map, never come out; the plane's texels are the highest (nothing constrains)
    depth = np.zeros((16, 16), np.float32)
    depth[7, 9] = 1.0
    assert np.all(relaxed_cone_map(depth, tile=False) == np.float32(1.0))
    # tiled, a ray through the plane comes out into the next copy of the pit, through the side of
    # the texel before it: 15.5 texels along a row or column from the pit's centre
    tiled = relaxed_cone_map(depth, tile=True)
    assert tiled[7, 9] == pytest.approx(15.5 / 16, rel=1e-6)
    tiled[7, 9] = 1.0
    assert np.all(tiled == np.float32(1.0))


def test_single_bump_is_limited_by_its_far_corners():
    # one high texel (depth 0) at row 8, column 8 of a deep floor (depth 1), 16 x 16: a ray from a
    # floor texel leaves the bump through one of the sides facing away from it; the nearest such
    # point is a corner (or the middle of the far side, in line)
    depth = np.ones((16, 16), np.float32)
    depth[8, 8] = 0.0
    got = relaxed_cone_map(depth, tile=False)
    expect = {
        (8, 4): math.hypot(3.5, 0.5),  # 4 columns left, same row: the top/bottom sides' near ends
        (8, 7): math.hypot(0.5, 0.5),  # right next to it: a corner clip
        (4, 4): math.hypot(4.5, 3.5),  # diagonal: the far corners (9, 8) and (8, 9)
        (8, 12): math.hypot(3.5, 0.5),
        (2, 8): math.hypot(0.5, 5.5),  # straight above
    }
    for (r, c), texels in expect.items():
        assert got[r, c] == pytest.approx(texels / 16, rel=1e-6), (r, c)
    assert got[8, 8] == 1.0  # the bump itself: nothing is higher
    np.testing.assert_allclose(relaxed_cone_map(depth, tile=True), got, rtol=1e-6)  # copies are farther


@pytest.mark.parametrize("axis", [1, 0])
def test_step_tile_wraps_clamp_does_not(axis):
    # non-square 8 x 16: a high band (depth 0.2) and a deep band (depth 0.9) across `axis`
    h, w = 8, 16
    n = (w, h)[1 - axis]  # texels along the step's axis
    depth = np.full((h, w), 0.9, np.float32)
    if axis == 1:
        depth[:, : w // 2] = 0.2
    else:
        depth[: h // 2, :] = 0.2
    clamp = relaxed_cone_map(depth, tile=False)
    assert np.all(clamp == 1.0)  # deep band: rays into the high band never leave it (map ends)
    tiled = relaxed_cone_map(depth, tile=True)
    idx = np.arange(n // 2, n)  # deep band indices along the axis
    # leaving the high band by its far side, one way (index 0's outer side, wrapped) or the other
    # (the copy of the band's last texel, one period on)
    texels = np.minimum(idx + 0.5, n + n // 2 - 0.5 - idx)
    want = np.minimum(texels / n / (0.9 - 0.2), 1.0)
    got = tiled[:, n // 2 :] if axis == 1 else tiled[h // 2 :, :].T
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-6)
    high = tiled[:, : n // 2] if axis == 1 else tiled[: h // 2, :]
    assert np.all(high == 1.0)


def test_descending_sides_bits():
    depth = np.array([[0.5, 0.2, 0.5], [0.5, 0.5, 0.5]], np.float32)
    sides = descending_sides(depth, tile=False)
    assert sides[0, 1] == 1 | 2 | 4  # +column, -column and +row neighbours are deeper; no row above
    assert sides[0, 0] == 0 and sides[1, 1] == 0
    assert descending_sides(depth, tile=True)[0, 1] == 1 | 2 | 4 | 8  # the row above wraps to row 1


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="2-D"):
        relaxed_cone_map(np.zeros((4, 4, 1)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        relaxed_cone_map(np.full((4, 4), 1.5))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        relaxed_cone_map(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="max_ratio"):
        relaxed_cone_map(np.zeros((4, 4)), max_ratio=2.0)
    with pytest.raises(ValueError, match="max_ratio"):  # (below it the kernel's float32 bounds could underflow)
        relaxed_cone_map(np.zeros((4, 4)), max_ratio=2.0**-21)
    with pytest.raises(ValueError, match="texels a side"):
        relaxed_cone_map(np.zeros((1, 1 << 22), np.float32))


# --- encoding -------------------------------------------------------------------------------------


def test_encoding_round_trips_through_a_16_bit_png(tmp_path):
    cone = relaxed_cone_map(_smooth((32, 40), 2.0, 10))
    enc = encode_cone(cone)
    assert enc.min() >= 0 and enc.max() <= 1
    assert np.array_equal(enc * 65535, np.rint(enc * 65535))  # on the 16-bit grid
    dec = decode_cone(enc)
    assert np.all(dec <= cone)  # rounded down: never a wider cone than baked
    assert np.all(np.sqrt(cone.astype(np.float64)) - np.sqrt(dec) < 1 / 65535)  # and by under a step
    path = write_cone_png(tmp_path / "cone.png", cone)
    info = image_info(path)
    assert (info.width, info.height, info.channels, info.bits) == (40, 32, 1, 16)
    assert np.array_equal(read_cone_png(path), dec)
    # what a GL shader sees: the normalised texture value e, ratio = e * e
    e = read_image(path)[:, :, 0].astype(np.float64)
    np.testing.assert_allclose(e * e, dec, rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError):
        encode_cone(np.array([[1.5]]))


def test_codes_are_the_largest_whose_square_fits():
    """encode_cone_codes: the largest k with (k / 65535)^2 <= ratio in float64, for exact squares of
    the grid, their float64 neighbours either side and random ratios; NaN and negatives refused."""
    grid = (np.arange(65536) / 65535.0) ** 2
    ratio = np.concatenate(
        [grid, np.nextafter(grid, 0.0), np.clip(np.nextafter(grid, 2.0), 0.0, 1.0)]
        + [np.random.default_rng(3).random(20000) ** p for p in (1, 4)]
    )
    k = encode_cone_codes(ratio).astype(np.int64)
    assert np.all((k / 65535.0) ** 2 <= ratio)
    assert np.all(((k + 1) / 65535.0) ** 2 > ratio)
    assert np.array_equal(encode_cone(ratio), k / 65535.0)
    for bad in (np.array([np.nan]), np.array([-1e-9])):
        with pytest.raises(ValueError):
            encode_cone_codes(bad)


# --- ray marching ---------------------------------------------------------------------------------


class _Field:
    """The texel-column height field of a tiled depth map, sampled nearest (row 0 = v = 1)."""

    def __init__(self, depth, cone):
        self.depth = np.asarray(depth, np.float64)
        self.cone = np.asarray(cone, np.float64)
        self.h, self.w = depth.shape

    def texel(self, uv):
        col = np.floor(uv[:, 0] * self.w).astype(int) % self.w
        row = np.floor((1.0 - uv[:, 1]) * self.h).astype(int) % self.h
        return row, col

    def centre(self, uv):
        """The centre of the texel holding uv, in the same copy of the map as uv."""
        col = np.floor(uv[:, 0] * self.w)
        row = np.floor((1.0 - uv[:, 1]) * self.h)
        return np.stack([(col + 0.5) / self.w, 1.0 - (row + 0.5) / self.h], axis=1)

    def depth_at(self, uv):
        return self.depth[self.texel(uv)]

    def cone_at(self, uv):
        return self.cone[self.texel(uv)]


def _rays(n, seed):
    """Rays entering the top of the volume: start uv, uv per unit depth (view direction times the
    height scale, up to 80 degrees from the normal), in UV units."""
    rng = np.random.default_rng(seed)
    start = rng.random((n, 2))
    theta = np.arccos(rng.uniform(np.cos(np.radians(80)), 1.0, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    scale = rng.uniform(0.03, 0.15, n)  # height_scale_uv
    ds = np.stack([np.cos(phi), np.sin(phi)], axis=1) * (np.tan(theta) * scale)[:, None]
    return start, ds


def _linear_first_hit(field, start, ds, samples=8192):
    """Depth parameter of the first sample inside the height field (inf: none), fine steps."""
    t = (np.arange(1, samples + 1) / samples)[None, :]
    hit = np.full(len(start), np.inf)
    for i in range(0, len(start), 256):
        uv = start[i : i + 256, None, :] + ds[i : i + 256, None, :] * t[..., None]
        inside = t >= field.depth_at(uv.reshape(-1, 2)).reshape(uv.shape[:2])
        first = np.argmax(inside, axis=1)
        hit[i : i + 256] = np.where(inside.any(axis=1), t[0, first], np.inf)
    return hit


def _cone_march(field, start, ds, steps, exact):
    """Cone steps along each ray; returns (z before the last step, z after it).

    exact=False: the shader's rule, apex under the ray (step = c * h / (ray_ratio + c)).
    exact=True: the bake's guarantee, apex at the texel centre: the longest step that stays inside
    that cone, or, where the ray is outside it, to the texel's edge (empty space above the
    column); never skips by construction if the cone map is right.
    """
    ray_ratio = np.linalg.norm(ds, axis=1)
    z = np.zeros(len(start))
    z_prev = z.copy()
    for _ in range(steps):
        uv = start + ds * z[:, None]
        d, c = field.depth_at(uv), field.cone_at(uv)
        h = np.maximum(d - z, 0.0)
        if not exact:
            step = c * h / (ray_ratio + c)
        else:
            e = uv - field.centre(uv)
            inside_cone = np.linalg.norm(e, axis=1) <= c * h
            lo, hi = np.zeros(len(z)), h.copy()
            for _ in range(50):  # the segment inside a convex cone is [0, s*]: bisect s*
                mid = (lo + hi) / 2
                ok = np.linalg.norm(e + ds * mid[:, None], axis=1) <= c * (h - mid)
                lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
            # outside the cone: to the edge of the texel (plus a hair) or down to its top
            col, row = uv[:, 0] * field.w, (1.0 - uv[:, 1]) * field.h
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = np.where(
                    ds[:, 0] > 0,
                    (np.floor(col) + 1 - col) / (ds[:, 0] * field.w),
                    np.where(ds[:, 0] < 0, (np.floor(col) - col) / (ds[:, 0] * field.w), np.inf),
                )
                tr = np.where(
                    ds[:, 1] < 0,
                    (np.floor(row) + 1 - row) / (-ds[:, 1] * field.h),
                    np.where(ds[:, 1] > 0, (np.floor(row) - row) / (-ds[:, 1] * field.h), np.inf),
                )
            to_edge = np.minimum(np.minimum(tc, tr) + 1e-9, h)
            # both are safe from here, so is the longer (the cone step alone stalls on its boundary)
            step = np.maximum(np.where(inside_cone, lo, 0.0), to_edge)
        moving = h > 0
        z_prev = np.where(moving, z, z_prev)
        z = np.minimum(z + np.where(moving, step, 0.0), 1.0)
    return z_prev, z


@pytest.fixture(scope="module")
def marching_field():
    depth = _smooth((64, 64), 3.0, 11, levels=64)
    return _Field(depth, relaxed_cone_map(depth))


def test_texel_exact_cone_march_never_skips_the_first_hit(marching_field):
    start, ds = _rays(2000, 12)
    first = _linear_first_hit(marching_field, start, ds)
    z_prev, z = _cone_march(marching_field, start, ds, steps=300, exact=True)
    hit = np.isfinite(first)
    assert hit.mean() > 0.9
    # everything before the last step was empty: the first inside sample is not before it
    assert np.all(z_prev[hit] <= first[hit] + 1e-9)
    # and the march got there
    depth_at_end = marching_field.depth_at(start + ds * z[:, None])
    assert np.all(z[hit] >= depth_at_end[hit])


def test_shader_cone_march_with_binary_search_matches_linear_search(marching_field):
    # the shader's rule (apex under the ray, cone and depth read where the ray is) approximates
    # the bake's apex at the texel centre by under a texel: count how often that lets a ray clip
    # through a corner, and how close 16 cone steps + 8 binary steps land
    f = marching_field
    start, ds = _rays(4000, 13)
    first = _linear_first_hit(f, start, ds)
    z_prev, z = _cone_march(f, start, ds, steps=16, exact=False)
    lo, hi = z_prev.copy(), z.copy()
    for _ in range(8):
        mid = (lo + hi) / 2
        inside = mid >= f.depth_at(start + ds * mid[:, None])
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    found = hi
    hit = np.isfinite(first)
    skipped = z_prev[hit] > first[hit] + 1e-9
    assert skipped.mean() < 0.01  # measured 0.4 %: sub-texel clips of corners
    err_texels = np.abs(found[hit] - first[hit]) * np.linalg.norm(ds[hit], axis=1) * f.w  # along uv
    assert np.median(err_texels) < 0.01
    assert np.mean(err_texels < 0.5) > 0.985  # measured 99.1 %


# --- real data ------------------------------------------------------------------------------------


def test_real_depth_map_properties():
    depth = read_image(BRICKS, channel=0)[::8, ::8, 0]  # 125 x 125 of the 1000 x 1000 JPEG
    cone = relaxed_cone_map(depth)
    assert cone.shape == depth.shape
    assert cone.min() >= 0.5 / 125 * (1 - 1e-6) and cone.max() <= 1.0
    # the highest texels (depth 0) are unconstrained; deeper texels (mortar) have narrow cones
    assert np.all(cone[depth == depth.min()] == 1.0)
    deep = depth > np.quantile(depth, 0.9)
    assert np.median(cone[deep]) < np.median(cone[~deep])
    # spot-check 40 texels against the brute force definition
    picks = np.random.default_rng(14).choice(depth.size, 40, replace=False)
    texels = [divmod(int(i), depth.shape[1]) for i in picks]
    want = _brute_cone(depth, True, texels=texels)
    np.testing.assert_allclose([cone[r, c] for r, c in texels], want, rtol=1e-6)
