"""Baked asset folders (docs/ASSET_FORMAT.md) and glTF files as viewer sources.

The asset is made by hand in the documented layout: a tessellated plane GLB, 16-bit normal and
depth PNGs of the analytic bump set, and a manifest, so the expected images are known exactly:
on the unit plane the asset must look like the texture set on the lecture's plane.
"""

import dataclasses
import json

import numpy as np
import pytest
from skimage.measure import label, regionprops
from skimage.metrics import structural_similarity

from helpers.data import mesh_file
from helpers.viewer import SCALE_UV, make_asset
from pipeline.errors import UserError
from viewer.camera import OrbitCamera
from viewer.maps import ViewerWarning
from viewer.offscreen import render_offscreen
from viewer.procedural import bumps_texture_set
from viewer.renderer import Renderer
from viewer.scene import load_scene, plane_scene
from viewer.settings import RenderSettings


def ssim(a, b):
    return structural_similarity(a.color, b.color, channel_axis=2, data_range=1.0)


def test_asset_reads_the_manifest_and_looks_like_the_texture_set(gl_ctx, tmp_path):
    maps = make_asset(tmp_path / "asset")
    scene = load_scene(str(tmp_path / "asset"))
    assert not scene.is_plane and scene.height_scale == pytest.approx(SCALE_UV)
    assert scene.uv_per_object_unit == pytest.approx(1.0) and scene.maps.normal_y == "gl"
    assert np.abs(scene.maps.depth - maps.depth).max() < 1e-4
    assert scene.maps.sources["albedo"] == "constant"
    plane = plane_scene(dataclasses.replace(maps, albedo=scene.maps.albedo), SCALE_UV)
    camera = OrbitCamera((0.0, 0.0, 0.0), 2.2, 50.0, 15.0, 35.0)
    settings = RenderSettings(discard_outside=False)
    for name in ("normal", "pom", "displaced"):
        a = Renderer(gl_ctx, scene, displaced_grid=128)
        b = Renderer(gl_ctx, plane, displaced_grid=128)
        try:
            got = render_offscreen(a, name, camera, (96, 96), settings)
            want = render_offscreen(b, name, camera, (96, 96), settings)
        finally:
            a.release()
            b.release()
        assert ssim(got, want) > 0.97, name


def test_asset_in_other_object_units_displaces_in_object_units(gl_ctx, tmp_path):
    """A 3 x 3 plane with UVs 0..1: uv_per_object_unit = 1/3, so `displaced` must move vertices by
    3 * height_scale_uv. Everything scales together: the image equals the unit case seen from 3x as far."""
    make_asset(tmp_path / "big", size=3.0)
    big = load_scene(str(tmp_path / "big"))
    assert big.displace_scale() == pytest.approx(3.0 * SCALE_UV)
    unit = plane_scene(dataclasses.replace(bumps_texture_set(96, 3, SCALE_UV), albedo=big.maps.albedo), SCALE_UV)
    settings = RenderSettings(discard_outside=False)
    far, near = (OrbitCamera((0, 0, 0), d, 55.0, 0.0, 35.0) for d in (6.6, 2.2))
    rb, ru = Renderer(gl_ctx, big), Renderer(gl_ctx, unit, displaced_grid=128)
    rw = Renderer(gl_ctx, dataclasses.replace(big, uv_per_object_unit=1.0))  # displacement 3x too small
    try:
        scores = {
            name: ssim(
                render_offscreen(rb, name, far, (96, 96), settings),
                render_offscreen(ru, name, near, (96, 96), settings),
            )
            for name in ("displaced", "relief")
        }
        wrong = ssim(
            render_offscreen(rw, "displaced", far, (96, 96), settings),
            render_offscreen(ru, "displaced", near, (96, 96), settings),
        )
    finally:
        for r in (rb, ru, rw):
            r.release()
    print(f"SSIM vs the unit plane: {scores}, displaced in the wrong units {wrong:.3f}")
    assert min(scores.values()) > 0.95, scores
    assert wrong < scores["displaced"] - 0.05


def test_asset_without_tangents_generates_them(gl_ctx, tmp_path):
    make_asset(tmp_path / "nt", tangents=False)
    with pytest.warns(ViewerWarning, match="no TANGENT"):
        scene = load_scene(str(tmp_path / "nt"))
    assert np.allclose(scene.mesh.tangents, [1.0, 0.0, 0.0, 1.0], atol=1e-5)  # the plane's analytic frame
    renderer = Renderer(gl_ctx, scene)
    try:
        result = render_offscreen(renderer, "pom", scene.camera(40.0), (64, 64))
    finally:
        renderer.release()
    assert result.color[result.coverage].mean() > 0.1 and result.mean_samples > 1.0


def test_bad_assets_are_refused(tmp_path):
    make_asset(tmp_path / "a")
    manifest = json.loads((tmp_path / "a" / "asset.json").read_text())
    manifest["schema"] = "something-else"
    (tmp_path / "a" / "asset.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="not a parallax-asset manifest"):
        load_scene(str(tmp_path / "a"))
    make_asset(tmp_path / "b")
    (tmp_path / "b" / "plane.glb").unlink()
    with pytest.raises(UserError, match="missing"):
        load_scene(str(tmp_path / "b"))
    make_asset(tmp_path / "c")
    (tmp_path / "c" / "depth.png").write_bytes(b"not an image")
    with pytest.raises(UserError, match="depth.png"):
        load_scene(str(tmp_path / "c"))
    with pytest.raises(UserError, match="texture set"):
        load_scene(str(tmp_path / "b"), normal="x.png")


@pytest.mark.parametrize("glb, supplied", [("NormalTangentTest.glb", False), ("NormalTangentMirrorTest.glb", True)])
def test_khronos_tangent_test_models_are_lit_consistently(gl_ctx, glb, supplied):
    """Khronos NormalTangent(Mirror)Test: every bump tile must be lit from the light's side. Without
    supplied tangents (generated MikkTSpace) and with mirrored ones (80 vertices w = -1) alike."""
    with pytest.warns(ViewerWarning) as record:
        scene = load_scene(str(mesh_file(glb)))
    assert any("no TANGENT" in str(w.message) for w in record) != supplied
    if supplied:
        assert (scene.mesh.tangents[:, 3] < 0).sum() == 80
    settings = RenderSettings(specular=0.0, light_azimuth_deg=0.0, light_polar_deg=60.0)  # light from +Y (up)
    renderer = Renderer(gl_ctx, scene)
    try:
        camera = scene.camera(0.0)
        shaded = render_offscreen(renderer, "normal", camera, (256, 256), settings)
        flat = render_offscreen(renderer, "flat", camera, (256, 256), settings)
    finally:
        renderer.release()
    change = shaded.color.mean(axis=2) - flat.color.mean(axis=2)
    rows = np.mgrid[0:256, 0:256][0]
    regions = label(shaded.coverage)
    upward = []
    for region in regionprops(regions):
        inside = regions == region.label
        if region.area < 100 or np.abs(change[inside]).max() < 0.05:
            continue  # labels and tiles without a normal-map pattern
        upward.append(np.corrcoef(change[inside], -rows[inside])[0, 1])
    assert len(upward) >= 10
    assert min(upward) > 0.15, np.round(upward, 2)
