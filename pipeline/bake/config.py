"""Frozen configuration of a bake. The resolved configuration is written into the manifest."""

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional

from pipeline.conventions import NORMAL_Y
from pipeline.errors import UserError

MAX_RESOLUTION = 16384
DEFAULT_PADDING = 16
LOW_NORMALS = ("auto", "file", "smooth", "minimax")


@dataclass(frozen=True)
class BakeConfig:
    """Everything that decides a bake's output.

    Attributes
    ----------
    high : str
        High-poly mesh path (OBJ, PLY, STL, OFF, glTF/GLB).
    out : str
        Output folder (created; replaced atomically).
    low : str or None
        Low-poly mesh path; None = decimate ``high`` to ``target_faces``.
    target_faces : int
        Face count for decimation when ``low`` is None.
    decimator : {'auto', 'hybrid', 'pymeshlab', 'fast'}
        Decimation backend when ``low`` is None (pipeline.bake.lowpoly): pymeshlab's quadric edge
        collapse, fast-simplification's (much faster on million-face scans), or 'hybrid' (the
        second to an intermediate count, the first from there); 'auto' = 'hybrid' above 100k
        faces, else 'pymeshlab'. The manifest's ``inputs.low`` records what it resolved to.
    resolution : int
        Map width = height, texels (16 .. 16384).
    padding : int or None
        Texels filled beyond every chart edge; None = 16, at most half the resolution.
    front, back : float or None
        Ray distances in object units outside / inside the low surface along its normal.
        None = measured from the meshes (see pipeline.bake.distances.default_distances).
    normal_y : {'gl', 'dx'}
        Green-channel convention of the written normal maps.
    low_normals : {'auto', 'file', 'smooth', 'minimax'}
        Low-poly vertex normals: from the file (auto: when present), else computed over vertices
        welded by position: 'smooth' area-weighted; 'minimax' the direction of least largest angle
        to the faces around each vertex (rays tilt least against their faces at creases:
        docs/BAKING.md).
    unwrap : {'auto', 'keep', 'force'}
        'keep' the low-poly's UVs (error if missing/invalid), 'force' xatlas, 'auto' keep when valid.
    max_chart_area : float or None
        xatlas ChartOptions.max_chart_area as a fraction of the mesh's surface area (0 = uncapped);
        None = chosen by face count (pipeline.bake.unwrap.default_chart_cap).
    uv_quality : {'fast', 'best'}
        xatlas: 3 chartings packed 8 times each, or 6 ('best'); the packing covering most texels kept.
    miss_fallback : {'closest', 'none'}
        A texel whose rays miss the high-poly takes the closest high-poly point ('closest'), or
        stays a miss, filled from its neighbours ('none').
    reject_strays : bool
        Reject hits whose height is far outside their neighbourhood's (another part of the
        high-poly seen through a gap): they become misses, filled from accepted neighbours.
    reference : bool
        Also store the high-poly, decimated to ``reference_faces``, as ``reference.glb``.
    reference_faces : int
        Face budget of ``reference.glb``.
    supersample : int
        N: N x N ray samples per texel, averaged.
    cage : str or None
        Optional cage mesh (same topology as the low-poly): rays start on the cage, end on the low.
    tile : int
        Texel rows processed per tile (bounds memory on large maps).
    cone : bool
        Also bake the relaxed cone step map ``cone.png`` from the depth map (for the viewer's
        ``cone`` technique; about 10 s at 1024² on 2 cores).
    name : str or None
        Asset name (file stem of the GLB); default: the high-poly's stem.
    quiet : bool
        No progress output.
    force : bool
        Allow ``out`` to be a folder that is not a parallax asset: its entries are deleted
        (pipeline/asset/output.py says what is never replaced, even then).
    """

    high: str
    out: str
    low: Optional[str] = None
    target_faces: int = 2000
    decimator: str = "auto"
    resolution: int = 1024
    padding: Optional[int] = None
    front: Optional[float] = None
    back: Optional[float] = None
    normal_y: str = "gl"
    low_normals: str = "auto"
    unwrap: str = "auto"
    max_chart_area: Optional[float] = None
    uv_quality: str = "fast"
    miss_fallback: str = "closest"
    reject_strays: bool = True
    reference: bool = False
    reference_faces: int = 200000
    supersample: int = 1
    cage: Optional[str] = None
    tile: int = 512
    cone: bool = False
    name: Optional[str] = None
    quiet: bool = False
    force: bool = False

    def __post_init__(self):
        if not (16 <= int(self.resolution) <= MAX_RESOLUTION):
            raise UserError(f"resolution {self.resolution} is out of range: use 16 .. {MAX_RESOLUTION} texels")
        if self.padding is None:  # the default shrinks with small maps
            object.__setattr__(self, "padding", min(DEFAULT_PADDING, int(self.resolution) // 2))
        if self.padding < 0 or self.padding > self.resolution // 2:
            raise UserError(
                f"padding {self.padding} is out of range for resolution {self.resolution}: "
                f"use 0 .. {self.resolution // 2} texels (at most half the map)"
            )
        if self.max_chart_area is not None and not (0.0 <= self.max_chart_area <= 1.0):
            raise UserError(
                f"max_chart_area {self.max_chart_area} is out of range: give a fraction of the "
                "surface in (0, 1], or 0 for no cap"
            )
        if self.name is not None:
            from pipeline.asset.output import validate_name

            validate_name(self.name)
        if self.normal_y not in NORMAL_Y:
            raise UserError(f"normal_y must be one of {', '.join(NORMAL_Y)}, not {self.normal_y!r}")
        if self.low_normals not in LOW_NORMALS:
            raise UserError(f"low_normals must be one of {', '.join(LOW_NORMALS)}, not {self.low_normals!r}")
        if self.unwrap not in ("auto", "keep", "force"):
            raise UserError(f"unwrap must be auto, keep or force, not {self.unwrap!r}")
        if self.uv_quality not in ("fast", "best"):
            raise UserError(f"uv_quality must be fast or best, not {self.uv_quality!r}")
        if self.miss_fallback not in ("closest", "none"):
            raise UserError(f"miss_fallback must be closest or none, not {self.miss_fallback!r}")
        if not (1000 <= self.reference_faces <= 5_000_000):
            raise UserError(f"reference_faces {self.reference_faces} is out of range: use 1000 .. 5000000")
        if self.decimator not in ("auto", "hybrid", "pymeshlab", "fast"):
            raise UserError(f"decimator must be auto, hybrid, pymeshlab or fast, not {self.decimator!r}")
        if self.target_faces < 4:
            raise UserError(f"target_faces {self.target_faces} is too small: use at least 4")
        if not (1 <= self.supersample <= 8):
            raise UserError(f"supersample {self.supersample} is out of range: use 1 .. 8")
        for label, value in (("front", self.front), ("back", self.back)):
            if value is not None and not (value >= 0 and value < float("inf")):
                raise UserError(f"--{label} must be a finite distance >= 0, not {value}")
        if self.tile < 16:
            raise UserError(f"tile {self.tile} is too small: use at least 16 rows")

    def replace(self, **changes: Any) -> "BakeConfig":
        """A copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Every field, as the manifest's ``config`` records it."""
        return dataclasses.asdict(self)
