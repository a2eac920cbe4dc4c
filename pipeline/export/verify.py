"""Check what an engine export wrote: files present, formats decode, sizes, converted scales.

Each file is checked by its kind; each engine's settings are recomputed from the asset with the
conversion functions of its module and compared with what the files hold (docs/ENGINES.md).
"""

from __future__ import annotations

import ast
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import UserError
from pipeline.export import godot, ktx2, unity, unreal
from pipeline.export.source import AssetSource

if TYPE_CHECKING:
    from pipeline.export.registry import EngineExport


@dataclass(frozen=True)
class Finding:
    """One row of the export table.

    Attributes
    ----------
    engine, file, kind : str
    ok : bool
    detail : str
    """

    engine: str
    file: str
    kind: str
    ok: bool
    detail: str


def _close(a, b, rel=1e-6):
    return a is not None and b is not None and math.isclose(float(a), float(b), rel_tol=rel, abs_tol=1e-12)


def _check_file(asset: AssetSource, path: str, kind: str) -> str:
    """A one-line description of the file; raises ValueError on a problem."""
    from pipeline.asset.images import image_info, read_image

    h, w = asset.depth_u16.shape
    if kind in ("png16", "exr"):
        info = image_info(path)
        read_image(path)
        if (info.width, info.height) != (w, h):
            raise ValueError(f"is {info.width}x{info.height}, the depth map is {w}x{h}")
        if kind == "png16" and info.bits != 16:
            raise ValueError(f"is {info.bits}-bit, not 16")
        return f"{info.width}x{info.height} {info.channels} ch {'float' if kind == 'exr' else '16-bit'}"
    if kind == "ktx2":
        with open(path, "rb") as f:
            k = ktx2.parse(f.read())
        if k.vk_format != ktx2.VK_FORMAT_R16_UNORM or (k.width, k.height) != (w, h):
            raise ValueError(f"vkFormat {k.vk_format}, {k.width}x{k.height}")
        if not np.array_equal(k.level_u16(0), asset.depth_u16):
            raise ValueError("level 0 differs from depth.png")
        return f"R16_UNORM {k.width}x{k.height}, {len(k.levels)} levels, level 0 = depth.png"
    if kind == "glb":
        from pipeline.asset.gltf import read_glb

        prims = read_glb(path)
        return f"{sum(len(p.faces) for p in prims)} triangles"
    if kind == "python":
        with open(path, encoding="utf-8") as f:
            compile(f.read(), path, "exec")
        return "compiles"
    if kind == "json":
        with open(path, encoding="utf-8") as f:
            json.load(f)
        return "parses"
    if kind == "html":
        with open(path, encoding="utf-8") as f:
            text = f.read()
        data = re.search(r'<script type="application/json" id="parallax-data">(.*?)</script>', text, re.S)
        if not data:
            raise ValueError("has no page data")
        doc = json.loads(data.group(1))
        imports = re.search(r'<script type="importmap">(.*?)</script>', text, re.S)
        modules = json.loads(imports.group(1))["imports"] if imports else {}
        if not all(modules.get(k, "").startswith("data:text/javascript;base64,") for k in ("three", "three/core")):
            raise ValueError("has no inlined three.js")
        return f"{len(text) / 1e6:.1f} MB, three.js {doc.get('three_version')}, {len(doc['techniques'])} techniques"
    with open(path, encoding="utf-8") as f:
        text = f.read()
    if kind == "rust" and text.count("{") != text.count("}"):
        raise ValueError("unbalanced braces")
    if kind == "tres" and not text.startswith("[gd_resource"):
        raise ValueError("is not a Godot text resource")
    if kind == "yaml" and not text.startswith(("%YAML", "fileFormatVersion")):
        raise ValueError("is not Unity YAML")
    return f"{len(text.splitlines())} lines"


def _value(pattern, text):
    m = re.search(pattern, text, re.M)
    return float(m.group(1)) if m else None


def _check_settings(asset: AssetSource, engine: str, folder: str, files: dict) -> list:
    """(label, ok, detail) for the engine's converted scales as written in its files."""
    name, s = asset.name, asset.height_scale_uv

    def read(file):
        with open(os.path.join(folder, file), encoding="utf-8") as f:
            return f.read()

    out = []
    if engine == "godot":
        text = read(f"{name}.tres")
        got, want = _value(r"^heightmap_scale = ([-0-9.e]+)", text), godot.heightmap_scale(s)
        out.append(("heightmap_scale", _close(got, want, 1e-5), f"{got} (= 100 x {s:.6g})"))
        refs = re.findall(r'path="res://[^/]+/([^"]+)"', text)
        out.append(("ext_resource paths", all(r in files for r in refs) and len(refs) == 2, ", ".join(refs)))
        out.append(("heightmap_flip_texture", "heightmap_flip_texture = true" in text, "depth map: white = deep"))
    elif engine == "unity":
        got = _value(r"^    - _Parallax: ([-0-9.e]+)", read(f"{name}.mat"))
        want = float(np.clip(unity.parallax_amplitude(s), unity.PARALLAX_MIN, unity.PARALLAX_MAX))
        out.append(("_Parallax", _close(got, want, 1e-5), f"{got} (= 1.42 x {s:.6g}, clamped to 0.005 .. 0.08)"))
        settings = json.loads(read(f"{name}_unity.json"))
        cm = settings["hdrp"]["_HeightPoMAmplitude"]
        out.append(("_HeightPoMAmplitude", _close(cm, unity.hdrp_amplitude_cm(asset.height_range)), f"{cm:.6g} cm"))
    elif engine == "unreal":
        tree = ast.parse(read(f"{name}_unreal.py"))
        consts = {
            t.id: node.value.value
            for node in tree.body
            if isinstance(node, ast.Assign)
            for t in node.targets
            if isinstance(t, ast.Name) and isinstance(node.value, ast.Constant)
        }
        ratio, plane = consts.get("HEIGHT_RATIO"), consts.get("REFERENCE_PLANE")
        out.append(("HeightRatio", _close(ratio, unreal.height_ratio(s)), f"{ratio}"))
        out.append(("ReferencePlane", _close(plane, unreal.reference_plane(asset.depth_of_zero_height)), f"{plane}"))
        dx = np.asarray(_read_u16(os.path.join(folder, f"{name}_normal_dx.png")))
        flipped = np.array_equal(dx[:, :, 1], 65535 - asset.normal_gl_u16[:, :, 1])
        out.append(("normal green flipped", flipped, "DirectX"))
    elif engine == "bevy":
        got = _value(r"HEIGHT_SCALE_UV: f32 = ([-0-9.e]+);", read(f"{name}_material.rs"))
        out.append(("parallax_depth_scale", _close(got, s, 1e-6), f"{got}"))
    elif engine == "blender":
        tree = ast.parse(read(f"{name}_blender.py"))
        consts = {
            t.id: node.value.value
            for node in tree.body
            if isinstance(node, ast.Assign)
            for t in node.targets
            if isinstance(t, ast.Name) and isinstance(node.value, ast.Constant)
        }
        out.append(
            (
                "Displacement Scale",
                _close(consts.get("DISPLACEMENT_SCALE"), asset.height_range),
                f"{consts.get('DISPLACEMENT_SCALE')} object units",
            )
        )
        midlevel = consts.get("DISPLACEMENT_MIDLEVEL")
        out.append(("Displacement Midlevel", _close(midlevel, 1.0 - asset.depth_of_zero_height), f"{midlevel}"))
    return out


def _read_u16(path):
    from pipeline.asset.images import quantize, read_image

    return quantize(read_image(path), 16)


def verify(asset_folder: str | os.PathLike, exports: Sequence[EngineExport]) -> list:
    """Check every file of each :class:`~pipeline.export.registry.EngineExport`.

    Returns
    -------
    list of Finding
    """
    asset = AssetSource.open(asset_folder)
    findings = []
    for result in exports:
        for file, kind in result.files.items():
            path = os.path.join(result.folder, file)
            if not os.path.isfile(path):
                findings.append(Finding(result.engine, file, kind, False, "missing"))
                continue
            try:
                detail = _check_file(asset, path, kind)
                findings.append(Finding(result.engine, file, kind, True, detail))
            except (ValueError, OSError, SyntaxError, UserError, KeyError) as error:
                findings.append(Finding(result.engine, file, kind, False, str(error).splitlines()[0]))
        try:
            for label, ok, detail in _check_settings(asset, result.engine, result.folder, result.files):
                findings.append(Finding(result.engine, label, "scale", bool(ok), detail))
        except (ValueError, OSError, SyntaxError, KeyError) as error:
            findings.append(Finding(result.engine, "settings", "scale", False, str(error).splitlines()[0]))
        for warning in result.warnings:
            findings.append(Finding(result.engine, "warning", "note", True, warning))
    return findings


def table(findings: Sequence[Finding]) -> str:
    """Plain-text table: engine, file / value, kind, ok, detail."""
    rows = [("engine", "file / value", "kind", "ok", "detail")] + [
        (f.engine, f.file, f.kind, "ok" if f.ok else "FAIL", f.detail) for f in findings
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4] for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 6)
    return "\n".join(lines)
