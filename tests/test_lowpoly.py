"""Decimation backends: each reaches the face budget and stays on the surface; fast welds split
vertices; the hybrid keeps a closed surface closed and stays as close to the high-poly as pymeshlab."""

import json

import numpy as np
import pytest

from pipeline.bake.lowpoly import HYBRID_MIN_FACES, INTERMEDIATE_RATIO, _drop_fins, decimate, resolve_decimator
from pipeline.errors import UserError


def _sphere(subdivisions=4):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _bumped_sphere(subdivisions, amplitude=0.03, frequency=16.0):
    """The unit icosphere with each vertex u moved to (1 + a sin(f u_x) sin(f u_y) sin(f u_z)) u."""
    v, f = _sphere(subdivisions)
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    r = 1.0 + amplitude * np.prod(np.sin(frequency * u), axis=1)
    return u * r[:, None], f


def _hausdorff(high_p, high_f, low_p, low_f, samples=50_000):
    """(low->high max, mean, high->low max, mean): pymeshlab's sampled Hausdorff distance, object units."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=high_p, face_matrix=high_f.astype(np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=low_p, face_matrix=low_f.astype(np.int32)))
    out = []
    for sampled, target in ((1, 0), (0, 1)):
        r = ms.get_hausdorff_distance(
            sampledmesh=sampled, targetmesh=target, samplevert=True, sampleedge=True, sampleface=True, samplenum=samples
        )
        out += [r["max"], r["mean"]]
    return np.array(out)


def _assert_closed_oriented(faces):
    """Every directed edge once and its reverse once: closed, manifold along edges, consistently wound."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    uniq = np.unique(directed, axis=0)
    assert len(uniq) == len(directed)  # no directed edge twice
    assert len(np.unique(np.concatenate([uniq, uniq[:, ::-1]]), axis=0)) == len(uniq)  # each has its reverse


@pytest.fixture(scope="module")
def bumped():
    return _bumped_sphere(6)  # 81,920 faces, bumps 0.03 high 0.2 apart


@pytest.mark.parametrize("decimator", ["pymeshlab", "fast", "hybrid"])
def test_decimation_keeps_the_sphere(decimator):
    pytest.importorskip("fast_simplification")
    v, f = _sphere()
    lp, lf = decimate(v, f, 500, decimator)
    assert abs(len(lf) - 500) <= 10
    assert lf.min() >= 0 and lf.max() < len(lp)
    assert len(np.unique(lf)) == len(lp)  # no unreferenced vertices
    # vertices of a decimated unit sphere stay near it (the quadric error keeps them on the surface)
    r = np.linalg.norm(lp, axis=1)
    assert np.abs(r - 1.0).max() < 0.02
    # faces wind outward, as the input's
    cross = np.cross(lp[lf[:, 1]] - lp[lf[:, 0]], lp[lf[:, 2]] - lp[lf[:, 0]])
    assert (np.einsum("ij,ij->i", cross, lp[lf].mean(axis=1)) > 0).mean() > 0.99


def test_fast_welds_split_vertices():
    pytest.importorskip("fast_simplification")
    v, f = _sphere(3)
    # a triangle soup: every face its own three vertices (what an STL gives)
    soup_v, soup_f = v[f.reshape(-1)], np.arange(3 * len(f)).reshape(-1, 3)
    lp, lf = decimate(soup_v, soup_f, 200, "fast")
    assert abs(len(lf) - 200) <= 10  # welded: edges collapse across the former seams
    # a closed surface: every edge shared by two faces
    edges = np.sort(np.concatenate([lf[:, [0, 1]], lf[:, [1, 2]], lf[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()


def test_hybrid_keeps_a_closed_surface_closed(bumped):
    v, f = bumped
    lp, lf = decimate(v, f, 700, "hybrid", intermediate_faces=3000)
    assert abs(len(lf) - 700) <= 2
    _assert_closed_oriented(lf)
    assert len(lp) - len(lf) * 3 // 2 + len(lf) == 2  # Euler characteristic: still a sphere
    assert len(np.unique(lf)) == len(lp)


def test_hybrid_is_as_close_to_the_high_poly_as_pymeshlab(bumped):
    """Measured (fractions of pymeshlab's distance; low->high max, mean, high->low max, mean): hybrid
    0.59 0.88 0.65 0.84; fast alone 1.32 1.20 1.27 1.25, which these bounds reject."""
    v, f = bumped
    reference = _hausdorff(v, f, *decimate(v, f, 2000, "pymeshlab"))
    lp, lf = decimate(v, f, 2000, "hybrid")  # intermediate: 8 x 2000
    assert abs(len(lf) - 2000) <= 2
    ratio = _hausdorff(v, f, lp, lf) / reference
    assert ratio[[0, 2]].max() < 1.25 and ratio[[1, 3]].max() < 1.1, ratio


def test_hybrid_without_room_for_the_first_stage_is_pymeshlab():
    v, f = _bumped_sphere(4)
    lp, lf = decimate(v, f, 600, "hybrid", intermediate_faces=len(f))
    mp, mf = decimate(v, f, 600, "pymeshlab")
    assert np.array_equal(lf, mf) and np.array_equal(lp, mp)
    with pytest.raises(UserError, match="below the target"):
        decimate(v, f, 600, "hybrid", intermediate_faces=599)


def test_auto_resolves_by_face_count():
    assert resolve_decimator("auto", HYBRID_MIN_FACES + 1, 3000) == ("hybrid", INTERMEDIATE_RATIO * 3000)
    assert resolve_decimator("auto", HYBRID_MIN_FACES, 3000) == ("pymeshlab", None)
    # a target so large that the intermediate count reaches the input's: pymeshlab alone
    big = HYBRID_MIN_FACES * 4
    assert resolve_decimator("auto", big, big // INTERMEDIATE_RATIO) == ("pymeshlab", None)
    assert resolve_decimator("hybrid", 10, 3) == ("hybrid", 3 * INTERMEDIATE_RATIO)
    assert resolve_decimator("fast", 10**7, 3000) == ("fast", None)


def test_fins_and_repeats_reduce_to_their_net_winding():
    # an octahedron, one face repeated, one folded onto itself (the same vertices wound back)
    octa = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    faces = np.concatenate([octa, [[2, 4, 0], [0, 4, 1], [4, 0, 1]]])
    kept = _drop_fins(faces)
    assert np.array_equal(kept, octa)  # the repeat (a rotation of face 0) and both faces of the fin go
    fin_and_a_third = np.concatenate([octa, [[0, 4, 1], [4, 0, 1], [1, 0, 4]]])
    assert np.array_equal(_drop_fins(fin_and_a_third), np.concatenate([octa, [[0, 4, 1]]]))
    _assert_closed_oriented(kept)


def test_unknown_decimator():
    v, f = _sphere(2)
    with pytest.raises(UserError, match="decimator"):
        decimate(v, f, 100, "quick")


@pytest.mark.parametrize(
    "subdivisions, option, resolved, intermediate",
    [
        (5, "fast", "fast", None),
        (5, None, "pymeshlab", None),  # 20,480 faces: auto keeps pymeshlab
        (7, None, "hybrid", 300 * INTERMEDIATE_RATIO),  # 327,680 faces: auto takes the hybrid
    ],
)
def test_cli_records_the_resolved_decimator(tmp_path, subdivisions, option, resolved, intermediate):
    from bench.meshes import write_ply
    from parallax.cli import main

    v, f = _bumped_sphere(subdivisions, 0.02, 7.0)
    high = tmp_path / "high.ply"
    write_ply(high, v.astype(np.float32), f)
    out = tmp_path / "asset"
    args = ["bake", str(high), "--target-faces", "300", "--out", str(out), "--resolution", "64", "--quiet"]
    assert main(args + (["--decimator", option] if option else [])) == 0
    manifest = json.loads((out / "asset.json").read_text())
    assert manifest["config"]["decimator"] == (option or "auto")
    low = manifest["inputs"]["low"]
    assert (low["decimator"], low["intermediate_faces"]) == (resolved, intermediate)
    assert abs(manifest["files"]["mesh"]["faces"] - 300) <= 40  # after the unwrap's seam splits: faces stay


def test_vertex_weights_keep_faces_where_they_are_raised():
    """pymeshlab's quality weighting (bench/bench_range.py's error-weighted decimation): on a bumped
    sphere whose vertices with x < 0 weigh 1000, that half keeps most of the low-poly's vertices;
    unweighted, or with every weight 1, the two halves keep about as many."""
    from pipeline.bake.lowpoly import _pymeshlab

    p, f = _bumped_sphere(4, amplitude=0.05, frequency=8.0)
    plain = _pymeshlab(p, f, 800)
    ones = _pymeshlab(p, f, 800, vertex_weights=np.ones(len(p)))
    heavy = _pymeshlab(p, f, 800, vertex_weights=np.where(p[:, 0] < 0, 1000.0, 1.0))
    share = [float(np.mean(v[:, 0] < 0)) for v, _ in (plain, ones, heavy)]
    assert abs(share[0] - 0.5) < 0.1 and abs(share[1] - 0.5) < 0.1, share
    assert share[2] > 0.75, share
    assert all(abs(len(fc) - 800) <= 2 for _, fc in (plain, ones, heavy))
