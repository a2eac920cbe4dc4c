"""The asset as the checks see it: an :class:`~pipeline.asset.folder.AssetFolder` plus what earlier
checks found broken, with maps read in bands of rows and every problem turned into :class:`NotRun`.

Memory is bounded (docs/CHECKS.md, "Memory"): the checks stream maps band by band
(:meth:`CheckedAsset.bands`, a few MB a band whatever the resolution) and reduce each band to
counts, extremes and sums; only the coverage and miss flags are kept whole, as bool (1 byte a texel).

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1, so
``dv = -drow / H`` and ``du = dcol / W``.
"""

import os
from collections.abc import Iterator
from dataclasses import dataclass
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

BAND_TEXELS = 1 << 20  # texels a band holds: 64 rows at 16384² (a float64 RGB band is 25 MB)

__all__ = [
    "BAND_TEXELS",
    "Band",
    "CheckedAsset",
    "EXPECTED_FORMAT",
    "FILE_KEYS",
    "MANIFEST",
    "NORMAL_MAPS",
    "OPTIONAL_FILE_KEYS",
    "PADDED_MAPS",
    "decode_normals",
]


@dataclass(frozen=True)
class Band:
    """Rows ``r0 <= r < r1`` of some maps, with ``halo`` rows either side where the image has them.

    Attributes
    ----------
    r0, r1 : int
        The band's own rows (bands partition the image).
    w0 : int
        First row of the arrays in ``maps``: ``max(0, r0 - halo)``; they end at ``min(H, r1 + halo)``.
    maps : tuple of (rows, W, C) float32
        One per key asked for, as :meth:`CheckedAsset.map` decodes it.
    """

    r0: int
    r1: int
    w0: int
    maps: tuple

    @property
    def core(self) -> slice:
        """Rows of the window arrays that are the band's own."""
        return slice(self.r0 - self.w0, self.r1 - self.w0)

    @property
    def w1(self) -> int:
        """One past the window's last row."""
        return self.w0 + len(self.maps[0])


def decode_normals(pixels: np.ndarray, normal_y: str) -> np.ndarray:
    """Encoded normal-map texels ``(..., 3)`` float32 in [0, 1] -> tangent-space normals ``(..., 3)``
    float64 with +y = +bitangent (+v): n = 2 rgb - 1, green flipped back for ``dx`` maps."""
    n = pixels.astype(np.float64) * 2.0 - 1.0
    if normal_y == "dx":
        n[..., 1] *= -1.0
    return n


class CheckedAsset:
    """A baked asset folder under check: manifest once accepted, maps decoded on first use.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder ``parallax bake --out`` wrote.
    band_rows : int, optional
        Rows per band when maps are streamed (default: :data:`BAND_TEXELS` / width). Results do
        not depend on it (tests compare a tiny band with the default).

    Attributes
    ----------
    folder : pathlib.Path
    source : AssetFolder or None
        The opened folder (None until ``check_manifest`` accepted its manifest).
    broken : dict
        file key -> reason, for files an earlier check found unusable.
    """

    def __init__(self, folder: Union[str, os.PathLike], band_rows: Optional[int] = None) -> None:
        self.folder = Path(folder)
        self.source: Optional[AssetFolder] = None
        self.broken: dict[str, str] = {}
        self._band_rows = band_rows
        self._flags: dict[str, np.ndarray] = {}
        self._glb: Optional[GlbContainer] = None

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

    def unusable(self, key: str) -> NotRun:
        """The NotRun that says file ``key`` is broken (``key`` must be in ``broken``)."""
        return NotRun(f"{self.file_name(key)} is unusable: {self.broken[key]}")

    @property
    def band_rows(self) -> int:
        """Rows per streamed band (at least 1)."""
        if self._band_rows is not None:
            return max(1, int(self._band_rows))
        return max(1, BAND_TEXELS // max(self.resolution[0], 1))

    def _broke(self, key, exc):
        self.broken[key] = one_line(exc.message)
        return self.unusable(key)

    def map(self, key: str) -> np.ndarray:
        """Decoded map ``key`` whole, as ``(H, W, C)`` float32 (PNG scaled to [0, 1]); raises NotRun.

        Not cached, and 4 to 16 bytes a texel: the checks use :meth:`bands` instead.
        """
        if key in self.broken:
            raise self.unusable(key)
        self.need_manifest()
        try:
            return self.source.read_map(key)
        except UserError as exc:
            raise self._broke(key, exc) from None

    def bands(self, *keys: str, halo: int = 0, band_rows: Optional[int] = None) -> Iterator[Band]:
        """Maps ``keys`` decoded together, band by band from the top (memory: one band of each).

        Parameters
        ----------
        *keys : str
            File keys of maps.
        halo : int
            Rows of context above and below each band (clipped at the image's edges).
        band_rows : int, optional
            Rows per band (default :attr:`band_rows`).

        Yields
        ------
        Band

        Raises
        ------
        NotRun
            A map is broken, or does not decode at some band (it is then marked broken).
        """
        step = band_rows or self.band_rows
        height = self.resolution[1]
        readers = []
        try:
            for key in keys:
                if key in self.broken:
                    raise self.unusable(key)
                self.need_manifest()
                try:
                    readers.append(self.source.read_map_rows(key, step))
                except UserError as exc:
                    raise self._broke(key, exc) from None
            buffers: list = [None] * len(keys)
            start = filled = 0  # the buffers hold rows start <= r < filled
            for r0 in range(0, height, step):
                r1 = min(height, r0 + step)
                want = min(height, r1 + halo)
                while filled < want:
                    blocks = []
                    for key, reader in zip(keys, readers):
                        try:
                            blocks.append(next(reader)[1])
                        except UserError as exc:
                            raise self._broke(key, exc) from None
                    buffers = [b if a is None else np.concatenate([a, b]) for a, b in zip(buffers, blocks)]
                    filled += len(blocks[0])
                w0 = max(0, r0 - halo)
                yield Band(r0, r1, w0, tuple(b[w0 - start : want - start] for b in buffers))
                keep = max(0, r1 - halo)
                buffers = [b[keep - start :] for b in buffers]
                start = keep
        finally:
            for reader in readers:
                reader.close()

    def _flag(self, key):
        """(H, W) bool: ``key``'s single channel > 0.5, streamed once and kept."""
        if key not in self._flags:
            w, h = self.resolution
            flag = np.empty((h, w), bool)
            for band in self.bands(key):
                np.greater(band.maps[0][:, :, 0], 0.5, out=flag[band.r0 : band.r1])
            self._flags[key] = flag
        return self._flags[key]

    def covered(self) -> np.ndarray:
        """(H, W) bool: texels covered by a low-poly triangle (``mask.png`` > 0.5); kept."""
        return self._flag("mask")

    def missed(self) -> np.ndarray:
        """(H, W) bool: covered texels whose ray missed (``misses.png`` > 0.5); kept."""
        return self._flag("misses")

    def hit(self, rows: slice = slice(None)) -> np.ndarray:
        """(rows, W) bool: covered texels whose ray hit the high-poly (all rows by default)."""
        return self.covered()[rows] & ~self.missed()[rows]

    def normals(self, key: str) -> np.ndarray:
        """Decoded tangent-space normals ``(H, W, 3)`` float64 with +y = +bitangent (+v), whole
        (:func:`decode_normals`; 24 bytes a texel: the checks decode band by band instead)."""
        return decode_normals(self.map(key), self.normal_y)

    def glb(self) -> "GlbContainer":
        """The parsed GLB (:class:`pipeline.asset.glb.GlbContainer`, tolerant); raises NotRun when unusable."""
        if "mesh" in self.broken:
            raise self.unusable("mesh")
        if self._glb is None:
            from pipeline.check.structure import parse_glb

            path = self.file_path("mesh")
            try:
                data = path.read_bytes()
            except OSError as exc:
                self.broken["mesh"] = exc.strerror or "cannot read"
                raise self.unusable("mesh") from None
            self._glb = parse_glb(data)
        return self._glb
