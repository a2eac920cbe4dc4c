"""``parallax diff OLD NEW``: measured differences against analytic ones, tolerances, outputs."""

import json
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from helpers.assets import bake_once, manifest, rehash, save_manifest
from parallax.cli import main
from pipeline.asset.images import read_image, write_exr, write_png


@pytest.fixture(scope="session")
def old(tmp_path_factory):
    return bake_once(tmp_path_factory)


@pytest.fixture
def new(old, tmp_path):
    dst = tmp_path / "new"
    shutil.copytree(old, dst)
    return dst


def run_diff(a, b, tmp_path, *extra):
    out = tmp_path / "diff.json"
    code = main(["diff", str(a), str(b), "--json", str(out), "-q", *extra])
    doc = json.loads(out.read_text())
    return code, {r["label"]: r for r in doc["reports"][0]["results"]}, doc


def test_identical_bakes_differ_by_nothing(old, new, tmp_path):
    code, rows, _ = run_diff(old, new, tmp_path)
    assert code == 0
    assert set(rows) == {
        "changed[mask.png]",
        "changed[misses.png]",
        "abs[depth.png]",
        "abs[height.exr]",
        "abs[normal.png]",
        "angle[normal.png]",
        "abs[normal_derived.png]",
        "angle[normal_derived.png]",
    }
    for label, row in rows.items():
        assert row["status"] == "pass"
        if label.startswith("angle"):  # arccos of a rounded 1.0
            assert row["details"]["max"] < 1e-5
        else:
            assert row["value"] == 0.0


def test_height_offset_is_measured_exactly(old, new, tmp_path):
    m = manifest(old)
    span = m["height"]["max"] - m["height"]["min"]
    height = read_image(new / "height.exr")
    write_exr(new / "height.exr", height + np.float32(0.1 * span))  # every texel 10 % of the range up
    code, rows, _ = run_diff(old, new, tmp_path)
    assert code == 1
    row = rows["abs[height.exr]"]
    assert row["status"] == "fail"
    assert row["details"]["max"] == pytest.approx(0.1, rel=1e-5)
    assert row["details"]["mean"] == pytest.approx(0.1, rel=1e-5)
    assert rows["abs[depth.png]"]["status"] == "pass"
    # a tolerance that allows it
    code, rows, _ = run_diff(old, new, tmp_path, "--set", "height_max_abs=0.2", "--set", "height_mean_abs=0.2")
    assert code == 0


def test_normal_angles_against_ground_truth(old, new, tmp_path):
    rgb = read_image(old / "normal.png").astype(np.float64)
    covered = read_image(old / "mask.png")[:, :, 0] > 0.5
    flat = np.zeros_like(rgb)
    flat[:, :, :] = (0.5, 0.5, 1.0)
    write_png(new / "normal.png", flat, 16)
    code, rows, _ = run_diff(old, new, tmp_path)
    n = rgb[covered] * 2 - 1
    truth = np.degrees(np.arccos(np.clip(n[:, 2] / np.linalg.norm(n, axis=1), -1, 1)))  # angle to +z
    row = rows["angle[normal.png]"]
    assert row["details"]["p50"] == pytest.approx(np.percentile(truth, 50), abs=0.01)
    assert row["details"]["p99"] == pytest.approx(np.percentile(truth, 99), abs=0.01)
    assert row["details"]["max"] == pytest.approx(truth.max(), abs=0.01)
    assert row["status"] == "fail" and code == 1
    assert rows["angle[normal_derived.png]"]["status"] == "pass"


def test_flipped_green_is_over_tolerance(old, new, tmp_path):
    rgb = read_image(new / "normal.png")
    rgb[:, :, 1] = 1.0 - rgb[:, :, 1]
    write_png(new / "normal.png", rgb, 16)
    code, rows, _ = run_diff(old, new, tmp_path)
    assert code == 1
    assert rows["angle[normal.png]"]["status"] == "fail"
    assert rows["angle[normal.png]"]["message"].startswith("normal.png")


def test_coverage_change_is_counted(old, new, tmp_path):
    mask = read_image(new / "mask.png")
    idx = np.argwhere(mask[:, :, 0] > 0.5)[:300]  # 300 covered texels dropped: 1.8 % of 128²
    mask[idx[:, 0], idx[:, 1]] = 0.0
    write_png(new / "mask.png", mask, 8)
    code, rows, _ = run_diff(old, new, tmp_path)
    assert code == 1
    row = rows["changed[mask.png]"]
    assert row["details"]["changed"] == 300 and row["value"] == pytest.approx(300 / 128**2)
    assert row["status"] == "fail"


def test_a_second_real_bake_within_default_tolerances(old, tmp_path_factory, tmp_path):
    ss2 = bake_once(tmp_path_factory, name="cube-ss2", supersample=2)
    code, rows, _ = run_diff(old, ss2, tmp_path)
    assert code == 0, {k: r["message"] for k, r in rows.items() if r["status"] != "pass"}
    # supersampling moves normals a little, not at all the coverage
    assert 0.0 < rows["angle[normal.png]"]["details"]["p99"] < 5.0
    assert rows["changed[mask.png]"]["value"] == 0.0


def test_resolution_change_is_reported(old, tmp_path_factory, tmp_path):
    from pipeline.bake import bake
    from pipeline.bake.config import BakeConfig

    m = manifest(old)
    cfg = dict(m["config"])
    out = tmp_path / "r64"
    bake(
        BakeConfig(
            high=cfg["high"],
            low=cfg["low"],
            out=str(out),
            resolution=64,
            padding=8,
            front=cfg["front"],
            back=cfg["back"],
            quiet=True,
        )
    )
    code, rows, _ = run_diff(old, out, tmp_path)
    assert code == 1
    assert "resolution changed from 128x128 to 64x64" in rows["resolution[asset.json]"]["message"]


def test_tolerances_from_pyproject_and_junit(old, new, tmp_path, monkeypatch):
    depth = read_image(new / "depth.png")
    write_png(new / "depth.png", np.clip(depth + 0.003, 0, 1), 16)
    (tmp_path / "pyproject.toml").write_text("[tool.parallax.diff]\ndepth_mean_abs = 0.01\n")
    monkeypatch.chdir(tmp_path)
    code, rows, doc = run_diff(old, new, tmp_path)
    assert code == 0 and doc["config"]["depth_mean_abs"] == 0.01
    (tmp_path / "pyproject.toml").unlink()
    junit = tmp_path / "diff.xml"
    assert main(["diff", str(old), str(new), "--junit", str(junit), "-q"]) == 1
    root = ET.parse(junit).getroot()
    failures = [c.get("name") for c in root.iter("testcase") if c.find("failure") is not None]
    assert failures == ["abs[depth.png]"]


def test_unusable_input_cannot_run(old, new, tmp_path, capsys):
    assert main(["diff", str(old), str(tmp_path / "missing")]) == 2
    data = manifest(new)
    data["version"] = 7
    save_manifest(new, data)
    assert main(["diff", str(old), str(new)]) == 2
    assert "cannot compare" in capsys.readouterr().err


def test_truncated_map_cannot_be_compared(old, new, capsys):
    raw = (new / "height.exr").read_bytes()
    (new / "height.exr").write_bytes(raw[:200])
    rehash(new, "height")
    assert main(["diff", str(old), str(new)]) == 2
    assert "height.exr" in capsys.readouterr().err
