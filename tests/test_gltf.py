"""GLB writer / glTF reader: round trips, spec structure, real files, transforms, bad files."""

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from helpers.data import mesh_file
from helpers.meshes import random_rotation, uv_sphere
from pipeline.asset.gltf import read_glb, write_glb
from pipeline.asset.images import write_png
from pipeline.errors import UserError
from pipeline.geometry.tangents import generate_tangents

MIRROR_GLB = mesh_file("NormalTangentMirrorTest.glb")
PLAIN_GLB = mesh_file("NormalTangentTest.glb")


@pytest.fixture(scope="module")
def sphere():
    """uv_sphere with MikkTSpace tangents; its UVs are multiples of 2^-6 (exact under 1 - v)."""
    mesh = uv_sphere(n_lon=32, n_lat=16)
    return generate_tangents(*mesh)


@pytest.fixture(scope="module")
def png_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("png") / "normal.png"
    rows = np.linspace(0, 1, 8)[:, None, None] * np.ones((8, 4, 3))
    write_png(path, rows, bits=16)
    return path.read_bytes()


def write_sphere(path, sphere, **kwargs):
    return write_glb(path, sphere.positions, sphere.normals, sphere.uvs, sphere.tangents, sphere.faces, **kwargs)


def split_glb(data):
    """(header (magic, version, length), JSON dict, raw JSON chunk bytes, BIN chunk bytes)."""
    header = struct.unpack_from("<III", data, 0)
    json_length, json_type = struct.unpack_from("<II", data, 12)
    json_bytes = data[20 : 20 + json_length]
    bin_length, bin_type = struct.unpack_from("<II", data, 20 + json_length)
    assert (json_type, bin_type) == (0x4E4F534A, 0x004E4942)
    bin_bytes = data[28 + json_length : 28 + json_length + bin_length]
    assert len(bin_bytes) == bin_length
    return header, json.loads(json_bytes), json_bytes, bin_bytes


def test_round_trip_is_exact(tmp_path, sphere, png_bytes):
    path = write_sphere(
        tmp_path / "sphere.glb",
        sphere,
        images={"normal": png_bytes},
        material={"normalTexture": "normal", "extras": {"kind": "test"}},
        extras={"parallax": {"height_scale_uv": 0.05, "range": np.array([-1.5, 2.0]), "count": np.int64(3)}},
        name="ball",
    )
    assert path == str(tmp_path / "sphere.glb")
    (prim,) = read_glb(path)
    np.testing.assert_array_equal(prim.positions, sphere.positions.astype(np.float32))
    np.testing.assert_array_equal(prim.normals, sphere.normals.astype(np.float32))
    np.testing.assert_array_equal(prim.tangents, sphere.tangents)
    np.testing.assert_array_equal(prim.uvs, sphere.uvs.astype(np.float32))  # flipped twice, exactly
    np.testing.assert_array_equal(prim.faces, sphere.faces)
    assert prim.faces.dtype == np.int64 and prim.positions.dtype == np.float32
    assert prim.name == "ball"
    assert prim.material["extras"] == {"kind": "test"} and prim.material["name"] == "ball"
    assert prim.textures == {"normalTexture": png_bytes}
    texture = prim.gltf["textures"][prim.material["normalTexture"]["index"]]
    assert prim.gltf["images"][texture["source"]]["name"] == "normal"
    assert prim.gltf["asset"]["extras"] == {"parallax": {"height_scale_uv": 0.05, "range": [-1.5, 2.0], "count": 3}}


def test_uvs_are_stored_top_left_and_round_trip_within_one_ulp(tmp_path):
    rng = np.random.default_rng(0)
    mesh = uv_sphere(8, 4)
    uvs = rng.uniform(0, 1, (len(mesh.positions), 2)).astype(np.float32)
    path = write_glb(tmp_path / "a.glb", mesh.positions, mesh.normals, uvs, None, mesh.faces)
    _, doc, _, blob = split_glb(Path(path).read_bytes())
    accessor = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]]
    view = doc["bufferViews"][accessor["bufferView"]]
    stored = np.frombuffer(blob, "<f4", 2 * accessor["count"], view["byteOffset"]).reshape(-1, 2)
    np.testing.assert_array_equal(stored[:, 0], uvs[:, 0])
    np.testing.assert_allclose(stored[:, 1], 1.0 - uvs[:, 1].astype(np.float64), atol=2.0**-25)
    (prim,) = read_glb(path)
    assert prim.tangents is None
    assert np.abs(prim.uvs.astype(np.float64) - uvs).max() <= 2.0**-24


def test_structure_follows_the_spec(tmp_path, sphere, png_bytes):
    path = write_sphere(
        tmp_path / "s.glb",
        sphere,
        images={"normal": png_bytes, "albedo": png_bytes},
        material={
            "normalTexture": {"index": "normal", "scale": 1.0},
            "pbrMetallicRoughness": {"baseColorTexture": "albedo"},
        },
    )
    data = Path(path).read_bytes()
    (magic, version, length), doc, json_bytes, blob = split_glb(data)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    assert len(json_bytes) % 4 == 0 and len(blob) % 4 == 0
    assert json_bytes.rstrip(b" ") == json_bytes.rstrip()  # JSON padded with spaces only
    assert doc["asset"]["version"] == "2.0" and doc["asset"]["generator"]
    assert doc["buffers"] == [{"byteLength": len(blob)}]
    prim = doc["meshes"][0]["primitives"][0]
    assert prim["mode"] == 4 and prim["material"] == 0
    for view in doc["bufferViews"]:
        assert view["byteOffset"] % 4 == 0 and view["byteOffset"] + view["byteLength"] <= len(blob)
    image_views = {image["bufferView"] for image in doc["images"]}
    assert all("target" not in doc["bufferViews"][v] for v in image_views)
    assert [image["name"] for image in doc["images"]] == ["albedo", "normal"]  # sorted, deterministic
    assert doc["materials"][0]["normalTexture"] == {"index": 1, "scale": 1.0}
    assert doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] == {"index": 0}
    expected = {
        "POSITION": ("VEC3", 5126, 34962),
        "NORMAL": ("VEC3", 5126, 34962),
        "TANGENT": ("VEC4", 5126, 34962),
        "TEXCOORD_0": ("VEC2", 5126, 34962),
    }
    n = len(sphere.positions)
    arrays = {}
    for key, (kind, component, target) in expected.items():
        accessor = doc["accessors"][prim["attributes"][key]]
        view = doc["bufferViews"][accessor["bufferView"]]
        assert (accessor["type"], accessor["componentType"], accessor["count"]) == (kind, component, n)
        assert view["target"] == target and view["byteLength"] == n * 4 * int(kind[-1])
        arrays[key] = np.frombuffer(blob, "<f4", n * int(kind[-1]), view["byteOffset"]).reshape(n, -1)
    indices = doc["accessors"][prim["indices"]]
    assert (indices["type"], indices["componentType"], indices["count"]) == ("SCALAR", 5125, 3 * len(sphere.faces))
    assert doc["bufferViews"][indices["bufferView"]]["target"] == 34963
    position = doc["accessors"][prim["attributes"]["POSITION"]]
    assert position["min"] == arrays["POSITION"].min(axis=0).tolist()
    assert position["max"] == arrays["POSITION"].max(axis=0).tolist()
    assert set(np.unique(arrays["TANGENT"][:, 3])) == {1.0}
    for key in ("NORMAL", "TANGENT"):
        np.testing.assert_allclose(np.linalg.norm(arrays[key][:, :3], axis=1), 1.0, atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["s.glb"]  # no temp file left


def test_output_is_byte_identical_for_identical_input(tmp_path, sphere, png_bytes):
    a = write_sphere(
        tmp_path / "a.glb",
        sphere,
        images={"n": png_bytes, "d": png_bytes},
        material={"normalTexture": "n"},
        extras={"b": 1, "a": [0.5]},
    )
    b = write_sphere(
        tmp_path / "b.glb",
        sphere,
        images={"d": png_bytes, "n": png_bytes},
        material={"normalTexture": "n"},
        extras={"a": [0.5], "b": 1},
    )
    assert Path(a).read_bytes() == Path(b).read_bytes()
    c = write_sphere(tmp_path / "a.glb", sphere, images={"n": png_bytes})  # overwrite in place
    assert Path(c).read_bytes() != Path(b).read_bytes()


def test_written_glb_loads_in_trimesh(tmp_path, sphere, png_bytes):
    trimesh = pytest.importorskip("trimesh")
    # (trimesh only builds texture visuals, hence keeps the UVs, for a primitive with a material)
    path = write_sphere(tmp_path / "t.glb", sphere, images={"normal": png_bytes}, material={"normalTexture": "normal"})
    mesh = trimesh.load(path, force="mesh")
    assert len(mesh.vertices) == len(sphere.positions) and len(mesh.faces) == len(sphere.faces)
    # trimesh keeps the OpenGL (v up) convention in memory, like us
    np.testing.assert_allclose(mesh.visual.uv, sphere.uvs, atol=1e-7)
    np.testing.assert_allclose(mesh.vertices, sphere.positions, atol=1e-6)


def test_reads_uvs_written_by_trimesh(tmp_path):
    # an independent writer: trimesh holds v up in memory and flips on export, like us
    trimesh = pytest.importorskip("trimesh")
    mesh = uv_sphere(8, 4)
    visual = trimesh.visual.TextureVisuals(uv=mesh.uvs, material=trimesh.visual.material.PBRMaterial())
    tm = trimesh.Trimesh(mesh.positions, mesh.faces, vertex_normals=mesh.normals, visual=visual, process=False)
    path = tmp_path / "trimesh.glb"
    tm.export(path)
    (prim,) = read_glb(path)
    np.testing.assert_allclose(prim.uvs, mesh.uvs, atol=1e-7)
    np.testing.assert_allclose(prim.positions, mesh.positions, atol=1e-6)
    np.testing.assert_array_equal(prim.faces, mesh.faces)


def test_reads_blender_normal_tangent_mirror_test():
    (prim,) = read_glb(MIRROR_GLB)
    doc = prim.gltf
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    assert prim.positions.shape == (2770, 3) and prim.faces.shape == (5240, 3)
    assert prim.tangents.shape == (2770, 4) and (prim.tangents[:, 3] == -1).sum() == 80
    assert set(np.unique(prim.tangents[:, 3])) == {-1.0, 1.0}
    position = doc["accessors"][attrs["POSITION"]]
    np.testing.assert_array_equal(prim.positions.min(axis=0), np.float32(position["min"]))
    np.testing.assert_array_equal(prim.positions.max(axis=0), np.float32(position["max"]))
    texcoord = doc["accessors"][attrs["TEXCOORD_0"]]
    np.testing.assert_allclose(prim.uvs[:, 0].min(), texcoord["min"][0], atol=1e-7)
    np.testing.assert_allclose(prim.uvs[:, 1].min(), 1.0 - texcoord["max"][1], atol=1e-7)  # v flipped
    np.testing.assert_allclose(prim.uvs[:, 1].max(), 1.0 - texcoord["min"][1], atol=1e-7)
    assert prim.faces.max() == 2769
    assert prim.material["name"] == "Material" and prim.material["normalTexture"] == {"index": 1}
    assert set(prim.textures) == {"normalTexture", "occlusionTexture", "baseColorTexture", "metallicRoughnessTexture"}
    assert all(data.startswith(b"\x89PNG\r\n\x1a\n") for data in prim.textures.values())


def test_reads_strided_views_and_accessor_offsets():
    # NormalTangentTest.glb interleaves nothing but packs NORMAL and POSITION in one strided view
    (prim,) = read_glb(PLAIN_GLB)
    doc = prim.gltf
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    assert prim.positions.shape == (3983, 3) and prim.faces.shape == (7774, 3) and prim.tangents is None
    position = doc["accessors"][attrs["POSITION"]]
    np.testing.assert_allclose(prim.positions.min(axis=0), position["min"], rtol=1e-6)
    np.testing.assert_allclose(prim.positions.max(axis=0), position["max"], rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(prim.normals, axis=1), 1.0, atol=1e-4)


def as_gltf(glb_path, out, nodes, *, external=False):
    """Rewrite our GLB as a .gltf with the given node list (mesh 0), buffer as data URI or .bin."""
    _, doc, _, blob = split_glb(Path(glb_path).read_bytes())
    if external:
        (out.parent / "my data.bin").write_bytes(blob)
        doc["buffers"] = [{"byteLength": len(blob), "uri": "my%20data.bin"}]
    else:
        uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
        doc["buffers"] = [{"byteLength": len(blob), "uri": uri}]
    doc["nodes"] = nodes
    doc["scenes"] = [{"nodes": [0]}]
    out.write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize("external", [False, True])
def test_node_transforms_are_applied(tmp_path, sphere, external):
    glb = write_sphere(tmp_path / "s.glb", sphere)
    rng = np.random.default_rng(5)
    rotation = random_rotation(rng)
    parent = np.eye(4)
    parent[:3, :3] = 2.0 * rotation
    parent[:3, 3] = [1.0, -2.0, 3.0]
    quaternion = [0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)]  # 45 deg about z
    nodes = [
        {"matrix": parent.T.reshape(-1).tolist(), "children": [1]},  # column-major
        {"mesh": 0, "translation": [0.5, 0, 0], "rotation": quaternion, "scale": [-1.0, 3.0, 1.0]},
    ]
    path = as_gltf(glb, tmp_path / "s.gltf", nodes, external=external)
    (prim,) = read_glb(path)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    child = np.eye(4)
    child[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([-1.0, 3.0, 1.0])
    child[:3, 3] = [0.5, 0, 0]
    world = parent @ child
    np.testing.assert_allclose(prim.matrix, world, atol=1e-12)
    m3 = world[:3, :3]
    np.testing.assert_allclose(prim.positions, sphere.positions @ m3.T + world[:3, 3], atol=1e-5)
    normals = sphere.normals @ np.linalg.inv(m3)
    np.testing.assert_allclose(prim.normals, normals / np.linalg.norm(normals, axis=1, keepdims=True), atol=1e-6)
    tangents = sphere.tangents[:, :3] @ m3.T
    np.testing.assert_allclose(
        prim.tangents[:, :3], tangents / np.linalg.norm(tangents, axis=1, keepdims=True), atol=1e-6
    )
    assert (prim.tangents[:, 3] == -1).all()  # det < 0: mirrored, w flipped
    np.testing.assert_array_equal(prim.faces, sphere.faces[:, [0, 2, 1]])
    # the winding still agrees with the normals, and regenerating the frame reproduces the read one
    p = prim.positions.astype(np.float64)[prim.faces]
    face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (np.einsum("ij,ij->i", face_normal, prim.normals[prim.faces].mean(axis=1)) > 0).all()
    # (M T . M^-T N = T . N: the transformed frame stays orthogonal)
    assert np.abs(np.einsum("ij,ij->i", prim.tangents[:, :3], prim.normals)).max() < 1e-5
    again = generate_tangents(prim.positions, prim.normals, prim.uvs, prim.faces)
    used = np.unique(prim.faces)  # (2 pole vertices are in no face)
    np.testing.assert_array_equal(again.tangents[used, 3], prim.tangents[used, 3])
    error = np.degrees(
        np.arccos(np.clip(np.einsum("ij,ij->i", again.tangents[used, :3], prim.tangents[used, :3]), -1, 1))
    )
    # the non-uniform scale (-1, 3, 1) changes the projected corner angles, so directions differ a
    # little: measured p50 0.10, max 1.45 degrees
    assert np.median(error) < 0.5 and error.max() < 3.0


def test_primitives_without_indices_and_strips(tmp_path, sphere):
    glb = write_sphere(tmp_path / "s.glb", sphere)
    _, doc, _, blob = split_glb(Path(glb).read_bytes())
    uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
    doc["buffers"] = [{"byteLength": len(blob), "uri": uri}]
    prim = doc["meshes"][0]["primitives"][0]
    strip = dict(prim, mode=5)
    unindexed = {"attributes": prim["attributes"], "mode": 4}
    lines = dict(prim, mode=1)
    doc["meshes"][0]["primitives"] = [strip, unindexed, lines]
    path = tmp_path / "x.gltf"
    path.write_text(json.dumps(doc))
    strip_prim, plain = read_glb(path)
    flat = sphere.faces.reshape(-1)
    np.testing.assert_array_equal(strip_prim.faces[0], flat[[0, 1, 2]])
    np.testing.assert_array_equal(strip_prim.faces[1], flat[[2, 1, 3]])  # odd strip triangles swap
    assert len(strip_prim.faces) == len(flat) - 2
    n = len(sphere.positions)
    np.testing.assert_array_equal(plain.faces, np.arange(n - n % 3).reshape(-1, 3))


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda b: b[: len(b) // 2], "truncated"),
        (lambda b: b[:10], "truncated"),
        (lambda b: b"glTX" + b[4:], "bad GLB magic"),
        (lambda b: b[:4] + struct.pack("<I", 1) + b[8:], "version 1"),
    ],
)
def test_malformed_files_raise_user_error_naming_the_file(tmp_path, sphere, damage, message):
    good = Path(write_sphere(tmp_path / "good.glb", sphere)).read_bytes()
    bad = tmp_path / "bad.glb"
    bad.write_bytes(damage(good))
    with pytest.raises(UserError, match=message) as info:
        read_glb(bad)
    assert info.value.path == str(bad) and str(bad) in str(info.value)


def test_missing_accessor_and_buffer_overrun_raise_user_error(tmp_path, sphere):
    glb = write_sphere(tmp_path / "s.glb", sphere)
    _, doc, _, blob = split_glb(Path(glb).read_bytes())
    uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
    doc["buffers"] = [{"byteLength": len(blob), "uri": uri}]
    missing = json.loads(json.dumps(doc))
    missing["meshes"][0]["primitives"][0]["indices"] = 42
    (tmp_path / "missing.gltf").write_text(json.dumps(missing))
    with pytest.raises(UserError, match=r"missing accessors\[42\]"):
        read_glb(tmp_path / "missing.gltf")
    overrun = json.loads(json.dumps(doc))
    overrun["accessors"][0]["count"] *= 2
    (tmp_path / "overrun.gltf").write_text(json.dumps(overrun))
    with pytest.raises(UserError, match=r"accessors\[0\] needs"):
        read_glb(tmp_path / "overrun.gltf")
    with pytest.raises(UserError, match="cannot read"):
        read_glb(tmp_path / "nothing.glb")


def test_writer_rejects_bad_input(tmp_path, sphere, png_bytes):
    out = tmp_path / "x.glb"
    bad_w = sphere.tangents.copy()
    bad_w[0, 3] = 0.0
    with pytest.raises(ValueError, match="w must be"):
        write_glb(out, sphere.positions, sphere.normals, sphere.uvs, bad_w, sphere.faces)
    with pytest.raises(ValueError, match="not in images"):
        write_sphere(out, sphere, images={"normal": png_bytes}, material={"normalTexture": "height"})
    with pytest.raises(ValueError, match="neither PNG nor JPEG"):
        write_sphere(out, sphere, images={"normal": b"GIF89a..."})
    with pytest.raises(ValueError, match="need normals"):
        write_glb(out, sphere.positions, None, sphere.uvs, sphere.tangents, sphere.faces)
    with pytest.raises(ValueError, match="face indices"):
        write_glb(out, sphere.positions, None, None, None, sphere.faces + len(sphere.positions))
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_writer_normalises_off_unit_normals_and_keeps_unit_bits(tmp_path, sphere):
    normals = sphere.normals.astype(np.float32).copy()
    normals[:5] *= 3.0
    path = write_glb(tmp_path / "n.glb", sphere.positions, normals, None, None, sphere.faces)
    (prim,) = read_glb(path)
    np.testing.assert_array_equal(prim.normals[5:], normals[5:])
    np.testing.assert_allclose(prim.normals[:5], normals[:5] / 3.0, atol=1e-7)
    assert prim.uvs is None and prim.tangents is None
