"""`parallax check` streams maps in bands of rows (docs/CHECKS.md, "Memory"): the report must not
depend on the band size, and the banded reader must decode exactly what the whole-image reader does."""

import dataclasses
import shutil

import numpy as np
import pytest

from helpers.assets import rehash
from helpers.data import mesh_file
from helpers.meshes import scaled_cube_obj
from pipeline.asset.images import read_image, read_image_rows, write_exr, write_png


@pytest.fixture(scope="module")
def baked_512(tmp_path_factory):
    """The bumpy cube baked onto the scaled cube at 512² (padding 8)."""
    from pipeline.bake import bake
    from pipeline.bake.config import BakeConfig

    root = tmp_path_factory.mktemp("baked-512")
    bake(
        BakeConfig(
            high=str(mesh_file("bumpy-cube.obj")),
            low=scaled_cube_obj(root),
            out=str(root / "asset"),
            resolution=512,
            padding=8,
            front=2.5,
            back=0.5,
            quiet=True,
        )
    )
    return root / "asset"


def damage(folder):
    """Faults spread over several bands: NaN / Inf heights, stretched and flipped normals, a stale
    depth texel, a cleared padding strip."""
    height = read_image(folder / "height.exr")
    height[300, 200, 0] = np.nan
    height[450, 10, 0] = np.inf
    write_exr(folder / "height.exr", height)
    normal = read_image(folder / "normal.png")
    normal[100, 130] = [0.9, 0.9, 0.9]
    normal[401, 260] = [0.5, 0.5, 0.0]
    normal[:300, 186:190] = [0.5, 0.5, 1.0]  # background in the padding left of the top chart
    write_png(folder / "normal.png", normal, 16)
    depth = read_image(folder / "depth.png")
    depth[:, :, 0] = np.where(np.arange(512)[:, None] > 250, depth[:, :, 0] * 0.5, depth[:, :, 0])
    write_png(folder / "depth.png", depth, 16)
    rehash(folder, "height", "normal", "depth")


def report_rows(folder, band_rows):
    from pipeline.check.runner import check_asset

    report = check_asset(folder, band_rows=band_rows)
    return [dataclasses.replace(row, seconds=0.0) for row in report.results]


@pytest.mark.parametrize("state", ["good", "damaged"])
def test_report_does_not_depend_on_band_size(baked_512, tmp_path, state):
    folder = tmp_path / "asset"
    shutil.copytree(baked_512, folder)
    if state == "damaged":
        damage(folder)
    default = report_rows(folder, None)
    tiny = report_rows(folder, 5)  # 103 bands, and the distance transform's halo spans several
    assert [r.label for r in tiny] == [r.label for r in default]
    statuses = {r.status for r in default}
    assert statuses <= {"pass", "warn"} if state == "good" else "fail" in statuses
    for a, b in zip(default, tiny):
        # equal values, messages (first texels, worst values) and details, not just close ones
        assert (a.status, a.measured, a.message, a.value) == (b.status, b.measured, b.message, b.value), a.label
        assert repr(a.details) == repr(b.details), a.label
    if state == "damaged":
        failed = {r.label: r.message for r in default if r.status == "fail"}
        assert "row 300, column 200" in failed["finite[height.exr]"]
        assert "row 100, column 130" in failed["normal_unit[normal.png]"]
        assert "row 401, column 260" in failed["normal_z[normal.png]"]
        assert "depth[depth.png]" in failed and "padding[normal.png]" in failed


@pytest.mark.parametrize("name", ["normal_depth.png", "height.exr", "mask.png"])
def test_banded_reader_equals_whole_reader(baked_512, name):
    whole = read_image(baked_512 / name)
    bands = read_image_rows(baked_512 / name, 37)
    assert bands.shape == whole.shape
    starts, parts = zip(*bands)
    assert starts == tuple(range(0, 512, 37))
    assert np.array_equal(np.concatenate(parts), whole, equal_nan=True)  # bit for bit, alpha unassociated


def test_banded_reader_keeps_the_texel_limit(baked_512, monkeypatch):
    from pipeline.errors import UserError

    monkeypatch.setenv("PARALLAX_MAX_TEXELS", str(512 * 512 * 4 - 1))
    with pytest.raises(UserError, match="more than the limit"):
        read_image_rows(baked_512 / "normal_depth.png", 64)
    read_image_rows(baked_512 / "normal.png", 64).close()  # 3 channels fit


def test_truncated_map_fails_decode_at_its_band(baked_512, tmp_path):
    from pipeline.check.runner import check_asset

    folder = tmp_path / "asset"
    shutil.copytree(baked_512, folder)
    data = (folder / "normal.png").read_bytes()
    (folder / "normal.png").write_bytes(data[: len(data) * 2 // 3])
    rehash(folder, "normal")
    rows = {r.label: r for r in check_asset(folder, band_rows=16).results}
    assert rows["decode[normal.png]"].status == "fail"
    assert "truncated" in rows["decode[normal.png]"].message
    for label in ("finite[normal.png]", "normal_unit[normal.png]", "padding[normal.png]"):
        assert rows[label].status == "skip", label
    assert rows["decode[normal_derived.png]"].status == "pass"
