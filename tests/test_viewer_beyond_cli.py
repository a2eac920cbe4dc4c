"""Beyond the lecture, from the outside: technique variants, the new flags of ``parallax render / compare``,
the window's new keys.

Separate from test_viewer_beyond.py on purpose: the CLI makes its own GL context, and a program
made on the session context before another context was created and released reports
GL_INVALID_VALUE when it is released afterwards (Mesa llvmpipe + glcontext), which would trip the
module-scoped renderers there.
"""

import numpy as np
import pytest

from viewer.maps import srgb_to_linear
from viewer.procedural import domes_texture_set
from viewer.settings import RenderSettings
from viewer.techniques import technique_names, variant


def luminance(color):
    return srgb_to_linear(color) @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def test_variants_parse():
    assert variant("pom+shadows")[1] == {"shadows": True}
    t, toggles = variant("cone+shadows+lod-fade+pdo")
    assert t.name == "cone" and toggles == {"shadows": True, "lod_fade": True, "depth_offset": True}
    assert technique_names("normal,all,pom+shadows")[-1] == "pom+shadows"
    assert "cone" in technique_names("all")
    from pipeline.errors import UserError

    with pytest.raises(UserError, match="unknown toggle"):
        variant("pom+glitter")
    with pytest.raises(UserError, match="parallax techniques"):
        variant("normal+shadows")


def test_render_and_compare_take_the_new_flags(gl_ctx, tmp_path, capsys):
    import json

    from parallax.cli import main
    from pipeline.asset.images import read_image
    from viewer.procedural import write_texture_set

    files = write_texture_set(tmp_path / "set", domes_texture_set(96, 3, 0.35, 0.08))
    common = [
        "--albedo",
        files["albedo"],
        "--normal",
        files["normal"],
        "--depth",
        files["depth"],
        "--height-scale",
        "0.08",
        "--light-angle",
        "68",
    ]
    images = {}
    for label, extra in (
        ("plain", []),
        ("shadows", ["--shadows", "--shadow-strength", "1"]),
        ("probe", ["--depth-offset", "--probe", "sphere", "--lod-fade"]),
    ):
        images[label] = tmp_path / f"{label}.png"
        assert (
            main(
                [
                    "render",
                    *common,
                    "--technique",
                    "cone",
                    "--size",
                    "64",
                    "--angle",
                    "40",
                    "--out",
                    str(images[label]),
                    *extra,
                ]
            )
            == 0
        )
    printed = capsys.readouterr().out
    assert "cone+shadows," in printed and "cone+lod-fade+depth-offset," in printed
    plain, shadowed, probe = (read_image(images[k]) for k in ("plain", "shadows", "probe"))
    darker = luminance(plain) - luminance(shadowed)
    assert darker.min() >= -1.0 / 255 and (darker > 0.02).mean() > 0.01
    redder = probe[:, :, 0] - probe[:, :, 2] - (plain[:, :, 0] - plain[:, :, 2])
    assert (redder > 0.2).sum() > 20  # the red probe sphere shows
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                *common,
                "--out",
                str(out),
                "--angles",
                "0,60",
                "--size",
                "48",
                "--frames",
                "0",
                "--grid",
                "48",
                "--techniques",
                "pom,cone,pom+shadows,cone+shadows",
                "--lod-fade",
                "--quiet",
            ]
        )
        == 0
    )
    doc = json.loads((out / "compare.json").read_text())
    rows = {(r["technique"], r["angle"]): r for r in doc["results"]}
    assert rows["cone+shadows", 60.0]["base"] == "cone" and rows["cone+shadows", 60.0]["toggles"] == ["shadows"]
    assert rows["pom+shadows", 60.0]["samples_per_pixel"] > rows["pom", 60.0]["samples_per_pixel"]
    assert doc["settings"]["lod_fade"] is True
    assert set(doc["summary"]) == {"pom", "cone", "pom+shadows", "cone+shadows", "displaced"}
    assert (out / "error_vs_cost.png").stat().st_size > 1000


def test_window_keys_toggle_the_new_settings():
    from helpers.viewer import FakeKeys
    from viewer.app import KEY_HELP, ViewState, apply_action, build_keymap

    keymap = build_keymap(FakeKeys)
    assert keymap[FakeKeys.NUMBER_0, False] == "technique:cone"
    assert {keymap[getattr(FakeKeys, k), False] for k in "SFOB"} == {"shadows", "lod_fade", "depth_offset", "probe"}
    assert keymap[FakeKeys.K, True] == "shadow_strength_up"
    assert "soft self-shadows" in KEY_HELP and "pixel depth offset" in KEY_HELP
    state = ViewState("cone", RenderSettings(), 0.05)
    for action in ("shadows", "lod_fade", "depth_offset", "probe", "shadow_strength_down"):
        apply_action(state, action)
    s = state.settings
    assert s.shadows and s.lod_fade and s.depth_offset and s.probe == "sphere"
    assert s.shadow_strength == pytest.approx(RenderSettings().shadow_strength - 0.1)
    line = state.status_line()
    assert "[0] cone" in line and "shadows 0.75" in line and "lod fade" in line and "depth offset" in line
