"""The compiled raster loop (pipeline.geometry._kernels, Cython) against the numpy path: the same samples,
owners and barycentrics, bit for bit."""

import numpy as np
import pytest

from pipeline.geometry.raster import rasterize

raster_kernel = pytest.importorskip("pipeline.geometry._kernels", reason="the compiled kernels are not built")


def _triangles(seed, m=300):
    rng = np.random.default_rng(seed)
    centre = rng.random((m, 1, 2))
    tri = centre + rng.normal(scale=0.04, size=(m, 3, 2))  # overlapping, some sliver, some off the map
    tri[::17] = tri[::17, [0, 2, 1]]  # clockwise ones too
    tri[5] = [[0.1, 0.1], [0.1, 0.1], [0.3, 0.3]]  # degenerate
    return tri


def _grid_triangles(k=12):
    # a regular triangulated grid: samples exactly on shared edges and vertices (the ties)
    g = np.linspace(0.0, 1.0, k + 1)
    tris = []
    for i in range(k):
        for j in range(k):
            a, b, c, d = (g[i], g[j]), (g[i + 1], g[j]), (g[i + 1], g[j + 1]), (g[i], g[j + 1])
            tris += [[a, b, c], [a, c, d]]
    return np.array(tris)


@pytest.mark.parametrize("case", ["random1", "random2", "grid"])
@pytest.mark.parametrize("size,rows", [((96, 64), None), ((256, 256), (37, 190)), ((24, 24), (0, 24))])
def test_kernel_matches_numpy(case, size, rows):
    tri = _grid_triangles() if case == "grid" else _triangles(int(case[-1]))
    w, h = size
    ref = rasterize(tri, w, h, row_range=rows, max_samples=997)  # small batches: clashes across batches
    got = rasterize(tri, w, h, row_range=rows, kernel=raster_kernel)
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert len(ref[0]) > 0.3 * w * ((rows[1] - rows[0]) if rows else h) or case != "grid"
