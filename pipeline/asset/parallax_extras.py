"""Where a GLB keeps its parallax: the depth map and its scale, read from a glTF material.

The bake writes (docs/ASSET_FORMAT.md, docs/ENGINES.md "the GLB"): ``normalTexture`` = the
normal_depth pack (RGB = the tangent-space normal map, A = depth, white = deep) and
``material.extras.parallax`` = ``{"depthIn": "normalTexture.alpha", "height_scale_uv": ...,
"depth_of_zero_height": ..., "normal_y": ..., ...}``. Nothing there is an index into the file's
arrays, so glTF tools that renumber textures or prune unused images (``gltf-transform copy``,
``prune``, ``optimize`` without texture compression) keep it right.

Older files named a second texture by index (``extras.parallax.depthTexture.index``); that is
not read: a tool that renumbers textures makes it point at any texture (measured: after
``gltf-transform copy`` it named the normal map), so such a file is treated as having no depth.
"""

from dataclasses import dataclass
from typing import Optional

DEPTH_IN_NORMAL_ALPHA = "normalTexture.alpha"


@dataclass(frozen=True)
class ParallaxExtras:
    """The parallax settings of one glTF material.

    Attributes
    ----------
    depth_in : str
        ``"normalTexture.alpha"``: the only layout read.
    height_scale_uv : float or None
        Depth range in UV units (uv -= V.xy / V.z * depth * height_scale_uv); None if absent.
    depth_of_zero_height : float or None
        Normalised depth of the low-poly surface (the reference plane), in [0, 1].
    uv_per_object_unit : float or None
    normal_y : {'gl', 'dx'}
    """

    depth_in: str
    height_scale_uv: Optional[float]
    depth_of_zero_height: Optional[float]
    uv_per_object_unit: Optional[float]
    normal_y: str = "gl"


def _number(value):
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def parallax_extras(material: dict) -> Optional[ParallaxExtras]:
    """The parallax settings in a glTF material object, or None when it has none usable.

    Parameters
    ----------
    material : dict
        One entry of the document's ``materials`` (as parsed JSON).
    """
    extras = (material.get("extras") or {}).get("parallax") if isinstance(material, dict) else None
    if not isinstance(extras, dict):
        return None
    normal_y = extras.get("normal_y") if extras.get("normal_y") in ("gl", "dx") else "gl"
    common = dict(
        height_scale_uv=_number(extras.get("height_scale_uv")),
        depth_of_zero_height=_number(extras.get("depth_of_zero_height")),
        uv_per_object_unit=_number(extras.get("uv_per_object_unit")),
        normal_y=normal_y,
    )
    if extras.get("depthIn") != DEPTH_IN_NORMAL_ALPHA or not isinstance(material.get("normalTexture"), dict):
        return None
    return ParallaxExtras(DEPTH_IN_NORMAL_ALPHA, **common)
