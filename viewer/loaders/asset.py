"""A baked asset folder as a :class:`~viewer.scene.Scene` (docs/ASSET_FORMAT.md): the GLB's low-poly
mesh, its ``normal.png`` and ``depth.png`` (and ``cone.png`` when listed), the manifest's
``parallax.height_scale_uv`` and green convention.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from pipeline.errors import UserError
from viewer.loaders.primitives import embedded_albedo, mesh_from_primitives
from viewer.maps import MapSpec, MaterialMaps, ViewerWarning, read_albedo, read_grey, read_normal
from viewer.scene import Scene


def asset_scene(
    folder: str | os.PathLike, albedo: str | MapSpec | None = None, height_scale: float | None = None
) -> Scene:
    """A baked asset folder (docs/ASSET_FORMAT.md).

    Parameters
    ----------
    folder : str or os.PathLike
        The folder holding ``asset.json`` (or that file).
    albedo : str or MapSpec, optional
        Colour texture for the asset's UVs (default: the GLB's baseColorTexture, else grey).
    height_scale : float, optional
        Override of ``parallax.height_scale_uv``.
    """
    from pipeline.asset.folder import AssetFolder
    from pipeline.asset.gltf import read_glb

    asset = AssetFolder(folder)  # every path it gives is confined to the folder
    manifest = dict(asset.manifest, _dir=str(asset.folder))  # the shape of pipeline.asset.manifest.load_manifest
    mesh_path = str(asset.file_path("mesh"))
    if not os.path.isfile(mesh_path):
        raise UserError("mesh file listed in asset.json is missing", mesh_path)
    primitives = read_glb(mesh_path)
    mesh = mesh_from_primitives(primitives, mesh_path)

    normal_y = manifest.get("conventions", {}).get("normal_y", "gl")
    normal = read_normal(str(asset.file_path("normal")))
    depth, _ = read_grey(str(asset.file_path("depth")), "depth")
    if depth.shape != normal.shape[:2]:
        from viewer.maps import resample

        warnings.warn(
            f"{folder}: depth {depth.shape[1]}x{depth.shape[0]} and normal "
            f"{normal.shape[1]}x{normal.shape[0]} differ; depth resampled",
            ViewerWarning,
            stacklevel=2,
        )
        depth = resample(depth, normal.shape[:2])
    sources = {"normal": str(asset.file_path("normal")), "depth": str(asset.file_path("depth"))}
    if albedo is not None:
        albedo_px, sources["albedo"] = read_albedo(albedo), str(albedo)
    else:
        base = next((p.textures["baseColorTexture"] for p in primitives if p.textures.get("baseColorTexture")), None)
        albedo_px = embedded_albedo(base, f"{mesh_path}: baseColorTexture")
        sources["albedo"] = "glb baseColorTexture" if base else "constant"
    cone = None
    if "cone" in manifest.get("files", {}):
        from pipeline.asset.cone_png import read_cone_png

        cone_path = str(asset.file_path("cone"))
        if not os.path.isfile(cone_path):
            raise UserError("cone map listed in asset.json is missing", cone_path)
        cone = read_cone_png(cone_path).astype(np.float32)
        sources["cone"] = cone_path
        if cone.shape != depth.shape:  # the depth was resampled above, or the files disagree
            warnings.warn(
                f"{cone_path}: cone map {cone.shape[1]}x{cone.shape[0]} and depth "
                f"{depth.shape[1]}x{depth.shape[0]} differ; the cone map is baked again from "
                "the depth",
                ViewerWarning,
                stacklevel=2,
            )
            cone, sources["cone"] = None, "baked (viewer.conemap)"
    maps = MaterialMaps(albedo_px, normal, np.clip(depth, 0.0, 1.0), normal_y, sources, cone)

    parallax = manifest.get("parallax", {})
    scale = parallax.get("height_scale_uv") if height_scale is None else height_scale
    if scale is None:
        raise UserError("asset.json has no parallax.height_scale_uv; pass --height-scale", folder)
    uv_per_unit = parallax.get("uv_per_object_unit") or mesh.uv_per_object_unit()
    reference_depth = parallax.get("depth_of_zero_height") or 0.0
    return Scene(
        manifest.get("name", asset.folder.name),
        mesh,
        maps,
        float(scale),
        float(uv_per_unit),
        is_plane=False,
        discard_outside=False,
        repeat=False,
        reference_depth=float(reference_depth),
        manifest=manifest,
    )
