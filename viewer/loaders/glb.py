"""A bare glTF file as a :class:`~viewer.scene.Scene`: its mesh, normal and base-colour textures; the
depth and scale where the bake put them (the normal texture's alpha, ``material.extras.parallax``).
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from pipeline.errors import UserError
from viewer.loaders.primitives import decode_embedded, embedded_albedo, mesh_from_primitives
from viewer.maps import MapSpec, MaterialMaps, ViewerWarning, normal_from_pixels, read_albedo
from viewer.scene import Scene


def glb_scene(path: str, albedo: str | MapSpec | None = None, height_scale: float | None = None) -> Scene:
    """A glTF file on its own: its mesh, ``normalTexture`` and ``baseColorTexture``.

    A GLB beside an ``asset.json`` is read as that asset. A bare GLB of ours (or one that glTF tools
    rewrote) carries its depth in the normal texture's alpha and its scale in
    ``material.extras.parallax`` (:mod:`pipeline.asset.parallax_extras`): every technique then
    renders as from the asset folder. Any other GLB with a normal map renders too, but has no depth:
    the parallax techniques fall back to plain normal mapping (a :class:`ViewerWarning` says so);
    green is then taken as 'gl', as glTF defines it.
    """
    from pipeline.asset.gltf import read_glb
    from pipeline.asset.manifest import MANIFEST_NAME
    from pipeline.asset.parallax_extras import parallax_extras
    from viewer.loaders.asset import asset_scene

    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isfile(os.path.join(folder, MANIFEST_NAME)):
        return asset_scene(folder, albedo=albedo, height_scale=height_scale)
    primitives = read_glb(path)
    mesh = mesh_from_primitives(primitives, path)
    normal_bytes = next((p.textures["normalTexture"] for p in primitives if "normalTexture" in p.textures), None)
    base_bytes = next((p.textures["baseColorTexture"] for p in primitives if "baseColorTexture" in p.textures), None)
    extras = next(
        (
            e
            for e in (parallax_extras(p.material) for p in primitives if "normalTexture" in p.textures)
            if e is not None
        ),
        None,
    )
    where = f"{path}: normalTexture"
    depth, normal = None, None
    if extras is not None:
        pixels = decode_embedded(normal_bytes, where)
        if pixels.shape[2] == 4:
            normal, depth = np.ascontiguousarray(pixels[:, :, :3]), np.clip(pixels[:, :, 3], 0.0, 1.0)
        else:
            warnings.warn(
                f"{path}: extras.parallax says the depth is in the normal texture's alpha, but it "
                f"has {pixels.shape[2]} channels; parallax techniques show normal mapping",
                ViewerWarning,
                stacklevel=3,
            )
            normal = np.ascontiguousarray(pixels[:, :, :3])
        sources = {
            "normal": "glb normalTexture rgb",
            "depth": "glb normalTexture alpha" if depth is not None else "constant",
        }
    else:
        if normal_bytes is not None:
            normal = normal_from_pixels(decode_embedded(normal_bytes, where), where, stacklevel=3)
        sources = {"normal": "glb normalTexture" if normal is not None else "constant", "depth": "constant"}
    if normal is None:
        normal = np.array([[[0.5, 0.5, 1.0]]], np.float32)
    if albedo is not None:
        albedo_px, sources["albedo"] = read_albedo(albedo), str(albedo)
    else:
        albedo_px = embedded_albedo(base_bytes, f"{path}: baseColorTexture")
        sources["albedo"] = "glb baseColorTexture" if base_bytes else "constant"
    name = os.path.splitext(os.path.basename(path))[0]
    if depth is not None:
        scale = extras.height_scale_uv if height_scale is None else float(height_scale)
        if scale is None:
            raise UserError("extras.parallax has no height_scale_uv; pass --height-scale", path)
        maps = MaterialMaps(albedo_px, normal, depth.astype(np.float32), extras.normal_y, sources)
        return Scene(
            name,
            mesh,
            maps,
            float(scale),
            extras.uv_per_object_unit or mesh.uv_per_object_unit(),
            reference_depth=float(extras.depth_of_zero_height or 0.0),
        )
    if extras is None:
        warnings.warn(
            f"{path}: this glTF file has no depth map (no extras.parallax.depthIn); parallax "
            "techniques show normal mapping",
            ViewerWarning,
            stacklevel=3,
        )
    maps = MaterialMaps(albedo_px, normal, np.zeros((1, 1), np.float32), "gl", sources)
    return Scene(name, mesh, maps, 0.0 if height_scale is None else float(height_scale), mesh.uv_per_object_unit())
