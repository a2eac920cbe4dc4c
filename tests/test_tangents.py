"""Tangent frames against analytic frames, symmetry and Blender's MikkTSpace output."""

import numpy as np
import pytest

from helpers.data import mesh_file
from helpers.meshes import icosphere_uv, mirrored_quad, mirrored_strip, quad, random_rotation, uv_sphere
from pipeline.asset.gltf import read_glb
from pipeline.geometry.tangents import bitangents, face_tangents, generate_tangents


def angles_deg(a, b):
    """Angle between rows of two (n, 3) arrays, degrees (atan2: accurate near 0, unlike arccos)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))


def assert_valid_frames(result):
    t = result.tangents
    assert t.dtype == np.float32 and t.shape == (len(result.positions), 4)
    assert np.isfinite(t).all()
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-6)
    n = result.normals / np.linalg.norm(result.normals, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", t[:, :3], n)).max() < 1e-6
    assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}


def test_uv_aligned_quad_gives_x_tangent_and_positive_w():
    result = generate_tangents(*quad())
    assert_valid_frames(result)
    np.testing.assert_allclose(result.tangents, np.tile([1, 0, 0, 1], (4, 1)), atol=1e-7)
    np.testing.assert_allclose(bitangents(result.normals, result.tangents), np.tile([0, 1, 0], (4, 1)), atol=1e-7)
    np.testing.assert_array_equal(result.source_index, np.arange(4))
    np.testing.assert_array_equal(result.faces, quad().faces)


def test_mirrored_uvs_give_negative_w_and_bitangent_along_plus_v():
    result = generate_tangents(*mirrored_quad())
    assert_valid_frames(result)
    np.testing.assert_allclose(result.tangents, np.tile([-1, 0, 0, -1], (4, 1)), atol=1e-7)
    # B = w * cross(N, T) = +y: still the direction in which v grows
    np.testing.assert_allclose(bitangents(result.normals, result.tangents), np.tile([0, 1, 0], (4, 1)), atol=1e-7)


def test_vertices_shared_by_mirrored_halves_are_split():
    mesh = mirrored_strip()
    result = generate_tangents(*mesh)
    assert_valid_frames(result)
    assert len(result.positions) == 8
    np.testing.assert_array_equal(result.source_index, [0, 1, 2, 3, 4, 5, 1, 4])
    # every corner's frame matches its own half: right (x > 0 face) T = +x w = +1, left T = -x w = -1
    face_right = mesh.positions[mesh.faces].mean(axis=1)[:, 0] > 0
    corner_t = result.tangents[result.faces]
    expected = np.where(face_right[:, None, None], [1, 0, 0, 1], [-1, 0, 0, -1])
    np.testing.assert_allclose(corner_t, np.broadcast_to(expected, corner_t.shape), atol=1e-7)
    # the split copies carry the source's attributes
    np.testing.assert_array_equal(result.positions, mesh.positions[result.source_index])
    np.testing.assert_array_equal(result.uvs, mesh.uvs[result.source_index])


def test_corner_angle_weighting():
    # A flat fan at the origin: triangle 1 has a 90-degree corner there and dP/du = +x, triangle 2 a
    # 45-degree corner and dP/du = (1, -1) / sqrt 2. MikkTSpace weights by corner angle:
    # T ~ (pi / 2) x + (pi / 4) (1, -1) / sqrt 2 (area or uniform weights would give -22.5 degrees).
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 1, 0]], np.float64)
    uvs = np.array([[0, 0], [1, 0], [0, 1], [-1, 0]], np.float64)
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    dpdu, dpdv, sign = face_tangents(positions, uvs, faces)
    np.testing.assert_allclose(dpdu, [[1, 0, 0], [1, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(dpdv, [[0, 1, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_array_equal(sign, [1, 1])
    result = generate_tangents(positions, normals, uvs, faces)
    expected = np.pi / 2 * np.array([1.0, 0, 0]) + np.pi / 4 * np.array([1.0, -1, 0]) / np.sqrt(2)
    expected /= np.linalg.norm(expected)
    np.testing.assert_allclose(result.tangents[0, :3], expected, atol=1e-6)
    assert np.degrees(np.arctan2(expected[1], expected[0])) == pytest.approx(-14.64, abs=0.01)


def test_face_tangents_recover_an_affine_uv_map():
    # uv = A @ (x, y) + b on a plane: dP/du, dP/dv are the columns of A^-1 (mirrored when det A < 0)
    rng = np.random.default_rng(3)
    for a in (np.array([[2.0, 0.5], [-0.3, 1.5]]), np.array([[-2.0, 0.5], [0.3, 1.5]])):
        xy = rng.uniform(-1, 1, (5, 2))
        positions = np.column_stack([xy, np.zeros(5)])
        uvs = xy @ a.T + [0.25, 0.5]
        faces = np.array([[0, 1, 2], [1, 3, 4], [0, 2, 4]])
        dpdu, dpdv, sign = face_tangents(positions, uvs, faces)
        inv = np.linalg.inv(a)
        e1, e2 = uvs[faces[:, 1]] - uvs[faces[:, 0]], uvs[faces[:, 2]] - uvs[faces[:, 0]]
        uv_area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        np.testing.assert_allclose(dpdu[:, :2], np.tile(inv[:, 0], (3, 1)), atol=1e-9)
        np.testing.assert_allclose(dpdv[:, :2], np.tile(inv[:, 1], (3, 1)), atol=1e-9)
        np.testing.assert_array_equal(sign, np.sign(uv_area))


def test_uv_sphere_tangents_point_east():
    n_lon, n_lat = 32, 16
    mesh = uv_sphere(n_lon=n_lon, n_lat=n_lat)
    result = generate_tangents(*mesh)
    assert_valid_frames(result)
    assert len(result.positions) == len(mesh.positions)  # no sign conflicts: no splits
    assert (result.tangents[:, 3] == 1).all()
    phi = 2 * np.pi * mesh.uvs[:, 0]
    east = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)])
    latitude = np.arcsin(np.clip(mesh.normals[:, 2], -1, 1))
    error = angles_deg(result.tangents[:, :3], east)
    column = np.arange(len(mesh.positions)) % (n_lon + 1)
    used = np.isin(np.arange(len(mesh.positions)), mesh.faces)
    seam = (column == 0) | (column == n_lon)
    # Inside, each face's dP/du is its chord's east, half a cell (delta) off the vertex's; the two
    # sides cancel exactly. A seam copy sees one side only: east tilted by atan(tan(delta) sin(lat))
    # once projected on its tangent plane. Pole vertices sit mid-cell in u: exact too.
    assert error[used & ~seam].max() < 1e-4
    delta = np.pi / n_lon
    tilt = np.degrees(np.arctan(np.tan(delta) * np.abs(np.sin(latitude))))
    ring = used & seam & (np.abs(latitude) < np.pi / 2 - 1e-9)
    np.testing.assert_allclose(error[ring], tilt[ring], atol=1e-4)
    north = np.column_stack([-np.sin(latitude) * np.cos(phi), -np.sin(latitude) * np.sin(phi), np.cos(latitude)])
    b = bitangents(result.normals, result.tangents)
    assert angles_deg(b[used & ~seam], north[used & ~seam]).max() < 1e-4


@pytest.mark.parametrize("reflect", [False, True])
def test_rigid_transform_equivariance(reflect):
    # T' = R T and B' = R B. A reflection (det R = -1) must also reverse the winding to keep the
    # faces outward (as read_glb does for a mirroring node): the UV triangles turn over, so w flips
    # and B' = -cross(RN, RT) = R B still points along +v.
    mesh = icosphere_uv(3)
    base = generate_tangents(*mesh)
    faces = mesh.faces[:, [0, 2, 1]] if reflect else mesh.faces
    rng = np.random.default_rng(7 + reflect)
    for _ in range(3):
        rotation = random_rotation(rng, reflect=reflect)
        moved = generate_tangents(mesh.positions @ rotation.T, mesh.normals @ rotation.T, mesh.uvs, faces)
        assert len(moved.positions) == len(base.positions)
        corners = [0, 2, 1] if reflect else [0, 1, 2]
        t_base = base.tangents[base.faces][:, corners].reshape(-1, 4)
        t_moved = moved.tangents[moved.faces].reshape(-1, 4)
        assert angles_deg(t_moved[:, :3], t_base[:, :3] @ rotation.T).max() < 1e-4
        np.testing.assert_array_equal(t_moved[:, 3], -t_base[:, 3] if reflect else t_base[:, 3])
        b_base = bitangents(base.normals, base.tangents)[base.faces][:, corners].reshape(-1, 3)
        b_moved = bitangents(moved.normals, moved.tangents)[moved.faces].reshape(-1, 3)
        assert angles_deg(b_moved, b_base @ rotation.T).max() < 1e-4


def test_degenerate_uvs_and_normals_give_no_nan():
    mesh = quad()
    collapsed = generate_tangents(mesh.positions, mesh.normals, np.zeros((4, 2)), mesh.faces)
    assert_valid_frames(collapsed)
    assert (collapsed.tangents[:, 3] == 1).all()
    np.testing.assert_array_equal(face_tangents(mesh.positions, np.zeros((4, 2)), mesh.faces).sign, [0, 0])

    # one UV-degenerate triangle beside a good one: shared vertices keep the good triangle's frame
    uvs = mesh.uvs.copy()
    uvs[3] = uvs[2]  # (0, 2, 3) has zero UV area
    partial = generate_tangents(mesh.positions, mesh.normals, uvs, mesh.faces)
    assert_valid_frames(partial)
    np.testing.assert_allclose(partial.tangents[[0, 1, 2], :3], np.tile([1, 0, 0], (3, 1)), atol=1e-7)
    # mirrored good triangle: the degenerate one takes the sign present at the vertex
    # (vertex 3 touches only the degenerate one: it takes the sign its other vertices have)
    flipped = generate_tangents(mesh.positions, mesh.normals, uvs * [-1, 1], mesh.faces)
    assert (flipped.tangents[:, 3] == -1).all() and len(flipped.positions) == 4

    # zero and NaN normals, a zero-area (position) triangle and an unreferenced vertex
    positions = np.vstack([mesh.positions, [[5, 5, 5]]])
    normals = np.vstack([mesh.normals, [[0, 0, 1]]])
    normals[1] = 0.0
    normals[2] = np.nan
    faces = np.vstack([mesh.faces, [[0, 0, 1]]])
    odd = generate_tangents(positions, normals, np.vstack([mesh.uvs, [[0.5, 0.5]]]), faces)
    assert np.isfinite(odd.tangents).all()
    np.testing.assert_allclose(odd.tangents[:4, :3], np.tile([1, 0, 0], (4, 1)), atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(odd.tangents[:, :3], axis=1), 1.0, atol=1e-6)


def test_bad_shapes_raise():
    mesh = quad()
    with pytest.raises(ValueError, match="uvs"):
        generate_tangents(mesh.positions, mesh.normals, mesh.uvs[:3], mesh.faces)
    with pytest.raises(ValueError, match="face indices"):
        generate_tangents(mesh.positions, mesh.normals, mesh.uvs, mesh.faces + 3)


def test_agrees_with_blender_mikktspace_on_normal_tangent_mirror_test():
    # Blender's glTF exporter wrote these tangents with mikktspace.c
    (prim,) = read_glb(mesh_file("NormalTangentMirrorTest.glb"))
    assert prim.tangents is not None and (prim.tangents[:, 3] < 0).sum() == 80
    result = generate_tangents(prim.positions, prim.normals, prim.uvs, prim.faces)
    assert_valid_frames(result)
    n = len(prim.positions)
    assert len(result.positions) == n  # the file's vertices already split by sign
    error = angles_deg(result.tangents[:n, :3], prim.tangents[:, :3])
    # measured: p50 0.00008, p99 0.0017, max 0.0029 degrees (float32 rounding); all 2770 signs agree
    assert np.percentile(error, 50) < 0.001
    assert np.percentile(error, 99) < 0.01
    assert error.max() < 0.05
    assert (result.tangents[:n, 3] == prim.tangents[:, 3]).mean() == 1.0


def test_runs_on_normal_tangent_test_without_supplied_tangents():
    (prim,) = read_glb(mesh_file("NormalTangentTest.glb"))
    assert prim.tangents is None
    result = generate_tangents(prim.positions, prim.normals, prim.uvs, prim.faces)
    assert_valid_frames(result)
    assert len(result.positions) == len(prim.positions) == 3983
    # the UV layout is not mirrored anywhere: every frame is right-handed
    assert (result.tangents[:, 3] == 1).all()
