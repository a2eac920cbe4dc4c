"""RenderSettings metadata: the flags and uniforms it generates match the shaders and the parser."""

import argparse
import dataclasses
import re
from pathlib import Path

import pytest

from parallax import view_commands
from pipeline.errors import UserError
from viewer.settings import RenderSettings

SHADERS = Path(__file__).resolve().parents[1] / "shaders"
GLSL_TYPES = {int: "int", float: "float", bool: "bool"}


def _declared_uniforms():
    text = "\n".join(p.read_text() for p in SHADERS.rglob("*") if p.suffix in (".glsl", ".frag", ".vert"))
    return dict((name, kind) for kind, name in re.findall(r"uniform\s+(\w+)\s+(u_\w+)\s*;", text))


def test_every_field_uniform_is_declared_with_its_type():
    declared = _declared_uniforms()
    values = RenderSettings(shadow_softness_deg=30.0).uniforms()
    assert len(values) >= 15
    for name, value in values.items():
        assert name in declared, f"{name} is set from RenderSettings but no shader declares it"
        assert declared[name] == GLSL_TYPES[type(value)], (name, declared[name], type(value))
    assert values["u_shadow_softness"] == pytest.approx(0.5235987755982988)  # 30 degrees in radians
    assert values["u_min_layers"] == 8.0 and isinstance(values["u_min_layers"], float)


def _parse(argv):
    parser = argparse.ArgumentParser()
    view_commands.register(parser.add_subparsers())
    return parser.parse_args(argv)


def test_no_flags_give_the_defaults_and_every_flag_reaches_its_field():
    assert view_commands.settings_from_args(_parse(["render", "--out", "o.png"])) == RenderSettings()
    flagged = [f for f in dataclasses.fields(RenderSettings) if "flag" in f.metadata]
    assert len(flagged) >= 20
    argv, expected = ["render", "--out", "o.png"], {}
    for f in flagged:
        kind = f.metadata.get("kind", "value")
        if kind == "value":
            # a valid value other than the default: a choice, mid-range, or twice the default
            if "choices" in f.metadata:
                value = f.metadata["choices"][-1]
            elif f.default is None:
                value = 0.25
            elif "range" in f.metadata:
                value = type(f.default)(sum(f.metadata["range"]) / 2)
            else:
                value = {"min_layers": 2, "max_layers": 40}.get(f.name, f.default * 2)
            assert value != f.default
            argv += [f.metadata["flag"], str(value)]
        else:
            argv.append(f.metadata["flag"])
            value = {"on": True, "off": False, "either": True}[kind]
        expected[f.name] = value
    got = view_commands.settings_from_args(_parse(argv))
    for name, value in expected.items():
        assert getattr(got, name) == pytest.approx(value) if isinstance(value, float) else getattr(got, name) == value


def test_range_metadata_is_validated():
    with pytest.raises(UserError, match=r"shadow softness 50 is out of range: use 0 \.\. 45 degrees"):
        RenderSettings(shadow_softness_deg=50)
    with pytest.raises(UserError, match=r"cone tolerance 0 is out of range: use 0.01 \.\. 64 texels"):
        RenderSettings(cone_tolerance=0)
    with pytest.raises(UserError, match="unknown debug view 'x'"):
        RenderSettings(debug_view="x")
