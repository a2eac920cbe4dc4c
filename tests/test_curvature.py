"""Per-vertex shape operators (pipeline/geometry/curvature.py) against analytic surfaces, and the
curved-reference march they drive (shaders/parallax.glsl) against an analytic silhouette."""

import numpy as np
import pytest

from helpers.meshes import icosphere_uv, random_rotation, uv_sphere
from pipeline.geometry.curvature import face_shape_operators, normal_curvature, vertex_shape_operators
from pipeline.geometry.normals import smooth_normals
from pipeline.geometry.tangents import generate_tangents


def east_tangents(positions):
    """Unit tangents along +longitude about z (the uv_sphere's +u), w = +1."""
    lon = np.arctan2(positions[:, 1], positions[:, 0])
    return np.column_stack([-np.sin(lon), np.cos(lon), np.zeros(len(lon)), np.ones(len(lon))])


def grid(rows, cols):
    """Counter-clockwise triangles of a (rows + 1) x (cols + 1) vertex grid, row-major."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = (r * (cols + 1) + c).ravel()
    b, d, e = a + 1, a + cols + 1, a + cols + 2
    return np.concatenate([np.c_[a, b, e], np.c_[a, e, d]])


def cylinder(radius, rings=8, segments=64, height=2.0):
    """A cylinder about z, outward normals exact, T = +z (along the axis), w = +1 (B = -east)."""
    lon = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    z = np.linspace(0.0, height, rings + 1)
    gz, glon = np.meshgrid(z, lon, indexing="ij")
    normals = np.column_stack([np.cos(glon).ravel(), np.sin(glon).ravel(), np.zeros(glon.size)])
    positions = normals * radius + np.column_stack([np.zeros((glon.size, 2)), gz.ravel()])
    tangents = np.tile([0.0, 0.0, 1.0, 1.0], (len(positions), 1))
    faces = grid(rings, segments)[:, [0, 2, 1]]  # row = z, column = longitude: outward this way round
    return positions, normals, tangents, faces


def test_a_sphere_with_exact_normals_has_both_curvatures_one_over_r():
    """dN = dP / R holds exactly along every edge, so every face and every vertex gets I / R
    (the rotation into each vertex's plane keeps it exact)."""
    mesh = uv_sphere(n_lon=32, n_lat=16, radius=2.5)
    positions, normals = mesh.positions, mesh.normals
    shape = vertex_shape_operators(positions, normals, east_tangents(positions), mesh.faces)
    inner = slice(33, -33)  # the pole rows have no east direction
    np.testing.assert_allclose(shape[inner, 0], 0.4, rtol=1e-5)
    np.testing.assert_allclose(shape[inner, 2], 0.4, rtol=1e-5)
    np.testing.assert_allclose(shape[inner, 1], 0.0, atol=1e-6)
    # the faces' own operators: I / R in their plane, nothing along their normal
    face = face_shape_operators(positions, normals, mesh.faces)
    eigen = np.sort(np.linalg.eigvalsh(face), axis=1)
    np.testing.assert_allclose(eigen[:, 1:], 0.4, rtol=1e-5)
    np.testing.assert_allclose(eigen[:, 0], 0.0, atol=1e-6)


def test_flipped_normals_give_negative_curvature_and_units_are_one_over_object_units():
    mesh = uv_sphere(n_lon=24, n_lat=12)
    tangents = east_tangents(mesh.positions)
    out = vertex_shape_operators(mesh.positions, mesh.normals, tangents, mesh.faces)
    inside = vertex_shape_operators(mesh.positions, -mesh.normals, tangents, mesh.faces[:, ::-1])
    big = vertex_shape_operators(mesh.positions * 4.0, mesh.normals, tangents, mesh.faces)
    inner = slice(25, -25)
    np.testing.assert_allclose(out[inner, 0], 1.0, rtol=1e-5)
    np.testing.assert_allclose(inside[inner, [0, 2]], -1.0, rtol=1e-5)
    np.testing.assert_allclose(big[inner, [0, 2]], 0.25, rtol=1e-5)


def test_a_cylinder_curves_around_its_axis_only_in_any_tangent_frame():
    positions, normals, tangents, faces = cylinder(0.5)
    shape = vertex_shape_operators(positions, normals, tangents, faces)
    # T along the axis: k = 0 there; B = w * cross(N, T) runs round the circumference: 1 / R
    np.testing.assert_allclose(shape[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(shape[:, 2], 2.0, rtol=1e-5)
    np.testing.assert_allclose(shape[:, 1], 0.0, atol=1e-6)
    # T turned 45 degrees about N towards B: T = (T0 + B0) / sqrt 2, B = (B0 - T0) / sqrt 2, so
    # S_TT = S_BB = S_TB = (1 / R) / 2
    east = np.cross(normals, tangents[:, :3])
    turned = np.c_[(tangents[:, :3] + east) / np.sqrt(2.0), np.ones(len(east))]
    shape = vertex_shape_operators(positions, normals, turned, faces)
    np.testing.assert_allclose(shape, np.tile([1.0, 1.0, 1.0], (len(shape), 1)), atol=1e-5)
    # and the normal curvature along any direction is the same whichever frame it is written in
    rng = np.random.default_rng(3)
    world = rng.standard_normal((len(east), 3))
    world -= np.einsum("ij,ij->i", world, normals)[:, None] * normals
    world /= np.linalg.norm(world, axis=1, keepdims=True)
    for frame, s in ((tangents, vertex_shape_operators(positions, normals, tangents, faces)), (turned, shape)):
        b = np.cross(normals, frame[:, :3])
        k = normal_curvature(s, np.c_[np.einsum("ij,ij->i", world, frame[:, :3]), np.einsum("ij,ij->i", world, b)])
        np.testing.assert_allclose(k, 2.0 * np.einsum("ij,ij->i", world, east) ** 2, atol=1e-5)


def test_a_plane_has_no_curvature():
    rng = np.random.default_rng(0)
    rotation = random_rotation(rng)
    xy = rng.uniform(-1.0, 1.0, (200, 2))
    from scipy.spatial import Delaunay

    faces = Delaunay(xy).simplices
    positions = np.c_[xy, np.zeros(len(xy))] @ rotation.T
    normals = np.tile(rotation[:, 2], (len(xy), 1))
    tangents = np.c_[np.tile(rotation[:, 0], (len(xy), 1)), np.ones(len(xy))]
    assert np.all(vertex_shape_operators(positions, normals, tangents, faces) == 0.0)


def test_an_irregular_sphere_with_smooth_normals_and_mikktspace_frames():
    """trimesh's icosphere (1280 faces), MikkTSpace tangents. With the exact normals both
    curvatures are 1 / R at every vertex in whatever frame MikkTSpace picks; with area-weighted
    smooth normals the median is within 0.5 % and every vertex within 8 % (measured 7 %: those
    normals are off by an angle of the order of the edge length times the curvature, so the error
    of dN / dP does not shrink as the mesh is refined; 2562 vertices: the same)."""
    mesh = icosphere_uv(subdivisions=3)
    positions = mesh.positions * 3.0
    for normals, rtol, median in ((positions / 3.0, 1e-5, 1e-5), (smooth_normals(positions, mesh.faces), 0.08, 0.005)):
        frames = generate_tangents(positions, normals, mesh.uvs, mesh.faces)
        shape = vertex_shape_operators(frames.positions, frames.normals, frames.tangents, frames.faces)
        np.testing.assert_allclose(shape[:, [0, 2]], 1.0 / 3.0, rtol=rtol)
        np.testing.assert_allclose(shape[:, 1], 0.0, atol=rtol / 3.0)
        assert abs(np.median(shape[:, [0, 2]]) * 3.0 - 1.0) < median


def ellipsoid(a, b, c, n_lon=128, n_lat=64):
    """x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 on the uv_sphere's grid (seam at longitude 0, through
    (a, 0, 0)), exact normals, east tangents."""
    mesh = uv_sphere(n_lon=n_lon, n_lat=n_lat)
    positions = mesh.positions * (a, b, c)
    normals = positions / np.array([a * a, b * b, c * c])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return positions, normals, mesh.uvs, mesh.faces


def test_an_ellipsoids_principal_curvatures_at_the_end_of_its_axis_and_the_seam_weld():
    """At (a, 0, 0), on the UV seam: curvature a / b^2 towards y (east), a / c^2 towards z (north).
    The seam's two copies each see faces on one side only: welded they agree (and are right);
    not welded they do not."""
    a, b, c = 2.0, 1.5, 1.0
    positions, normals, uvs, faces = ellipsoid(a, b, c)
    tangents = east_tangents(positions)
    tip = np.nonzero(np.linalg.norm(positions - (a, 0.0, 0.0), axis=1) < 1e-9)[0]
    assert len(tip) == 2  # longitude 0 and 2 pi
    welded = vertex_shape_operators(positions, normals, tangents, faces)
    np.testing.assert_allclose(welded[tip, 0], a / b**2, rtol=0.01)
    np.testing.assert_allclose(welded[tip, 2], a / c**2, rtol=0.01)
    np.testing.assert_allclose(welded[tip[0]], welded[tip[1]], atol=1e-7)
    # every seam pair (longitude 0 and 2 pi, poles aside)
    n_lon = 128
    first = np.arange(n_lon + 1, len(positions) - n_lon - 1, n_lon + 1)
    pairs = np.c_[first, first + n_lon]
    np.testing.assert_allclose(positions[pairs[:, 0]], positions[pairs[:, 1]], atol=1e-12)
    np.testing.assert_array_equal(welded[pairs[:, 0]], welded[pairs[:, 1]])
    alone = vertex_shape_operators(positions, normals, tangents, faces, weld=False)
    assert np.abs(alone[pairs[:, 0]] - alone[pairs[:, 1]]).max() > 0.01

    # the two copies in different tangent frames (as two charts meeting at a seam): one operator
    turned = tangents.copy()
    turned[tip[1], :3] = (0.0, 0.0, 1.0)  # T north on one copy: B = cross(N, T) points west
    shape = vertex_shape_operators(positions, normals, turned, faces)
    direction = np.array([0.0, 0.6, 0.8])  # a tangent direction at the tip, in world space
    k = [
        normal_curvature(shape[[v]], [[direction @ turned[v, :3], direction @ np.cross(normals[v], turned[v, :3])]])[0]
        for v in tip
    ]
    assert k[0] == pytest.approx(k[1], abs=1e-6)
    assert k[0] == pytest.approx(0.36 * a / b**2 + 0.64 * a / c**2, rel=0.01)


def test_degenerate_faces_are_skipped():
    mesh = uv_sphere(n_lon=16, n_lat=8)
    positions = np.concatenate([mesh.positions, [[5.0, 5.0, 5.0]]])
    normals = np.concatenate([mesh.normals, [[0.0, 0.0, 1.0]]])
    faces = np.concatenate([mesh.faces, [[len(positions) - 1] * 3]])
    shape = vertex_shape_operators(positions, normals, east_tangents(positions), faces)
    assert np.all(np.isfinite(shape)) and np.all(shape[-1] == 0.0)


# --- the curved-reference march (shaders/parallax.glsl) -------------------------------------------
def sphere_scene(depth_value, reference_depth, depth_range):
    """A unit sphere (96 x 48 quads, exact normals, east tangents) whose depth map is one value:
    the surface it stands for is the concentric sphere of radius 1 - (depth - d0) * depth range."""
    from viewer.geometry import SurfaceMesh
    from viewer.maps import MaterialMaps
    from viewer.scene import Scene

    mesh = uv_sphere(n_lon=96, n_lat=48)
    surface = SurfaceMesh(
        mesh.positions.astype(np.float32),
        mesh.normals.astype(np.float32),
        mesh.uvs.astype(np.float32),
        east_tangents(mesh.positions).astype(np.float32),
        mesh.faces.astype(np.uint32),
    )
    maps = MaterialMaps(
        np.full((8, 8, 3), 0.5, np.float32),
        np.tile(np.array([0.5, 0.5, 1.0], np.float32), (64, 64, 1)),
        np.full((64, 64), depth_value, np.float32),
    )
    # one UV unit per object unit, tiling (no chart clamp): the depth range is depth_range in both
    return Scene("sphere", surface, maps, depth_range, 1.0, repeat=True, reference_depth=reference_depth)


def sphere_mask(camera, size, radius):
    """Pixels whose eye ray passes within ``radius`` of the origin (row 0 = top)."""
    w, h = size
    inverse = np.linalg.inv(camera.view_projection(w / h))
    col, row = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    ndc = np.stack([2.0 * col / w - 1.0, 1.0 - 2.0 * row / h, np.zeros_like(col), np.ones_like(col)], axis=-1)
    world = ndc @ inverse.T
    direction = world[..., :3] / world[..., 3:] - camera.eye
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    along = -(direction @ camera.eye)
    closest = camera.eye + direction * along[..., None]
    return np.linalg.norm(closest, axis=-1) < radius


@pytest.mark.parametrize("technique", ["pom", "cone"])
def test_a_cage_sphere_draws_the_silhouette_of_the_sphere_inside_it(gl_ctx, technique):
    """The unit sphere with a depth map of 0.75 under d0 = 0.25 and a depth range of 0.1 stands for
    the sphere of radius 0.95. With the curved reference the rays that pass outside it leave the
    relief through its top and are discarded: the coverage is the inner sphere's (the model's
    paraboloid puts the silhouette at sin = 0.9535 of the outer one: tan^2 = 10 where the ray's
    deepest point d0 + 1 / (4 bend) reaches 0.75); with the flat tangent plane every ray meets the
    map and the coverage is the outer sphere's. Measured (128 px, ring = 332 px between the two
    silhouettes): pom keeps none outside the inner silhouette and loses 3 inside it (a skimming
    ray's deepest point falls between two layers), cone keeps 6 outside (it converges on grazing
    rays) and loses none inside (its steps, sized by the path's slope, never step over the hit);
    flat: 14 px off the outer silhouette, the polygon's own."""
    from viewer.offscreen import render_offscreen
    from viewer.renderer import Renderer
    from viewer.settings import RenderSettings

    scene = sphere_scene(0.75, 0.25, 0.1)
    size = (128, 128)
    camera = scene.camera(60.0, 30.0, fit=True)
    inner, outer = sphere_mask(camera, size, 0.9535), sphere_mask(camera, size, 1.0)
    ring = int((outer & ~inner).sum())
    renderer = Renderer(gl_ctx, scene)
    try:
        curved = render_offscreen(renderer, technique, camera, size).coverage
        flat = render_offscreen(renderer, technique, camera, size, RenderSettings(curvature=False)).coverage
        normal = render_offscreen(renderer, "normal", camera, size).coverage
    finally:
        renderer.release()
    assert ring > 300, ring  # the two silhouettes are apart by ~1.5 px all round
    assert (flat ^ outer).sum() < 0.08 * ring and (normal ^ outer).sum() < 0.08 * ring
    assert (curved & ~inner).sum() < 0.1 * ring, ((curved & ~inner).sum(), ring)
    assert (inner & ~curved).sum() < 0.03 * ring, ((inner & ~curved).sum(), ring)
    if technique == "cone":
        assert (inner & ~curved).sum() == 0
