"""``parallax render / compare / view`` through the CLI entry point, and their bad-input answers."""

import json

import numpy as np
import pytest

from parallax.cli import main
from pipeline.asset.images import read_image
from viewer.procedural import bumps_texture_set, write_texture_set


@pytest.fixture(scope="module")
def texture_files(tmp_path_factory):
    return write_texture_set(tmp_path_factory.mktemp("set"), bumps_texture_set(96, 3, 0.08))


def render_args(files, out, *extra):
    return [
        "render",
        "--albedo",
        files["albedo"],
        "--normal",
        files["normal"],
        "--depth",
        files["depth"],
        "--height-scale",
        "0.08",
        "--size",
        "64",
        "--angle",
        "55",
        "--out",
        str(out),
        *extra,
    ]


def test_render_writes_the_image(gl_ctx, texture_files, tmp_path, capsys):
    out = tmp_path / "pom.png"
    assert main(render_args(texture_files, out, "--technique", "pom")) == 0
    image = read_image(out)
    assert image.shape == (64, 64, 3)
    assert image.mean() > 0.1
    assert "pom, 64x64, 55 deg" in capsys.readouterr().out


def test_render_packed_normal_and_height_channel_equals_separate_files(gl_ctx, texture_files, tmp_path):
    """--normal pack.png --height pack.png:a reads RGB as the normal, A as height (= 1 - depth)."""
    separate, packed = tmp_path / "separate.png", tmp_path / "packed.png"
    assert main(render_args(texture_files, separate, "--technique", "relief")) == 0
    args = [
        "render",
        "--albedo",
        texture_files["albedo"],
        "--normal",
        texture_files["pack"],
        "--height",
        texture_files["pack"] + ":a",
        "--height-scale",
        "0.08",
        "--size",
        "64",
        "--angle",
        "55",
        "--technique",
        "relief",
        "--out",
        str(packed),
    ]
    assert main(args) == 0
    assert np.abs(read_image(separate) - read_image(packed)).mean() < 1.0 / 255


def test_render_green_flag_changes_the_shading(gl_ctx, texture_files, tmp_path):
    gl, dx = tmp_path / "gl.png", tmp_path / "dx.png"
    assert main(render_args(texture_files, gl, "--technique", "normal", "--angle", "0")) == 0
    assert main(render_args(texture_files, dx, "--technique", "normal", "--angle", "0", "--normal-y", "dx")) == 0
    assert np.abs(read_image(gl) - read_image(dx)).mean() > 0.01


def test_compare_writes_grid_table_and_plot(gl_ctx, texture_files, tmp_path, capsys):
    out = tmp_path / "cmp"
    args = [
        "compare",
        "--albedo",
        texture_files["albedo"],
        "--normal",
        texture_files["normal"],
        "--depth",
        texture_files["depth"],
        "--height-scale",
        "0.08",
        "--out",
        str(out),
        "--angles",
        "0,60",
        "--size",
        "48",
        "--techniques",
        "normal,pom",
        "--frames",
        "1",
        "--grid",
        "48",
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "techniques vs displaced" in printed and "pom" in printed
    doc = json.loads((out / "compare.json").read_text())
    assert doc["angles"] == [0.0, 60.0] and doc["size"] == 48
    rows = {(r["technique"], r["angle"]): r for r in doc["results"]}
    assert set(rows) == {(t, a) for t in ("normal", "pom", "displaced") for a in (0.0, 60.0)}
    assert rows["displaced", 60.0]["ssim"] == pytest.approx(1.0) and rows["displaced", 60.0]["mae"] == 0.0
    assert rows["pom", 60.0]["samples_per_pixel"] > 1.0 and rows["normal", 60.0]["samples_per_pixel"] == 0.0
    assert rows["pom", 60.0]["mae"] < rows["normal", 60.0]["mae"]
    assert all(r["frame_ms"] > 0 for r in doc["results"])
    assert set(doc["summary"]) == {"normal", "pom", "displaced"}
    grid = read_image(out / "compare.png")
    assert grid.shape[0] > 3 * 48 and grid.shape[1] > 2 * 48
    assert (out / "error_vs_cost.png").stat().st_size > 1000


def test_view_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["view", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "--technique" in text and "--window" in text and "FILE:r|g|b|a" in text


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda f, d: ["render", "--albedo", str(d / "missing.png"), "--out", str(d / "o.png")], "file not found"),
        (lambda f, d: ["render", "--normal", str(d / "garbage.png"), "--out", str(d / "o.png")], "cannot"),
        (lambda f, d: ["render", "--normal", f["depth"], "--out", str(d / "o.png")], "channel"),
        (lambda f, d: ["render", "--normal", f["normal"] + ":g", "--out", str(d / "o.png")], "three channels"),
        (
            lambda f, d: ["render", "--depth", f["depth"] + ":a", "--out", str(d / "o.png")],
            "channel 'a' does not exist",
        ),
        (lambda f, d: ["render", "--out", str(d / "o.png")], "no maps given"),
        (lambda f, d: ["render", str(d / "no-asset"), "--out", str(d / "o.png")], "no such asset"),
        (
            lambda f, d: ["render", "--normal", f["normal"], "--angle", "95", "--out", str(d / "o.png")],
            "0 <= angle < 90",
        ),
        (
            lambda f, d: [
                "render",
                "--normal",
                f["normal"],
                "--max-layers",
                "4",
                "--min-layers",
                "8",
                "--out",
                str(d / "o.png"),
            ],
            "layers",
        ),
        (lambda f, d: ["compare", "--normal", f["normal"], "--angles", "0,x", "--out", str(d / "c")], "--angles"),
    ],
)
def test_bad_input_is_one_clear_error(gl_ctx, texture_files, tmp_path, capsys, make_args, message):
    (tmp_path / "garbage.png").write_bytes(b"\x89PNG\r\n\x1a\nthis is not a png")
    assert main([str(a) for a in make_args(texture_files, tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and message in err and "\n" not in err, err


def test_depth_and_height_together_are_refused(texture_files, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["render", "--depth", texture_files["depth"], "--height", texture_files["height"], "--out", "x.png"])
    assert exit_info.value.code == 2


def test_size_mismatch_warns_and_still_renders(gl_ctx, texture_files, tmp_path, capsys):
    from pipeline.asset.images import write_png

    small_depth = tmp_path / "small_depth.png"
    write_png(small_depth, read_image(texture_files["depth"])[::2, ::2], bits=16)
    out = tmp_path / "o.png"
    args = [
        "render",
        "--albedo",
        texture_files["albedo"],
        "--normal",
        texture_files["normal"],
        "--depth",
        str(small_depth),
        "--size",
        "48",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "warning: map sizes differ" in err and "depth resampled to the normal map's 96x96" in err
    assert read_image(out).mean() > 0.1


def test_no_gl_context_is_one_message_naming_what_to_install(monkeypatch, capsys, texture_files, tmp_path):
    import viewer.context

    def refuse(**kwargs):
        raise Exception(f"no {kwargs.get('backend', 'default')} display")

    monkeypatch.setattr(viewer.context.moderngl, "create_standalone_context", refuse)
    assert main(["render", "--normal", texture_files["normal"], "--out", str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no egl display" in err and "no default display" in err
    assert "libegl1 libgl1-mesa-dri libegl-mesa0" in err and "\n" not in err
    assert not (tmp_path / "o.png").exists()
