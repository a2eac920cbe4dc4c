"""Conventions shared by the bake, the manifest, the checks and the shaders.

See ``docs/CONVENTIONS.md`` for the prose. Everything here is recorded in each manifest.
"""

from __future__ import annotations

from typing import Any

SCHEMA = "parallax-asset"
SCHEMA_VERSION = 1

CONVENTIONS = {
    "uv_origin": "bottom-left (OpenGL): v grows upwards; glTF files store 1 - v",
    "image_rows": "row 0 is the top of the image (v = 1); texel (r, c) centre at "
    "u = (c + 0.5) / W, v = 1 - (r + 0.5) / H",
    "height": "signed distance along the low-poly's smooth normal, object units, + outward",
    "depth": "depth = (height_max - height) / (height_max - height_min); white (1) = deep",
    "normal_space": "tangent (MikkTSpace frame)",
    "normal_encoding": "rgb = n * 0.5 + 0.5",
    "tangent_w": "bitangent = w * cross(N, T); w = +1 or -1; bitangent points along +v",
    "color_space": "linear (all baked maps)",
    "parallax_offset": "uv -= V.xy / V.z * depth * height_scale_uv (tangent space, V towards eye)",
}

NORMAL_Y = ("gl", "dx")
NORMAL_Y_MEANING = {
    "gl": "green = +Y = +bitangent (+v, up in the image): OpenGL, glTF, Blender",
    "dx": "green = -Y (flipped): DirectX, Unreal",
}

# file keys in the manifest -> file names in the asset folder
MAP_FILES = {
    "normal": "normal.png",
    "normal_derived": "normal_derived.png",
    "depth": "depth.png",
    "height": "height.exr",
    "normal_depth": "normal_depth.png",
    "mask": "mask.png",
    "misses": "misses.png",
    "cone": "cone.png",  # only with --cone
}


def conventions(normal_y: str = "gl") -> dict[str, Any]:
    """The conventions block of a manifest for the given green-channel convention.

    Parameters
    ----------
    normal_y : {'gl', 'dx'}

    Returns
    -------
    dict
    """
    if normal_y not in NORMAL_Y:
        raise ValueError(f"normal_y must be one of {NORMAL_Y}, not {normal_y!r}")
    out = dict(CONVENTIONS)
    out["normal_y"] = normal_y
    out["normal_y_meaning"] = NORMAL_Y_MEANING[normal_y]
    return out
