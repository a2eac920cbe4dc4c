"""Helpers of the ``parallax check`` tests (tests/test_check_*.py): run the CLI and read its JSON,
edit a GLB's JSON and binary chunks in place, re-embed maps, point manifest entries elsewhere.

The good asset these tests corrupt is the ``baked`` fixture (tests/conftest.py: the bumpy cube
baked at 128² once per session); ``asset`` is a private copy of it.
"""

import json
import shutil
import struct
from pathlib import Path

import numpy as np

from helpers.assets import manifest, rehash, save_manifest
from parallax.cli import main
from pipeline.asset.images import read_image, write_png


def run(folder, tmp_path, *extra):
    """``parallax check FOLDER --json F -q``; returns (exit code, JSON document)."""
    out = tmp_path / "report.json"
    code = main(["check", str(folder), "--json", str(out), "-q", *extra])
    return code, json.loads(out.read_text())


def rows(doc):
    return doc["reports"][0]["results"]


def by_status(doc, status):
    return {r["label"]: r["message"] for r in rows(doc) if r["status"] == status}


def assert_only_fails(doc, expected):
    """The failing rows are exactly ``expected`` (labels); returns {label: message}."""
    failed = by_status(doc, "fail")
    assert set(failed) == set(expected), failed
    assert not by_status(doc, "error"), by_status(doc, "error")
    return failed


def edit_glb(path, edit):
    """Rewrite a GLB through ``edit(gltf_json_dict, bin_bytearray)`` (in place), re-packing the chunks."""
    data = path.read_bytes()
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + jlen])
    blen = struct.unpack_from("<I", data, 20 + jlen)[0]
    binary = bytearray(data[28 + jlen : 28 + jlen + blen])
    edit(doc, binary)
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(j) + 8 + len(binary)
    path.write_bytes(
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<II", len(j), 0x4E4F534A)
        + j
        + struct.pack("<II", len(binary), 0x004E4942)
        + bytes(binary)
    )


def attribute_view(doc, binary, name):
    """numpy view (count, k) float32 into ``binary`` of the first primitive's attribute ``name``."""
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    k = {"VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, np.float32, acc["count"] * k, start).reshape(-1, k)


def writable(view):
    view.flags.writeable = True  # np.frombuffer on a bytearray: safe to write through
    return view


def glb_path(folder):
    return folder / manifest(folder)["mesh"]


def validator_available():
    from pipeline.check.validator import find_gltf_validator

    node, package = find_gltf_validator()
    return bool(node and package)


def embed_maps(folder, normal="normal.png", depth="depth.png"):
    """Rewrite the GLB embedding the folder's current ``normal`` and ``depth`` files as the bake
    does: one RGBA texture, RGB = normal, A = depth (``extras.parallax.depthIn``)."""
    import tempfile

    from pipeline.asset.gltf import read_glb, write_glb

    path = glb_path(folder)
    prim = read_glb(path)[0]
    mat = dict(prim.material)
    mat["normalTexture"] = {"index": "normal_depth", "scale": 1.0}
    pack = np.concatenate([read_image(folder / normal)[:, :, :3], read_image(folder / depth)[:, :, :1]], axis=2)
    with tempfile.TemporaryDirectory() as tmp:
        write_png(Path(tmp) / "pack.png", pack, 16)
        png = (Path(tmp) / "pack.png").read_bytes()
    write_glb(
        path,
        prim.positions,
        prim.normals,
        prim.uvs,
        prim.tangents,
        prim.faces,
        images={"normal_depth": png},
        material=mat,
        name=manifest(folder)["name"],
    )
    rehash(folder, "mesh")


def rewrite_normals(folder, fn):
    """Apply ``fn`` to normal.png's rgb; keep normal_depth.png's rgb and the GLB's texture equal to it."""
    rgb = fn(read_image(folder / "normal.png"))
    write_png(folder / "normal.png", rgb, 16)
    pack = read_image(folder / "normal_depth.png")
    pack[:, :, :3] = rgb
    write_png(folder / "normal_depth.png", pack, 16)
    rehash(folder, "normal", "normal_depth")
    embed_maps(folder)


def point_file(folder, key, rel):
    """Make ``asset.json`` list file ``key`` at ``rel`` (the mesh in both places the manifest names it)."""
    data = manifest(folder)
    data["files"][key]["path"] = rel
    if key == "mesh":
        data["mesh"] = rel
    save_manifest(folder, data)


def outside_copy(folder, tmp_path, name):
    """A byte-exact copy of the folder's ``name`` outside the folder: valid and with the recorded
    hash, so only confinement can refuse it."""
    outside = tmp_path / "outside"
    outside.mkdir(exist_ok=True)
    shutil.copy(folder / name, outside / name)
    return outside / name
