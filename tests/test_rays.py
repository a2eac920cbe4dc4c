"""The ray backend's compiled packet kernel (pipeline.bake._kernels, Cython) against its ctypes path
and embreex: the same answers."""

import numpy as np
import pytest

from pipeline.bake import rays
from pipeline.bake.rays import RayScene


def _sphere_rays(k=5000, seed=1):
    import trimesh

    mesh = trimesh.creation.icosphere(4)
    rng = np.random.default_rng(seed)
    o = rng.normal(size=(k, 3)) * 0.2
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tfar = rng.uniform(0.3, 1.5, k).astype(np.float32)  # some rays stop short of the surface
    tfar[::97] = -1.0  # empty segments
    return mesh.vertices, mesh.faces, o.astype(np.float32), d.astype(np.float32), tfar


@pytest.fixture(scope="module")
def scene_and_rays():
    compiled = pytest.importorskip("pipeline.bake._kernels", reason="the compiled kernels are not built")
    if rays._direct_library() is None:
        pytest.skip("the direct Embree library is unavailable")
    assert rays._compiled_kernel() is compiled  # the extension passed its check against the ctypes path
    v, f, o, d, tfar = _sphere_rays()
    return RayScene(v, f, threads=2), o, d, tfar


@pytest.mark.parametrize("grouped", [False, True])
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_kernel_matches_ctypes_path(scene_and_rays, grouped, threads):
    scene, o, d, tfar = scene_and_rays
    scene.batch = 1024  # several batches, split among threads
    groups = np.repeat(np.arange(len(o) // 37 + 1), 37)[: len(o)] if grouped else None
    kernel = rays._compiled_kernel()
    a = scene._intersect_compiled(kernel, o.T, d.T, tfar, groups, threads)
    b = scene._intersect_python(o.T, d.T, tfar, groups, threads)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    t, prim, _ = a
    assert (prim[tfar < 0] == -1).all() and np.isinf(t[tfar < 0]).all()
    # a ray from inside the unit sphere hits it at |o + t d| = 1 where it reaches that far
    hit = prim >= 0
    assert hit.mean() > 0.3
    radius = np.linalg.norm(o[hit] + t[hit, None] * d[hit], axis=1)
    assert np.allclose(radius, 1.0, atol=2e-2)  # the icosphere's faces lie within 1.2% of the sphere


def test_intersect_agrees_with_embreex(scene_and_rays):
    scene, o, d, tfar = scene_and_rays
    v, f, *_ = _sphere_rays()
    other = RayScene(v, f, threads=1, backend="embreex")
    t1, f1, _ = scene.intersect(o, d, tfar)
    t2, f2, _ = other.intersect(o, d, tfar)
    np.testing.assert_array_equal(f1, f2)
    hit = f1 >= 0
    np.testing.assert_allclose(t1[hit], t2[hit], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("buffers", [False, True])
@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("k", [5000, 13, 0])
def test_both_legs_in_one_call_match_two_intersect_calls(scene_and_rays, monkeypatch, k, compiled, buffers):
    """The bake's legs (out to tfar, then in to min(back, t_out) where kept) in one compiled call,
    or in two calls where the kernel is not loaded, into fresh arrays or the caller's (views of
    larger ones, holding stale values): the answers and the ray count of two ``intersect`` calls
    on the ctypes path, to the bit."""
    scene, o, d, tfar = scene_and_rays
    if not compiled:
        monkeypatch.setattr(rays, "_kernel", False)  # as where the extension failed its check
    out = None
    if buffers:
        cap = k + 40
        out = tuple(
            np.full(shape, 7, dtype)[..., :k]
            for shape, dtype in [(cap, np.float32), (cap, np.int64), ((2, cap), np.float32)] * 2
        )
    o, d, tfar = np.ascontiguousarray(o[:k].T), np.ascontiguousarray(d[:k].T), tfar[:k]
    keep = np.arange(k) % 11 != 3  # some samples without an inward leg
    back = np.float32(0.4)  # shorter than some outward hits: both bounds of the inward leg occur
    before = scene.rays_cast
    got = scene.intersect_legs(o, d, tfar, keep, back, out=out)
    cast = scene.rays_cast - before
    if buffers:
        assert all(np.shares_memory(x, y) for x, y in zip(got, out) if k)
    ta, fa, uva = scene._intersect_python(o, d, tfar, None, 1)
    tf_in = np.where(keep, np.minimum(back, ta), -1.0).astype(np.float32)
    tb, fb, uvb = scene._intersect_python(o, -d, tf_in, None, 1)
    for x, y in zip(got, (ta, fa, uva.T, tb, fb, uvb.T)):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert cast == np.count_nonzero(tfar >= 0) + np.count_nonzero(tf_in >= 0)
    if k > 16:
        # the inward leg from inside the unit sphere reaches it only where back allows
        assert (fb >= 0).any() and (fa >= 0).any()
        assert np.isinf(tb[~keep]).all() and (fb[~keep] == -1).all()
        assert (tb[fb >= 0] <= np.minimum(back, ta[fb >= 0])).all()
