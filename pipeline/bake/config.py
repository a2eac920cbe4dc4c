"""Frozen configuration of a bake. The resolved configuration is written into the manifest."""

import dataclasses
from dataclasses import dataclass
from typing import Optional

from pipeline.conventions import NORMAL_Y
from pipeline.errors import UserError

MAX_RESOLUTION = 16384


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
    resolution : int
        Map width = height, texels (16 .. 16384).
    padding : int
        Texels filled beyond every chart edge.
    front, back : float or None
        Ray distances in object units outside / inside the low surface along its normal.
        None = measured from the meshes (see bake.default_distances).
    normal_y : {'gl', 'dx'}
        Green-channel convention of the written normal maps.
    low_normals : {'auto', 'file', 'smooth'}
        Low-poly vertex normals: from the file (auto: when present) or smooth (area-weighted).
    unwrap : {'auto', 'keep', 'force'}
        'keep' the low-poly's UVs (error if missing/invalid), 'force' xatlas, 'auto' keep when valid.
    max_chart_area : float
        xatlas ChartOptions.max_chart_area as a fraction of the mesh's surface area (0 = uncapped).
    supersample : int
        N: N x N ray samples per texel, averaged.
    cage : str or None
        Optional cage mesh (same topology as the low-poly): rays start on the cage, end on the low.
    tile : int
        Texel rows processed per tile (bounds memory on large maps).
    cone : bool
        Also bake the relaxed cone step map ``cone.png`` from the depth map (issue 6's cone
        technique; about 10 s at 1024² on 2 cores).
    name : str or None
        Asset name (file stem of the GLB); default: the high-poly's stem.
    quiet : bool
        No progress output.
    """

    high: str
    out: str
    low: Optional[str] = None
    target_faces: int = 2000
    resolution: int = 1024
    padding: int = 16
    front: Optional[float] = None
    back: Optional[float] = None
    normal_y: str = "gl"
    low_normals: str = "auto"
    unwrap: str = "auto"
    max_chart_area: float = 0.02
    supersample: int = 1
    cage: Optional[str] = None
    tile: int = 512
    cone: bool = False
    name: Optional[str] = None
    quiet: bool = False

    def __post_init__(self):
        if not (16 <= int(self.resolution) <= MAX_RESOLUTION):
            raise UserError(f"resolution {self.resolution} is out of range: use 16 .. {MAX_RESOLUTION} texels")
        if self.padding < 0 or self.padding > self.resolution // 2:
            raise UserError(f"padding {self.padding} is out of range: use 0 .. {self.resolution // 2}")
        if self.normal_y not in NORMAL_Y:
            raise UserError(f"normal_y must be one of {', '.join(NORMAL_Y)}, not {self.normal_y!r}")
        if self.low_normals not in ("auto", "file", "smooth"):
            raise UserError(f"low_normals must be auto, file or smooth, not {self.low_normals!r}")
        if self.unwrap not in ("auto", "keep", "force"):
            raise UserError(f"unwrap must be auto, keep or force, not {self.unwrap!r}")
        if self.target_faces < 4:
            raise UserError(f"target_faces {self.target_faces} is too small: use at least 4")
        if not (1 <= self.supersample <= 8):
            raise UserError(f"supersample {self.supersample} is out of range: use 1 .. 8")
        for label, value in (("front", self.front), ("back", self.back)):
            if value is not None and not (value >= 0 and value < float("inf")):
                raise UserError(f"--{label} must be a finite distance >= 0, not {value}")
        if self.tile < 16:
            raise UserError(f"tile {self.tile} is too small: use at least 16 rows")

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def to_dict(self):
        return dataclasses.asdict(self)
