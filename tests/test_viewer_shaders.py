"""The GLSL include preprocessor, programs built from the shader folder, compile errors."""

import re

import numpy as np
import pytest

from pipeline.errors import UserError
from viewer.shaders import build_program, explain_compile_error, preprocess, shader_dir
from viewer.techniques import TECHNIQUES, technique, technique_names


def write(root, name, text):
    path = root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_includes_once_and_defines_after_version(tmp_path):
    write(tmp_path, "common/a.glsl", '#include "b.glsl"\nfloat a() { return b(); }\n')
    write(tmp_path, "common/b.glsl", "float b() { return 1.0; }\n")
    write(
        tmp_path, "main.frag", '#version 330 core\n#include "common/a.glsl"\n#include "common/b.glsl"\nvoid main() {}\n'
    )
    source, files = preprocess("main.frag", {"USE_POM": None, "LAYERS": 12}, root=tmp_path)
    lines = source.splitlines()
    assert lines[0] == "#version 330 core"
    assert lines[1:3] == ["#define USE_POM", "#define LAYERS 12"]
    assert source.count("float b()") == 1  # included once although named twice
    assert source.index("float b()") < source.index("float a()")
    assert files == ["main.frag", "common/a.glsl", "common/b.glsl"]
    assert "#line 2 1" in lines  # back in a.glsl after including b.glsl


def test_include_errors_name_the_file(tmp_path):
    write(tmp_path, "x.glsl", '#include "y.glsl"\n')
    write(tmp_path, "y.glsl", '#include "x.glsl"\n')
    write(tmp_path, "cycle.frag", '#version 330 core\n#include "x.glsl"\n')
    with pytest.raises(UserError, match="circular #include"):
        preprocess("cycle.frag", root=tmp_path)
    write(tmp_path, "missing.frag", '#version 330 core\n#include "nope.glsl"\n')
    with pytest.raises(UserError, match="nope.glsl"):
        preprocess("missing.frag", root=tmp_path)
    write(tmp_path, "noversion.frag", "void main() {}\n")
    with pytest.raises(UserError, match="#version"):
        preprocess("noversion.frag", root=tmp_path)
    with pytest.raises(ValueError):
        preprocess("missing.frag", ["BAD NAME"], root=tmp_path)


def test_compile_error_points_at_the_included_file(gl_ctx, tmp_path, monkeypatch):
    write(tmp_path, "broken.glsl", "float broken() { return undefined_name; }\n")
    write(tmp_path, "t.vert", "#version 330 core\nin vec2 p;\nvoid main() { gl_Position = vec4(p, 0.0, 1.0); }\n")
    write(
        tmp_path,
        "t.frag",
        '#version 330 core\n#include "broken.glsl"\nout vec4 c;\nvoid main() { c = vec4(broken()); }\n',
    )
    monkeypatch.setenv("PARALLAX_SHADER_DIR", str(tmp_path))
    assert shader_dir() == tmp_path
    with pytest.raises(UserError, match=r"broken\.glsl:1"):
        build_program(gl_ctx, "t.vert", "t.frag")
    assert gl_ctx.error in ("GL_NO_ERROR", "GL_INVALID_OPERATION", "GL_INVALID_VALUE")


def test_explain_compile_error_maps_source_numbers():
    assert (
        explain_compile_error("0:12(3): error: x\n1:4(1): error: y", ["a.frag", "b.glsl"])
        == "a.frag:12(3): error: x\nb.glsl:4(1): error: y"
    )


def test_every_program_is_compiled_from_the_shader_folder(gl_ctx, tmp_path, monkeypatch):
    """Every technique's program comes from the GLSL files in the shader folder, none from Python:
    a copy of the folder renders exactly as the original does, and a syntax error put into the
    copy's parallax.glsl (which surface.frag includes) or surface.vert makes every technique fail
    with that file and line named."""
    import shutil

    from viewer.offscreen import render_offscreen
    from viewer.procedural import bumps_texture_set
    from viewer.renderer import Renderer
    from viewer.scene import plane_scene

    scene = plane_scene(bumps_texture_set(32, 2, 0.08), 0.08)
    camera = scene.camera(45.0, fit=True)
    names = [t.name for t in TECHNIQUES]

    def render_all():
        renderer = Renderer(gl_ctx, scene, displaced_grid=16)
        try:
            return {name: render_offscreen(renderer, name, camera, (32, 32)).color for name in names}
        finally:
            renderer.release()

    original = render_all()
    copy = tmp_path / "shaders"
    shutil.copytree(shader_dir(), copy)
    monkeypatch.setenv("PARALLAX_SHADER_DIR", str(copy))
    copied = render_all()
    for name in names:
        assert np.array_equal(copied[name], original[name]), name
    for broken in ("parallax.glsl", "surface.vert"):
        text = (copy / broken).read_text()
        (copy / broken).write_text(text + "\nthis is not glsl;\n")
        pattern = rf"{re.escape(broken)}:{len(text.splitlines()) + 2}\b"
        renderer = Renderer(gl_ctx, scene, displaced_grid=16)
        try:
            for name in names:
                with pytest.raises(UserError, match=pattern):
                    render_offscreen(renderer, name, camera, (32, 32))
        finally:
            renderer.release()
        (copy / broken).write_text(text)
        assert gl_ctx.error in ("GL_NO_ERROR", "GL_INVALID_OPERATION", "GL_INVALID_VALUE")  # read: cleared


def test_technique_names_and_keys():
    assert [t.key for t in TECHNIQUES] == [1, 2, 3, 4, 5, 6, 7, 8, 0, 9]  # 0: cone, the reference last
    assert technique("pom").layered and technique("displaced").displaced and not technique("flat").normal_mapping
    assert technique_names("normal, pom") == ("normal", "pom")
    with pytest.raises(UserError, match="unknown technique 'bogus'"):
        technique_names("normal,bogus")
