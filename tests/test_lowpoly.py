"""Decimation backends: both reach the face budget and stay on the surface; fast welds split vertices."""

import json

import numpy as np
import pytest

from pipeline.bake.lowpoly import decimate
from pipeline.errors import UserError


def _sphere(subdivisions=4):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


@pytest.mark.parametrize("decimator", ["pymeshlab", "fast"])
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


def test_unknown_decimator():
    v, f = _sphere(2)
    with pytest.raises(UserError, match="decimator"):
        decimate(v, f, 100, "quick")


def test_cli_decimator_fast(tmp_path):
    pytest.importorskip("fast_simplification")
    from bench.meshes import write_ply
    from parallax.cli import main

    v, f = _sphere(5)
    v = v * (1.0 + 0.02 * np.sin(7 * v[:, :1]))
    high = tmp_path / "high.ply"
    write_ply(high, v.astype(np.float32), f)
    out = tmp_path / "asset"
    assert (
        main(
            [
                "bake",
                str(high),
                "--target-faces",
                "300",
                "--decimator",
                "fast",
                "--out",
                str(out),
                "--resolution",
                "64",
                "--quiet",
            ]
        )
        == 0
    )
    manifest = json.loads((out / "asset.json").read_text())
    assert manifest["config"]["decimator"] == "fast"
    assert manifest["inputs"]["low"]["decimator"] == "fast"
    assert abs(manifest["files"]["mesh"]["faces"] - 300) <= 40  # after the unwrap's seam splits: faces stay
