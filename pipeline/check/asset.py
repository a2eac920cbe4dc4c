"""The asset as the checks see it: an :class:`~pipeline.asset.folder.AssetFolder` plus what earlier
checks found broken, with maps decoded once and every problem turned into :class:`NotRun`.

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1, so
``dv = -drow / H`` and ``du = dcol / W``.
"""

import os
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Union

import numpy as np

from pipeline.asset.folder import MAP_FORMATS, OPTIONAL_FILE_KEYS, REQUIRED_FILE_KEYS, AssetFolder
from pipeline.asset.manifest import MANIFEST_NAME
from pipeline.check.results import NotRun, one_line
from pipeline.errors import UserError

if TYPE_CHECKING:
    from pipeline.asset.glb import GlbContainer

MANIFEST = MANIFEST_NAME
FILE_KEYS = REQUIRED_FILE_KEYS
EXPECTED_FORMAT = MAP_FORMATS
NORMAL_MAPS = ("normal", "normal_derived")
PADDED_MAPS = ("normal", "normal_derived", "depth", "height", "normal_depth")

__all__ = ["CheckedAsset", "EXPECTED_FORMAT", "FILE_KEYS", "MANIFEST", "NORMAL_MAPS", "OPTIONAL_FILE_KEYS",
           "PADDED_MAPS"]


class CheckedAsset:
    """A baked asset folder under check: manifest once accepted, maps decoded on first use.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder ``parallax bake --out`` wrote.

    Attributes
    ----------
    folder : pathlib.Path
    source : AssetFolder or None
        The opened folder (None until ``check_manifest`` accepted its manifest).
    broken : dict
        file key -> reason, for files an earlier check found unusable.
    """

    def __init__(self, folder: Union[str, os.PathLike]):
        self.folder = Path(folder)
        self.source: Optional[AssetFolder] = None
        self.broken = {}
        self._glb = None

    @property
    def manifest(self) -> Optional[dict]:
        """The accepted manifest, or None."""
        return None if self.source is None else self.source.manifest

    def need_manifest(self) -> dict:
        """The accepted manifest; raises NotRun when ``check_manifest`` refused it."""
        if self.source is None:
            raise NotRun(f"{MANIFEST} could not be used (see 'manifest')")
        return self.source.manifest

    @property
    def resolution(self) -> tuple:
        """``(width, height)`` in texels."""
        self.need_manifest()
        return self.source.resolution

    def map_keys(self) -> tuple:
        """The maps to check: every required one, and the optional ones the manifest lists."""
        listed = self.need_manifest().get("files", {})
        return tuple(k for k in EXPECTED_FORMAT if k not in OPTIONAL_FILE_KEYS or k in listed)

    def file_name(self, key: str) -> str:
        """File ``key`` as the manifest lists it (relative to the folder): for messages."""
        self.need_manifest()
        return self.source.file_name(key)

    def file_path(self, key: str) -> Path:
        """File ``key`` resolved inside the folder; raises NotRun when its path leaves the folder."""
        self.need_manifest()
        try:
            return self.source.file_path(key)
        except UserError as exc:
            self.broken[key] = one_line(exc.message)
            raise NotRun(f"{self.file_name(key)} is unusable: {self.broken[key]}") from None

    @property
    def normal_y(self) -> str:
        """``conventions.normal_y``: 'gl' or 'dx'."""
        return self.need_manifest()["conventions"]["normal_y"]

    def _unusable(self, key):
        return NotRun(f"{self.file_name(key)} is unusable: {self.broken[key]}")

    def map(self, key: str) -> np.ndarray:
        """Decoded map ``key`` as ``(H, W, C)`` float32 (PNG scaled to [0, 1]); raises NotRun."""
        if key in self.broken:
            raise self._unusable(key)
        self.need_manifest()
        try:
            return self.source.read_map(key)
        except UserError as exc:
            self.broken[key] = one_line(exc.message)
            raise self._unusable(key) from None

    def covered(self) -> np.ndarray:
        """(H, W) bool: texels covered by a low-poly triangle (``mask.png`` > 0.5)."""
        return self.map("mask")[:, :, 0] > 0.5

    def missed(self) -> np.ndarray:
        """(H, W) bool: covered texels whose ray missed (``misses.png`` > 0.5)."""
        return self.map("misses")[:, :, 0] > 0.5

    def hit(self) -> np.ndarray:
        """(H, W) bool: covered texels whose ray hit the high-poly."""
        return self.covered() & ~self.missed()

    def normals(self, key: str) -> np.ndarray:
        """Decoded tangent-space normals ``(H, W, 3)`` float64 with +y = +bitangent (+v).

        ``dx`` maps have their green flipped back, so callers see one frame.
        """
        n = self.map(key).astype(np.float64) * 2.0 - 1.0
        if self.normal_y == "dx":
            n[:, :, 1] *= -1.0
        return n

    def glb(self) -> "GlbContainer":
        """The parsed GLB (:class:`pipeline.asset.glb.GlbContainer`, tolerant); raises NotRun when unusable."""
        if "mesh" in self.broken:
            raise self._unusable("mesh")
        if self._glb is None:
            from pipeline.check.structure import parse_glb

            path = self.file_path("mesh")
            try:
                data = path.read_bytes()
            except OSError as exc:
                self.broken["mesh"] = exc.strerror or "cannot read"
                raise self._unusable("mesh") from None
            self._glb = parse_glb(data)
        return self._glb
