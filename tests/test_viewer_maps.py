"""Texture-set loading: channel selectors, depth vs height, colour space, fallbacks, bad files."""

import numpy as np
import pytest

from pipeline.asset.images import write_exr, write_png
from pipeline.errors import UserError
from viewer.geometry import grid_mesh, plane_mesh, subdivide_mesh
from viewer.maps import (
    MapSpec,
    ViewerWarning,
    height_to_depth,
    load_texture_set,
    read_grey,
    srgb_to_linear,
)


def test_map_spec_parsing():
    assert MapSpec.parse("pack.png:a") == MapSpec("pack.png", "a")
    assert MapSpec.parse("pack.png:R") == MapSpec("pack.png", "r")
    assert MapSpec.parse("C:/maps/x.png") == MapSpec("C:/maps/x.png", None)
    assert MapSpec.parse("x.png") == MapSpec("x.png", None)
    assert str(MapSpec("p.png", "g")) == "p.png:g"


def test_srgb_decode_known_values():
    assert srgb_to_linear(np.array([0.0, 0.04045, 0.5, 1.0])) == pytest.approx(
        [0.0, 0.04045 / 12.92, 0.21404, 1.0], abs=1e-5
    )


def test_grey_channels_and_luminance(tmp_path):
    rgba = np.zeros((4, 6, 4), np.float32)
    rgba[..., 0], rgba[..., 1], rgba[..., 2], rgba[..., 3] = 0.2, 0.4, 0.6, 0.9
    write_png(tmp_path / "rgba.png", rgba, bits=16)
    lum, _ = read_grey(tmp_path / "rgba.png")
    assert lum.shape == (4, 6) and lum.mean() == pytest.approx(0.2126 * 0.2 + 0.7152 * 0.4 + 0.0722 * 0.6, abs=1e-4)
    alpha, _ = read_grey(f"{tmp_path / 'rgba.png'}:a")
    assert alpha.mean() == pytest.approx(0.9, abs=1e-4)


def test_height_becomes_depth(tmp_path):
    h = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    assert height_to_depth(h) == pytest.approx(1.0 - h)
    metres = np.array([[-0.1, 0.0], [0.1, 0.3]], np.float32)  # float data in object units
    assert np.allclose(height_to_depth(metres, is_float=True), [[1.0, 0.75], [0.5, 0.0]])
    write_exr(tmp_path / "h.exr", metres)
    write_png(tmp_path / "n.png", np.full((2, 2, 3), [0.5, 0.5, 1.0], np.float32))
    maps = load_texture_set(normal=tmp_path / "n.png", height=tmp_path / "h.exr")
    assert np.allclose(maps.depth, [[1.0, 0.75], [0.5, 0.0]])
    assert maps.sources["depth"].startswith("1 - height")


def test_missing_maps_are_documented_constants(tmp_path):
    write_png(tmp_path / "d.png", np.full((8, 8), 0.5, np.float32))
    maps = load_texture_set(depth=tmp_path / "d.png")
    assert maps.sources["albedo"] == maps.sources["normal"] == "constant"
    assert maps.normal.reshape(-1, 3)[0] == pytest.approx([0.5, 0.5, 1.0])
    assert maps.albedo.reshape(-1)[0] == pytest.approx(srgb_to_linear(0.75))
    with pytest.raises(UserError, match="no maps given"):
        load_texture_set()
    with pytest.raises(UserError, match="not both"):
        load_texture_set(depth=tmp_path / "d.png", height=tmp_path / "d.png")
    with pytest.raises(UserError, match="normal-y"):
        load_texture_set(depth=tmp_path / "d.png", normal_y="up")


def test_size_mismatch_resamples_depth_to_the_normal_map(tmp_path):
    write_png(tmp_path / "n.png", np.full((16, 24, 3), [0.5, 0.5, 1.0], np.float32))
    ramp = np.tile(np.linspace(0, 1, 48, dtype=np.float32), (32, 1))
    write_png(tmp_path / "d.png", ramp)
    write_png(tmp_path / "a.png", np.full((10, 10, 3), 0.5, np.float32), bits=8)
    with pytest.warns(ViewerWarning, match="depth resampled to the normal map's 24x16") as record:
        maps = load_texture_set(albedo=tmp_path / "a.png", normal=tmp_path / "n.png", depth=tmp_path / "d.png")
    assert any("aspect ratio differs" in str(w.message) for w in record)
    assert maps.depth.shape == (16, 24) and maps.albedo.shape == (10, 10, 3)
    assert np.all(np.diff(maps.depth[8]) > 0) and maps.depth[:, 0].max() < 0.05 and maps.depth[:, -1].min() > 0.95


def test_bad_normal_maps(tmp_path):
    write_png(tmp_path / "grey.png", np.full((4, 4), 0.5, np.float32))
    with pytest.raises(UserError, match="needs RGB"):
        load_texture_set(normal=tmp_path / "grey.png")
    write_png(tmp_path / "height_as_rgb.png", np.full((4, 4, 3), 0.2, np.float32))
    with pytest.warns(ViewerWarning, match="mean blue"):
        load_texture_set(normal=tmp_path / "height_as_rgb.png")
    (tmp_path / "truncated.png").write_bytes((tmp_path / "grey.png").read_bytes()[:40])
    with pytest.raises(UserError, match="truncated.png"):
        load_texture_set(normal=tmp_path / "truncated.png")


def test_meshes_carry_the_documented_frame():
    plane = plane_mesh()
    assert len(plane.positions) == 6 and plane.uv_per_object_unit() == pytest.approx(1.0)
    assert np.allclose(plane.uvs, plane.positions[:, :2] + 0.5)
    grid = grid_mesh(8)
    p = grid.positions[grid.faces]
    assert np.all(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0)  # counter-clockwise from +Z
    fine = subdivide_mesh(plane, 5)
    assert len(fine.faces) == 2 * 25
    q = fine.positions[fine.faces].astype(np.float64)
    area = np.abs(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])[:, 2]).sum() / 2
    assert area == pytest.approx(1.0) and np.allclose(fine.uvs, fine.positions[:, :2] + 0.5, atol=1e-6)
