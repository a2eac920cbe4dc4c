"""``parallax check``, the map families: depth vs height, the pack, the green convention, normals,
misses, coverage statistics and padding each fail on a copy corrupted in exactly their way.

The good asset is the ``baked`` fixture (tests/conftest.py): ``bumpy-cube.obj`` baked onto ``cube.obj``
scaled by 4.16 (six charts of the cross layout, smooth low-poly normals) at 128² once per session.
Each test corrupts its own copy (``asset``), re-records the corrupted file's hash where the test is
not about hashes (so only the intended check can fail), and runs the CLI through ``parallax.cli.main``
(helpers: tests/helpers/checks.py).
"""

import numpy as np
import pytest

from helpers.assets import bake_once, manifest, rehash, save_manifest
from helpers.checks import (
    assert_only_fails,
    by_status,
    rewrite_normals,
    rows,
    run,
)
from helpers.data import MESHES
from pipeline.asset.images import read_image, write_exr, write_png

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


def test_flipped_green_fails(asset, tmp_path):
    def flip(rgb):
        rgb[:, :, 1] = 1.0 - rgb[:, :, 1]
        return rgb

    rewrite_normals(asset, flip)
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
        n = (rgb * 2 - 1) * 0.98  # 2 % short: what blurring or 8-bit resaving does
        return n * 0.5 + 0.5

    rewrite_normals(asset, shrink)
    code, doc = run(asset, tmp_path)
    assert code == 1
    failed = by_status(doc, "fail")
    assert "normal_unit[normal.png]" in failed and "not unit length" in failed["normal_unit[normal.png]"]
    assert next(r["value"] for r in rows(doc) if r["label"] == "normal_unit[normal.png]") == pytest.approx(
        0.02, abs=1e-4
    )


def test_normals_pointing_inwards_fail(asset, tmp_path):
    def invert_blue(rgb):
        rgb[:40, :, 2] = 1.0 - rgb[:40, :, 2]
        return rgb

    rewrite_normals(asset, invert_blue)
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
    from pipeline.bake import bake
    from pipeline.bake.config import BakeConfig

    spot = MESHES / "spot"
    out = tmp_path / "spot"
    bake(
        BakeConfig(
            high=str(spot / "spot_triangulated.obj"),
            low=str(spot / "spot_control_mesh.obj"),
            out=str(out),
            resolution=128,
            padding=4,
            quiet=True,
        )
    )
    code, doc = run(out, tmp_path, "--set", "gltf_validator=off")
    green = next(r for r in rows(doc) if r["label"] == "normal_green[normal.png]")
    assert green["status"] == "pass", green["message"]
    assert green["details"]["best"] == "surface" and green["details"]["corr_y_surface"] > 0.6
    assert green["details"]["corr_y_uv"] < 0.5
    rewrite_normals(out, lambda rgb: np.dstack([rgb[:, :, 0], 1 - rgb[:, :, 1], rgb[:, :, 2]]))
    code, doc = run(out, tmp_path, "--set", "gltf_validator=off")
    assert "green channel is flipped" in by_status(doc, "fail")["normal_green[normal.png]"]


# --- coverage, misses, padding ----------------------------------------------------------------


def test_misses_over_threshold_fail(asset, tmp_path):
    mask = read_image(asset / "mask.png")[:, :, 0] > 0.5
    misses = np.zeros(mask.shape, np.float32)
    idx = np.argwhere(mask)[:200]  # 200 of 6144 covered texels: 3.3 %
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
    from pipeline.check.asset import CheckedAsset
    from pipeline.check.files import check_manifest
    from pipeline.check.maps import map_background

    a = CheckedAsset(asset)
    check_manifest(a, None)
    covered = a.covered()
    name = a.file_name(key)
    pixels = read_image(asset / name)
    bg, _ = map_background(a, key)
    pixels[~covered] = bg  # what a tool that clears the background does
    if key == "height":
        write_exr(asset / name, pixels)
    else:
        write_png(asset / name, pixels, 16)
    keys = [key]
    if key in ("normal", "depth"):  # keep the packed map consistent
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
    write_exr(asset / "height.exr", height[ir, ic])  # dilated over the whole map
    rehash(asset, "height")
    code, doc = run(asset, tmp_path)
    assert code == 1
    assert "beyond the padding are not the background" in by_status(doc, "fail")["padding[height.exr]"]
