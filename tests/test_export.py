"""``parallax export``: every engine's files, their converted scales, the KTX2 writer, and the GLB
that keeps its parallax through glTF tooling (docs/ENGINES.md).

One real bake (the sample brick wall, 256 x 256) is exported; numbers are checked against the
conversions stated in docs/ENGINES.md, maps against the asset's own files, bit for bit.
"""

import ast
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from parallax.cli import main
from pipeline.asset.images import quantize, read_image
from pipeline.export import ktx2

ROOT = Path(__file__).resolve().parents[1]
GLTF_TRANSFORM = ROOT / "tools" / "node_modules" / ".bin" / "gltf-transform"


def bake_brick(folder, resolution=256):
    """The sample brick wall (129 x 129 grid) baked onto its plane; returns the manifest."""
    from pipeline.bake.bake import bake
    from pipeline.bake.config import BakeConfig
    from pipeline.bake.samples import brick_wall_height, grid_mesh, plane_obj_text, write_ply

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    positions, faces = grid_mesh(129, brick_wall_height)
    write_ply(folder / "brick_high.ply", positions, faces)
    (folder / "plane_low.obj").write_text(plane_obj_text())
    return bake(
        BakeConfig(
            high=str(folder / "brick_high.ply"),
            low=str(folder / "plane_low.obj"),
            out=str(folder / "asset"),
            resolution=resolution,
            quiet=True,
            name="brick",
        )
    )


@pytest.fixture(scope="module")
def brick(tmp_path_factory):
    return bake_brick(tmp_path_factory.mktemp("brick"))


@pytest.fixture(scope="module")
def exported(brick, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "engines"
    code = main(["export", brick["_dir"], "--engine", "all", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def u16(path):
    return quantize(read_image(path), 16)


def constants(script):
    """Module-level NAME = constant assignments of a Python file."""
    tree = ast.parse(Path(script).read_text())
    return {
        t.id: node.value.value
        for node in tree.body
        if isinstance(node, ast.Assign)
        for t in node.targets
        if isinstance(t, ast.Name) and isinstance(node.value, ast.Constant)
    }


# --- KTX2 -------------------------------------------------------------------------------------------


def test_ktx2_header_dfd_levels_and_data():
    depth = np.random.default_rng(7).integers(0, 65536, size=(6, 10), dtype=np.uint16)
    data = ktx2.encode_r16_unorm(depth)
    assert data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n"
    k = ktx2.parse(data)
    assert (k.vk_format, k.type_size, k.width, k.height, k.depth, k.layers, k.faces, k.supercompression) == (
        70,
        2,
        10,
        6,
        0,
        0,
        1,
        0,
    )
    assert len(k.levels) == 4  # 10x6, 5x3, 2x1, 1x1
    assert k.dfd["descriptor"] == 0 and k.dfd["version"] == 2 and k.dfd["block_size"] == 40
    assert (k.dfd["model"], k.dfd["primaries"], k.dfd["transfer"], k.dfd["bytes_plane0"]) == (1, 1, 1, 2)
    assert k.dfd["samples"] == [(0, 16, 0, 0, 65535)]  # 16 bits at 0, channel R, full range
    assert k.kvd["KTXorientation"] == "rd"
    assert np.array_equal(k.level_u16(0), depth)
    # level 1 by hand: the rounded mean of each 2 x 2 block
    a = depth.astype(np.float64)
    expect = np.array(
        [
            [
                round((a[2 * r, 2 * c] + a[2 * r + 1, 2 * c] + a[2 * r, 2 * c + 1] + a[2 * r + 1, 2 * c + 1]) / 4)
                for c in range(5)
            ]
            for r in range(3)
        ]
    )
    assert np.array_equal(k.level_u16(1), expect)
    # odd sides drop their last row / column: 5 x 3 -> 2 x 1 -> 1 x 1
    level2 = [round(float(expect[0:2, 2 * c : 2 * c + 2].mean())) for c in range(2)]
    assert k.level_u16(2).tolist() == [level2]
    assert k.level_u16(3)[0, 0] == round((level2[0] + level2[1]) / 2)
    # the spec's layout: level index offsets 4-aligned, smallest level first in the file
    offsets = [int.from_bytes(data[80 + 24 * i : 88 + 24 * i], "little") for i in range(4)]
    assert all(o % 4 == 0 for o in offsets) and offsets == sorted(offsets, reverse=True)


def test_ktx2_refuses_what_it_cannot_write():
    with pytest.raises(ValueError):
        ktx2.encode_r16_unorm(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError):
        ktx2.parse(b"not a ktx2 file" + bytes(100))


# --- every engine -----------------------------------------------------------------------------------


def test_export_all_prints_the_checked_table(brick, tmp_path, capsys):
    code = main(["export", brick["_dir"], "--engine", "bevy", "--out", str(tmp_path / "bevy")])
    out = capsys.readouterr().out
    assert code == 0
    assert "brick_depth.ktx2" in out and "R16_UNORM 256x256" in out and "level 0 = depth.png" in out
    assert "FAIL" not in out and re.search(r"parallax_depth_scale\s+scale\s+ok", out)


def test_godot_material_and_import_hints(brick, exported):
    s = brick["parallax"]["height_scale_uv"]
    folder = exported / "godot"
    tres = (folder / "brick.tres").read_text()
    assert tres.startswith('[gd_resource type="StandardMaterial3D" load_steps=3 format=3]')
    values = dict(re.findall(r"^(\w+) = (.+)$", tres, re.M))
    assert float(values["heightmap_scale"]) == pytest.approx(100.0 * s, rel=1e-5)
    assert values["heightmap_flip_texture"] == "true" and values["heightmap_deep_parallax"] == "true"
    assert values["normal_enabled"] == "true" and values["heightmap_enabled"] == "true"
    assert (values["heightmap_min_layers"], values["heightmap_max_layers"]) == ("8", "32")
    paths = dict(re.findall(r'path="res://brick/([^"]+)" id="([^"]+)"', tres))
    assert values["normal_texture"] == f'ExtResource("{paths["brick_normal.png"]}")'
    assert values["heightmap_texture"] == f'ExtResource("{paths["brick_depth.exr"]}")'
    assert "compress/normal_map=1" in (folder / "brick_normal.png.import").read_text()
    assert "compress/normal_map=2" in (folder / "brick_depth.exr.import").read_text()
    asset = Path(brick["_dir"])
    assert np.array_equal(u16(folder / "brick_normal.png"), u16(asset / "normal.png"))  # 'gl' asset: as is
    depth = read_image(folder / "brick_depth.exr")[:, :, 0]
    assert np.array_equal(quantize(depth, 16), u16(asset / "depth.png")[:, :, 0])


def test_unity_height_is_inverted_depth_and_parallax_converted(brick, exported):
    s = brick["parallax"]["height_scale_uv"]
    folder, asset = exported / "unity", Path(brick["_dir"])
    height = u16(folder / "brick_height.png")
    assert height.shape == (256, 256, 1)
    assert np.array_equal(height[:, :, 0], 65535 - u16(asset / "depth.png")[:, :, 0])
    mat = (folder / "brick.mat").read_text()
    assert float(re.search(r"- _Parallax: ([0-9.e-]+)", mat).group(1)) == pytest.approx(1.42 * s, rel=1e-5)
    guid = re.search(r"guid: (\w+)", (folder / "brick_height.png.meta").read_text()).group(1)
    assert re.search(r"_ParallaxMap:\n\s+m_Texture: \{fileID: 2800000, guid: " + guid, mat)
    assert "textureType: 1" in (folder / "brick_normal.png.meta").read_text()
    settings = json.loads((folder / "brick_unity.json").read_text())
    h = brick["height"]
    assert settings["hdrp"]["_HeightPoMAmplitude"] == pytest.approx(100.0 * (h["max"] - h["min"]))
    assert settings["hdrp"]["_HeightCenter"] == pytest.approx(1.0 - brick["parallax"]["depth_of_zero_height"])
    assert settings["warnings"] == []


def test_unity_parallax_is_clamped_with_a_warning(brick, tmp_path, capsys):
    asset = tmp_path / "deep"
    shutil.copytree(brick["_dir"], asset)
    manifest = json.loads((asset / "asset.json").read_text())
    manifest["parallax"]["height_scale_uv"] = 0.2  # 1.42 x 0.2 = 0.284 > 0.08
    (asset / "asset.json").write_text(json.dumps(manifest))
    assert main(["export", str(asset), "--engine", "unity", "--out", str(tmp_path / "u"), "--quiet"]) == 0
    assert "clamped to 0.08" in capsys.readouterr().err
    settings = json.loads((tmp_path / "u" / "brick_unity.json").read_text())
    assert settings["urp_builtin"]["_Parallax"] == 0.08
    assert settings["urp_builtin"]["_Parallax_unclamped"] == pytest.approx(0.284)
    assert "clamped" in settings["warnings"][0]


def test_unreal_directx_normal_and_script(brick, exported):
    folder, asset = exported / "unreal", Path(brick["_dir"])
    gl, dx = u16(asset / "normal.png"), u16(folder / "brick_normal_dx.png")
    assert np.array_equal(dx[:, :, [0, 2]], gl[:, :, [0, 2]])
    assert np.array_equal(dx[:, :, 1], 65535 - gl[:, :, 1])
    script = folder / "brick_unreal.py"
    py_compile.compile(str(script), doraise=True)
    c = constants(script)
    assert c["HEIGHT_RATIO"] == pytest.approx(brick["parallax"]["height_scale_uv"])
    assert c["REFERENCE_PLANE"] == pytest.approx(1.0 - brick["parallax"]["depth_of_zero_height"])
    assert (c["MIN_STEPS"], c["MAX_STEPS"]) == (8, 32)
    text = script.read_text()
    for api in (
        "AssetToolsHelpers",
        "AssetImportTask",
        "MaterialEditingLibrary",
        "MaterialInstanceConstantFactoryNew",
        "ParallaxOcclusionMapping",
        '"Height Ratio"',
        '"Reference Plane"',
        '"Parallax UVs"',
    ):
        assert api in text
    for file in (c["MESH_FILE"], c["NORMAL_FILE"], c["HEIGHT_FILE"]):
        assert (folder / file).is_file()


def test_a_directx_asset_is_converted_for_each_engine(brick, tmp_path):
    asset = tmp_path / "dx"
    shutil.copytree(brick["_dir"], asset)
    gl = u16(asset / "normal.png")
    dx = gl.copy()
    dx[:, :, 1] = 65535 - dx[:, :, 1]
    from pipeline.export.source import write_png_u16

    write_png_u16(asset / "normal.png", dx)
    manifest = json.loads((asset / "asset.json").read_text())
    manifest["conventions"]["normal_y"] = "dx"
    manifest["files"]["normal"].pop("sha256", None)
    (asset / "asset.json").write_text(json.dumps(manifest))
    assert main(["export", str(asset), "--engine", "all", "--out", str(tmp_path / "out"), "--quiet"]) == 0
    for engine in ("godot", "unity", "bevy"):  # +Y engines get the +Y map back
        assert np.array_equal(u16(tmp_path / "out" / engine / "brick_normal.png"), gl), engine
    assert np.array_equal(u16(tmp_path / "out" / "unreal" / "brick_normal_dx.png"), dx)


def test_bevy_ktx2_is_the_depth_map_and_the_snippet_its_scale(brick, exported):
    folder, asset = exported / "bevy", Path(brick["_dir"])
    k = ktx2.parse((folder / "brick_depth.ktx2").read_bytes())
    assert k.vk_format == ktx2.VK_FORMAT_R16_UNORM and (k.width, k.height) == (256, 256) and len(k.levels) == 9
    assert np.array_equal(k.level_u16(0), u16(asset / "depth.png")[:, :, 0])
    rust = (folder / "brick_material.rs").read_text()
    scale = float(re.search(r"HEIGHT_SCALE_UV: f32 = ([0-9.e-]+);", rust).group(1))
    assert scale == pytest.approx(brick["parallax"]["height_scale_uv"], rel=1e-8)
    assert "ParallaxMappingMethod::Relief { max_steps: RELIEF_STEPS }" in rust
    assert "RELIEF_STEPS: u32 = 5;" in rust and "MAX_LAYERS: f32 = 32.0;" in rust
    assert 'depth_map: Some(asset_server.load("brick_depth.ktx2"))' in rust
    assert rust.count("{") == rust.count("}")


def test_blender_script_compiles_with_the_displacement_values(brick, exported):
    script = exported / "blender" / "brick_blender.py"
    py_compile.compile(str(script), doraise=True)
    c = constants(script)
    h = brick["height"]
    assert c["DISPLACEMENT_SCALE"] == pytest.approx(h["max"] - h["min"])
    assert c["DISPLACEMENT_MIDLEVEL"] == pytest.approx(1.0 - brick["parallax"]["depth_of_zero_height"])
    # midlevel and scale give the baked height back: (1 - depth - midlevel) * scale = h
    depth = read_image(exported / "blender" / c["DEPTH_FILE"])[:, :, 0].astype(np.float64)
    height = read_image(Path(brick["_dir"]) / "height.exr")[:, :, 0]
    mask = read_image(Path(brick["_dir"]) / "mask.png")[:, :, 0] > 0.5
    offset = (1.0 - depth - c["DISPLACEMENT_MIDLEVEL"]) * c["DISPLACEMENT_SCALE"]
    assert np.abs(offset - height)[mask].max() < 2.0 * (h["max"] - h["min"]) / 65535


def _bpy_python():
    """A Python with bpy: $PARALLAX_BPY_PYTHON, this one if it has bpy, else the repository's
    ``.venv-bpy`` (tools/setup.sh; bpy pins numpy < 2, so it lives in a venv of its own)."""
    import importlib.util

    other = os.environ.get("PARALLAX_BPY_PYTHON")
    if other:
        return other
    if importlib.util.find_spec("bpy") is not None:
        return sys.executable
    own = Path(__file__).resolve().parents[1] / ".venv-bpy" / "bin" / "python"  # made by tools/setup.sh
    if own.is_file():
        return str(own)
    pytest.skip("bpy is not installed: set PARALLAX_BPY_PYTHON to a Python with `pip install bpy==5.0.1`")


BPY_CHECK = r"""
import json, runpy, sys
import bpy, numpy as np
bpy.ops.wm.read_factory_settings(use_empty=True)
ns = runpy.run_path(sys.argv[1], run_name="parallax_export")
materials = ns["apply"]()
tree = materials[0].node_tree
disp = tree.nodes["parallax displacement"]
image = tree.nodes["parallax depth"].image
links = sorted((l.from_node.name, l.to_node.name, l.to_socket.name) for l in tree.links)
scene = bpy.context.scene
scene.render.engine = "CYCLES"; scene.cycles.samples = 4; scene.cycles.device = "CPU"
scene.render.resolution_x = scene.render.resolution_y = 64
bpy.ops.object.camera_add(location=(0.0, -1.2, 1.2), rotation=(0.785, 0.0, 0.0)); scene.camera = bpy.context.object
bpy.ops.object.light_add(type="SUN", rotation=(0.9, 0.0, 0.6))
def shot(path):
    scene.render.filepath = path; bpy.ops.render.render(write_still=True)
    return np.array(bpy.data.images.load(path).pixels[:]).reshape(64, 64, 4)[..., :3]
relief = shot(sys.argv[2] + "/relief.png")
tree.links.remove(tree.nodes["Material Output"].inputs["Displacement"].links[0])
flat = shot(sys.argv[2] + "/flat.png")
print("RESULT " + json.dumps({"materials": len(materials), "scale": disp.inputs["Scale"].default_value,
    "midlevel": disp.inputs["Midlevel"].default_value, "links": links, "colorspace": image.colorspace_settings.name,
    "size": list(image.size), "method": materials[0].displacement_method,
    "modifiers": [m.type for o in bpy.data.objects for m in o.modifiers],
    "relief_vs_flat": float(np.abs(relief - flat).mean())}))
"""


def test_blender_script_builds_the_node_tree_and_cycles_shows_the_relief(brick, exported, tmp_path):
    python = _bpy_python()
    script = exported / "blender" / "brick_blender.py"
    run = subprocess.run(
        [python, "-c", BPY_CHECK, str(script), str(tmp_path)], capture_output=True, text=True, timeout=180
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.split("RESULT ", 1)[1].splitlines()[0])
    h = brick["height"]
    assert result["materials"] == 1 and result["method"] == "BOTH" and result["modifiers"] == ["SUBSURF"]
    assert result["scale"] == pytest.approx(h["max"] - h["min"], rel=1e-6)
    assert result["midlevel"] == pytest.approx(1.0 - brick["parallax"]["depth_of_zero_height"], rel=1e-6)
    assert result["colorspace"] == "Non-Color" and result["size"] == [256, 256]
    assert ["parallax depth", "parallax height = 1 - depth", "Value"] in result["links"]
    assert ["parallax displacement", "Material Output", "Displacement"] in result["links"]
    # the displaced render differs from the normal-mapped one: the relief is geometry in Cycles
    assert result["relief_vs_flat"] > 0.02


def test_bad_asset_folder_is_one_error_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["export", str(tmp_path / "missing"), "--engine", "godot", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "missing" in err[0]
    (tmp_path / "empty").mkdir()
    assert main(["export", str(tmp_path / "empty"), "--engine", "all", "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()


# --- the GLB through glTF tools ---------------------------------------------------------------------


def _gltf_transform(*args):
    if shutil.which("node") is None or not GLTF_TRANSFORM.is_file():
        pytest.skip("node / @gltf-transform/cli not installed: run tools/setup.sh (npm install in tools/)")
    run = subprocess.run([str(GLTF_TRANSFORM), *map(str, args)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr


@pytest.mark.parametrize("command", ["copy", "prune"])
def test_glb_keeps_depth_and_scale_through_gltf_transform(gl_ctx, brick, tmp_path, command):
    from parallax.view_commands import render_image
    from pipeline.asset.gltf import read_glb
    from pipeline.asset.parallax_extras import parallax_extras
    from viewer.scene import load_scene

    asset = Path(brick["_dir"])
    bare = tmp_path / "bare"  # no asset.json beside it: the GLB alone
    bare.mkdir()
    _gltf_transform(command, asset / "brick.glb", bare / "brick.glb")
    prim = read_glb(bare / "brick.glb")[0]
    extras = parallax_extras(prim.material)
    assert extras is not None and extras.height_scale_uv == pytest.approx(brick["parallax"]["height_scale_uv"])
    assert extras.depth_of_zero_height == pytest.approx(brick["parallax"]["depth_of_zero_height"])
    (tmp_path / "n.png").write_bytes(prim.textures["normalTexture"])
    pack = u16(tmp_path / "n.png")
    assert np.array_equal(pack[:, :, :3], u16(asset / "normal.png"))  # RGB identical
    assert np.array_equal(pack[:, :, 3], u16(asset / "depth.png")[:, :, 0])
    from pipeline.check.validator import find_gltf_validator, run_gltf_validator

    node, package = find_gltf_validator()
    if node and package:  # the earlier layout had UNUSED_OBJECT /textures/0
        for glb in (asset / "brick.glb", bare / "brick.glb"):
            report = run_gltf_validator(glb, node, package)
            assert report["issues"]["messages"] == [], (glb, report["issues"]["messages"])
    scene = load_scene(str(bare / "brick.glb"))
    assert scene.maps.sources["depth"] == "glb normalTexture alpha"
    tooled = render_image(scene, "pom", 256, 60.0, ctx=gl_ctx)
    reference = render_image(load_scene(str(asset)), "pom", 256, 60.0, ctx=gl_ctx)
    assert structural_similarity(tooled.color, reference.color, channel_axis=2, data_range=1.0) >= 0.99


def test_bare_glb_without_depth_falls_back_to_normal_mapping(gl_ctx, brick, tmp_path):
    from parallax.view_commands import render_image
    from pipeline.asset.gltf import read_glb, write_glb
    from viewer.maps import ViewerWarning
    from viewer.scene import load_scene

    prim = read_glb(Path(brick["_dir"]) / "brick.glb")[0]
    path = tmp_path / "plain.glb"  # someone else's GLB: a normal map, no extras
    write_glb(
        path,
        prim.positions,
        prim.normals,
        prim.uvs,
        prim.tangents,
        prim.faces,
        images={"n": (Path(brick["_dir"]) / "normal.png").read_bytes()},
        material={"normalTexture": "n"},
    )
    with pytest.warns(ViewerWarning, match="no depth map"):
        scene = load_scene(str(path))
    assert scene.maps.sources["depth"] == "constant"
    pom = render_image(scene, "pom", 128, 45.0, ctx=gl_ctx)
    normal = render_image(scene, "normal", 128, 45.0, ctx=gl_ctx)
    assert np.array_equal(pom.color, normal.color) and pom.mean_samples == 0.0
    assert main(["render", str(path), "--technique", "relief", "--size", "64", "--out", str(tmp_path / "r.png")]) == 0
