"""The xatlas unwrap's guarantees, measured on its output: charts never overlap and keep the gap
the map asks for, texels stay square, faces keep their order and corners, and the search over
chartings and packings (the retries, the large-mesh path, 'best') does what it says.
Data: spot's control cage (tests/data, 372 triangles: an unwrap takes well under a second).
"""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

import pipeline.bake.unwrap as unwrap_module
from helpers.data import mesh_file
from pipeline.bake.meshio import load_mesh
from pipeline.bake.unwrap import covered_fraction, unwrap, uv_area
from pipeline.errors import UserError
from pipeline.geometry.normals import smooth_normals
from pipeline.geometry.raster import rasterize


@pytest.fixture(scope="module")
def cage():
    mesh = load_mesh(mesh_file("spot/spot_control_mesh.obj"))
    return mesh.positions, mesh.faces, smooth_normals(mesh.positions, mesh.faces)


def chart_labels(positions, vmap, faces, uvs):
    """(m,) int: the chart of each face, faces joined where they share a corner (the same point at
    the same UV, within 1e-5): xatlas' charts, whatever the input's own vertex splits."""
    _, point = np.unique(positions[vmap], axis=0, return_inverse=True)
    # points 10 apart in the first coordinate never pair; the same point pairs when its UVs agree
    pairs = cKDTree(np.c_[10.0 * point.ravel(), uvs]).query_pairs(1e-5, output_type="ndarray")
    n = len(uvs)
    rows = np.concatenate([faces[:, 0], faces[:, 1], pairs[:, 0]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], pairs[:, 1]])
    _, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    return label[faces[:, 0]]


def least_gap(positions, vmap, faces, uvs, resolution, radius=8.0):
    """Least distance (texels, up to ``radius``: inf beyond) between covered texel centres of two
    different charts; only the texels on a chart's border can be the nearest."""
    chart = chart_labels(positions, vmap, faces, uvs)
    idx, face, _ = rasterize(uvs[faces], resolution, resolution)
    label = np.full((resolution + 2, resolution + 2), -1)
    y, x = np.divmod(idx, resolution)
    label[y + 1, x + 1] = chart[face]
    inner = label[1:-1, 1:-1]
    border = (inner >= 0) & (
        (label[:-2, 1:-1] != inner)
        | (label[2:, 1:-1] != inner)
        | (label[1:-1, :-2] != inner)
        | (label[1:-1, 2:] != inner)
    )
    by, bx = np.nonzero(border)
    points, labels = np.c_[bx, by].astype(float), inner[by, bx]
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    pairs = pairs[labels[pairs[:, 0]] != labels[pairs[:, 1]]]
    if not len(pairs):
        return np.inf
    return float(np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1).min())


@pytest.mark.parametrize("resolution, gap", [(512, 2), (2048, 4)])
def test_charts_keep_the_gap_and_never_overlap(cage, resolution, gap):
    """The default gap, max(2, resolution // 512) texels of the map, holds between every two
    charts (xatlas' dilation, both charts, with the side checked); no texel centre lies in two
    charts, and the UV area is the covered fraction (charts overlapping would count twice)."""
    pos, faces, normals = cage
    vmap, new_faces, uvs, stats = unwrap(pos, faces, normals, resolution)
    assert stats["pack_padding"] >= gap
    assert least_gap(pos, vmap, new_faces, uvs, resolution) >= gap
    assert uv_area(uvs, new_faces) == pytest.approx(covered_fraction(uvs, new_faces, resolution), abs=0.02)
    assert np.array_equal(vmap[new_faces], faces)  # same faces, same corners, same order


def test_texels_stay_square(cage):
    """One scale for u and v: the map from each face to its UVs is conformal up to the charts' own
    distortion (area-weighted mean of sigma_max / sigma_min - 1: 0.02-0.04 measured; u and v
    normalised by different sides would add their ratio - 1, 0.1 for a 10:11 atlas)."""
    pos, faces, normals = cage
    vmap, new_faces, uvs, _ = unwrap(pos, faces, normals, 2048)
    t3 = pos[vmap][new_faces]
    e1, e2 = t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 0]
    normal = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(normal, axis=1)
    x = e1 / np.linalg.norm(e1, axis=1)[:, None]
    y = np.cross(normal / (2 * area)[:, None], x)
    local = np.stack([np.c_[(e1 * x).sum(1), (e1 * y).sum(1)], np.c_[(e2 * x).sum(1), (e2 * y).sum(1)]], axis=1)
    t2 = uvs[new_faces]
    jacobian = np.linalg.solve(local, np.stack([t2[:, 1] - t2[:, 0], t2[:, 2] - t2[:, 0]], axis=1))
    sigma = np.linalg.svd(jacobian, compute_uv=False)
    anisotropy = float(((sigma[:, 0] / sigma[:, 1] - 1) * area).sum() / area.sum())
    assert anisotropy < 0.06, anisotropy


def test_best_packs_more_and_keeps_the_best(cage):
    """'best' packs the 'fast' candidates and more, so it covers at least as much."""
    pos, faces, normals = cage
    fast = unwrap(pos, faces, normals, 1024)
    best = unwrap(pos, faces, normals, 1024, quality="best")
    assert best[3]["candidates"] > fast[3]["candidates"] and best[3]["uv_quality"] == "best"
    assert uv_area(best[2], best[1]) >= uv_area(fast[2], fast[1])
    assert covered_fraction(best[2], best[1], 1024) >= 0.60


def test_large_meshes_pack_one_charting_twice(cage, monkeypatch):
    """Above UNCAPPED_FACES: charts capped at 2 % of the surface, one charting packed twice."""
    pos, faces, normals = cage
    monkeypatch.setattr(unwrap_module, "UNCAPPED_FACES", 100)
    vmap, new_faces, uvs, stats = unwrap(pos, faces, normals, 1024)
    assert stats["max_chart_area"] == unwrap_module.AUTO_CHART_CAP and stats["candidates"] == 2
    assert stats["charting"] == unwrap_module.FAST_CHARTINGS[0].changes()
    assert least_gap(pos, vmap, new_faces, uvs, 1024) >= 2


def test_packings_too_large_for_the_gap_are_retried_smaller(cage, monkeypatch):
    """Packings aimed past the largest side that keeps the gap are discarded; smaller ones follow
    until one fits, and when none does the user is told."""
    pos, faces, normals = cage
    monkeypatch.setattr(unwrap_module, "FIRST_FILL", 1.2)
    monkeypatch.setattr(unwrap_module, "FILLS", ((1.15, True),))
    monkeypatch.setattr(unwrap_module, "FAST_CHARTINGS", unwrap_module.FAST_CHARTINGS[:1])
    vmap, new_faces, uvs, stats = unwrap(pos, faces, normals, 1024)
    assert stats["discarded"] >= 2 and stats["candidates"] > stats["discarded"] and stats["fill"] <= 1.0
    assert least_gap(pos, vmap, new_faces, uvs, 1024) >= 2
    monkeypatch.setattr(unwrap_module, "FIRST_FILL", 3.0)
    monkeypatch.setattr(unwrap_module, "FILLS", ((3.0, True),))
    monkeypatch.setattr(unwrap_module, "FILL_RETRIES", 1)
    with pytest.raises(UserError, match="could not pack"):
        unwrap(pos, faces, normals, 1024)
