"""The asset folder an engine export reads: manifest, maps and the parallax numbers in one object.

Conventions (docs/CONVENTIONS.md): depth white = deep, in [0, 1]; the shader shift is
``uv -= V.xy / V.z * depth * height_scale_uv``; normal maps linear, rgb = n * 0.5 + 0.5, green per
``normal_y``; arrays keep the file row order (row 0 = top = v 1).
"""

import os
import shutil
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pipeline.errors import UserError


@dataclass(frozen=True)
class AssetSource:
    """A baked asset folder, loaded lazily.

    Attributes
    ----------
    manifest : dict
        ``asset.json`` with ``_dir`` (the absolute folder).
    """

    manifest: dict

    @classmethod
    def open(cls, folder: str | os.PathLike) -> "AssetSource":
        """Load and check ``folder`` (an asset folder or its ``asset.json``).

        Raises
        ------
        UserError
            Not an asset folder, or a file the exports need (mesh, normal, depth, normal_depth)
            is missing or not listed.
        """
        from pipeline.asset.manifest import asset_file, load_manifest

        if not os.path.exists(folder):
            raise UserError("no such asset folder", folder)
        manifest = load_manifest(folder)
        for key in ("mesh", "normal", "depth", "normal_depth"):
            path = asset_file(manifest, key)
            if not os.path.isfile(path):
                raise UserError(f"{key} file listed in asset.json is missing", path)
        parallax = manifest.get("parallax") or {}
        scale = parallax.get("height_scale_uv")
        if not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale < 0:
            raise UserError("asset.json has no valid parallax.height_scale_uv", manifest["_dir"])
        return cls(manifest)

    # --- numbers ------------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return str(self.manifest.get("name") or os.path.basename(self.folder))

    @property
    def folder(self) -> str:
        return self.manifest["_dir"]

    @property
    def height_scale_uv(self) -> float:
        """Depth range in UV units."""
        return float(self.manifest["parallax"]["height_scale_uv"])

    @property
    def depth_of_zero_height(self) -> float:
        """Normalised depth of the low-poly surface, [0, 1] (0 when the manifest has none)."""
        return float(self.manifest["parallax"].get("depth_of_zero_height") or 0.0)

    @property
    def height_range(self) -> float:
        """h_max - h_min, object units (glTF: metres)."""
        h = self.manifest.get("height") or {}
        if "min" in h and "max" in h:
            return float(h["max"]) - float(h["min"])
        uvpu = self.manifest["parallax"].get("uv_per_object_unit") or 1.0
        return self.height_scale_uv / float(uvpu)

    @property
    def normal_y(self) -> str:
        return (self.manifest.get("conventions") or {}).get("normal_y", "gl")

    def path(self, key: str) -> str:
        """Absolute path of ``files[key]``."""
        from pipeline.asset.manifest import asset_file

        return asset_file(self.manifest, key)

    # --- maps ---------------------------------------------------------------------------------------
    @cached_property
    def depth_u16(self) -> np.ndarray:
        """(h, w) uint16: ``depth.png`` exactly (white = deep), row 0 = top."""
        from pipeline.asset.images import quantize, read_image

        return quantize(read_image(self.path("depth"))[:, :, 0], 16)

    @cached_property
    def normal_gl_u16(self) -> np.ndarray:
        """(h, w, 3) uint16: ``normal.png`` with green +Y (OpenGL), whatever the asset's convention."""
        from pipeline.asset.images import quantize, read_image

        rgb = quantize(read_image(self.path("normal"))[:, :, :3], 16)
        if self.normal_y == "dx":
            rgb[:, :, 1] = 65535 - rgb[:, :, 1]
        return rgb

    def normal_dx_u16(self) -> np.ndarray:
        """(h, w, 3) uint16: the normal map with green flipped (DirectX / Unreal)."""
        rgb = self.normal_gl_u16.copy()
        rgb[:, :, 1] = 65535 - rgb[:, :, 1]
        return rgb

    def copy(self, key: str, dest: str) -> str:
        """Copy ``files[key]`` to ``dest`` byte for byte."""
        shutil.copyfile(self.path(key), dest)
        return dest


def write_png_u16(path: str | os.PathLike, pixels: np.ndarray) -> str:
    """Write uint16 pixels (row 0 = top) as a 16-bit PNG, exactly."""
    from pipeline.asset.images import write_png

    return write_png(path, np.asarray(pixels, np.float32) / np.float32(65535.0), bits=16)
