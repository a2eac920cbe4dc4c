"""The reference plane (``parallax.depth_of_zero_height``), the chart clamp and the welded
``displaced`` reference.

A baked low-poly lies at height 0, which is depth d0 of the depth map, not depth 0: the relief
rises out of the polygon where depth < d0. Every technique must start its march where the eye ray
enters the relief's top (uv + V.xy / V.z * d0 * scale) and the displaced reference must move each
vertex by (depth - d0) * scale. Checked analytically (a flat map at depth d0 is the polygon
itself), against the displaced reference (honouring d0 must match it better than ignoring it),
and on the chart machinery (labels, border distances, the clamp's effect).
"""

import dataclasses
import json

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from helpers.viewer import SCALE_UV, make_asset
from viewer.charts import border_distance, chart_id_map, chart_ids, chart_radius_map
from viewer.displacement import (
    boundary_edges,
    displaced_positions,
    sample_bilinear,
    subdivided_weld_keys,
    weld_corners,
)
from viewer.geometry import grid_mesh, subdivide_mesh
from viewer.maps import MaterialMaps
from viewer.offscreen import render_offscreen
from viewer.procedural import bumps_texture_set
from viewer.renderer import Renderer
from viewer.scene import load_scene, plane_scene
from viewer.settings import RenderSettings

D0 = 0.5  # the synthetic asset's reference depth (the bump set's depths span 0.005 .. 1, mean 0.75)
SIZE = 128
TECHNIQUES = ("parallax", "steep", "pom", "relief", "cone")


def covered_ssim(a, b):
    """Mean SSIM over the pixels either render covers (as viewer.compare measures)."""
    _, full = structural_similarity(a.color, b.color, channel_axis=2, data_range=1.0, full=True)
    return float(full.mean(axis=2)[a.coverage | b.coverage].mean())


@pytest.fixture(scope="module")
def d0_asset(tmp_path_factory):
    """The hand-made plane asset with its manifest's depth_of_zero_height set to D0."""
    folder = tmp_path_factory.mktemp("reference") / "asset"
    maps = make_asset(folder)
    path = folder / "asset.json"
    manifest = json.loads(path.read_text())
    manifest["parallax"]["depth_of_zero_height"] = D0
    path.write_text(json.dumps(manifest))
    return folder, maps


def test_the_scene_reads_the_reference_depth_from_the_manifest(d0_asset):
    folder, _ = d0_asset
    assert load_scene(str(folder)).reference_depth == pytest.approx(D0)
    flat = plane_scene(bumps_texture_set(32, 2, 0.05), 0.05)
    assert flat.reference_depth == 0.0  # a texture set's polygon is the relief's top


@pytest.mark.parametrize("name", TECHNIQUES + ("parallax-limited", "steep-adaptive"))
def test_a_map_at_the_reference_depth_is_the_polygon_itself(gl_ctx, name):
    """A flat depth map at d0 lies exactly on the polygon: every technique then shows the plain
    normal-mapped image (no shift), while the same map taken from depth 0 is shifted."""
    base = bumps_texture_set(64, 3, 0.05)
    c = 0.6
    maps = MaterialMaps(
        base.albedo,
        np.tile([[[0.5, 0.5, 1.0]]], (64, 64, 1)).astype(np.float32),
        np.full((64, 64), c, np.float32),
        "gl",
        base.sources,
    )
    scene = plane_scene(maps, 0.05)
    renderer = Renderer(gl_ctx, scene, displaced_grid=64)
    try:
        camera = scene.camera(50.0, 30.0, fit=True)
        normal = render_offscreen(renderer, "normal", camera, (96, 96), RenderSettings(reference_depth=c))
        on_plane = render_offscreen(renderer, name, camera, (96, 96), RenderSettings(reference_depth=c))
        below = render_offscreen(renderer, name, camera, (96, 96), RenderSettings(reference_depth=0.0))
    finally:
        renderer.release()
    surface = normal.coverage & on_plane.coverage
    error = np.abs(on_plane.color - normal.color)[surface]
    if name.startswith("steep"):
        # steep stops on the first layer at or below d0 (layer depths k / layers): a residual
        # shift of up to one layer
        assert error.mean() <= 1.0 / 255.0, name
    else:
        assert error.max() <= 2.0 / 255.0, name
    assert np.abs(below.color - normal.color)[surface].mean() > 0.01, name  # the albedo pattern moved


def test_displaced_moves_each_vertex_by_depth_less_the_reference(gl_ctx, d0_asset):
    """Unit plane asset (one object unit = one UV unit, N = +Z): a vertex's height is
    (d0 - depth) * scale, so texels shallower than d0 rise above the polygon."""
    folder, maps = d0_asset
    scene = load_scene(str(folder))
    renderer = Renderer(gl_ctx, scene, displaced_triangles=1 << 14)
    try:
        mesh, attributes, weld = renderer.displaced_vertices()
    finally:
        renderer.release()
    depth = sample_bilinear(maps.depth, mesh.uvs)
    np.testing.assert_allclose(attributes[:, 0], depth, atol=2e-4)  # welded: equal on this seamless plane
    z = displaced_positions(mesh, attributes, scene.displace_scale(), scene.reference_depth)[:, 2]
    np.testing.assert_allclose(z, (D0 - depth) * SCALE_UV, atol=2e-5)
    assert (z > 0).any() and (z < 0).any()


@pytest.mark.parametrize("angle, margin", [(30.0, 0.10), (60.0, 0.25)])
def test_honouring_the_reference_depth_matches_the_displaced_reference(gl_ctx, d0_asset, angle, margin):
    """Measured (128 px, azimuth 20): SSIM vs displaced with d0 honoured / ignored:
    30 deg parallax 0.879 / 0.741, steep 0.880 / 0.733, pom, relief, cone 0.881 / 0.739;
    60 deg 0.670 / 0.241, 0.697 / 0.318, 0.700 / 0.333 (normal mapping: 0.776, 0.431)."""
    folder, _ = d0_asset
    scene = load_scene(str(folder))
    renderer = Renderer(gl_ctx, scene, displaced_triangles=1 << 16)
    try:
        camera = scene.camera(angle, 20.0, fit=True)
        reference = render_offscreen(renderer, "displaced", camera, (SIZE, SIZE))
        normal = covered_ssim(render_offscreen(renderer, "normal", camera, (SIZE, SIZE)), reference)
        for name in TECHNIQUES:
            honoured = covered_ssim(render_offscreen(renderer, name, camera, (SIZE, SIZE)), reference)
            ignored = covered_ssim(
                render_offscreen(renderer, name, camera, (SIZE, SIZE), RenderSettings(reference_depth=0.0)), reference
            )
            assert honoured > ignored + margin, (name, honoured, ignored)
            assert honoured > normal + 0.05, (name, honoured, normal)
    finally:
        renderer.release()


def test_depth_offset_follows_the_reference_plane(gl_ctx):
    """Pixel depth offset with d0: the relief above the polygon comes forward, so the plane's
    probe sphere (its top half the depth range above the polygon) is hidden on more pixels than
    when the relief is taken as all below the polygon."""
    scene = plane_scene(bumps_texture_set(96, 3, SCALE_UV), SCALE_UV)
    renderer = Renderer(gl_ctx, scene)
    try:
        camera = scene.camera(40.0, 20.0, fit=True)
        probe = RenderSettings(depth_offset=True, probe="sphere", reference_depth=D0)
        honoured = render_offscreen(renderer, "pom", camera, (SIZE, SIZE), probe)
        ignored = render_offscreen(renderer, "pom", camera, (SIZE, SIZE), probe.replace(reference_depth=0.0))
    finally:
        renderer.release()
    assert honoured.probe.sum() < ignored.probe.sum()


# --- charts ---------------------------------------------------------------------------------------
def two_chart_square():
    """Two unit-area squares side by side in 3-D, packed as two separate UV islands."""
    positions = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0]], float
    )
    uvs = np.array(
        [[0.05, 0.05], [0.45, 0.05], [0.45, 0.95], [0.05, 0.95], [0.55, 0.05], [0.95, 0.05], [0.95, 0.95], [0.55, 0.95]]
    )
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return positions, uvs, faces


def test_charts_are_uv_connected_faces():
    _, uvs, faces = two_chart_square()
    assert chart_ids(uvs, faces).tolist() == [0, 0, 1, 1]
    ids = chart_id_map(uvs, faces, (64, 64))
    assert set(np.unique(ids)) == {-1, 0, 1}
    assert ids[32, 10] == 0 and ids[32, 50] == 1 and ids[32, 32] == -1  # the gutter between them


def test_border_distance_is_the_distance_to_the_other_chart():
    ids = np.full((1, 40), 0)
    ids[0, 20:] = 1
    d = border_distance(np.repeat(ids, 41, axis=0))[20]
    # border texels are 19 and 20; texel 10 is 9 texels from 19 and 10 from the other chart
    assert d[10] == pytest.approx(9.0) and d[19] == 0.0 and d[25] == pytest.approx(5.0)
    radius = chart_radius_map(*two_chart_square()[1:], (64, 64))
    # chart 0 spans u 0.05 .. 0.45: its centre column is ~0.2 UV from either side
    assert 0.17 < radius[32, 16] < 0.21 and radius[32, 32] == 0.0


def test_the_chart_clamp_keeps_reads_inside_the_chart(gl_ctx):
    """Two UV islands of one texture (u 0.05 .. 0.45 and 0.55 .. 0.95), the left one flat
    (depth 0), the right one deep (depth 1). Seen from the right (+x), a ray entering the deep
    chart marches towards -u, away from the eye: unclamped it crosses the gutter into the flat
    chart's texels and stops there (final u below the chart's 0.55, read from the uv debug view); clamped it
    descends at the edge of its chart disc and ends inside its own chart."""
    positions, uvs, faces = two_chart_square()
    from pipeline.geometry.tangents import generate_tangents
    from viewer.geometry import SurfaceMesh
    from viewer.scene import Scene

    normals = np.tile([0.0, 0.0, 1.0], (8, 1))
    tm = generate_tangents(positions, normals, uvs, faces)
    mesh = SurfaceMesh(
        tm.positions.astype(np.float32),
        tm.normals.astype(np.float32),
        tm.uvs.astype(np.float32),
        tm.tangents.astype(np.float32),
        tm.faces.astype(np.uint32),
    )
    depth = np.zeros((64, 64), np.float32)
    depth[:, 32:] = 1.0
    maps = MaterialMaps(
        np.full((1, 1, 3), 0.5, np.float32),
        np.tile([[[0.5, 0.5, 1.0]]], (64, 64, 1)).astype(np.float32),
        depth,
        "gl",
        {},
    )
    scene = Scene("two charts", mesh, maps, 0.3, float(np.sqrt(0.4 * 0.9)))
    renderer = Renderer(gl_ctx, scene)
    try:
        camera = next(c for c in (scene.camera(60.0, a, fit=True) for a in (90.0, 270.0)) if c.eye[0] > 1.5)
        uv_view = RenderSettings(debug_view="uv")
        entry = render_offscreen(renderer, "normal", camera, (SIZE, SIZE), uv_view)
        final = {
            clamp: render_offscreen(renderer, name, camera, (SIZE, SIZE), uv_view.replace(chart_clamp=clamp))
            for clamp in (True, False)
            for name in ("pom",)
        }
        relief = render_offscreen(renderer, "cone", camera, (SIZE, SIZE), uv_view)
    finally:
        renderer.release()
    deep = entry.coverage & (entry.color[:, :, 0] > 0.56)  # entry u on the deep chart (red = u)
    assert deep.sum() > 500
    # the chart ends at u 0.55 (its first texel centre 0.555); 0.54 leaves 8-bit rounding room
    crossed = {clamp: float((result.color[:, :, 0][deep] < 0.54).mean()) for clamp, result in final.items()}
    assert crossed[False] > 0.5, crossed  # measured 0.90
    assert crossed[True] == 0.0, crossed
    assert float((relief.color[:, :, 0][deep] < 0.54).mean()) == 0.0  # the cone march is clamped too


# --- welding --------------------------------------------------------------------------------------
def test_weld_keys_match_across_shared_edges_exactly():
    """A grid of 2 x 2 quads split into separate triangles (every edge a seam): after welding,
    the subdivided mesh has as many distinct points as the subdivided grid, and only the outer
    boundary is open."""
    grid = grid_mesh(2)
    f = grid.faces.astype(np.int64)
    soup = dataclasses.replace(
        grid,
        positions=grid.positions[f].reshape(-1, 3),
        normals=grid.normals[f].reshape(-1, 3),
        uvs=grid.uvs[f].reshape(-1, 2),
        tangents=grid.tangents[f].reshape(-1, 4),
        faces=np.arange(len(f) * 3, dtype=np.uint32).reshape(-1, 3),
    )
    level = 4
    dense = subdivide_mesh(soup, level)
    keys = subdivided_weld_keys(weld_corners(soup.positions), soup.faces, level)
    assert len(np.unique(keys)) == (2 * level + 1) ** 2
    # every copy of a point has the same position
    spread = np.zeros(keys.max() + 1)
    np.maximum.at(
        spread, keys, np.abs(dense.positions - dense.positions[np.unique(keys, return_index=True)[1]][keys]).max(axis=1)
    )
    assert spread.max() < 1e-6
    assert len(boundary_edges(dense.faces, keys)) == 4 * 2 * level
    assert len(boundary_edges(dense.faces)) == len(soup.faces) * 3 * level  # unwelded: every parent edge is open
