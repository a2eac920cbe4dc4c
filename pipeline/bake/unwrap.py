"""UV unwrapping backend (xatlas) and UV validation."""

import numpy as np

from pipeline.errors import UserError


def uv_valid(uvs, faces, tol=1e-4):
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
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    degenerate = float((area < 1e-12).mean())
    if degenerate > 0.05:
        return False, f"{degenerate:.0%} of the faces have zero UV area"
    return True, ""


def unwrap(positions, faces, normals, resolution, max_chart_area=0.02, pack_padding=None):
    """Unwrap a mesh with xatlas.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    normals : (n, 3) float
    resolution : int
        Atlas size in texels (square).
    max_chart_area : float
        Cap on a chart's surface area as a fraction of the mesh's total (0 = uncapped). Capping
        keeps xatlas fast on large meshes (100k faces: 97 s uncapped vs ~4 s capped).
    pack_padding : int, optional
        Texels between charts; default ``max(2, resolution // 256)``.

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
        ``charts``, ``atlas_utilization``, ``atlas_size``, ``pack_padding``, ``texels_per_unit``.
    """
    try:
        import xatlas
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("xatlas is not installed: pip install xatlas") from exc
    positions = np.ascontiguousarray(positions, dtype=np.float32)
    faces_u = np.ascontiguousarray(faces, dtype=np.uint32)
    normals = np.ascontiguousarray(normals, dtype=np.float32)
    tri = positions[faces_u].astype(np.float64)
    total = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()

    chart = xatlas.ChartOptions()
    if max_chart_area and max_chart_area > 0:
        chart.max_chart_area = float(max_chart_area * total)
    padding = int(pack_padding if pack_padding is not None else max(2, resolution // 256))
    # texels per object unit chosen so the charts fill about half the atlas; shrink until they
    # fit in one atlas of ``resolution`` (xatlas would otherwise start a second atlas)
    fill = 0.5
    for _ in range(8):
        atlas = xatlas.Atlas()
        atlas.add_mesh(positions, faces_u, normals)
        pack = xatlas.PackOptions()
        pack.resolution = int(resolution)
        pack.padding = padding
        pack.bilinear = True
        pack.texels_per_unit = float(resolution * np.sqrt(fill / max(total, 1e-30)))
        atlas.generate(chart, pack)
        if atlas.atlas_count == 1:
            break
        fill *= 0.7
    else:
        raise UserError(f"xatlas could not pack the charts into one {resolution}x{resolution} atlas")
    vmap, new_faces, uvs = atlas[0]
    # keep texels square: one scale for u and v (xatlas normalises each by its own size)
    w, h = int(atlas.width), int(atlas.height)
    side = max(w, h)
    uvs = np.asarray(uvs, dtype=np.float64) * np.array([w / side, h / side])
    new_faces = np.asarray(new_faces, dtype=np.int64)
    # xatlas' v runs down the atlas image: flip to our v-up if that mirrors the charts
    t = uvs[new_faces]
    signed = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
              - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    if signed.sum() < 0:
        uvs[:, 1] = 1.0 - uvs[:, 1]
    stats = {"charts": int(atlas.chart_count), "atlas_utilization": float(np.mean(atlas.utilization)),
             "atlas_size": [w, h], "pack_padding": padding,
             "texels_per_unit": float(pack.texels_per_unit) * resolution / side}
    return np.asarray(vmap, dtype=np.int64), new_faces, uvs, stats
