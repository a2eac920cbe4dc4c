"""``parallax check``, the GLB families: tangents, UVs, the container's structure, the material and
the glTF-Validator each fail on a copy corrupted in exactly their way.

The good asset is the ``baked`` fixture (tests/conftest.py): ``bumpy-cube.obj`` baked onto ``cube.obj``
scaled by 4.16 (six charts of the cross layout, smooth low-poly normals) at 128² once per session.
Each test corrupts its own copy (``asset``), re-records the corrupted file's hash where the test is
not about hashes (so only the intended check can fail), and runs the CLI through ``parallax.cli.main``
(helpers: tests/helpers/checks.py).
"""

import struct

import numpy as np
import pytest

from helpers.assets import manifest, rehash
from helpers.checks import (
    assert_only_fails,
    attribute_view,
    by_status,
    edit_glb,
    embed_maps,
    glb_path,
    run,
    validator_available,
    writable,
)
from parallax.cli import main

# --- GLB --------------------------------------------------------------------------------------


def test_zeroed_tangents_fail(asset, tmp_path):
    def zero(doc, binary):
        writable(attribute_view(doc, binary, "TANGENT"))[:] = 0.0

    edit_glb(glb_path(asset), zero)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    name = manifest(asset)["mesh"]
    msg = failed[f"glb_tangents[{name}]"]
    assert msg.startswith(name) and "are not unit length" in msg and "have |w| != 1" in msg
    assert f"glb_tangents_regenerated[{name}]" in failed
    if validator_available():
        assert "ACCESSOR_" in failed[f"gltf_validator[{name}]"]


def test_rotated_tangents_disagree_with_regenerated(asset, tmp_path):
    def rotate(doc, binary):
        t = writable(attribute_view(doc, binary, "TANGENT"))
        n = attribute_view(doc, binary, "NORMAL").astype(np.float64)
        b = np.cross(n, t[:, :3])
        a = np.radians(10.0)  # still unit and orthogonal to N
        t[:, :3] = (np.cos(a) * t[:, :3] + np.sin(a) * b).astype(np.float32)

    edit_glb(glb_path(asset), rotate)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = assert_only_fails(doc, [f"glb_tangents_regenerated[{name}]"])
    assert "10.00 deg" in failed[f"glb_tangents_regenerated[{name}]"]
    assert code == 1


def test_flipped_handedness_disagrees_with_regenerated(asset, tmp_path):
    def flip_w(doc, binary):
        writable(attribute_view(doc, binary, "TANGENT"))[:, 3] *= -1.0

    edit_glb(glb_path(asset), flip_w)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = assert_only_fails(doc, [f"glb_tangents_regenerated[{name}]"])
    assert "opposite handedness" in failed[f"glb_tangents_regenerated[{name}]"]


def test_uvs_outside_unit_square_fail(asset, tmp_path):
    def shift(doc, binary):
        writable(attribute_view(doc, binary, "TEXCOORD_0"))[:, 0] += 1.0  # a UDIM-style tile

    edit_glb(glb_path(asset), shift)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = by_status(doc, "fail")
    assert "outside [0, 1]" in failed[f"glb_uvs[{name}]"]


@pytest.mark.parametrize(
    "tamper, words",
    [
        ("length", "header length is"),
        ("index", "indices reach"),
        ("count", "runs past its bufferView"),
        ("version", "asset.version is '1.0'"),
        ("json", "JSON chunk does not parse"),
    ],
)
def test_tampered_glb_fails_structure(asset, tmp_path, tamper, words):
    path = glb_path(asset)
    if tamper == "length":
        raw = bytearray(path.read_bytes())
        raw[8:12] = struct.pack("<I", len(raw) + 8)
        path.write_bytes(bytes(raw))
    elif tamper == "json":
        raw = bytearray(path.read_bytes())
        raw[20:22] = b"[{"
        path.write_bytes(bytes(raw))
    else:

        def edit(doc, binary):
            prim = doc["meshes"][0]["primitives"][0]
            if tamper == "index":
                acc = doc["accessors"][prim["indices"]]
                view = doc["bufferViews"][acc["bufferView"]]
                struct.pack_into("<I", binary, view.get("byteOffset", 0) + acc.get("byteOffset", 0), 10**6)
            elif tamper == "count":
                doc["accessors"][prim["attributes"]["POSITION"]]["count"] *= 50
            else:
                doc["asset"]["version"] = "1.0"

        edit_glb(path, edit)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    assert code == 1
    name = manifest(asset)["mesh"]
    failed = by_status(doc, "fail")
    assert failed[f"glb_structure[{name}]"].startswith(name) and words in failed[f"glb_structure[{name}]"]
    if validator_available():
        assert f"gltf_validator[{name}]" in failed


def test_glb_with_another_bakes_texture_fails_material(asset, tmp_path):
    embed_maps(asset, normal="normal_derived.png")  # not normal.png
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = assert_only_fails(doc, [f"glb_material[{name}]"])
    assert "normalTexture differs from normal.png" in failed[f"glb_material[{name}]"]


def test_rewritten_glb_passes(asset, tmp_path):
    embed_maps(asset)  # the same maps again: nothing to find
    code, doc = run(asset, tmp_path)
    assert code == 0, by_status(doc, "fail")


def test_validator_errors_are_failures(asset, tmp_path):
    if not validator_available():
        pytest.skip("node / gltf-validator not available")

    def bad_min(doc, binary):
        doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["min"] = [0.0, 0.0, 0.0]

    edit_glb(glb_path(asset), bad_min)  # our structure check does not compare bounds; Khronos does
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = assert_only_fails(doc, [f"gltf_validator[{name}]"])
    assert "ACCESSOR_MIN_MISMATCH" in failed[f"gltf_validator[{name}]"]
    assert code == 1


def test_missing_node_is_a_warning_not_a_pass(baked, tmp_path, monkeypatch):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    code, doc = run(baked, tmp_path)
    assert code == 0
    warned = by_status(doc, "warn")
    assert any("skipped: node not found" in m for m in warned.values())
    assert main(["check", str(baked), "-q", "--strict"]) == 1
    code, doc = run(baked, tmp_path, "--set", "gltf_validator=require")
    assert code == 1 and any("node not found" in m for m in by_status(doc, "fail").values())
