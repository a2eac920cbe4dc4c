"""The benchmark's cases and ground truth (bench/): analytic bumped sphere, exact ray cast, texel raster."""

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench import cases, evaluate, ground_truth, texels  # noqa: E402
from helpers.data import mesh_file  # noqa: E402

A, F = 0.05, 8.0


def _directions(n, seed=0):
    u = np.random.default_rng(seed).normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def test_bumped_sphere_vertices_lie_on_the_analytic_surface():
    v, f = cases.bumped_sphere(cases.Bump(A, F, 3))
    assert f.shape == (1280, 3)
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    # r = 1 + 0.05 sin(8x) sin(8y) sin(8z) at the unit point; float32 storage
    assert np.abs(np.linalg.norm(v, axis=1) - ground_truth.bump_radius(u, A, F)).max() < 2e-7
    assert np.ptp(np.linalg.norm(v, axis=1)) > 0.08  # the bumps are there (up to +-0.05)
    assert v.dtype == np.float64 and np.array_equal(v, v.astype(np.float32).astype(np.float64))


def test_bump_normal_is_orthogonal_to_the_surface():
    # the surface S(theta, phi) = r(u) u; central differences of S span the tangent plane
    rng = np.random.default_rng(1)
    theta, phi = rng.uniform(0.2, np.pi - 0.2, 200), rng.uniform(0, 2 * np.pi, 200)

    def surface(th, ph):
        u = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
        return ground_truth.bump_radius(u, A, F)[:, None] * u

    e = 1e-6
    d_th = (surface(theta + e, phi) - surface(theta - e, phi)) / (2 * e)
    d_ph = (surface(theta, phi + e) - surface(theta, phi - e)) / (2 * e)
    fd = np.cross(d_th, d_ph)
    fd /= np.linalg.norm(fd, axis=1, keepdims=True)
    n = ground_truth.bump_normal(surface(theta, phi), A, F)
    assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-12
    assert evaluate.angle_deg(n, fd).max() < 1e-5
    # the bumps tilt the normal by up to about atan(A F) = 22 degrees
    u = surface(theta, phi) / np.linalg.norm(surface(theta, phi), axis=1, keepdims=True)
    assert 10 < evaluate.angle_deg(n, u).max() < 25


def test_intersect_bump_radial_rays_have_the_closed_form():
    u = _directions(500)
    s = np.random.default_rng(2).uniform(0.93, 1.02, 500)  # anchors inside and outside the surface
    h = ground_truth.intersect_bump(s[:, None] * u, u, np.full(500, np.nan), -0.15, 0.15, A, F)
    assert np.abs(h - (ground_truth.bump_radius(u, A, F) - s)).max() < 1e-13


def test_intersect_bump_oblique_rays_land_on_the_surface():
    u = _directions(500, seed=3)
    tilt = np.cross(u, _directions(500, seed=4))
    d = u + 0.2 * tilt
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = 0.98 * u
    h = ground_truth.intersect_bump(p, d, np.full(500, np.nan), -0.15, 0.15, A, F)
    assert np.isfinite(h).all()
    q = p + h[:, None] * d
    residual = np.linalg.norm(q, axis=1) - ground_truth.bump_radius(q / np.linalg.norm(q, axis=1, keepdims=True), A, F)
    assert np.abs(residual).max() < 1e-14
    # no sign change in the window -> NaN, not a made-up root
    assert np.isnan(ground_truth.intersect_bump(1.5 * u[:3], u[:3], np.full(3, np.nan), -0.1, 0.1, A, F)).all()


def test_cast_first_hit_is_exact_on_a_plane():
    verts = np.array(
        [[-1.0, -1.0, 0.3], [3.0, -1.0, 0.3], [-1.0, 3.0, 0.3], [-1.0, -1.0, 0.7], [3.0, -1.0, 0.7], [-1.0, 3.0, 0.7]]
    )
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    rng = np.random.default_rng(5)
    origins = np.column_stack([rng.uniform(0, 0.5, 100), rng.uniform(0, 0.5, 100), np.full(100, 1.0)])
    d = np.column_stack([rng.uniform(-0.2, 0.2, 100), rng.uniform(-0.2, 0.2, 100), -np.ones(100)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, face, bary = ground_truth.cast_first_hit(verts, faces, origins, d, 2.0)
    assert (face == 1).all()  # the first plane met, z = 0.7
    assert np.abs((origins + t[:, None] * d)[:, 2] - 0.7).max() < 1e-15
    t, face, _ = ground_truth.cast_first_hit(verts, faces, origins, d, 0.2)  # too short
    assert (face == -1).all() and np.isnan(t).all()


def test_ray_cast_of_the_mesh_converges_to_the_analytic_height():
    # the triangle mesh deviates from the smooth surface by its sagitta: ~4x less per subdivision
    u = _directions(3000, seed=6)
    tilt = np.cross(u, _directions(3000, seed=7))
    n = u + 0.1 * tilt
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = 0.99 * u
    errors = []
    for level in (4, 5):
        v, f = cases.bumped_sphere(cases.Bump(A, F, level))
        out = ground_truth.rays_truth(v, f, p, n, 0.15, 0.15, cases.Bump(A, F, level))
        assert np.isfinite(out["h_mesh"]).all()
        assert np.allclose(out["h_mesh"], out["h_nearest"], atol=1e-12)  # one crossing per ray
        errors.append(np.abs(out["h_mesh"] - out["h_analytic"]).mean())
        assert evaluate.angle_deg(out["n_mesh"], out["n_analytic"]).mean() < (2.0 if level == 4 else 0.6)
    assert errors[1] < 3e-4
    assert 3.0 < errors[0] / errors[1] < 5.0


def test_rasterize_covers_each_texel_centre_once():
    W = 37
    # two triangles tiling the unit square: every texel exactly once
    square = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
    t, f, b = texels.rasterize(square, W)
    assert np.array_equal(t, np.arange(W * W))
    uv = np.einsum("nj,njk->nk", b, square[f])
    assert np.abs(uv - texels.texel_uv(t, W)).max() < 1e-12
    # the lower-left half u + v <= 1: centre (r, c) is inside when c <= r (diagonal included)
    t, f, _ = texels.rasterize(np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]]), W)
    row, col = np.divmod(t, W)
    assert len(t) == W * (W + 1) // 2 and (col <= row).all()
    # row 0 is the top of the image (v = 1): a sliver at the top lands in row 0
    top = np.array([[[0, 1 - 0.8 / W], [1, 1 - 0.8 / W], [0.5, 1 - 0.2 / W]]])
    assert set(np.divmod(texels.rasterize(top, W)[0], W)[0]) == {0}


def test_sphere_case_files_are_deterministic_and_consistent(tmp_path):
    case = cases.build_case("sphere", tmp_path / "a")
    again = cases.build_case("sphere", tmp_path / "b")
    assert cases.file_sha256(case.low) == cases.file_sha256(again.low)
    assert cases.file_sha256(case.high) == cases.file_sha256(again.high)
    low = cases.read_obj_low(case.low)
    assert low.faces.shape == (320, 3) and len(low.positions) == 162
    assert low.uvs.min() >= 0 and low.uvs.max() <= 1
    # vn are the radial directions of the (unit) vertices
    assert np.abs(low.normals[low.normal_faces] - low.corner_positions).max() < 1e-6
    v, f = cases.read_high(case.high)
    assert f.shape == (81920, 3)
    # charts do not overlap: the raster covers the total UV area (texel quantisation aside)
    uv = low.corner_uvs
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    t, _, _ = texels.rasterize(uv, 512)
    assert abs(len(t) / 512**2 - area) < 0.01
    # ground truth at the texels: every ray hits, mesh vs analytic within the sagitta of level 6
    truth = ground_truth.texel_truth(case, 64)
    assert truth.hit.all()
    assert np.abs(truth.h_mesh - truth.h_analytic).max() < 5e-4
    assert -0.06 < truth.h_mesh.min() < -0.03 and 0.05 < truth.h_mesh.max() < 0.075


def test_cube_low_is_the_cube_scaled():
    low = cases.cube_low(4.16, mesh_file("cube.obj"))
    assert np.allclose(np.abs(low.positions), 2.08, atol=1e-6)
    # angle-weighted smooth normals of a cube's corners are the diagonals
    assert np.allclose(np.abs(low.normals), 1 / np.sqrt(3), atol=1e-6)
    assert np.allclose(np.sign(low.normals), np.sign(low.positions))


def test_tangent_encode_decode_round_trip():
    low = cases.sphere_low(1)
    frame = evaluate.vertex_tangent_frame(low.corner_uvs, low.corner_positions, low.corner_normals)
    t, f, b = texels.rasterize(frame.corner_uvs, 64)
    T, N, w = frame.at_texels(t, 64)
    assert np.isfinite(T).all() and set(np.unique(w)) <= {-1.0, 1.0}
    # T is orthogonal to N at the vertices
    assert np.abs(np.einsum("ijk,ijk->ij", frame.corner_tangents, frame.corner_normals)).max() < 1e-9
    target = _directions(len(t), seed=8)
    target = target * np.sign(np.einsum("ij,ij->i", target, N))[:, None]
    enc = evaluate.encode_tangent(target, T, N, w)
    assert evaluate.angle_deg(evaluate.decode_tangent(enc, T, N, w), target).max() < 1e-6
