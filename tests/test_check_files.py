"""``parallax check``, the manifest and files families: the good asset passes; a bad manifest, an
edited, missing or undecodable file, a wrong size or bit depth, a NaN fail; nothing outside the folder
is read; reports, thresholds and the golden renders.

The good asset is the ``baked`` fixture (tests/conftest.py): ``bumpy-cube.obj`` baked onto ``cube.obj``
scaled by 4.16 (six charts of the cross layout, smooth low-poly normals) at 128² once per session.
Each test corrupts its own copy (``asset``), re-records the corrupted file's hash where the test is
not about hashes (so only the intended check can fail), and runs the CLI through ``parallax.cli.main``
(helpers: tests/helpers/checks.py).
"""

import json
import shutil
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from helpers.assets import manifest, rehash, save_manifest
from helpers.checks import (
    assert_only_fails,
    by_status,
    embed_maps,
    glb_path,
    outside_copy,
    point_file,
    rewrite_normals,
    rows,
    run,
    validator_available,
)
from parallax.cli import main
from pipeline.asset.images import read_image, write_exr, write_png

# --- the good asset -----------------------------------------------------------------------------


def test_good_asset_passes_every_check(baked, tmp_path):
    code, doc = run(baked, tmp_path)
    assert code == 0
    statuses = {r["label"]: r["status"] for r in rows(doc)}
    names = {r["name"] for r in rows(doc)}
    assert names >= {
        "manifest",
        "files",
        "formats",
        "decode",
        "finite",
        "height_range",
        "depth",
        "pack",
        "normal_unit",
        "normal_z",
        "normal_green",
        "coverage",
        "misses",
        "padding",
        "glb_structure",
        "gltf_validator",
        "glb_tangents",
        "glb_uvs",
        "glb_tangents_regenerated",
        "glb_material",
    }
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
    assert depth["value"] <= 0.5 / 65535 + 1e-7  # only 16-bit rounding


def test_table_output_names_every_check(baked, capsys):
    assert main(["check", str(baked), "--set", "gltf_validator=off"]) == 0
    out = capsys.readouterr().out
    for name in ("manifest", "files", "normal_green", "padding", "glb_tangents_regenerated"):
        assert name in out
    assert "OK:" in out


# --- manifest -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda m: "{not json", "does not parse"),
        (lambda m: {**m, "version": 99}, "version 99"),
        (lambda m: {**m, "schema": "other-tool"}, "schema is 'other-tool'"),
        (lambda m: {k: v for k, v in m.items() if k != "padding"}, "padding"),
        (lambda m: {**m, "conventions": {**m["conventions"], "normal_y": "up"}}, "normal_y"),
    ],
)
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
    write_exr(asset / "height.exr", height)  # a valid EXR, edited after the bake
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
    rehash(asset, "depth")  # so only the decode can catch it
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "decode[depth.png]" in failed
    assert failed["decode[depth.png]"].startswith("depth.png") and "truncated" in failed["decode[depth.png]"]
    assert "files[depth.png]" not in failed
    assert any(r["status"] == "skip" and "depth.png" in r["message"] for r in rows(doc) if r["name"] == "depth")


def test_wrong_resolution_fails(asset, tmp_path):
    normal = read_image(asset / "normal.png")
    write_png(asset / "normal.png", normal[::2, ::2], 16)  # 64 x 64
    rehash(asset, "normal")
    data = manifest(asset)
    data["files"]["normal"].update(width=64, height=64)  # even with a consistent entry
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


# --- confinement: nothing outside the asset folder is read -------------------------------------


@pytest.mark.parametrize("kind", ["absolute", "parent", "symlink", "etc-passwd"])
def test_map_path_leaving_the_folder_is_refused(asset, tmp_path, capsys, kind):
    copy = outside_copy(asset, tmp_path, "normal.png")
    rel = {
        "absolute": str(copy),
        "parent": "../outside/normal.png",
        "symlink": "normal-link.png",
        "etc-passwd": "/etc/passwd",
    }[kind]
    if kind == "symlink":
        (asset / rel).symlink_to(copy)
    point_file(asset, "normal", rel)
    code, doc = run(asset, tmp_path, "--set", "gltf_validator=off")
    assert code == 1
    failed = by_status(doc, "fail")
    msg = failed[f"files[{rel}]"]
    assert msg.startswith(rel) and "files.normal.path" in msg and "leaves the asset folder" in msg
    assert not by_status(doc, "error")
    about = [r for r in rows(doc) if r["file"] == rel and r["name"] != "files"]
    assert about and all(r["status"] == "skip" for r in about)  # never decoded or compared
    assert "root:" not in json.dumps(doc)  # no byte of /etc/passwd echoed
    capsys.readouterr()
    # the viewer refuses it as well: one line naming the key, exit 2
    assert main(["render", str(asset), "--out", str(tmp_path / "r.png"), "--size", "32"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "files.normal.path" in err and "leaves the asset folder" in err
    assert "\n" not in err and "root:" not in err
    assert not (tmp_path / "r.png").exists()
    # and so does diff
    assert main(["diff", str(asset), str(asset)]) == 2
    assert "leaves the asset folder" in capsys.readouterr().err


def test_mesh_outside_the_folder_is_never_given_to_the_validator(asset, tmp_path, monkeypatch):
    import pipeline.check.validator as validator

    given = []

    def spy(path, node, package, timeout=120):
        given.append(Path(path))
        return {"version": "spy", "issues": {"messages": []}}

    # a validator that is "installed", so only confinement can stop it running
    monkeypatch.setattr(validator, "find_gltf_validator", lambda: ("node", "gltf-validator"))
    monkeypatch.setattr(validator, "run_gltf_validator", spy)
    name = manifest(asset)["mesh"]
    code, doc = run(asset, tmp_path)  # control: the spy sees the folder's GLB
    assert code == 0 and given == [(asset / name).resolve()]
    given.clear()
    copy = outside_copy(asset, tmp_path, name)
    point_file(asset, "mesh", str(copy))
    code, doc = run(asset, tmp_path)
    assert code == 1 and given == []
    assert "leaves the asset folder" in by_status(doc, "fail")[f"files[{copy}]"]
    validated = next(r for r in rows(doc) if r["name"] == "gltf_validator")
    assert validated["status"] == "skip" and "leaves the asset folder" in validated["message"]


def test_gltf_uri_leaving_its_folder_is_refused(asset, tmp_path):
    from pipeline.asset.gltf import read_glb
    from pipeline.errors import UserError

    data = glb_path(asset).read_bytes()
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + jlen])
    blob = data[28 + jlen :]
    import base64

    doc["buffers"] = [
        {
            "byteLength": len(blob),
            "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii"),
        }
    ]
    copy = outside_copy(asset, tmp_path, "normal.png")
    for image in doc["images"]:
        image.pop("bufferView", None)
        image["uri"] = "../outside/normal.png"
    inner = tmp_path / "inner"
    inner.mkdir()
    (inner / "m.gltf").write_text(json.dumps(doc))
    with pytest.raises(UserError, match=r"images\[0\]\.uri '\.\./outside/normal\.png' leaves the asset folder"):
        read_glb(inner / "m.gltf")
    shutil.copy(copy, inner / "normal.png")  # the same file inside: read
    for image in doc["images"]:
        image["uri"] = "normal.png"
    (inner / "m.gltf").write_text(json.dumps(doc))
    assert read_glb(inner / "m.gltf")[0].textures["normalTexture"] == copy.read_bytes()


# --- reports and configuration ----------------------------------------------------------------


def test_json_and_junit_parse(asset, tmp_path):
    rewrite_normals(asset, lambda rgb: np.dstack([rgb[:, :, 0], 1 - rgb[:, :, 1], rgb[:, :, 2]]))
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
    cfg.write_text("min_coverage = 0.5\n")  # the cross layout covers 0.375
    code, doc = run(baked, tmp_path, "--config", str(cfg))
    assert code == 1
    failed = assert_only_fails(doc, ["coverage[mask.png]"])
    assert "below the minimum 50.0%" in failed["coverage[mask.png]"]
    assert doc["config_source"] == str(cfg)


def test_thresholds_from_pyproject(baked, tmp_path, monkeypatch):
    project = tmp_path / "proj" / "sub"
    project.mkdir(parents=True)
    (tmp_path / "proj" / "pyproject.toml").write_text(
        "[project]\nname = 'x'\n\n[tool.parallax.check]\nmin_coverage = 0.5\nmax_miss_rate = 0\n"
    )
    monkeypatch.chdir(project)  # found in a parent folder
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
    import pipeline.check.runner as check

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
    """Golden renders on the session's GL context (one context per process: see viewer.golden.golden_context)."""
    import viewer.golden as golden

    monkeypatch.setattr(golden, "golden_context", lambda: gl_ctx)
    return gl_ctx


def test_golden_renders_round_trip_and_catch_a_regression(asset, tmp_path, golden_gl):
    golden = tmp_path / "golden"
    code, doc = run(
        asset,
        tmp_path,
        "--golden",
        str(golden),
        "--update-golden",
        "--set",
        "gltf_validator=off",
        "--set",
        "golden_size=96",
    )
    assert code == 0
    # updating compares nothing (a render against the image just written from it proves nothing)
    updated = [r for r in rows(doc) if r["name"] == "golden"]
    assert len(updated) == 1 and updated[0]["value"] is None and "nothing compared" in updated[0]["message"]
    name = manifest(asset)["name"]
    written = sorted(p.name for p in (golden / name).glob("*.png"))
    assert written == ["normal-front.png", "pom-below.png", "pom-front.png", "pom-side.png"]
    assert read_image(golden / name / "pom-front.png").shape == (96, 96, 4)
    code, doc = run(asset, tmp_path, "--golden", str(golden), "--set", "gltf_validator=off", "--set", "golden_size=96")
    assert code == 0
    ssim = [r["value"] for r in rows(doc) if r["name"] == "golden"]
    assert len(ssim) == 4 and min(ssim) > 0.999  # same renderer, same maps
    # a regression: the depth map inverted (and packed / embedded like a bake would)
    depth = 1.0 - read_image(asset / "depth.png")
    write_png(asset / "depth.png", depth, 16)
    embed_maps(asset)
    code, doc = run(asset, tmp_path, "--golden", str(golden), "--set", "gltf_validator=off", "--set", "golden_size=96")
    assert code == 1
    failed = {k: v for k, v in by_status(doc, "fail").items() if k.startswith("golden")}
    assert failed, by_status(doc, "fail")
    label, msg = next(iter(failed.items()))
    view = label[len(f"golden[{name}/") : -len(".png]")]
    assert msg.startswith(f"{name}/{view}.png: SSIM") and "below 0.98" in msg
    strip = read_image(golden / name / "_diff" / f"{view}.png")
    assert strip.shape == (96, 3 * 96, 4)  # golden | render | difference
    assert strip[:, 2 * 96 :, :3].max() > 0.5


def test_golden_missing_images_fail_and_missing_folder_cannot_run(baked, tmp_path, golden_gl):
    (tmp_path / "empty").mkdir()
    code, doc = run(
        baked, tmp_path, "--golden", str(tmp_path / "empty"), "--set", "gltf_validator=off", "--set", "golden_size=64"
    )
    assert code == 1
    assert all("no golden image" in m for k, m in by_status(doc, "fail").items())
    assert len(by_status(doc, "fail")) == 4
    assert main(["check", str(baked), "--golden", str(tmp_path / "nope")]) == 2
    assert main(["check", str(baked), "--update-golden"]) == 2
