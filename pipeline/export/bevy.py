"""Bevy: the depth map as KTX2 ``R16_UNORM``, the normal map, and the ``StandardMaterial`` in Rust.

Bevy's parallax (crates/bevy_pbr/src/render/parallax_mapping.wgsl) reads ``depth_map`` with our
convention (white = deep) and ``parallax_depth_scale`` with our meaning (the depth range in UV
units, the shift divided by the view z): the numbers pass through unchanged. Its PNG loader turns
a 16-bit grey PNG into ``R16Uint``, which a float ``depth_map`` cannot sample, hence the KTX2
(:mod:`pipeline.export.ktx2`; needs Bevy's ``ktx2`` feature, and ``R16Unorm`` needs wgpu's
``TEXTURE_FORMAT_16BIT_NORM``, which native Vulkan / Metal / DX12 adapters have). The normal map
stays a 16-bit RGB PNG (Bevy loads it as ``Rgba16Unorm``; green +Y, Bevy's convention, linear:
``is_srgb = false`` in the snippet's loader settings).
"""

import os

from pipeline.export import ktx2
from pipeline.export.source import AssetSource, write_png_u16

ENGINE = "bevy"

SNIPPET = """// Written by `parallax export --engine bevy`: the material of {name} (docs/ENGINES.md).
// Cargo: bevy = {{ version = "0.16", features = ["ktx2"] }} (KTX2 loading); the mesh needs tangents
// (the GLB has them: load it with GltfLoaderSettings {{ load_materials: empty, .. }} or replace
// its material with this one).
use bevy::image::ImageLoaderSettings;
use bevy::pbr::{{ParallaxMappingMethod, StandardMaterial}};
use bevy::prelude::*;

pub const HEIGHT_SCALE_UV: f32 = {scale!r};
pub const MAX_LAYERS: f32 = {max_layers:.1f};
pub const RELIEF_STEPS: u32 = {refine};

pub fn {ident}_material(asset_server: &AssetServer) -> StandardMaterial {{
    StandardMaterial {{
        base_color: Color::srgb(0.8, 0.8, 0.8),
        perceptual_roughness: 0.6,
        normal_map_texture: Some(asset_server.load_with_settings(
            "{normal}",
            |settings: &mut ImageLoaderSettings| settings.is_srgb = false,
        )),
        depth_map: Some(asset_server.load("{depth}")),
        parallax_depth_scale: HEIGHT_SCALE_UV,
        parallax_mapping_method: ParallaxMappingMethod::Relief {{ max_steps: RELIEF_STEPS }},
        max_parallax_layer_count: MAX_LAYERS,
        ..default()
    }}
}}
"""


def write(asset: AssetSource, out: str, *, min_layers: int = 8, max_layers: int = 32, refine_steps: int = 5) -> dict:
    """Write the Bevy files into ``out``; returns ``files`` and ``settings``."""
    name = asset.name
    normal, depth, glb, rust = f"{name}_normal.png", f"{name}_depth.ktx2", f"{name}.glb", f"{name}_material.rs"
    write_png_u16(os.path.join(out, normal), asset.normal_gl_u16)
    with open(os.path.join(out, depth), "wb") as f:
        f.write(ktx2.encode_r16_unorm(asset.depth_u16))
    asset.copy("mesh", os.path.join(out, glb))
    ident = "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_") or "asset"
    if ident[0].isdigit():
        ident = "asset_" + ident
    settings = {
        "parallax_depth_scale": asset.height_scale_uv,
        "max_parallax_layer_count": float(max_layers),
        "parallax_mapping_method": f"Relief {{ max_steps: {int(refine_steps)} }}",
    }
    with open(os.path.join(out, rust), "w", encoding="utf-8") as f:
        f.write(
            SNIPPET.format(
                name=name,
                ident=ident,
                scale=asset.height_scale_uv,
                max_layers=float(max_layers),
                refine=int(refine_steps),
                normal=normal,
                depth=depth,
            )
        )
    return {"files": {normal: "png16", depth: "ktx2", glb: "glb", rust: "rust"}, "settings": settings}
