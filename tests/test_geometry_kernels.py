"""Shared kernels: connected components, smooth normals and welding, atomic files."""

import os
import stat

import numpy as np
import pytest

from pipeline.asset.files import atomic_path, atomic_write, file_sha256
from pipeline.geometry.components import connected_components, face_groups
from pipeline.geometry.normals import MINIMAX_SUBSET, face_cross, minimax_directions, smooth_normals, weld_positions


def _components_by_search(n, a, b):
    """Labels by depth-first search: the definition, slowly."""
    adj = [[] for _ in range(n)]
    for x, y in zip(a, b):
        adj[x].append(y)
        adj[y].append(x)
    label = [-1] * n
    for start in range(n):
        if label[start] < 0:
            stack, label[start] = [start], start
            while stack:
                for y in adj[stack.pop()]:
                    if label[y] < 0:
                        label[y] = start
                        stack.append(y)
    return np.array(label)


@pytest.mark.parametrize("seed", range(6))
def test_components_match_a_graph_search(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    e = int(rng.integers(0, 2 * n))
    a, b = rng.integers(0, n, e), rng.integers(0, n, e)
    got = connected_components(n, a, b)
    assert np.array_equal(got, _components_by_search(n, a, b))  # both label by the smallest node


def test_face_groups_count_uv_charts():
    # two quads sharing no UV vertex, and a third sharing one UV vertex with the second
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [7, 8, 9]])
    labels = face_groups(faces, np.arange(10))
    assert labels.tolist() == [0, 0, 2, 2, 2]


def test_smooth_normals_of_a_sphere_point_outwards():
    import trimesh

    sphere = trimesh.creation.uv_sphere(count=[24, 24])  # duplicated seam vertices: welding matters
    p, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    radial = p / np.linalg.norm(p, axis=1, keepdims=True)
    for weighting in ("area", "angle"):
        n = smooth_normals(p, f, weighting=weighting)
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
        assert np.degrees(np.arccos(np.clip((n * radial).sum(axis=1), -1, 1))).max() < 2.0
    assert np.allclose(face_cross(p, f), np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]))


def test_smooth_normals_weighting_and_the_zero_fallback():
    # a fan around vertex 0: one big face tilted 45 degrees about x, two small flat ones
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 4, 4], [-1, 0, 0], [0, -1, 0], [1, 0, 0.0]])
    f = np.array([[0, 1, 2], [0, 3, 4], [0, 4, 5]])
    area = smooth_normals(p, f, weld=False)[0]
    angle = smooth_normals(p, f, weld=False, weighting="angle")[0]
    assert area[2] < angle[2]  # the big tilted face dominates the area weighting
    np.testing.assert_allclose(smooth_normals(np.zeros((3, 3)), np.array([[0, 1, 2]])), [[0, 0, 1]] * 3)


@pytest.mark.parametrize("k", [1, 2, 3, 7, MINIMAX_SUBSET, MINIMAX_SUBSET + 1, 17, 40])
def test_minimax_directions_are_the_centres_of_the_smallest_caps(k):
    """Every vector lies within the cap; no direction nearby holds them all in a smaller one
    (20,000 random directions within 3 degrees of each answer); sets larger than the exact
    search's subset agree with the exact search over all their candidates."""
    from pipeline.geometry.normals import _exact_caps

    rng = np.random.default_rng(k)
    n = rng.normal(size=(60, k, 3)) * [0.6, 0.6, 0.0] + [0.0, 0.0, 1.0]  # within 90° of +z
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    d, cover = minimax_directions(n)
    assert (cover > 0).all()
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("vkj,vj->vk", n, d).min(axis=1), cover, atol=1e-15)
    if k > MINIMAX_SUBSET:
        np.testing.assert_allclose(cover, _exact_caps(n)[1], atol=1e-14)
    for row in range(0, 60, 6):
        trial = d[row] + rng.normal(size=(20000, 3)) * 0.05 * rng.random((20000, 1))
        trial /= np.linalg.norm(trial, axis=1, keepdims=True)
        assert (trial @ n[row].T).min(axis=1).max() <= cover[row] + 1e-12


def test_minimax_normals_split_creases_evenly_whatever_the_faces_areas():
    """On a cube's edge and corner the minimax normal is the bisector, (1, 1, 0) / sqrt 2 and
    (1, 1, 1) / sqrt 3 exactly, however the faces are cut; the area-weighted normal leans to the
    bigger faces. A fan with no direction within 90 degrees of every face keeps the area normal."""
    # vertex 0 on the edge x = y = 0 of the quarter space x, y >= 0: one big face in the plane
    # y = 0 (normal -y), three slivers in the plane x = 0 (normal -x); all turn outwards
    p = np.array([[0, 0, 0], [4, 0, 0], [0, 0, 4], [0, 1, 0], [0, 1, 1], [0, 0.2, 1], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [0, 4, 3], [0, 5, 4], [0, 6, 5]])
    fn = face_cross(p, f)
    assert np.allclose(fn[0] / np.linalg.norm(fn[0]), [0, -1, 0]) and np.allclose(
        fn[1:] / np.linalg.norm(fn[1:], axis=1, keepdims=True), [-1, 0, 0]
    )
    edge = smooth_normals(p, f, weld=False, weighting="minimax")[0]
    np.testing.assert_allclose(edge, [-(0.5**0.5), -(0.5**0.5), 0.0], atol=1e-12)
    area = smooth_normals(p, f, weld=False)[0]
    assert abs(area[1]) > abs(area[0]) + 0.3  # the big face dominates
    import trimesh

    box = trimesh.creation.box()  # two triangles a side: corners touch one or two of each side
    bp, bf = np.asarray(box.vertices), np.asarray(box.faces)
    corner = smooth_normals(bp, bf, weighting="minimax")
    np.testing.assert_allclose(corner, np.sign(bp) / 3**0.5, atol=1e-12)
    # a fin: two faces back to back around vertex 0, plus one at right angles
    fin_p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    fin_f = np.array([[0, 1, 2], [0, 2, 1], [0, 3, 1]])
    np.testing.assert_allclose(
        smooth_normals(fin_p, fin_f, weld=False, weighting="minimax"), smooth_normals(fin_p, fin_f, weld=False)
    )


def test_compiled_cross_products_and_normal_sums_match_numpy_to_the_bit(monkeypatch):
    """The extension's face cross products and corner-order sums (a million-face high-poly's two
    costliest load passes) against the numpy path, on a mesh with welded seams, int32 faces and
    coordinates spanning six orders of magnitude."""
    from pipeline.geometry import normals

    if normals._kernels() is None:
        pytest.fail("pipeline.geometry._kernels is not built: run `pip install -e .`")
    rng = np.random.default_rng(7)
    positions = rng.standard_normal((5000, 3)) * np.array([1e-3, 1.0, 1e3])
    positions[4000:] = positions[:1000]  # split copies, welded by smooth_normals
    faces = rng.integers(0, 5000, (20000, 3)).astype(np.int32)
    compiled = (normals.face_cross(positions, faces), normals.smooth_normals(positions, faces))
    monkeypatch.setattr(normals, "_kernels", lambda: None)
    reference = (normals.face_cross(positions, faces), normals.smooth_normals(positions, faces))
    for a, b in zip(compiled, reference):
        assert a.dtype == b.dtype == np.float64 and np.array_equal(a, b)


def test_compiled_welding_forms_weld_positions_groups():
    """The hash-table welding of smooth_normals gives the partition weld_positions' sort gives
    (labels may differ), on duplicated, near-duplicate (below and above the 1e-6 rounding) and
    degenerate (one point) vertex sets."""
    from pipeline.geometry import normals

    kernel = normals._kernels()
    if kernel is None:
        pytest.fail("pipeline.geometry._kernels is not built: run `pip install -e .`")
    rng = np.random.default_rng(11)
    base = rng.standard_normal((3000, 3)) * np.array([1e-2, 1.0, 1e2])
    cases = [
        np.concatenate([base, base[:1000], base[:500] + 1e-9, base[500:900] + 1e-3]),
        np.round(rng.random((5000, 3)), 2),
        np.zeros((7, 3)),
    ]
    for positions in cases:
        expected = weld_positions(positions)
        group = np.empty(len(positions), np.int64)
        count = kernel.weld_groups(positions, group)
        pairs = np.unique(np.stack([expected, group], axis=1), axis=0)
        assert count == expected.max() + 1 == len(pairs)  # a bijection between the two labellings


def test_weld_groups_equal_positions():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 1e-9, 0]])
    assert weld_positions(p).tolist() == [0, 1, 0, 1]


def test_atomic_files_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        path = atomic_write(tmp_path / "sub" / "x.bin", b"abc")
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o640
    finally:
        os.umask(old)
    assert file_sha256(path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "y.bin") as tmp:
        open(tmp, "wb").write(b"half")
        raise RuntimeError("writer failed")
    assert sorted(os.listdir(tmp_path)) == ["sub"]  # no y.bin, no temp
