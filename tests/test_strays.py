"""Stray hits without SciPy: the fences' percentiles and the regions match numpy / SciPy to the
bit, the clearance test (pipeline/bake/hits.py) rejects rays that skim their low face or meet
another part of the low surface and keeps peaks, and a low-poly equal to its high-poly bakes
zeros. Data: generated meshes and maps, tests/data (teapot).
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from helpers.data import mesh_file
from helpers.meshes import write_obj
from pipeline.bake.closest import SurfaceNear, closest_on_triangles
from pipeline.bake.hits import CLEARANCE, height_noise, skimming_hits
from pipeline.bake.prepare import LowPoly
from pipeline.geometry.outliers import label_regions, robust_range, stray_hits

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_robust_range_is_numpys_percentile(dtype):
    """The partial sort gives np.percentile of the float64 heights to the bit, ties and tiny
    samples included."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 7, 1000, 4097, 100_003):
        for values in (rng.standard_normal(n), np.round(rng.standard_normal(n), 1), rng.uniform(-1e-7, 1e-7, n)):
            h = values.astype(dtype).reshape(1, -1)
            valid = rng.random(h.shape) < 0.9
            valid[0, 0] = True
            for q in (0.1, 1.0, 25.0):
                want = np.percentile(h[valid].astype(np.float64), [q, 100.0 - q])
                assert robust_range(h, valid, q) == (float(want[0]), float(want[1])), (n, q)


def test_regions_are_scipys_labels():
    """8-connected regions over the candidates alone, numbered as scipy.ndimage.label numbers
    them (random masks, sparse to dense, touching the map's edges)."""
    ndimage = pytest.importorskip("scipy.ndimage")
    rng = np.random.default_rng(1)
    for density in (0.002, 0.05, 0.3, 0.6, 0.9):
        mask = rng.random((97, 131)) < density
        r, c = np.nonzero(mask)
        labels, n = label_regions(r, c, mask.shape)
        want, n_want = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
        assert n == n_want and np.array_equal(labels, want[r, c]), density
    assert label_regions(np.zeros(0, int), np.zeros(0, int), (4, 4))[1] == 0


def test_stray_rule_imports_no_scipy():
    """The rejection on a map with candidates of every kind (a patch, specks, a streak, a cone),
    and the clearance test, run in a fresh interpreter without importing SciPy (its import alone
    cost the bake 0.1-0.5 s)."""
    code = (
        "import sys, numpy as np\n"
        "from pipeline.geometry.outliers import stray_hits\n"
        "from pipeline.bake.closest import SurfaceNear\n"
        "rng = np.random.default_rng(2)\n"
        "h = np.sin(np.mgrid[0:256, 0:256][1] / 20.0).astype(np.float32)\n"
        "h[100:106, 100:106] = 9.0\n"
        "h[rng.integers(0, 256, 20), rng.integers(0, 256, 20)] = 7.0\n"
        "rej, info = stray_hits(h, np.ones(h.shape, bool))\n"
        "assert rej.sum() >= 36 and info['regions'] > 1, info\n"
        "tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])\n"
        "assert SurfaceNear(tri, np.array([[0, 1, 2]])).within(np.array([[0.2, 0.2, 0.05]]), 0.1).all()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'scipy')\n"
        "assert not bad, bad\n"
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]


def random_triangles(rng, m):
    """A soup of m triangles of assorted sizes in the unit cube, a few of them outsized."""
    centre = rng.uniform(0, 1, (m, 1, 3))
    size = rng.uniform(0.005, 0.05, (m, 1, 1))
    size[: max(1, m // 100)] = 0.8  # outsized: measured for every query
    return centre + size * rng.standard_normal((m, 3, 3))


def test_surface_near_matches_brute_force():
    """Against every triangle measured: the same answer for every point, at radii from a tenth of
    a triangle to many triangles (several grid levels)."""
    rng = np.random.default_rng(3)
    tri = random_triangles(rng, 600)
    positions, faces = tri.reshape(-1, 3), np.arange(len(tri) * 3).reshape(-1, 3)
    near = SurfaceNear(positions, faces)
    assert len(near.big) > 0
    points = rng.uniform(-0.1, 1.1, (3000, 3))
    radius = np.exp(rng.uniform(np.log(1e-4), np.log(0.5), 3000))
    closest, _ = closest_on_triangles(points[:, None, :], tri[None])
    distance = np.linalg.norm(closest - points[:, None, :], axis=2).min(axis=1)
    got = near.within(points, radius)
    assert np.array_equal(got, distance < radius)
    assert 0.1 < got.mean() < 0.9  # both answers are exercised


def flat_low(normal):
    """The quad z = 0 over [-1, 1]^2 (UVs = (x + 1) / 2), every vertex normal ``normal``."""
    positions = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    n = np.tile(np.asarray(normal, float) / np.linalg.norm(normal), (4, 1))
    t = np.tile([1.0, 0, 0, 1], (4, 1)).astype(np.float32)
    return LowPoly(positions, n, (positions[:, :2] + 1) / 2, t, np.array([[0, 1, 2], [0, 2, 3]]), {})


def face_map(low, res):
    """The low-poly face under each texel centre at res² (-1 where none)."""
    from pipeline.geometry.raster import rasterize

    index, face, _ = rasterize(low.uvs[low.faces], res, res)
    out = np.full(res * res, -1)
    out[index] = face
    return out.reshape(res, res)


def relief_with_spikes(res):
    h = 0.01 * np.sin(np.mgrid[0:res, 0:res][1] * 2 * np.pi / res).astype(np.float32)
    r, c = np.mgrid[0:res, 0:res]
    for r0, c0 in ((40, 40), (100, 150), (200, 60)):
        d = np.hypot(r - r0, c - c0)
        h += np.where(d < 4, 0.3 * (1 - d / 4), 0.0).astype(np.float32)
    return h


def test_clearance_keeps_peaks_and_rejects_skimming_rays():
    """Spikes 30 x the relief on a flat low face with straight normals: every hit lies its whole
    ray length above the face, nothing is rejected. The same heights with normals tilted 80°
    from the face: the rays leave 10° above the face's plane, their hits keep cos 80° = 0.17 of
    their length from it (< 0.25): the tails are rejected, in rounds, down to the relief (a cage
    along the tilted normals, the same; a cage straight above, none). Heights within the noise
    are not tested."""
    res = 256
    h = relief_with_spikes(res)
    valid = np.ones(h.shape, bool)
    straight = flat_low([0, 0, 1])
    face = face_map(straight, res)
    rejected, info, settled = skimming_hits(h, valid, face, straight)
    assert not rejected.any() and info["rounds"] == 1 and info["tested"] > 0
    assert settled == robust_range(h, valid)

    tilted = flat_low([np.sin(np.radians(80)), 0, np.cos(np.radians(80))])
    rejected, info, _ = skimming_hits(h, valid, face, tilted)
    assert rejected[h > 0.05].all() and info["rounds"] > 1
    assert np.cos(np.radians(80)) < CLEARANCE
    cage = tilted.positions + 0.5 * tilted.normals
    assert np.array_equal(skimming_hits(h, valid, face, tilted, cage=cage)[0], rejected)
    # a cage straight above the face: the rays run along +z (the heights are their projection on
    # the tilted normal), every hit lies its whole ray length above the face: all kept
    assert not skimming_hits(h, valid, face, tilted, cage=tilted.positions + [0, 0, 0.5])[0].any()
    assert not skimming_hits(h, valid, face, tilted, noise=1.0)[0].any()


def test_clearance_rejects_hits_on_another_part():
    """Two parallel plates 0.1 apart, the low-poly: rays from the lower plate that reach 0.1
    up meet the upper plate's surface (as on a low-poly equal to its high-poly, where a ray that
    misses its own face meets another part): rejected; hits 0.05 up keep half their length."""
    res = 128
    low = flat_low([0, 0, 1])
    upper = low.positions + [0, 0, 0.1]
    two = LowPoly(
        np.concatenate([low.positions, upper]),
        np.concatenate([low.normals, -low.normals]),
        np.concatenate([low.uvs * [0.5, 1], low.uvs * [0.5, 1] + [0.5, 0]]),
        np.concatenate([low.tangents, low.tangents]),
        np.concatenate([low.faces, low.faces[:, ::-1] + 4]),
        {},
    )
    face = face_map(two, res)  # the lower plate fills the left half of the atlas
    valid = (face >= 0) & (face < 2)
    h = np.where(valid, 0.002 * np.cos(np.arange(res) / 5.0)[None, :], 0.0).astype(np.float32)
    ramp = 1e-4 * np.arange(6).reshape(2, 3)
    h[10:12, 10:13] = 0.1 + ramp  # on the upper plate
    h[60:62, 20:23] = 0.05 + ramp  # halfway up
    rejected, info, _ = skimming_hits(h, valid, face, two)
    assert rejected[10:12, 10:13].all() and not rejected[60:62, 20:23].any()
    assert not rejected[h < 0.01].any() and info["tested"] >= 12, info


def test_low_poly_equal_to_high_poly_bakes_zeros(tmp_path):
    """The teapot decimated to 2000 faces, baked onto itself at 512²: rays from points on the
    surface that miss their own face (where the smooth normals turn more than 90° from it) meet
    other parts of the model; those hits are rejected and the closest point, the texel's own
    point, answers: every covered texel has a height within the noise floor of zero (before,
    0.03 % of the texels stayed misses)."""
    from pipeline.asset.images import read_image
    from pipeline.bake import BakeConfig, bake
    from pipeline.bake.lowpoly import decimate
    from pipeline.bake.meshio import load_mesh

    mesh = load_mesh(mesh_file("teapot.obj"))
    pos, faces = decimate(mesh.positions, mesh.faces, 2000)
    same = write_obj(tmp_path / "teapot_2000.obj", pos, faces)
    m = bake(BakeConfig(high=same, low=same, out=str(tmp_path / "a"), resolution=512, quiet=True))
    st = m["stats"]
    noise = st["stray_test"]["noise"]
    assert noise == pytest.approx(height_noise(pos), rel=1e-6) and noise < 1e-5
    assert st["stray_test"]["skimming"]["rejected"] > 0  # such hits were there
    assert st["miss_rate"] == 0.0
    h = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0]
    mask = read_image(os.path.join(m["_dir"], "mask.png"))[:, :, 0] > 0.5
    assert np.abs(h[mask]).max() <= noise
    # the range test against the floor: the heights are rounding, their range is within it
    lo, hi = robust_range(h, mask)
    assert h[mask].max() - h[mask].min() <= 2.0 * max(hi - lo, noise)


def test_stray_hits_noise_floor():
    """A map of rounding noise (mostly 1e-9, a long tail up to 3e-6, as a low-poly equal to its
    high-poly bakes) with one real 0.5 patch: with the noise floor the noise has no candidates;
    the patch is judged as before."""
    rng = np.random.default_rng(4)
    h = np.clip(1e-9 * rng.standard_cauchy((128, 128)), -3e-6, 3e-6).astype(np.float32)
    valid = np.ones(h.shape, bool)
    assert stray_hits(h, valid)[1]["candidates"] > 0  # the noise's own tails
    rejected, info = stray_hits(h, valid, noise=1e-5)
    assert info["candidates"] == 0 and not rejected.any()
    h[50:53, 50:53] = 0.5  # a patch of another surface, on a cliff
    rejected, info = stray_hits(h, valid, noise=1e-5)
    assert rejected[50:53, 50:53].all() and rejected.sum() == 9
