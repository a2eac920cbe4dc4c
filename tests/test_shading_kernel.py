"""The compiled per-sample shading (pipeline.bake._kernels, Cython) against its numpy path: the same
bits, on rays that hit, miss, face away, fold onto the horizon, and frames that degenerate."""

import numpy as np
import pytest

from pipeline.bake.kernels import shading_kernel
from pipeline.bake.rays import RayScene
from pipeline.bake.sampling import SampleShader
from pipeline.geometry.normals import face_cross, smooth_normals

extension = pytest.importorskip("pipeline.bake._kernels", reason="the compiled kernels are not built")


class _Low:
    def __init__(self, positions, normals, tangents, faces):
        self.positions, self.normals, self.tangents, self.faces = positions, normals, tangents, faces


def _timer(name):
    from contextlib import nullcontext

    return nullcontext()


def _setup(seed, cage, facing):
    import trimesh

    rng = np.random.default_rng(seed)
    high = trimesh.creation.icosphere(3)
    hv = high.vertices * (1.0 + 0.08 * np.sin(9 * high.vertices[:, :1]))
    hf = np.asarray(high.faces)
    low_mesh = trimesh.creation.icosphere(1)
    lp = np.asarray(low_mesh.vertices, np.float64)
    lf = np.asarray(low_mesh.faces, np.int64)
    ln = lp + rng.normal(scale=0.3, size=lp.shape)  # normals that skew the rays, some nearly flipped
    ln[0] = 0.0  # a zero normal: the +z fallback
    tangents = np.concatenate([rng.normal(size=(len(lp), 3)), np.sign(rng.normal(size=(len(lp), 1)))], axis=1)
    tangents[1, :3] = ln[1]  # a tangent along the normal: a degenerate frame
    low = _Low(lp, ln, tangents.astype(np.float32), lf)
    cage_p = lp * 1.15 if cage else None
    if cage:
        cage_p[2] = lp[2]  # a cage point on the low surface
    scene = RayScene(hv, hf, threads=1)
    face_n = face_cross(hv, hf).astype(np.float32) if facing else None
    shader = SampleShader(
        low, cage_p, hf, smooth_normals(hv, hf).astype(np.float32), scene, 0.2, 0.15, face_n, -1.0 if seed == 2 else 1.0
    )  # -1: every hit faces away
    s = 4000
    face = rng.integers(0, len(lf), s).astype(np.int64)
    bary = rng.dirichlet([1, 1, 1], s).astype(np.float32)
    valid = rng.random(s) > 0.05
    return shader, face, bary, valid


@pytest.mark.parametrize("cage", [False, True])
@pytest.mark.parametrize("facing", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
def test_compiled_shading_is_the_numpy_shading(cage, facing, seed):
    kernel = shading_kernel()
    assert kernel is extension
    shader, face, bary, valid = _setup(seed, cage, facing)
    ref = shader._shade_numpy(face, bary, valid, _timer)
    back_ref, shader.backfacing = shader.backfacing, 0
    got = shader._shade_compiled(kernel, face, bary, valid, _timer)
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    assert shader.backfacing == back_ref
    h, hit, tn = ref
    assert (0.2 < hit.mean() < 1.0) or (facing and seed == 2)  # hits and misses both exercised
    assert (tn[2, hit] >= 1.0 / 256.0 - 1e-7).all()  # folded onto the hemisphere
    if facing and seed == 2:
        assert back_ref > 0


@pytest.mark.parametrize("normal_y", ["gl", "dx"])
def test_compiled_store_is_the_numpy_store(normal_y, monkeypatch):
    from pipeline.bake import kernels
    from pipeline.bake.sampling import TexelGrid

    assert shading_kernel() is extension
    rng = np.random.default_rng(4)
    H, W, t0, t1 = 40, 30, 8, 20
    n = (t1 - t0) * W
    texel = np.sort(rng.choice(n, 250, replace=False)) + t0 * W
    face = rng.integers(0, 50, len(texel))
    h = rng.normal(size=len(texel)).astype(np.float32)
    hit = rng.random(len(texel)) > 0.2
    tn = rng.normal(size=(3, len(texel))).astype(np.float32)
    tn /= np.linalg.norm(tn, axis=0)
    tn[:, :3] = [[1.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]  # the clip's and rounding's edges
    grids = []
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(kernels, "shading_kernel", lambda: None)
        g = TexelGrid(H, W, normal_y)
        g.store(t0, t1, texel, face, (h, hit, tn), 1)
        grids.append(g)
    for name in ("height", "normal", "face", "covered", "hit"):
        np.testing.assert_array_equal(getattr(grids[0], name), getattr(grids[1], name))


class _LowUV:
    def __init__(self, rng, m):
        self.positions = rng.normal(size=(3 * m, 3))
        self.uvs = rng.random((3 * m, 2))
        self.faces = np.arange(3 * m).reshape(m, 3)
        self.uvs[:3] = 0.25  # a face with no UV extent: scale 0


@pytest.mark.parametrize("normal_y", ["gl", "dx"])
@pytest.mark.parametrize("shape,flat", [((150, 97), False), ((64, 64), False), ((33, 40), True)])
def test_compiled_post_process_is_the_numpy_one(normal_y, shape, flat, monkeypatch):
    from pipeline.bake import kernels
    from pipeline.bake.sampling import post_process

    assert shading_kernel() is extension
    rng = np.random.default_rng(sum(shape))
    H, W = shape
    low = _LowUV(rng, 20)
    height = (np.cumsum(rng.normal(scale=0.01, size=(H, W)), axis=1)).astype(np.float32)
    face = rng.integers(-1, 20, size=(H, W)).astype(np.int32)
    filled = rng.random((H, W)) > 0.3
    filled[0, :] = filled[-1, :] = filled[:, 0] = filled[:, -1] = True  # the borders' one-sided differences
    h_min, h_max = (0.1, 0.1) if flat else (float(height[filled].min()), float(height[filled].max()))
    depth_zero = 0.37
    got = post_process(height, face, filled, low, h_min, h_max, depth_zero, normal_y)
    monkeypatch.setattr(kernels, "shading_kernel", lambda: None)
    ref = post_process(height, face, filled, low, h_min, h_max, depth_zero, normal_y)
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
