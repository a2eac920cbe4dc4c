"""UV unwrapping backend (xatlas) and UV validation.

The atlas options are chosen for the map's resolution (measurements in docs/BAKING.md):

* xatlas chooses the scale itself (``texels_per_unit = 0`` with ``resolution`` set): a fixed
  scale that fills half the atlas left two thirds of the texture empty.
* Charts are packed on an atlas of at most ``PACK_RESOLUTION`` texels a side, the gap between
  charts scaled to it, and the UVs normalised to [0, 1]: packing time grows with the atlas area
  (1.3 s at 2048 vs 0.3 s at 1024 for 2000 faces) and the coverage is the same or better.
* Charts are uncapped on meshes of up to ``UNCAPPED_FACES`` faces (fewer, larger charts: covered
  texels 0.60 instead of 0.46 on the teapot) and capped at 2 % of the surface above (xatlas
  takes 97 s uncapped on 100k faces).
* xatlas' own scale estimate saturates on small meshes (it packed the bunny, 0.06 m² in metres,
  into 354² of 1024²; spot scaled by 0.01 into a tenth): a mesh under ``SMALL_AREA`` is also
  unwrapped scaled up to ``NORMAL_AREA`` (a second candidate: xatlas' charts depend on the scale),
  and a packing whose atlas stays below ``UNDERFILLED`` x the packing resolution is *filled*: its
  scale raised by bisection (``FILL_STEPS`` packings) up to the last that fits one atlas. Covered
  texels at 2048², fast: 0.50 -> 0.54 (bunny), 0.45 -> 0.59 (igea); spot at 1/100 scale 0.10 -> 0.63.
* ``quality='best'`` packs more candidates (chart options that grow or shrink charts, block-aligned
  placement, brute-force placement where it is affordable), fills the ``FILL_CANDIDATES`` that
  promise most, and keeps the one whose UVs cover most of the square (bunny 0.63, igea 0.62).
"""

import time

import numpy as np

from pipeline.errors import UserError

PACK_RESOLUTION = 1024  # largest atlas xatlas packs on; its UVs are normalised to any map size
UNCAPPED_FACES = 20000  # above this face count charts are capped (auto cap) to keep xatlas fast
AUTO_CHART_CAP = 0.02  # the cap then, a fraction of the surface area
BRUTE_FORCE_FACES = 5000  # 'best' tries brute-force packing (every position) up to this face count
# 'best' also tries these (chart options, pack options); which one wins depends on the mesh
BEST_OPTIONS = (
    ({"max_cost": 4.0}, {}),
    ({"max_cost": 1.0}, {}),
    ({"max_cost": 1.0}, {"blockAlign": True}),
    ({"max_cost": 4.0, "max_iterations": 2}, {}),
)
SCALED_OPTIONS = (({}, {}), ({"max_cost": 4.0, "max_iterations": 2}, {}))
SMALL_AREA = 1.0  # meshes of a smaller surface area (object units²) are scaled up to
NORMAL_AREA = 16.0  # this one before unwrapping
UNDERFILLED = 0.9  # an atlas side below this fraction of the packing resolution is filled
FILL_MAX_SCALE = 1.3  # the fill's bisection bracket: 1 .. this times the scale that spans the atlas
FILL_STEPS = 4  # bisection steps (packings) of the fill
FILL_CANDIDATES = 2  # 'best' fills only this many candidates (ranked by their area scaled to span)
SCORE_RESOLUTION = 1024  # covered texels are counted on a map of at most this size (the bake
# counts them again at its own resolution: stats.coverage)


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
    t = uvs[faces]
    area = 0.5 * np.abs(
        (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
    )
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
    t = np.asarray(uvs, np.float64)[faces]
    return float(
        0.5
        * np.abs(
            (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
            - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])
        ).sum()
    )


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
        Texels of the ``resolution``² map between charts; default ``max(2, resolution // 512)``.
    quality : {'fast', 'best'}
        'fast': one packing. 'best': several packings, the one covering most texels kept.

    Returns
    -------
    vmap : (n',) int64
        For each new vertex, the input vertex it was split from.
    faces : (m, 3) int64
        Same face order as the input.
    uvs : (n', 2) float64
        OpenGL origin (v up) in [0, 1], one scale for u and v (square texels); charts oriented
        so that faces keep w = +1.
    stats : dict
        ``charts``, ``atlas_utilization`` (xatlas' own, on its atlas), ``covered_fraction`` (texel
        centres covered on a map of ``min(resolution, SCORE_RESOLUTION)``), ``atlas_size``,
        ``pack_padding`` (texels of the map), ``pack_resolution``, ``max_chart_area``, ``uv_quality``,
        ``brute_force``, ``chart_options`` and ``pack_options`` (the winner's), ``fill_scale`` (its
        scale over xatlas' estimate, 1 = not filled), ``position_scale`` (the winner's mesh was
        unwrapped scaled by this), ``candidates``, ``unwrap_s``,
        ``texels_per_unit`` (of the map).
    """
    try:
        import xatlas
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("xatlas is not installed: pip install xatlas") from exc
    if quality not in ("fast", "best"):
        raise ValueError(f"quality must be 'fast' or 'best', not {quality!r}")
    t0 = time.perf_counter()
    positions = np.ascontiguousarray(positions, dtype=np.float32)
    faces_u = np.ascontiguousarray(faces, dtype=np.uint32)
    normals = np.ascontiguousarray(normals, dtype=np.float32)
    tri = positions[faces_u].astype(np.float64)
    total = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    cap = default_chart_cap(len(faces_u)) if max_chart_area is None else float(max_chart_area)
    gap = int(pack_padding if pack_padding is not None else max(2, resolution // 512))

    pack_res = min(int(resolution), PACK_RESOLUTION)
    options = [(pack_res, False, {}, {})]
    if quality == "best":
        # charts grown further or less (max_cost), relaxed longer (max_iterations) or placed on blocks
        # pack tighter on some meshes (teapot 0.63 -> 0.68, igea 0.59 -> 0.62 covered at 2048²),
        # worse on others
        options += [(pack_res, False, chart, pack) for chart, pack in BEST_OPTIONS]
        if len(faces_u) <= BRUTE_FORCE_FACES:
            options.append((min(pack_res, 512), True, {}, {}))
    # xatlas' scale estimate saturates on small meshes (a bunny in metres, 0.06 m², packs into 350²
    # of 1024²) and its charts depend on the scale: such a mesh is also unwrapped scaled up to
    # NORMAL_AREA (the UVs are normalised, so only the layout changes)
    scales = [1.0] + ([float(np.sqrt(NORMAL_AREA / total))] if total < SMALL_AREA else [])
    candidates = [(1.0, *option) for option in options]
    # scaled up: only the options that won there (bunny, igea at 2000-3000 faces): 'best' stays under 3 s
    candidates += [
        (scale, *option) for scale in scales[1:] for option in options if (option[2], option[3]) in SCALED_OPTIONS
    ]
    packed = []  # (score, score once filled to span the atlas, result, scale, cand_res, brute, padding, chart, pack)
    for scale, cand_res, brute, chart, pack in candidates:
        # the gap in the packing atlas's texels; xatlas' atlas comes out near cand_res a side
        padding = max(1, int(round(gap * cand_res / resolution)))
        result = _pack(
            xatlas,
            positions * np.float32(scale),
            faces_u,
            normals,
            cap * total * scale**2,
            cand_res,
            padding,
            brute,
            chart,
            pack,
        )
        if result is None:
            continue
        score = uv_area(result[2], result[1])
        underfilled = not brute and result[4] < UNDERFILLED * cand_res
        spanning = score * (cand_res / result[4]) ** 2 if underfilled else None
        packed.append((score, spanning, result, scale, cand_res, brute, padding, chart, pack))
    # fill the few underfilled candidates that promise most when scaled to span the atlas (each
    # fill costs FILL_STEPS packings)
    fillable = sorted((c for c in packed if c[1] is not None), key=lambda c: -c[1])[:FILL_CANDIDATES]
    best = None
    for score, _spanning, result, scale, cand_res, brute, padding, chart, pack in packed:
        fill = 1.0
        if any(c[2] is result for c in fillable):
            score, result, fill = _fill(
                xatlas,
                positions * np.float32(scale),
                faces_u,
                normals,
                cap * total * scale**2,
                cand_res,
                padding,
                chart,
                pack,
                result,
                score,
            )
        if best is None or score > best[0]:
            best = (score, *result, scale, cand_res, brute, padding, chart, pack, fill)
    if best is None:
        raise UserError(f"xatlas could not pack the charts into one {resolution}x{resolution} atlas")
    _, vmap, new_faces, uvs, atlas, side, scale, cand_res, brute, padding, chart, pack, fill = best
    stats = {
        "charts": int(atlas.chart_count),
        "atlas_utilization": float(np.mean(atlas.utilization)),
        "covered_fraction": covered_fraction(uvs, new_faces, min(int(resolution), SCORE_RESOLUTION)),
        "atlas_size": [int(atlas.width), int(atlas.height)],
        "pack_resolution": cand_res,
        "pack_padding": round(padding * resolution / side, 2),
        "max_chart_area": cap,
        "uv_quality": quality,
        "brute_force": bool(brute),
        "chart_options": dict(chart),
        "pack_options": dict(pack),
        "fill_scale": round(float(fill), 4),
        "position_scale": round(scale, 6),
        "candidates": len(candidates),
        "texels_per_unit": float(atlas.texels_per_unit) * scale * resolution / side,
        "unwrap_s": round(time.perf_counter() - t0, 4),
    }
    return vmap, new_faces, uvs, stats


def _fill(
    xatlas, positions, faces_u, normals, max_area, resolution, padding, chart_options, pack_options, result, score
):
    """Raise an underfilled packing's scale until it no longer fits one atlas; the best-covering
    packing that fits, its score and its scale over xatlas' own estimate (1 = kept as it was).

    xatlas lays the charts out again at every scale, so the covered fraction grows with the scale
    (about as its square) up to the first scale that spills into a second atlas.
    """
    spanning = resolution / result[4]
    tpu = float(result[3].texels_per_unit) * spanning  # spans `resolution`
    low, high, scale = 1.0, FILL_MAX_SCALE, 1.0
    for _ in range(FILL_STEPS):
        mid = 0.5 * (low + high)
        atlas = _generate(
            xatlas,
            positions,
            faces_u,
            normals,
            max_area,
            resolution,
            padding,
            False,
            chart_options,
            pack_options,
            tpu * mid,
        )
        if atlas.atlas_count != 1:
            high = mid
            continue
        low = mid
        candidate = _atlas_uvs(atlas)
        candidate_score = uv_area(candidate[2], candidate[1])
        if candidate_score > score:
            score, result, scale = candidate_score, candidate, spanning * mid
    return score, result, scale


def _generate(
    xatlas,
    positions,
    faces_u,
    normals,
    max_area,
    resolution,
    padding,
    brute,
    chart_options,
    pack_options,
    texels_per_unit,
):
    """One xatlas run (charts and packing); the Atlas."""
    chart = xatlas.ChartOptions()
    if max_area > 0:
        chart.max_chart_area = float(max_area)
    for key, value in chart_options.items():
        setattr(chart, key, value)
    atlas = xatlas.Atlas()
    atlas.add_mesh(positions, faces_u, normals)
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = int(padding)
    pack.bilinear = True
    pack.bruteForce = bool(brute)
    for key, value in pack_options.items():
        setattr(pack, key, value)
    pack.texels_per_unit = float(texels_per_unit)
    atlas.generate(chart, pack)
    return atlas


def _pack(xatlas, positions, faces_u, normals, max_area, resolution, padding, brute, chart_options, pack_options):
    """One xatlas run; (vmap, faces, uvs, atlas, side) or None when it needs a second atlas."""
    tpu = 0.0
    for shrink in (1.0, 0.8, 0.6, 0.45, 0.3):
        # 0: xatlas estimates the scale that fills `resolution`; if that spills into a second
        # atlas, a smaller explicit scale
        atlas = _generate(
            xatlas,
            positions,
            faces_u,
            normals,
            max_area,
            resolution,
            padding,
            brute,
            chart_options,
            pack_options,
            0.0 if shrink == 1.0 else tpu * shrink,
        )
        if shrink == 1.0:
            tpu = float(atlas.texels_per_unit)
        if atlas.atlas_count == 1:
            break
    else:
        return None
    return _atlas_uvs(atlas)


def _atlas_uvs(atlas):
    """(vmap, faces, uvs, atlas, side) of a one-atlas xatlas result, UVs in our convention."""
    vmap, new_faces, uvs = atlas[0]
    # keep texels square: one scale for u and v (xatlas normalises each by its own size)
    w, h = int(atlas.width), int(atlas.height)
    side = max(w, h)
    uvs = np.asarray(uvs, dtype=np.float64) * np.array([w / side, h / side])
    new_faces = np.asarray(new_faces, dtype=np.int64)
    # xatlas' v runs down the atlas image: flip to our v-up if that mirrors the charts
    t = uvs[new_faces]
    signed = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 1, 1] - t[:, 0, 1]) * (
        t[:, 2, 0] - t[:, 0, 0]
    )
    if signed.sum() < 0:
        uvs[:, 1] = 1.0 - uvs[:, 1]
    return np.asarray(vmap, dtype=np.int64), new_faces, uvs, atlas, side
