"""GLSL source loading: a tiny ``#include`` preprocessor and define injection.

Shaders live as files in the repository's ``shaders/`` folder (override with the environment
variable ``PARALLAX_SHADER_DIR``). ``#include "name.glsl"`` is resolved relative to the including
file, then to the shader root; each file is included at most once (like ``#pragma once``), so common
files can include each other freely. Defines are inserted right after the ``#version`` line, which is
what makes ``#ifdef USE_...`` switches work (moderngl's own ``defines=`` only rewrites ``#define``
lines that already exist). Each file gets a GLSL source-string number through ``#line`` so compile
errors can be mapped back to file names (:func:`explain_compile_error`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Union

from pipeline.errors import UserError

if TYPE_CHECKING:
    import moderngl

_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$')
_VERSION = re.compile(r"^\s*#\s*version\b")
_DEFINE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
Defines = Union[Mapping[str, object], Iterable[str]]  # {'USE_POM': None, 'N': 128} or ['USE_POM']


def shader_dir() -> Path:
    """Folder holding the GLSL files: ``$PARALLAX_SHADER_DIR`` or ``<repo>/shaders``."""
    override = os.environ.get("PARALLAX_SHADER_DIR")
    return Path(override) if override else Path(__file__).resolve().parents[1] / "shaders"


def _define_lines(defines):
    """``#define`` lines from a mapping {name: value or None} or an iterable of names."""
    items = defines.items() if hasattr(defines, "items") else ((name, None) for name in defines)
    lines = []
    for name, value in items:
        if not _DEFINE_NAME.match(str(name)):
            raise ValueError(f"not a valid GLSL define name: {name!r}")
        lines.append(f"#define {name}" if value is None else f"#define {name} {value}")
    return lines


def preprocess(name: str, defines: Defines = (), root: str | os.PathLike | None = None) -> tuple[str, list[str]]:
    """Resolve includes and inject defines.

    Parameters
    ----------
    name : str
        Shader file relative to the shader root, e.g. ``'surface.frag'``.
    defines : mapping or iterable of str
        ``{'USE_POM': None, 'PARALLAX_MAX_LAYERS': 128}`` or ``['USE_POM']``.
    root : path, optional
        Shader root (default :func:`shader_dir`).

    Returns
    -------
    source : str
        One GLSL string; ``#version`` stays the first line.
    files : list of str
        Source-string numbers used in ``#line`` directives -> file names (index = number).
    """
    root = Path(root) if root else shader_dir()
    files = []
    included = set()
    out = []

    def emit(path, stack):
        resolved = path.resolve()
        if resolved in stack:
            chain = " -> ".join(p.name for p in stack + [resolved])
            raise UserError(f"circular #include ({chain})", path)
        if resolved in included:
            return
        included.add(resolved)
        try:
            text = resolved.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise UserError("shader file not found (set PARALLAX_SHADER_DIR?)", path) from None
        number = len(files)
        files.append(
            str(resolved.relative_to(root.resolve())) if resolved.is_relative_to(root.resolve()) else str(resolved)
        )
        if out:  # an included file (the top-level one must start with #version, before any #line)
            out.append(f"#line 1 {number}")
        for lineno, line in enumerate(text.splitlines(), start=1):
            if _VERSION.match(line):
                if out:
                    raise UserError(f"line {lineno}: #version must be the first line of the top-level shader", path)
                out.append(line)
                out.extend(_define_lines(defines))
                out.append(f"#line {lineno + 1} {number}")
                continue
            match = _INCLUDE.match(line)
            if match:
                target = resolved.parent / match.group(1)
                if not target.is_file():
                    target = root / match.group(1)
                emit(target, stack + [resolved])
                out.append(f"#line {lineno + 1} {number}")
                continue
            out.append(line)

    emit(root / name, [])
    if not out or not _VERSION.match(out[0]):
        raise UserError("the top-level shader must start with a #version line", root / name)
    return "\n".join(out) + "\n", files


_ERROR_LOCATION = re.compile(r"\b(\d+):(\d+)\((\d+)\)")


def explain_compile_error(message: str, files: list[str]) -> str:
    """Replace Mesa-style ``S:L(C)`` locations in a compiler log by ``file:L(C)``."""

    def repl(match):
        number = int(match.group(1))
        name = files[number] if number < len(files) else match.group(1)
        return f"{name}:{match.group(2)}({match.group(3)})"

    return _ERROR_LOCATION.sub(repl, message)


def build_program(ctx: moderngl.Context, vertex: str, fragment: str, defines: Defines = ()) -> moderngl.Program:
    """Compile and link a program from two shader files with the same defines.

    Parameters
    ----------
    ctx : moderngl.Context
    vertex, fragment : str
        File names under the shader root.
    defines : mapping or iterable of str

    Returns
    -------
    moderngl.Program

    Raises
    ------
    UserError
        With the compiler log, locations named by file.
    """
    vs, vs_files = preprocess(vertex, defines)
    fs, fs_files = preprocess(fragment, defines)
    try:
        return ctx.program(vertex_shader=vs, fragment_shader=fs)
    except Exception as exc:  # moderngl.Error carries the compiler / linker log
        text = str(exc)
        # moderngl's log: "GLSL Compiler failed", a blank line, then the stage ("vertex_shader")
        stage = next((line for line in text.lower().splitlines() if line.endswith("_shader")), "")
        which = vs_files if stage.startswith("vertex") else fs_files
        raise UserError(
            f"shader build failed ({vertex} + {fragment}, defines "
            f"{sorted(defines) if not hasattr(defines, 'items') else sorted(defines.items())}): "
            f"{explain_compile_error(text, which)}"
        ) from exc
