"""``parallax check``: every check passes on a real bake and fails on a copy corrupted in exactly its way.

The fixture bakes ``bumpy-cube.obj`` onto ``cube.obj`` scaled by 4.16 (six charts of the cross
layout, smooth low-poly normals) at 128² once per session. Each test copies the folder, corrupts
one thing, re-records the corrupted file's hash where the test is not about hashes (so only the
intended check can fail), and runs the CLI through ``pipeline.cli.main``.
"""

import hashlib
import json
import shutil
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from parallax.cli import main
from pipeline.asset.images import read_image, write_exr, write_png

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
MESHES = DATA / "meshes"
CUBE_SCALE = 4.16  # SOURCES.md: bumpy-cube's base level is the unit cube scaled by 4.16

_BAKED = {}


def bake_once(tmp_path_factory, name="cube", **options):
    """Bake the bumpy cube once per session and per option set; returns the asset folder."""
    key = (name, tuple(sorted(options.items())))
    if key not in _BAKED:
        from pipeline.bake.bake import bake
        from pipeline.bake.config import BakeConfig

        root = tmp_path_factory.mktemp(f"baked-{name}")
        low = root / "cube416.obj"
        lines = []
        for line in (MESHES / "cube.obj").read_text().splitlines():
            if line.startswith("v "):
                xyz = [float(t) * CUBE_SCALE for t in line.split()[1:4]]
                line = "v " + " ".join(f"{t:.6f}" for t in xyz)
            lines.append(line)
        low.write_text("\n".join(lines) + "\n")
        cfg = BakeConfig(high=str(MESHES / "bumpy-cube.obj"), low=str(low), out=str(root / "asset"),
                         resolution=128, padding=8, front=2.5, back=0.5, quiet=True, **options)
        bake(cfg)
        _BAKED[key] = root / "asset"
    return _BAKED[key]


@pytest.fixture(scope="session")
def baked(tmp_path_factory):
    return bake_once(tmp_path_factory)


@pytest.fixture
def asset(baked, tmp_path):
    """A private copy of the good bake."""
    dst = tmp_path / "asset"
    shutil.copytree(baked, dst)
    return dst


# --- helpers ----------------------------------------------------------------------------------

def manifest(folder):
    return json.loads((folder / "asset.json").read_text())


def save_manifest(folder, data):
    (folder / "asset.json").write_text(json.dumps(data, indent=2))


def rehash(folder, *keys):
    """Record the current size and SHA-256 of files ``keys`` in the manifest."""
    data = manifest(folder)
    for key in keys:
        path = folder / data["files"][key]["path"]
        raw = path.read_bytes()
        data["files"][key]["sha256"] = hashlib.sha256(raw).hexdigest()
        data["files"][key]["bytes"] = len(raw)
    save_manifest(folder, data)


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
    doc = json.loads(data[20:20 + jlen])
    blen = struct.unpack_from("<I", data, 20 + jlen)[0]
    binary = bytearray(data[28 + jlen:28 + jlen + blen])
    edit(doc, binary)
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(j) + 8 + len(binary)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(j), 0x4E4F534A) + j
                     + struct.pack("<II", len(binary), 0x004E4942) + bytes(binary))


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
    from pipeline.check.checks import find_gltf_validator
    node, package = find_gltf_validator()
    return bool(node and package)


# --- the good asset -----------------------------------------------------------------------------

def test_good_asset_passes_every_check(baked, tmp_path):
    code, doc = run(baked, tmp_path)
    assert code == 0
    statuses = {r["label"]: r["status"] for r in rows(doc)}
    names = {r["name"] for r in rows(doc)}
    assert names >= {"manifest", "files", "formats", "decode", "finite", "height_range", "depth", "pack",
                     "normal_unit", "normal_z", "normal_green", "coverage", "misses", "padding",
                     "glb_structure", "gltf_validator", "glb_tangents", "glb_uvs",
                     "glb_tangents_regenerated", "glb_material"}
    not_pass = {k: v for k, v in statuses.items() if v != "pass"}
    if validator_available():
        assert not_pass == {}
    else:  # a warning, never a silent pass
        assert not_pass == {f"gltf_validator[{manifest(baked)['mesh']}]": "warn"}
    # real numbers: 6 of the 16 cells of the cross layout's 4x4 grid are charts
    cov = next(r for r in rows(doc) if r["name"] == "coverage")
    assert cov["value"] == pytest.approx(6 / 16, abs=2e-3)
    green = {r["file"]: r["details"] for r in rows(doc) if r["name"] == "normal_green"}
    # baked from the high-poly: the displaced low-poly P + h N predicts it almost exactly
    assert green["normal.png"]["best"] == "surface" and green["normal.png"]["corr_y_surface"] > 0.99
    # derived from height.exr on the flat tangent plane: the UV-gradient model
    assert green["normal_derived.png"]["best"] == "uv" and green["normal_derived.png"]["corr_y_uv"] > 0.85
    depth = next(r for r in rows(doc) if r["name"] == "depth")
    assert depth["value"] <= 0.5 / 65535 + 1e-7              # only 16-bit rounding


def test_table_output_names_every_check(baked, capsys):
    assert main(["check", str(baked), "--set", "gltf_validator=off"]) == 0
    out = capsys.readouterr().out
    for name in ("manifest", "files", "normal_green", "padding", "glb_tangents_regenerated"):
        assert name in out
    assert "OK:" in out


# --- manifest -----------------------------------------------------------------------------------

@pytest.mark.parametrize("edit, words", [
    (lambda m: "{not json", "does not parse"),
    (lambda m: {**m, "version": 99}, "version 99"),
    (lambda m: {**m, "schema": "other-tool"}, "schema is 'other-tool'"),
    (lambda m: {k: v for k, v in m.items() if k != "padding"}, "padding"),
    (lambda m: {**m, "conventions": {**m["conventions"], "normal_y": "up"}}, "normal_y"),
])
def test_bad_manifest_fails_and_skips_the_rest(asset, tmp_path, edit, words):
    new = edit(manifest(asset))
    (asset / "asset.json").write_text(new if isinstance(new, str) else json.dumps(new))
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = assert_only_fails(doc, ["manifest[asset.json]"])
    assert "asset.json" in failed["manifest[asset.json]"] and words in failed["manifest[asset.json]"]
    assert all(r["status"] == "skip" for r in rows(doc)[1:])


def test_missing_folder_cannot_run(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nowhere")]) == 2
    assert "asset folder not found" in capsys.readouterr().err


# --- files: hashes, sizes, presence -----------------------------------------------------------

def test_edited_file_fails_on_its_hash(asset, tmp_path):
    height = read_image(asset / "height.exr")
    height[64, 64, 0] += 1e-3
    write_exr(asset / "height.exr", height)          # a valid EXR, edited after the bake
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "files[height.exr]" in failed
    assert "SHA-256" in failed["files[height.exr]"] and failed["files[height.exr]"].startswith("height.exr")


def test_missing_file_fails(asset, tmp_path):
    (asset / "misses.png").unlink()
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "missing" in failed["files[misses.png]"]
    # what needs the misses map is skipped, naming it
    skipped = by_status(doc, "skip")
    assert any("misses.png" in msg for msg in skipped.values())


def test_truncated_png_fails_to_decode(asset, tmp_path):
    raw = (asset / "depth.png").read_bytes()
    (asset / "depth.png").write_bytes(raw[: len(raw) // 2])
    rehash(asset, "depth")                            # so only the decode can catch it
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "decode[depth.png]" in failed
    assert failed["decode[depth.png]"].startswith("depth.png") and "truncated" in failed["decode[depth.png]"]
    assert "files[depth.png]" not in failed
    assert any(r["status"] == "skip" and "depth.png" in r["message"] for r in rows(doc) if r["name"] == "depth")


def test_wrong_resolution_fails(asset, tmp_path):
    normal = read_image(asset / "normal.png")
    write_png(asset / "normal.png", normal[::2, ::2], 16)   # 64 x 64
    rehash(asset, "normal")
    data = manifest(asset)
    data["files"]["normal"].update(width=64, height=64)      # even with a consistent entry
    save_manifest(asset, data)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "formats[normal.png]" in failed
    assert "is 64x64, the manifest's resolution is 128x128" in failed["formats[normal.png]"]


def test_wrong_bit_depth_fails(asset, tmp_path):
    depth = read_image(asset / "depth.png")
    write_png(asset / "depth.png", depth, 8)
    rehash(asset, "depth")
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "8-bit, expected 16-bit" in failed["formats[depth.png]"]


# --- map contents -----------------------------------------------------------------------------

def test_nan_in_exr_fails(asset, tmp_path):
    height = read_image(asset / "height.exr")
    height[10:12, 20:23, 0] = np.nan
    height[50, 50, 0] = np.inf
    write_exr(asset / "height.exr", height)
    rehash(asset, "height")
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    msg = failed["finite[height.exr]"]
    assert msg.startswith("height.exr") and "7 texel(s)" in msg and "6 NaN, 1 Inf" in msg


def test_depth_inconsistent_with_height_fails(asset, tmp_path):
    depth = read_image(asset / "depth.png")
    mask = read_image(asset / "mask.png")[:, :, 0] > 0.5
    r, c = np.argwhere(mask)[100]
    depth[r, c, 0] = np.clip(depth[r, c, 0] + 0.01, 0, 1) if depth[r, c, 0] < 0.5 else depth[r, c, 0] - 0.01
    write_png(asset / "depth.png", depth, 16)
    rehash(asset, "depth")
    code, doc = run(asset, tmp_path)
    failed = by_status(doc, "fail")
    assert code == 1
    msg = failed["depth[depth.png]"]
    assert "1 covered texel(s)" in msg and f"row {r}, column {c}" in msg and "height.exr" in msg
    assert next(x for x in rows(doc) if x["name"] == "depth")["value"] == pytest.approx(0.01, abs=2e-5)


def test_inverted_depth_is_named(asset, tmp_path):
    depth = read_image(asset / "depth.png")
    write_png(asset / "depth.png", 1.0 - depth, 16)
    rehash(asset, "depth")
    code, doc = run(asset, tmp_path)
    assert code == 1
    assert "inverted" in by_status(doc, "fail")["depth[depth.png]"]


def test_recorded_height_range_must_match(asset, tmp_path):
    data = manifest(asset)
    data["height"]["max"] += 0.1
    save_manifest(asset, data)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "height.exr" in failed["height_range[height.exr]"] and "records" in failed["height_range[height.exr]"]


def test_stale_pack_fails(asset, tmp_path):
    pack = read_image(asset / "normal_depth.png")
    pack[:, :, 3] = np.clip(pack[:, :, 3] + 0.002, 0, 1)
    write_png(asset / "normal_depth.png", pack, 16)
    rehash(asset, "normal_depth")
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = assert_only_fails(doc, ["pack[normal_depth.png]"])
    assert "A vs depth.png" in failed["pack[normal_depth.png]"]


def embed_maps(folder, normal="normal.png", depth="depth.png"):
    """Rewrite the GLB embedding the folder's current ``normal`` and ``depth`` files (as the bake does)."""
    from pipeline.asset.gltf import read_glb, write_glb
    path = glb_path(folder)
    prim = read_glb(path)[0]
    mat = dict(prim.material)
    mat["normalTexture"] = {"index": "normal", "scale": 1.0}
    write_glb(path, prim.positions, prim.normals, prim.uvs, prim.tangents, prim.faces,
              images={"normal": (folder / normal).read_bytes(), "depth": (folder / depth).read_bytes()},
              material=mat, name=manifest(folder)["name"])
    rehash(folder, "mesh")


def _rewrite_normals(folder, fn):
    """Apply ``fn`` to normal.png's rgb; keep normal_depth.png's rgb and the GLB's texture equal to it."""
    rgb = fn(read_image(folder / "normal.png"))
    write_png(folder / "normal.png", rgb, 16)
    pack = read_image(folder / "normal_depth.png")
    pack[:, :, :3] = rgb
    write_png(folder / "normal_depth.png", pack, 16)
    rehash(folder, "normal", "normal_depth")
    embed_maps(folder)


def test_flipped_green_fails(asset, tmp_path):
    def flip(rgb):
        rgb[:, :, 1] = 1.0 - rgb[:, :, 1]
        return rgb
    _rewrite_normals(asset, flip)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = assert_only_fails(doc, ["normal_green[normal.png]"])
    msg = failed["normal_green[normal.png]"]
    assert msg.startswith("normal.png: green channel is flipped") and "'dx'" in msg
    details = next(r["details"] for r in rows(doc) if r["label"] == "normal_green[normal.png]")
    assert details["flipped"] > 0.99 and details["corr_y_surface"] < -0.99 and details["corr_x_surface"] > 0.99


def test_manifest_convention_disagreeing_with_maps_fails(asset, tmp_path):
    data = manifest(asset)
    data["conventions"]["normal_y"] = "dx"
    save_manifest(asset, data)
    code, doc = run(asset, tmp_path)
    assert code == 1
    assert_only_fails(doc, ["normal_green[normal.png]", "normal_green[normal_derived.png]"])


def test_dx_bake_passes_with_its_convention(tmp_path_factory, tmp_path):
    folder = bake_once(tmp_path_factory, name="cube-dx", normal_y="dx")
    code, doc = run(folder, tmp_path, "--set", "gltf_validator=off")
    assert code == 0, by_status(doc, "fail")


def test_unnormalised_normals_fail(asset, tmp_path):
    def shrink(rgb):
        n = (rgb * 2 - 1) * 0.98          # 2 % short: what blurring or 8-bit resaving does
        return n * 0.5 + 0.5
    _rewrite_normals(asset, shrink)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "normal_unit[normal.png]" in failed and "not unit length" in failed["normal_unit[normal.png]"]
    assert next(r["value"] for r in rows(doc) if r["label"] == "normal_unit[normal.png]") == pytest.approx(0.02, abs=1e-4)


def test_normals_pointing_inwards_fail(asset, tmp_path):
    def invert_blue(rgb):
        rgb[:40, :, 2] = 1.0 - rgb[:40, :, 2]
        return rgb
    _rewrite_normals(asset, invert_blue)
    code, doc = run(asset, tmp_path)
    failed = by_status(doc, "fail")
    assert code == 1
    msg = failed["normal_z[normal.png]"]
    assert "point into the surface" in msg
    bad = next(r for r in rows(doc) if r["label"] == "normal_z[normal.png]")["details"]["fraction"]
    assert 0.05 < bad <= 40 / 128
    code, doc = run(asset, tmp_path, "--set", f"normal_z_max_fraction={40 / 128}")
    assert "normal_z[normal.png]" not in by_status(doc, "fail")


def test_green_on_a_coarse_curved_low_poly(tmp_path_factory, tmp_path):
    """Spot baked onto its 188-vertex control cage: the flat UV-gradient model fails here (the
    h * dN/du term of a coarse curved low-poly dominates); the displaced-surface model does not."""
    from pipeline.bake.bake import bake
    from pipeline.bake.config import BakeConfig
    spot = MESHES / "spot"
    out = tmp_path / "spot"
    bake(BakeConfig(high=str(spot / "spot_triangulated.obj"), low=str(spot / "spot_control_mesh.obj"),
                    out=str(out), resolution=128, padding=4, quiet=True))
    code, doc = run(out, tmp_path, "--set", "gltf_validator=off")
    green = next(r for r in rows(doc) if r["label"] == "normal_green[normal.png]")
    assert green["status"] == "pass", green["message"]
    assert green["details"]["best"] == "surface" and green["details"]["corr_y_surface"] > 0.6
    assert green["details"]["corr_y_uv"] < 0.5
    _rewrite_normals(out, lambda rgb: np.dstack([rgb[:, :, 0], 1 - rgb[:, :, 1], rgb[:, :, 2]]))
    code, doc = run(out, tmp_path, "--set", "gltf_validator=off")
    assert "green channel is flipped" in by_status(doc, "fail")["normal_green[normal.png]"]


# --- coverage, misses, padding ----------------------------------------------------------------

def test_misses_over_threshold_fail(asset, tmp_path):
    mask = read_image(asset / "mask.png")[:, :, 0] > 0.5
    misses = np.zeros(mask.shape, np.float32)
    idx = np.argwhere(mask)[:200]                      # 200 of 6144 covered texels: 3.3 %
    misses[idx[:, 0], idx[:, 1]] = 1.0
    write_png(asset / "misses.png", misses, 8)
    rehash(asset, "misses")
    data = manifest(asset)
    data["stats"].update(misses=200, miss_rate=200 / int(mask.sum()))
    save_manifest(asset, data)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "200 of 6144 covered texels missed" in failed["misses[misses.png]"]
    # and a threshold that allows it
    code, doc = run(asset, tmp_path, "--set", "max_miss_rate=0.05")
    assert "misses[misses.png]" not in by_status(doc, "fail")


def test_stats_disagreeing_with_mask_fail(asset, tmp_path):
    data = manifest(asset)
    data["stats"]["covered"] += 10
    save_manifest(asset, data)
    code, doc = run(asset, tmp_path)
    assert code == 1
    assert "stats say" in by_status(doc, "fail")["coverage[mask.png]"]


@pytest.mark.parametrize("key", ["normal", "depth", "height", "normal_derived"])
def test_padding_removed_fails(asset, tmp_path, key):
    from pipeline.check.checks import Asset, check_manifest, map_background
    a = Asset(asset)
    check_manifest(a, None)
    covered = a.covered()
    name = a.file_name(key)
    pixels = read_image(asset / name)
    bg, _ = map_background(a, key)
    pixels[~covered] = bg                              # what a tool that clears the background does
    if key == "height":
        write_exr(asset / name, pixels)
    else:
        write_png(asset / name, pixels, 16)
    keys = [key]
    if key in ("normal", "depth"):                     # keep the packed map consistent
        pack = read_image(asset / "normal_depth.png")
        if key == "normal":
            pack[:, :, :3] = pixels
        else:
            pack[:, :, 3:] = pixels
        write_png(asset / "normal_depth.png", pack, 16)
        keys.append("normal_depth")
    rehash(asset, *keys)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    label = f"padding[{name}]"
    assert label in failed, failed
    assert failed[label].startswith(name) and "not padded" in failed[label]
    assert next(r for r in rows(doc) if r["label"] == label)["value"] > 0.9


def test_padding_beyond_the_distance_fails(asset, tmp_path):
    from scipy.ndimage import distance_transform_edt
    mask = read_image(asset / "mask.png")[:, :, 0] > 0.5
    _, (ir, ic) = distance_transform_edt(~mask, return_indices=True)
    height = read_image(asset / "height.exr")
    write_exr(asset / "height.exr", height[ir, ic])    # dilated over the whole map
    rehash(asset, "height")
    code, doc = run(asset, tmp_path)
    assert code == 1
    assert "beyond the padding are not the background" in by_status(doc, "fail")["padding[height.exr]"]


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
        a = np.radians(10.0)                            # still unit and orthogonal to N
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
        writable(attribute_view(doc, binary, "TEXCOORD_0"))[:, 0] += 1.0   # a UDIM-style tile
    edit_glb(glb_path(asset), shift)
    rehash(asset, "mesh")
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = by_status(doc, "fail")
    assert "outside [0, 1]" in failed[f"glb_uvs[{name}]"]


@pytest.mark.parametrize("tamper, words", [
    ("length", "header length is"),
    ("index", "indices reach"),
    ("count", "runs past its bufferView"),
    ("version", "asset.version is '1.0'"),
    ("json", "JSON chunk does not parse"),
])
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
                struct.pack_into("<I", binary, view.get("byteOffset", 0) + acc.get("byteOffset", 0), 10 ** 6)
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
    embed_maps(asset, normal="normal_derived.png")     # not normal.png
    code, doc = run(asset, tmp_path)
    name = manifest(asset)["mesh"]
    failed = assert_only_fails(doc, [f"glb_material[{name}]"])
    assert "normalTexture differs from normal.png" in failed[f"glb_material[{name}]"]


def test_rewritten_glb_passes(asset, tmp_path):
    embed_maps(asset)                                  # the same maps again: nothing to find
    code, doc = run(asset, tmp_path)
    assert code == 0, by_status(doc, "fail")


def test_validator_errors_are_failures(asset, tmp_path):
    if not validator_available():
        pytest.skip("node / gltf-validator not available")
    def bad_min(doc, binary):
        doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["min"] = [0.0, 0.0, 0.0]
    edit_glb(glb_path(asset), bad_min)       # our structure check does not compare bounds; Khronos does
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


# --- reports and configuration ----------------------------------------------------------------

def test_json_and_junit_parse(asset, tmp_path):
    _rewrite_normals(asset, lambda rgb: np.dstack([rgb[:, :, 0], 1 - rgb[:, :, 1], rgb[:, :, 2]]))
    junit = tmp_path / "junit.xml"
    js = tmp_path / "r.json"
    code = main(["check", str(asset), "--json", str(js), "--junit", str(junit), "-q"])
    assert code == 1
    doc = json.loads(js.read_text())
    assert doc["exit_code"] == 1 and doc["summary"]["fail"] == 1
    assert doc["config"]["green_min_correlation"] == 0.5
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuites"
    cases = root.findall("./testsuite/testcase")
    assert len(cases) == len(rows(doc))
    failures = [c for c in cases if c.find("failure") is not None]
    assert [c.get("name") for c in failures] == ["normal_green[normal.png]"]
    assert "flipped" in failures[0].find("failure").get("message")
    assert root.get("failures") == "1" and root.get("tests") == str(len(cases))


def test_thresholds_from_config_file(baked, tmp_path):
    cfg = tmp_path / "check.toml"
    cfg.write_text("min_coverage = 0.5\n")                # the cross layout covers 0.375
    code, doc = run(baked, tmp_path, "--config", str(cfg))
    assert code == 1
    failed = assert_only_fails(doc, ["coverage[mask.png]"])
    assert "below the minimum 50.0%" in failed["coverage[mask.png]"]
    assert doc["config_source"] == str(cfg)


def test_thresholds_from_pyproject(baked, tmp_path, monkeypatch):
    project = tmp_path / "proj" / "sub"
    project.mkdir(parents=True)
    (tmp_path / "proj" / "pyproject.toml").write_text(
        "[project]\nname = 'x'\n\n[tool.parallax.check]\nmin_coverage = 0.5\nmax_miss_rate = 0\n")
    monkeypatch.chdir(project)                        # found in a parent folder
    code, doc = run(baked, tmp_path)
    assert code == 1
    assert_only_fails(doc, ["coverage[mask.png]"])
    assert doc["config"]["min_coverage"] == 0.5 and doc["config"]["max_miss_rate"] == 0.0


def test_bad_config_cannot_run(baked, tmp_path, capsys):
    cfg = tmp_path / "check.toml"
    cfg.write_text("min_coverag = 0.5\n")
    assert main(["check", str(baked), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert str(cfg) in err and "unknown check setting(s) min_coverag" in err
    cfg.write_text("min_coverage = 'lots'\n")
    assert main(["check", str(baked), "--config", str(cfg)]) == 2
    assert main(["check", str(baked), "--set", "nonsense=1"]) == 2


def test_a_crashing_check_is_an_error_not_a_pass(baked, tmp_path, monkeypatch):
    import pipeline.check.checks as check

    def broken(asset, config):
        raise ZeroDivisionError("boom")
    monkeypatch.setattr(check, "CHECKS", check.CHECKS[:3] + (broken,))
    code, doc = run(baked, tmp_path)
    assert code == 2
    assert any("ZeroDivisionError: boom" in m for m in by_status(doc, "error").values())


def test_several_assets_in_one_run(baked, asset, tmp_path):
    data = manifest(asset)
    data["stats"]["misses"] = 5
    save_manifest(asset, data)
    out = tmp_path / "both.json"
    assert main(["check", str(baked), str(asset), "--json", str(out), "-q", "--set", "gltf_validator=off"]) == 1
    doc = json.loads(out.read_text())
    assert [r["exit_code"] for r in doc["reports"]] == [0, 1]


# --- render regression (--golden) -------------------------------------------------------------

@pytest.fixture
def golden_gl(gl_ctx, monkeypatch):
    """Golden renders on the session's GL context (one context per process: see check.golden_context)."""
    import pipeline.check.checks as check
    monkeypatch.setattr(check, "golden_context", lambda: gl_ctx)
    return gl_ctx


def test_golden_renders_round_trip_and_catch_a_regression(asset, tmp_path, golden_gl):
    golden = tmp_path / "golden"
    assert main(["check", str(asset), "--golden", str(golden), "--update-golden", "-q",
                 "--set", "gltf_validator=off", "--set", "golden_size=96"]) == 0
    name = manifest(asset)["name"]
    written = sorted(p.name for p in (golden / name).glob("*.png"))
    assert written == ["normal-front.png", "pom-below.png", "pom-front.png", "pom-side.png"]
    assert read_image(golden / name / "pom-front.png").shape == (96, 96, 4)
    code, doc = run(asset, tmp_path, "--golden", str(golden), "--set", "gltf_validator=off",
                    "--set", "golden_size=96")
    assert code == 0
    ssim = [r["value"] for r in rows(doc) if r["name"] == "golden"]
    assert len(ssim) == 4 and min(ssim) > 0.999                    # same renderer, same maps
    # a regression: the depth map inverted (and packed / embedded like a bake would)
    depth = 1.0 - read_image(asset / "depth.png")
    write_png(asset / "depth.png", depth, 16)
    embed_maps(asset)
    code, doc = run(asset, tmp_path, "--golden", str(golden), "--set", "gltf_validator=off",
                    "--set", "golden_size=96")
    assert code == 1
    failed = {k: v for k, v in by_status(doc, "fail").items() if k.startswith("golden")}
    assert failed, by_status(doc, "fail")
    label, msg = next(iter(failed.items()))
    view = label[len(f"golden[{name}/"):-len(".png]")]
    assert msg.startswith(f"{name}/{view}.png: SSIM") and "below 0.98" in msg
    strip = read_image(golden / name / "_diff" / f"{view}.png")
    assert strip.shape == (96, 3 * 96, 4)                           # golden | render | difference
    assert strip[:, 2 * 96:, :3].max() > 0.5


def test_golden_missing_images_fail_and_missing_folder_cannot_run(baked, tmp_path, golden_gl):
    (tmp_path / "empty").mkdir()
    code, doc = run(baked, tmp_path, "--golden", str(tmp_path / "empty"), "--set", "gltf_validator=off",
                    "--set", "golden_size=64")
    assert code == 1
    assert all("no golden image" in m for k, m in by_status(doc, "fail").items())
    assert len(by_status(doc, "fail")) == 4
    assert main(["check", str(baked), "--golden", str(tmp_path / "nope")]) == 2
    assert main(["check", str(baked), "--update-golden"]) == 2
