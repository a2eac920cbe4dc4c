"""Unity: URP Lit material (``.mat``), a white-is-high height map, the normal map, and the settings.

URP Lit and the Built-in Standard shader share one parallax (``ParallaxOffset1Step`` /
``UnityCG ParallaxOffset``): ``h = height * A - A / 2``, ``v = normalize(V); v.z += 0.42``,
``uv += h * v.xy / v.z``, with ``A = _Parallax`` in UV units, slider range 0.005 .. 0.08. With
height = 1 - depth the shift is ``-A * (depth - 0.5) * V.xy / (V.z + 0.42)``: its slope in depth
equals ours (``height_scale_uv / V.z``) at normal incidence for ``A = 1.42 * height_scale_uv``
(docs/ENGINES.md). HDRP Lit's pixel displacement marches the height map itself, its amplitude
``_HeightPoMAmplitude`` in centimetres of world space: ``100 * (h_max - h_min)`` for object units
of one metre (glTF's), centred at ``_HeightCenter = 1 - depth_of_zero_height``.

Files: ``<name>_normal.png``, ``<name>_height.png`` (16-bit, the depth map's size, white = high),
their ``.meta`` import settings (normal map type; height linear), ``<name>.mat`` (URP Lit),
``<name>_unity.json`` (URP/Built-in and HDRP values, with any clamping warning) and the GLB.
"""

import hashlib
import json
import os

import numpy as np

from pipeline.export.source import AssetSource, write_png_u16

ENGINE = "unity"
PARALLAX_MIN, PARALLAX_MAX = 0.005, 0.08
VIEW_Z_BIAS = 0.42  # Unity's v.z += 0.42
URP_LIT_GUID = "933532a4fcc9baf4fa0491de14d08ed7"  # Packages/com.unity.render-pipelines.universal/Shaders/Lit.shader


def parallax_amplitude(height_scale_uv: float) -> float:
    """Unity ``_Parallax`` of our depth range, before clamping: equal slope at normal incidence."""
    return (1.0 + VIEW_Z_BIAS) * float(height_scale_uv)


def hdrp_amplitude_cm(height_range_object: float) -> float:
    """HDRP ``_HeightPoMAmplitude`` (cm) of a depth range in object units taken as metres."""
    return 100.0 * float(height_range_object)


def _guid(*parts) -> str:
    return hashlib.md5("\0".join(parts).encode("utf-8")).hexdigest()


def _texture_meta(guid: str, normal_map: bool) -> str:
    # textureType 1 = Normal map, 0 = Default; sRGBTexture 0 = linear data
    return "\n".join(
        [
            "fileFormatVersion: 2",
            f"guid: {guid}",
            "TextureImporter:",
            "  serializedVersion: 12",
            "  mipmaps:",
            "    sRGBTexture: 0",
            "    enableMipMap: 1",
            f"  textureType: {1 if normal_map else 0}",
            "  textureShape: 1",
            "  textureCompression: 0" if not normal_map else "  textureCompression: 1",
            "  alphaUsage: 0",
            "  wrapU: 1",
            "  wrapV: 1",
            "  filterMode: 1",
            "",
        ]
    )


def _mat(name: str, normal_guid: str, height_guid: str, parallax: float) -> str:
    def tex(prop, guid):
        ref = f"{{fileID: 2800000, guid: {guid}, type: 3}}" if guid else "{fileID: 0}"
        return [
            f"    - {prop}:",
            f"        m_Texture: {ref}",
            "        m_Scale: {x: 1, y: 1}",
            "        m_Offset: {x: 0, y: 0}",
        ]

    lines = [
        "%YAML 1.1",
        "%TAG !u! tag:unity3d.com,2011:",
        "--- !u!21 &2100000",
        "Material:",
        "  serializedVersion: 8",
        "  m_ObjectHideFlags: 0",
        "  m_CorrespondingSourceObject: {fileID: 0}",
        "  m_PrefabInstance: {fileID: 0}",
        "  m_PrefabAsset: {fileID: 0}",
        f"  m_Name: {name}",
        f"  m_Shader: {{fileID: 4800000, guid: {URP_LIT_GUID}, type: 3}}",
        "  m_ValidKeywords:",
        "  - _NORMALMAP",
        "  - _PARALLAXMAP",
        "  m_InvalidKeywords: []",
        "  m_LightmapFlags: 4",
        "  m_EnableInstancingVariants: 0",
        "  m_DoubleSidedGI: 0",
        "  m_CustomRenderQueue: -1",
        "  stringTagMap:",
        "    RenderType: Opaque",
        "  disabledShaderPasses: []",
        "  m_SavedProperties:",
        "    serializedVersion: 3",
        "    m_TexEnvs:",
        *tex("_BaseMap", None),
        *tex("_BumpMap", normal_guid),
        *tex("_ParallaxMap", height_guid),
        "    m_Ints: []",
        "    m_Floats:",
        "    - _BumpScale: 1",
        "    - _Metallic: 0",
        f"    - _Parallax: {parallax:.6g}",
        "    - _Smoothness: 0.4",
        "    - _WorkflowMode: 1",
        "    m_Colors:",
        "    - _BaseColor: {r: 0.8, g: 0.8, b: 0.8, a: 1}",
        "    - _Color: {r: 0.8, g: 0.8, b: 0.8, a: 1}",
        "  m_BuildTextureStacks: []",
        "",
    ]
    return "\n".join(lines)


def write(asset: AssetSource, out: str, *, min_layers: int = 8, max_layers: int = 32) -> dict:
    """Write the Unity files into ``out``; returns ``files``, ``settings`` and ``warnings``."""
    name = asset.name
    normal, height, glb = f"{name}_normal.png", f"{name}_height.png", f"{name}.glb"
    write_png_u16(os.path.join(out, normal), asset.normal_gl_u16)
    write_png_u16(os.path.join(out, height), np.uint16(65535) - asset.depth_u16)
    asset.copy("mesh", os.path.join(out, glb))
    guids = {normal: _guid(name, normal), height: _guid(name, height)}
    for file, is_normal in ((normal, True), (height, False)):
        with open(os.path.join(out, file + ".meta"), "w", encoding="utf-8") as f:
            f.write(_texture_meta(guids[file], is_normal))
    wanted = parallax_amplitude(asset.height_scale_uv)
    parallax = float(np.clip(wanted, PARALLAX_MIN, PARALLAX_MAX))
    warnings = []
    if parallax != wanted:
        warnings.append(
            f"unity _Parallax {wanted:.4g} is outside the engine's range {PARALLAX_MIN} .. "
            f"{PARALLAX_MAX}; clamped to {parallax:g} (the relief looks "
            f"{'shallower' if parallax < wanted else 'deeper'} than baked)"
        )
    with open(os.path.join(out, f"{name}.mat"), "w", encoding="utf-8") as f:
        f.write(_mat(name, guids[normal], guids[height], parallax))
    settings = {
        "urp_builtin": {
            "_BumpMap": normal,
            "_ParallaxMap": height,
            "_Parallax": parallax,
            "_Parallax_unclamped": wanted,
            "keywords": ["_NORMALMAP", "_PARALLAXMAP"],
            "formula": "uv += (h * A - A / 2) * v.xy / (v.z + 0.42), h = 1 - depth",
        },
        "hdrp": {
            "_NormalMap": normal,
            "_HeightMap": height,
            "displacement_mode": "Pixel displacement",
            "_HeightPoMAmplitude": hdrp_amplitude_cm(asset.height_range),
            "_HeightCenter": 1.0 - asset.depth_of_zero_height,
            "_PPDMinSamples": int(min_layers),
            "_PPDMaxSamples": int(max_layers),
            "units": "_HeightPoMAmplitude in centimetres; object units taken as metres (glTF)",
        },
        "source": {
            "height_scale_uv": asset.height_scale_uv,
            "height_range_object": asset.height_range,
            "uv_per_object_unit": asset.height_scale_uv / asset.height_range if asset.height_range else None,
            "depth_of_zero_height": asset.depth_of_zero_height,
        },
        "warnings": warnings,
    }
    with open(os.path.join(out, f"{name}_unity.json"), "w", encoding="utf-8") as f:
        json.dump(settings, f, indent=2, sort_keys=True)
        f.write("\n")
    return {
        "files": {
            normal: "png16",
            height: "png16",
            glb: "glb",
            f"{name}.mat": "yaml",
            f"{name}_unity.json": "json",
            normal + ".meta": "yaml",
            height + ".meta": "yaml",
        },
        "settings": {"_Parallax": parallax, "_HeightPoMAmplitude": settings["hdrp"]["_HeightPoMAmplitude"]},
        "warnings": warnings,
    }
