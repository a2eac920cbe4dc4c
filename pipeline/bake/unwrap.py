"""UV unwrapping backend (xatlas) and UV validation.

How the atlas is made (the measurements are in docs/BAKING.md, section 2):

* The mesh is scaled to ``NORMAL_AREA`` units² of surface before xatlas sees it, so its charts and
  their packing do not depend on the mesh's units (xatlas' own scale estimate saturated on the scans
  in metres: the bunny packed into 354² of 1024², spot at 1/100 scale covered 0.10).
* xatlas places each chart at the best of 4096 random positions, so one packing's covered fraction
  is a lottery: packings of the same charts at scales 2-3 % apart differ by up to 0.05, and which
  chart options win changes from mesh to mesh. Each *charting* (:class:`Charting`) is computed
  once, by its first packing, and its charts are packed again as a UV mesh (``Atlas.add_uv_mesh``:
  no chart computation, 0.03-0.1 s a packing against 0.05-0.25 s for the charts) at the ``FILLS``;
  the packing with the largest UV area is kept. 'fast' (the default) packs the
  ``FAST_CHARTINGS`` 8 times each, 'best' all ``CHARTINGS``.
* The gap between charts is what the map needs, no more: xatlas dilates each chart's conservative
  raster by its ``padding`` and places charts where their dilated rasters do not overlap, so two
  charts stay at least ``2 padding`` packing texels apart (xatlas' ``bilinear`` margin, another
  texel around each chart, is off: the bake's edge padding fills the gap). A packing whose side
  would bring that below ``pack_padding`` texels of the map is discarded. The default
  ``max(2, resolution // 512)`` keeps bilinear reads clean at mip 0 (2 texels: every texel within
  one texel of a chart is nearer to it than to any other, so the bake's padding filled it from
  that chart) and at 2048² also at mip 1 (4). Measured before: 11-14 texels at 2048², now 6-8.
* Charts are uncapped on meshes of up to ``UNCAPPED_FACES`` faces (fewer, larger charts: covered
  texels 0.60 instead of 0.46 on the teapot) and capped at ``AUTO_CHART_CAP`` of the surface above
  (xatlas takes 97 s uncapped on 100k faces), where one charting is packed twice.

Covered texels at 2048², default options, meshes decimated to 2000 and 3000 faces: the scans
(bunny, Stanford bunny, igea) 0.618-0.638 (0.537-0.608 before), teapot, spot, fandisk and the bumpy
cube 0.624-0.684, suzanne 0.658, spot's cage 0.662; 0.8-1.9 s of CPU (0.1-1.4 s before).
"""

import time
from dataclasses import asdict, dataclass, fields, replace
from typing import NamedTuple

import numpy as np

from pipeline.errors import UserError

PACK_RESOLUTION = 1024  # largest side xatlas packs on; its UVs are normalised to any map size
UNCAPPED_FACES = 20000  # above this face count charts are capped (auto cap) to keep xatlas fast
AUTO_CHART_CAP = 0.02  # the cap then, a fraction of the surface area
NORMAL_AREA = 16.0  # surface area (units²) the mesh is scaled to before unwrapping
FIRST_FILL = 0.72  # the charting's own packing: texels_per_unit = this * max_side / sqrt(NORMAL_AREA)
# the further packings of each charting, (fill, rotate_to_axis): the side they aim at over
# max_side (the scale comes from the last packing's side), the charts rotated to their hull's
# axis or kept as the last packing placed them
FILLS = tuple((fill, rotate) for rotate in (True, False) for fill in (0.99, 0.97, 0.95, 0.93))[:-1]
LARGE_FILLS = FILLS[:1]  # above UNCAPPED_FACES: one charting, packed twice
FILL_RETRIES = 4  # while none of a charting's packings kept the gap, this many more, each smaller
FILL_SHRINK = 0.93
SCORE_RESOLUTION = 1024  # covered texels are counted on a map of at most this size (the bake
# counts them again at its own resolution: stats.coverage)


@dataclass(frozen=True)
class Charting:
    """The chart options of one xatlas candidate (``xatlas.ChartOptions`` fields; defaults are xatlas').

    Larger ``max_cost`` grows charts further; ``normal_deviation_weight`` penalises curvature
    inside a chart; ``max_iterations`` relaxes the chart borders longer.
    """

    max_cost: float = 2.0
    normal_deviation_weight: float = 2.0
    roundness_weight: float = 0.01
    straightness_weight: float = 6.0
    max_iterations: int = 1

    def changes(self) -> dict:
        """The options that differ from xatlas' defaults (what the manifest records)."""
        default = Charting()
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)
        }


# chartings packed by 'fast' and by 'best': the three with the best least and mean coverage
# over 16 meshes, of 13 measured (docs/BAKING.md), then three more
FAST_CHARTINGS = (
    Charting(max_cost=1.0, normal_deviation_weight=8.0),
    Charting(max_cost=4.0),
    Charting(roundness_weight=0.1),
)
CHARTINGS = FAST_CHARTINGS + (
    Charting(normal_deviation_weight=0.5),
    Charting(max_cost=1.0),
    Charting(),
)


class _Charts(NamedTuple):
    """One charting's charts as xatlas parametrised them: what a packing packs again."""

    vmap: np.ndarray  # (n',) int64: the input vertex of each chart vertex
    faces: np.ndarray  # (m, 3) uint32, the input's face order
    uvs: np.ndarray  # (n', 2) float32, normalised units of the mesh (charts placed apart)
    area: float  # their total UV area, normalised units²


@dataclass(frozen=True)
class _Packed:
    """One packing on one atlas: UVs in our convention and what it measured."""

    vmap: np.ndarray  # (n'',) int64: the chart vertex of each vertex
    faces: np.ndarray  # (m, 3) int64
    uvs: np.ndarray  # (n', 2) float64, [0, 1], v up, one scale for u and v
    side: int  # texels of the packing's longer side (the UVs' unit)
    size: tuple  # (width, height) texels
    utilization: float  # xatlas' own, on its atlas
    charts: int
    texels_per_unit: float  # on the packing, of the normalised mesh


def uv_valid(uvs: np.ndarray | None, faces: np.ndarray, tol: float = 1e-4) -> tuple[bool, str]:
    """Whether UVs can be baked into: finite, within [0, 1], and not mostly degenerate.

    Parameters
    ----------
    uvs : (n, 2) float or None
    faces : (m, 3) int

    Returns
    -------
    ok : bool
    reason : str
        Why not, or '' when ok.
    """
    if uvs is None:
        return False, "the mesh has no UVs"
    uvs = np.asarray(uvs, dtype=np.float64)
    if not np.isfinite(uvs).all():
        return False, "UVs contain NaN or Inf"
    if uvs.min() < -tol or uvs.max() > 1 + tol:
        return False, f"UVs leave [0, 1] (range {uvs.min():.3g} .. {uvs.max():.3g}): tiled/UDIM UVs are not supported"
    area = 0.5 * np.abs(_signed_areas(uvs, faces))
    degenerate = float((area < 1e-12).mean())
    if degenerate > 0.05:
        return False, f"{degenerate:.0%} of the faces have zero UV area"
    return True, ""


def default_chart_cap(n_faces: int) -> float:
    """The chart area cap (fraction of the surface, 0 = none) used when none is given."""
    return 0.0 if n_faces <= UNCAPPED_FACES else AUTO_CHART_CAP


def covered_fraction(uvs: np.ndarray, faces: np.ndarray, resolution: int) -> float:
    """Fraction of a ``resolution``² map's texel centres that a face covers.

    Parameters
    ----------
    uvs : (n, 2) float
        OpenGL origin, [0, 1].
    faces : (m, 3) int
    resolution : int
    """
    from pipeline.geometry.raster import rasterize

    idx, _, _ = rasterize(np.asarray(uvs, np.float64)[faces], resolution, resolution)
    hit = np.zeros(resolution * resolution, dtype=bool)
    hit[idx] = True
    return float(np.count_nonzero(hit)) / float(resolution * resolution)


def uv_area(uvs: np.ndarray, faces: np.ndarray) -> float:
    """Total UV area of the faces (the unit square = 1): how a packing's candidates are ranked.

    xatlas' charts never overlap, so this is the covered fraction of :func:`covered_fraction` up to
    the raster's rounding along chart borders, without rasterising a map per candidate.

    Parameters
    ----------
    uvs : (n, 2) float
    faces : (m, 3) int
    """
    return float(0.5 * np.abs(_signed_areas(uvs, faces)).sum())


def unwrap(
    positions: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    resolution: int,
    max_chart_area: float | None = None,
    pack_padding: int | None = None,
    quality: str = "fast",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Unwrap a mesh with xatlas.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    normals : (n, 3) float
    resolution : int
        Map size in texels (square).
    max_chart_area : float, optional
        Cap on a chart's surface area as a fraction of the mesh's total (0 = uncapped); default
        :func:`default_chart_cap` of the face count.
    pack_padding : int, optional
        Least texels of the ``resolution``² map between two charts; default
        ``max(2, resolution // 512)``.
    quality : {'fast', 'best'}
        'fast': the ``FAST_CHARTINGS``, 'best': all ``CHARTINGS``, each packed at the ``FILLS``;
        the packing covering most texels is kept.

    Returns
    -------
    vmap : (n',) int64
        For each new vertex, the input vertex it was split from.
    faces : (m, 3) int64
        Same face order and corners as the input.
    uvs : (n', 2) float64
        OpenGL origin (v up) in [0, 1], one scale for u and v (square texels). xatlas may transpose
        a chart to place it, which mirrors it: those faces get tangent w = -1.
    stats : dict
        ``charts``, ``atlas_utilization`` (xatlas' own, on its atlas), ``covered_fraction`` (texel
        centres covered on a map of ``min(resolution, SCORE_RESOLUTION)``), ``atlas_size``,
        ``pack_resolution`` (the longest side packed on), ``pack_padding`` (least texels of the map
        between two charts), ``max_chart_area``, ``uv_quality``, ``charting`` (the winner's chart
        options that differ from xatlas' defaults), ``fill`` (its side over the largest that keeps
        the gap) and ``rotate_to_axis`` (of its packing),
        ``position_scale`` (the mesh was unwrapped scaled by this), ``candidates`` (packings tried),
        ``discarded`` (packings whose gap came out too small), ``unwrap_s``, ``texels_per_unit``
        (of the map, in the mesh's units).
    """
    try:
        import xatlas
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("xatlas is not installed: pip install xatlas") from exc
    if quality not in ("fast", "best"):
        raise ValueError(f"quality must be 'fast' or 'best', not {quality!r}")
    t0 = time.perf_counter()
    faces_u = np.ascontiguousarray(faces, dtype=np.uint32)
    tri = np.asarray(positions, np.float64)[faces_u]
    total = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    scale = float(np.sqrt(NORMAL_AREA / total)) if np.isfinite(total) and total > 0 else 1.0
    positions = np.ascontiguousarray(np.asarray(positions, np.float64) * scale, dtype=np.float32)
    normals = np.ascontiguousarray(normals, dtype=np.float32)
    cap = default_chart_cap(len(faces_u)) if max_chart_area is None else float(max_chart_area)
    gap = int(pack_padding if pack_padding is not None else max(2, resolution // 512))
    # xatlas keeps two charts 2 * padding packing texels apart; normalised by a side of up to
    # max_side that is >= gap texels of the map
    pack_res = min(int(resolution), PACK_RESOLUTION)
    padding = max(1, int(round(gap * pack_res / (2.0 * resolution))))
    max_side = int(2 * padding * resolution // max(gap, 1))

    chartings = FAST_CHARTINGS if quality == "fast" else CHARTINGS
    fills = FILLS
    if len(faces_u) > UNCAPPED_FACES:
        chartings, fills = chartings[:1], LARGE_FILLS
    # then smaller ones while none of a charting's packings kept the gap
    retries = tuple((fills[-1][0] * FILL_SHRINK ** (i + 1), True) for i in range(FILL_RETRIES))
    best, tried, discarded = None, 0, 0
    for charting in chartings:
        options = _PackOptions(padding, FIRST_FILL * max_side / np.sqrt(NORMAL_AREA))
        packed, charts = _pack_mesh(xatlas, positions, faces_u, normals, charting, cap * NORMAL_AREA, options)
        kept = 0
        for i, ticket in enumerate(((None, True),) + fills + retries):
            if i > len(fills) and kept:
                break
            if i:
                # the side grows with the scale: aim at fill * max_side from the last packing's
                fill, rotate = ticket
                tpu = options.texels_per_unit * fill * max_side / packed.side
                options = _PackOptions(padding, tpu, rotate)
                packed = _pack_charts(xatlas, charts, options)
            tried += 1
            if packed.side > max_side:
                discarded += 1
                continue
            kept += 1
            score = uv_area(packed.uvs, packed.faces)
            if best is None or score > best[0]:
                best = (score, packed, charts, charting, options)
    if best is None:
        raise UserError(f"xatlas could not pack the charts {gap} texels apart on a {resolution}x{resolution} map")
    _, packed, charts, charting, options = best
    vmap = charts.vmap[packed.vmap]
    stats = {
        "charts": packed.charts,
        "atlas_utilization": packed.utilization,
        "covered_fraction": covered_fraction(packed.uvs, packed.faces, min(int(resolution), SCORE_RESOLUTION)),
        "atlas_size": list(packed.size),
        "pack_resolution": int(packed.side),
        "pack_padding": round(2 * padding * resolution / packed.side, 2),
        "max_chart_area": cap,
        "uv_quality": quality,
        "charting": charting.changes(),
        "fill": round(packed.side / max_side, 4),
        "rotate_to_axis": options.rotate_to_axis,
        "position_scale": round(scale, 6),
        "candidates": tried,
        "discarded": discarded,
        "texels_per_unit": packed.texels_per_unit * scale * resolution / packed.side,
        "unwrap_s": round(time.perf_counter() - t0, 4),
    }
    return vmap, packed.faces, packed.uvs, stats


@dataclass(frozen=True)
class _PackOptions:
    """The pack options of one xatlas packing (the rest fixed: see :func:`_xatlas_pack_options`)."""

    padding: int  # texels dilated around each chart's raster on the packing atlas
    texels_per_unit: float  # of the normalised mesh
    rotate_to_axis: bool = True  # False: keep the orientation the charts come in


def _xatlas_pack_options(xatlas, options: _PackOptions):
    """xatlas.PackOptions of one packing."""
    pack = xatlas.PackOptions()
    # resolution 0: one atlas that grows as the charts need (its side is checked afterwards)
    pack.resolution = 0
    pack.padding = int(options.padding)
    pack.bilinear = False  # the gap comes from the padding alone
    pack.texels_per_unit = float(options.texels_per_unit)
    pack.rotate_charts_to_axis = bool(options.rotate_to_axis)
    return pack


def _pack_mesh(
    xatlas, positions, faces_u, normals, charting: Charting, max_area: float, options: _PackOptions
) -> tuple["_Packed", _Charts]:
    """One charting's charts and their first packing."""
    chart = xatlas.ChartOptions()
    for key, value in asdict(charting).items():
        setattr(chart, key, value)
    if max_area > 0:
        chart.max_chart_area = float(max_area)
    atlas = xatlas.Atlas()
    atlas.add_mesh(positions, faces_u, normals)
    atlas.generate(chart, _xatlas_pack_options(xatlas, options))
    vmap, chart_faces, uvs = atlas[0]
    # back from the atlas' normalised UVs to texels and to the mesh's units
    chart_uvs = np.asarray(uvs, np.float64) * np.array([atlas.width, atlas.height]) / float(atlas.texels_per_unit)
    chart_faces = np.ascontiguousarray(chart_faces, dtype=np.uint32)
    charts = _Charts(
        np.asarray(vmap, np.int64), chart_faces, chart_uvs.astype(np.float32), uv_area(chart_uvs, chart_faces)
    )
    # this packing's vertices are the charts' own
    return replace(_packed(atlas), vmap=np.arange(len(charts.vmap), dtype=np.int64)), charts


def _pack_charts(xatlas, charts: _Charts, options: _PackOptions) -> "_Packed":
    """Another packing of computed charts (xatlas packs a UV mesh's islands without charting it again)."""
    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(charts.uvs, charts.faces)
    atlas.generate(xatlas.ChartOptions(), _xatlas_pack_options(xatlas, options))
    return _packed(atlas)


def _packed(atlas) -> "_Packed":
    """A one-atlas xatlas result in our convention."""
    vmap, new_faces, uvs = atlas[0]
    # keep texels square: one scale for u and v (xatlas normalises each by its own size)
    w, h = int(atlas.width), int(atlas.height)
    side = max(w, h, 1)
    uvs = np.asarray(uvs, dtype=np.float64) * np.array([w / side, h / side])
    new_faces = np.asarray(new_faces, dtype=np.int64)
    # xatlas' v runs down the atlas image: flip to our v-up if that mirrors most of the area
    if _signed_areas(uvs, new_faces).sum() < 0:
        uvs[:, 1] = 1.0 - uvs[:, 1]
    return _Packed(
        np.asarray(vmap, dtype=np.int64),
        new_faces,
        uvs,
        side,
        (w, h),
        float(np.mean(atlas.utilization)),
        int(atlas.chart_count),
        float(atlas.texels_per_unit),
    )


def _signed_areas(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64: twice each face's signed UV area, > 0 counter-clockwise with v up."""
    t = np.asarray(uvs, np.float64)[faces]
    return (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
