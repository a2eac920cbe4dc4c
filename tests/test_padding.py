"""Edge padding: the compiled feature transform against SciPy's, exactly (ties included)."""

import numpy as np
import pytest
from scipy import ndimage

from pipeline.geometry.padding import feature_transform, nearest_source, pad


def _scipy_nearest(source):
    ir, ic = ndimage.distance_transform_edt(~source, return_distances=False, return_indices=True)
    return ir.astype(np.int64) * source.shape[1] + ic


def _masks():
    rng = np.random.default_rng(7)
    yield "sparse", rng.random((97, 131)) < 0.002
    yield "dense", rng.random((64, 300)) < 0.4
    yield "single", np.pad(np.ones((1, 1), bool), ((40, 9), (3, 70)))
    # equidistant sources everywhere: every tie SciPy settles, settled the same way
    grid = np.zeros((120, 90), bool)
    grid[::6, ::4] = True
    yield "lattice", grid
    checker = np.add.outer(np.arange(50), np.arange(70)) % 7 == 0
    yield "diagonals", checker
    disc = np.hypot(*np.mgrid[-60:61, -60:61]) < 30.5
    yield "ring", disc & ~(np.hypot(*np.mgrid[-60:61, -60:61]) < 20.5)
    yield "column", np.pad(np.ones((200, 1), bool), ((0, 0), (100, 155)))


@pytest.mark.parametrize("name,source", list(_masks()))
@pytest.mark.parametrize("threads", [1, 3])
def test_feature_transform_is_scipys(name, source, threads):
    near = feature_transform(source, threads=threads)
    assert near.dtype == np.int32
    np.testing.assert_array_equal(near.astype(np.int64), _scipy_nearest(source))


def test_feature_transform_fill_radius_matches_distances():
    rng = np.random.default_rng(3)
    source = rng.random((333, 257)) < 0.001
    fill = np.zeros_like(source)
    feature_transform(source, fill, radius=9, threads=2)
    dist = ndimage.distance_transform_edt(~source)
    np.testing.assert_array_equal(fill, dist <= 9)


def test_empty_source():
    assert (feature_transform(np.zeros((20, 30), bool)) == -1).all()
    t, n = nearest_source(np.zeros((20, 30), bool), 4, np.ones((20, 30), bool))
    assert len(t) == len(n) == 0


def _reference_nearest_source(source, padding, fill):
    """The definition: fill texels within ``padding`` of a covered texel, and the misses."""
    covered = fill | source
    band = (ndimage.distance_transform_edt(~covered) <= padding) & ~source
    band |= fill & ~source
    target = np.flatnonzero(band)
    return target, _scipy_nearest(source).reshape(-1)[target]


@pytest.mark.parametrize("padding", [0, 1, 5, 16])
def test_nearest_source_against_its_definition(padding):
    # two charts with ray misses inside and on their rims
    yy, xx = np.mgrid[0:256, 0:256]
    fill = (np.hypot(yy - 80, xx - 90) < 50) | ((abs(yy - 190) < 30) & (abs(xx - 170) < 60))
    rng = np.random.default_rng(11)
    source = fill & (rng.random(fill.shape) > 0.05)
    source[75:85, 60:140] = False  # a run of misses
    target, nearest = nearest_source(source, padding, fill)
    ref_t, ref_n = _reference_nearest_source(source, padding, fill)
    np.testing.assert_array_equal(target, ref_t)
    np.testing.assert_array_equal(nearest, ref_n)
    image = np.where(source, np.arange(source.size).reshape(source.shape), -1)
    pad(image, target, nearest)
    assert (image.reshape(-1)[target] == ref_n).all()


def test_scipy_fallback_is_the_same(monkeypatch):
    from pipeline.geometry import padding

    compiled = pytest.importorskip("pipeline.geometry._kernels", reason="the compiled kernels are not built")
    assert padding._kernels() is compiled
    rng = np.random.default_rng(5)
    source = rng.random((80, 120)) < 0.01
    fill_a, fill_b = np.zeros_like(source), np.zeros_like(source)
    compiled = padding.feature_transform(source, fill_a, radius=6)
    monkeypatch.setattr(padding, "_kernels", lambda: None)
    fallback = padding.feature_transform(source, fill_b, radius=6)
    np.testing.assert_array_equal(compiled, fallback)
    np.testing.assert_array_equal(fill_a, fill_b)
