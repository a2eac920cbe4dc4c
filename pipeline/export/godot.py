"""Godot 4: a ``StandardMaterial3D`` text resource (``.tres``) with the normal and height maps.

Godot's height map (scene/resources/material.cpp, ``heightmap_*``) reads ``1 - texture.r`` as
depth unless ``heightmap_flip_texture`` is on: we give it our depth map and turn the flip on. Its
shift is ``V.xy * depth * heightmap_scale * 0.01`` (no divide by V.z, in both the one-step and the
deep-parallax paths), so ``heightmap_scale = 100 * height_scale_uv`` makes it equal to ours at
normal incidence; at a view angle theta Godot shifts cos(theta) times ours (docs/ENGINES.md).

Files (``res://<res_dir>/`` = where the folder is copied in the Godot project):
``<name>.tres``, ``<name>_normal.png`` (16-bit, green +Y as Godot expects), ``<name>_depth.exr``
(float, because Godot's PNG loader keeps 8 bits per channel), the GLB, and ``.import`` files that
import the normal map as a normal map and both maps losslessly with mipmaps.
"""

import os

from pipeline.export.source import AssetSource, write_png_u16

ENGINE = "godot"
SCALE_FACTOR = 100.0  # Godot multiplies heightmap_scale by 0.01


def heightmap_scale(height_scale_uv: float) -> float:
    """Godot ``heightmap_scale`` of our UV-unit depth range (equal shift at normal incidence)."""
    return SCALE_FACTOR * float(height_scale_uv)


def _import_file(res_path: str, normal_map: bool) -> str:
    # compress/mode 0 = lossless; normal_map 1 = enable (RGTC/BC5-style decode, +Y as authored)
    return "\n".join(
        [
            "[remap]",
            "",
            'importer="texture"',
            'type="CompressedTexture2D"',
            "",
            "[deps]",
            "",
            f'source_file="{res_path}"',
            "",
            "[params]",
            "",
            "compress/mode=0",
            "compress/high_quality=false",
            "compress/lossy_quality=0.7",
            "compress/hdr_compression=1",
            f"compress/normal_map={1 if normal_map else 2}",
            "compress/channel_pack=0",
            "mipmaps/generate=true",
            "mipmaps/limit=-1",
            "roughness/mode=0",
            'roughness/src_normal=""',
            "process/fix_alpha_border=true",
            "process/premult_alpha=false",
            "process/normal_map_invert_y=false",
            "process/hdr_as_srgb=false",
            "process/hdr_clamp_exposure=false",
            "process/size_limit=0",
            "detect_3d/compress_to=0",
            "",
        ]
    )


def write(asset: AssetSource, out: str, *, min_layers: int = 8, max_layers: int = 32) -> dict:
    """Write the Godot files into ``out``.

    Returns
    -------
    dict
        ``files`` (name -> kind) and ``settings`` (the material values written).
    """
    from pipeline.asset.images import write_exr

    name = asset.name
    res_dir = f"res://{name}"
    normal, depth, glb = f"{name}_normal.png", f"{name}_depth.exr", f"{name}.glb"
    write_png_u16(os.path.join(out, normal), asset.normal_gl_u16)
    write_exr(os.path.join(out, depth), asset.depth_u16.astype("float32") / 65535.0)
    asset.copy("mesh", os.path.join(out, glb))
    for file, is_normal in ((normal, True), (depth, False)):
        with open(os.path.join(out, file + ".import"), "w", encoding="utf-8") as f:
            f.write(_import_file(f"{res_dir}/{file}", is_normal))
    settings = {
        "heightmap_scale": heightmap_scale(asset.height_scale_uv),
        "heightmap_flip_texture": True,
        "heightmap_deep_parallax": True,
        "heightmap_min_layers": int(min_layers),
        "heightmap_max_layers": int(max_layers),
    }
    lines = [
        '[gd_resource type="StandardMaterial3D" load_steps=3 format=3]',
        "",
        f'[ext_resource type="Texture2D" path="{res_dir}/{normal}" id="1_normal"]',
        f'[ext_resource type="Texture2D" path="{res_dir}/{depth}" id="2_depth"]',
        "",
        "[resource]",
        f'resource_name = "{name}"',
        "albedo_color = Color(0.8, 0.8, 0.8, 1)",
        "roughness = 0.6",
        "normal_enabled = true",
        "normal_scale = 1.0",
        'normal_texture = ExtResource("1_normal")',
        "heightmap_enabled = true",
        f"heightmap_scale = {settings['heightmap_scale']:.6g}",
        "heightmap_deep_parallax = true",
        f"heightmap_min_layers = {settings['heightmap_min_layers']}",
        f"heightmap_max_layers = {settings['heightmap_max_layers']}",
        "heightmap_flip_tangent = false",
        "heightmap_flip_binormal = false",
        "heightmap_flip_texture = true",
        'heightmap_texture = ExtResource("2_depth")',
        "",
    ]
    with open(os.path.join(out, f"{name}.tres"), "w", encoding="utf-8") as f:
        f.write("\n".join(lines))
    return {
        "files": {
            f"{name}.tres": "tres",
            normal: "png16",
            depth: "exr",
            glb: "glb",
            normal + ".import": "text",
            depth + ".import": "text",
        },
        "settings": settings,
    }
