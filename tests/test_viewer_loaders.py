"""The viewer's scene loaders read a GLB's embedded textures (decoded in memory) exactly as the same
bytes read from a file: a bare GLB of ours renders with the asset folder's depth, bit for bit."""

import numpy as np
import pytest

from pipeline.asset.gltf import write_glb
from pipeline.asset.images import read_image, write_png
from pipeline.errors import UserError
from viewer.geometry import grid_mesh
from viewer.loaders.glb import glb_scene
from viewer.maps import ViewerWarning, read_albedo, read_normal
from viewer.procedural import bumps_texture_set


def bare_glb(tmp_path, images, material):
    mesh = grid_mesh(4)
    path = tmp_path / "bare" / "plane.glb"
    path.parent.mkdir()
    write_glb(path, mesh.positions, mesh.normals, mesh.uvs, mesh.tangents, mesh.faces, images=images, material=material)
    return path


def test_embedded_16_bit_pack_and_jpeg_albedo_equal_the_files(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    maps = bumps_texture_set(48, 3, 0.08)
    pack = np.concatenate([maps.normal, maps.depth[:, :, None]], axis=2)
    write_png(tmp_path / "pack.png", pack, bits=16)
    rgb = (np.random.default_rng(3).random((20, 24, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "albedo.jpg", quality=90)
    material = {
        "normalTexture": {"index": "pack"},
        "pbrMetallicRoughness": {"baseColorTexture": "albedo"},
        "extras": {
            "parallax": {
                "depthIn": "normalTexture.alpha",
                "height_scale_uv": 0.08,
                "depth_of_zero_height": 0.25,
                "normal_y": "dx",
            }
        },
    }
    path = bare_glb(
        tmp_path,
        {"pack": (tmp_path / "pack.png").read_bytes(), "albedo": (tmp_path / "albedo.jpg").read_bytes()},
        material,
    )
    scene = glb_scene(str(path))
    want = read_image(tmp_path / "pack.png")
    assert np.array_equal(scene.maps.normal, want[:, :, :3]) and np.array_equal(scene.maps.depth, want[:, :, 3])
    assert np.array_equal(scene.maps.albedo, read_albedo(str(tmp_path / "albedo.jpg")))
    assert scene.maps.sources == {
        "normal": "glb normalTexture rgb",
        "depth": "glb normalTexture alpha",
        "albedo": "glb baseColorTexture",
    }
    assert scene.maps.normal_y == "dx" and scene.height_scale == 0.08 and scene.reference_depth == 0.25


def test_embedded_normal_map_without_extras_is_checked_like_a_file(tmp_path):
    maps = bumps_texture_set(32, 2, 0.08)
    write_png(tmp_path / "n.png", maps.normal, bits=8)
    path = bare_glb(tmp_path, {"n": (tmp_path / "n.png").read_bytes()}, {"normalTexture": "n"})
    with pytest.warns(ViewerWarning, match="no depth map"):
        scene = glb_scene(str(path))
    assert np.array_equal(scene.maps.normal, read_normal(str(tmp_path / "n.png")))
    assert scene.maps.sources["normal"] == "glb normalTexture" and scene.maps.albedo.shape == (1, 1, 3)

    write_png(tmp_path / "grey.png", maps.depth, bits=16)  # one channel: not a normal map
    (tmp_path / "g").mkdir()
    path = bare_glb(tmp_path / "g", {"n": (tmp_path / "grey.png").read_bytes()}, {"normalTexture": "n"})
    with pytest.raises(UserError, match="needs RGB") as err:
        glb_scene(str(path))
    assert err.value.path == f"{path}: normalTexture"
