"""The normal-map green check: does the normal map's y follow the slope of the height map in the
direction ``conventions.normal_y`` says? (docs/CHECKS.md, ``normal_green``.)

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1, so
``dv = -drow / H`` and ``du = dcol / W``.
"""

import math
from typing import Any, Optional

import numpy as np

from pipeline.check.asset import MANIFEST, NORMAL_MAPS, CheckedAsset, decode_normals
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, NotRun, fmt, make_result, one_line
from pipeline.errors import UserError


def height_gradient(height: np.ndarray, valid: np.ndarray, rows: Optional[int] = None) -> tuple:
    """Central-difference gradient of a height map in UV space.

    Parameters
    ----------
    height : (h, W) float64
        Row 0 = v 1 (docs/CONVENTIONS.md); the whole map or a band of it.
    valid : (h, W) bool
        Texels whose height is meaningful.
    rows : int, optional
        The whole map's height H (default ``h``): a row is 1 / H in v.

    Returns
    -------
    dh_du, dh_dv : (h, W) float64
        Object units per UV unit; ``dh_dv`` > 0 where the surface rises towards the TOP of the image.
        Zero on the first and last row and column (of the band).
    interior : (h, W) bool
        Texels where both are defined (the texel and its 4 neighbours valid).
    """
    h_, w_ = height.shape
    h_ = h_ if rows is None else rows
    interior = np.zeros_like(valid)
    interior[1:-1, 1:-1] = valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1] & valid[1:-1, :-2] & valid[1:-1, 2:]
    dh_du = np.zeros_like(height)
    dh_dv = np.zeros_like(height)
    dh_du[:, 1:-1] = (height[:, 2:] - height[:, :-2]) * 0.5 * w_  # dc = 1 texel = 1 / W in u
    dh_dv[1:-1, :] = -(height[2:, :] - height[:-2, :]) * 0.5 * h_  # dr = 1 texel = -1 / H in v
    return dh_du, dh_dv, interior


class Sums:
    """Sums over texels given band by band, the same for any split into bands.

    Each row's sum is taken on its own (``np.bincount``: texel order within the row) and the rows'
    sums are added exactly (``math.fsum``), so the result depends on the texels alone.
    """

    def __init__(self, terms: int) -> None:
        self.rows: list = [[] for _ in range(terms)]
        self.count = 0

    def add(self, row: np.ndarray, *values: np.ndarray) -> None:
        """Texels with image (or band) row ``row`` (k,) int and value arrays (k,) float64."""
        if row.size:
            self.count += row.size
            for acc, v in zip(self.rows, values):
                acc.extend(np.bincount(row, weights=v).tolist())

    def totals(self) -> list:
        """The exact-rounded sum of each term."""
        return [math.fsum(acc) for acc in self.rows]


class Pearson:
    """Pearson correlation of pairs (a, b) given band by band (:class:`Sums` of a, b, a², b², ab).

    The values are shifted by the first pair seen (the first texel in row-major order, whatever the
    bands), so the one-pass formula does not lose digits when the means are large.
    """

    def __init__(self) -> None:
        self.shift: Optional[tuple] = None
        self.sums = Sums(5)

    @property
    def count(self) -> int:
        return self.sums.count

    def add(self, row: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        if row.size == 0:
            return
        if self.shift is None:
            self.shift = (float(a[0]), float(b[0]))
        a = a - self.shift[0]
        b = b - self.shift[1]
        self.sums.add(row, a, b, a * a, b * b, a * b)

    def value(self) -> float:
        """The correlation; NaN for fewer than 2 pairs or a constant sequence."""
        n = self.count
        if n < 2:
            return float("nan")
        sa, sb, saa, sbb, sab = self.sums.totals()
        var_a, var_b = saa - sa * sa / n, sbb - sb * sb / n
        den = math.sqrt(max(var_a, 0.0) * max(var_b, 0.0))
        return (sab - sa * sb / n) / den if den > 0 else float("nan")


def surface_mesh(asset: CheckedAsset) -> list:
    """The GLB's primitives for :func:`surface_normals`; raises NotRun when one lacks UVs, normals or tangents."""
    from pipeline.asset.gltf import read_glb

    prims = read_glb(asset.file_path("mesh"))
    for prim in prims:
        if prim.uvs is None or prim.normals is None or prim.tangents is None:
            raise NotRun(f"{asset.file_name('mesh')} lacks TEXCOORD_0, NORMAL or TANGENT")
    return prims


def surface_normals(prims: list, resolution: tuple, height: np.ndarray, valid: np.ndarray, w0: int = 0) -> tuple:
    """Tangent-space normals of the displaced low-poly ``P + h N`` predicted from the height map.

    The low-poly is rasterised again from the GLB (positions, normals, tangents per covered texel);
    each texel's surface point is S = P + h * normalize(N) with h from ``height``; S_u and S_v are
    central differences along columns (+u) and rows (dv = -1 / H per row); the object-space normal
    w * (S_u x S_v) (w flips it back on mirrored charts, where T x B = -N) is expressed in the
    pixel tangent frame exactly as the bake does (``pipeline.maps.world_to_tangent``). Unlike the
    UV-gradient model this keeps the h * dN/du term, which dominates on coarse, curved low-polys.
    Every step is per texel or a central difference, so a band computed with one row of halo is
    exactly those rows of the whole map.

    Parameters
    ----------
    prims : list of pipeline.asset.gltf.Primitive
        From :func:`surface_mesh`.
    resolution : (int, int)
        ``(W, H)`` of the maps.
    height : (h, W) float64
        Object units, + outward; image rows ``w0 <= r < w0 + h`` (row 0 = v 1).
    valid : (h, W) bool
        Texels whose height is meaningful.
    w0 : int
        The first image row of ``height``.

    Returns
    -------
    normals : (h, W, 3) float64
        Unit predicted tangent-space normals (+y = +B), zero outside ``interior``.
    interior : (h, W) bool
        Texels covered by the rasterised mesh with all 4 neighbours valid and covered too (never
        on the band's first or last row).
    """
    from pipeline.geometry import maps
    from pipeline.geometry.raster import rasterize

    w_, h_ = resolution
    rows = height.shape[0]
    flat = rows * w_
    p = np.zeros((flat, 3))
    nrm = np.zeros((flat, 3))
    tan = np.zeros((flat, 3))
    sign = np.zeros(flat)
    covered = np.zeros(flat, bool)
    for prim in prims:
        f = np.asarray(prim.faces, np.int64)
        idx, face, bary = rasterize(prim.uvs[f].astype(np.float64), w_, h_, row_range=(w0, w0 + rows))
        idx = idx - w0 * w_
        p[idx] = maps.interpolate(prim.positions.astype(np.float64), f, face, bary)
        nrm[idx] = maps.interpolate(prim.normals.astype(np.float64), f, face, bary)
        tan[idx] = maps.interpolate(prim.tangents[:, :3].astype(np.float64), f, face, bary)
        sign[idx] = np.where(prim.tangents[f[face, 0], 3] < 0, -1.0, 1.0)
        covered[idx] = True
    ok = valid & covered.reshape(rows, w_)
    interior = np.zeros_like(ok)
    interior[1:-1, 1:-1] = ok[1:-1, 1:-1] & ok[:-2, 1:-1] & ok[2:, 1:-1] & ok[1:-1, :-2] & ok[1:-1, 2:]
    lift = np.where(ok.reshape(-1), height.reshape(-1), 0.0)[:, None]
    surface = (p + lift * maps.normalize(nrm)).reshape(rows, w_, 3)
    del p
    s_u = np.zeros_like(surface)
    s_v = np.zeros_like(surface)
    s_u[:, 1:-1] = (surface[:, 2:] - surface[:, :-2]) * 0.5
    s_v[1:-1, :] = -(surface[2:, :] - surface[:-2, :]) * 0.5
    n_obj = np.cross(s_u, s_v).reshape(-1, 3) * sign[:, None]
    sel = interior.reshape(-1)
    out = np.zeros((flat, 3))
    if sel.any():
        out[sel] = maps.world_to_tangent(maps.normalize(n_obj[sel]), tan[sel], nrm[sel], sign[sel])
    return out.reshape(rows, w_, 3), interior


class GreenSums:
    """What :func:`green_correlation` needs of one normal map, accumulated band by band.

    Per model ``m`` ('uv', and 'surface' when used): the Pearson correlations of n.y and n.x with
    the model's y and x over its interior texels where the normal is finite.
    """

    def __init__(self, models: tuple) -> None:
        self.models = models
        self.corr = {m: (Pearson(), Pearson()) for m in models}  # (y, x)

    def add(self, normals: np.ndarray, predicted: dict) -> None:
        """Band ``normals`` (rows, W, 3) float64 (+y = +B); ``predicted`` model -> ((rows, W, 2)
        predicted x, y; (rows, W) bool interior)."""
        finite = np.isfinite(normals).all(axis=2)
        for name, (pred, mask) in predicted.items():
            sel = mask & finite
            row = np.nonzero(sel)[0]
            corr_y, corr_x = self.corr[name]
            corr_y.add(row, normals[:, :, 1][sel], pred[:, :, 1][sel])
            corr_x.add(row, normals[:, :, 0][sel], pred[:, :, 0][sel])


def green_correlation(sums: GreenSums, slope: Sums) -> dict:
    """How well a normal map's x and y follow the slope of a height map.

    Two models of the normal a height map implies: ``uv`` (a flat tangent plane: n proportional
    to (-dh/du, -dh/dv, 1), how ``normal_derived.png`` is made) and, when used, ``surface`` (the
    displaced low-poly, :func:`surface_normals`: what a bake from the high-poly should match).

    Parameters
    ----------
    sums : GreenSums
        The normal map's correlations, accumulated over the image.
    slope : Sums
        One term: (dh/du)² + (dh/dv)² (object units per UV unit, squared) over the uv model's
        interior texels.

    Returns
    -------
    dict
        Per model ``m``: ``corr_y_m`` (Pearson correlation of n.y with the model's y over its
        interior texels), ``corr_x_m`` and ``texels_m``; ``best`` (model with the largest
        ``corr_y``), ``corr_y``, ``corr_x`` and ``texels`` of that model, ``flipped`` (the largest
        correlation of -n.y), and ``rms_slope_uv`` (object units per UV unit) of the height map.
    """
    out: dict[str, Any] = {}
    for name in sums.models:
        corr_y, corr_x = sums.corr[name]
        out[f"texels_{name}"] = corr_y.count
        if corr_y.count < 2:
            out[f"corr_y_{name}"] = out[f"corr_x_{name}"] = float("nan")
            continue
        out[f"corr_y_{name}"] = corr_y.value()
        out[f"corr_x_{name}"] = corr_x.value()
    scores = {m: out[f"corr_y_{m}"] for m in sums.models if math.isfinite(out[f"corr_y_{m}"])}
    best = max(scores, key=scores.get) if scores else "uv"
    out.update(
        best=best,
        corr_y=out[f"corr_y_{best}"],
        corr_x=out[f"corr_x_{best}"],
        texels=out[f"texels_{best}"],
        flipped=max((-v for v in scores.values()), default=float("nan")),
    )
    out["rms_slope_uv"] = math.sqrt(slope.totals()[0] / slope.count) if slope.count else 0.0
    return out


def _green_pass(asset, keys, prims):
    """One streamed pass over height and the normal maps ``keys``: their GreenSums and the slope Sums."""
    w, h = asset.resolution
    covered_hit = asset.hit()
    models = ("uv", "surface") if prims is not None else ("uv",)
    sums = {key: GreenSums(models) for key in keys}
    slope = Sums(1)
    for band in asset.bands("height", *keys, halo=1):
        height = band.maps[0][:, :, 0].astype(np.float64)
        hit = covered_hit[band.w0 : band.w1] & np.isfinite(height)
        core = band.core
        dh_du, dh_dv, interior = height_gradient(np.where(hit, height, 0.0), hit, rows=h)
        predicted = {"uv": (np.stack([-dh_du[core], -dh_dv[core]], axis=2), interior[core])}
        if prims is not None:
            normals, inside = surface_normals(prims, (w, h), height, hit, band.w0)
            predicted["surface"] = (normals[core][:, :, :2], inside[core])
            del normals
        sel = interior[core]
        slope.add(np.nonzero(sel)[0], dh_du[core][sel] ** 2 + dh_dv[core][sel] ** 2)
        for key, pixels in zip(keys, band.maps[1:]):
            sums[key].add(decode_normals(pixels[core], asset.normal_y), predicted)
    return sums, slope


def check_normal_green(asset: CheckedAsset, config: CheckConfig) -> list:
    """The green channel's direction agrees with ``conventions.normal_y``.

    A surface h(u, v) over the tangent plane has tangent-space normal proportional to
    (-dh/du, -dh/dv, 1) (per object unit): B points along +v, so where the surface rises towards
    +v (the top of the image) the normal tilts towards -B, and n.y and dh/dv have opposite signs.
    The check correlates the decoded n.y (in the +B frame, i.e. after undoing ``dx``) with the y
    of the normal the height map implies, under two models (:func:`green_correlation`): the flat
    UV gradient and the displaced low-poly surface (:func:`surface_normals`); the better one must
    reach ``green_min_correlation``. A flipped green negates every correlation. Height, normals
    and the surface model are streamed together in bands with one row of halo.
    """
    k = float(asset.need_manifest()["parallax"].get("uv_per_object_unit") or 1.0)
    convention = asset.normal_y
    prims, surface_note = None, ""
    try:
        if not asset.glb().problems:
            prims = surface_mesh(asset)
        else:
            surface_note = f"; surface model not used: {asset.file_name('mesh')} is not valid"
    except (NotRun, UserError) as exc:
        surface_note = f"; surface model not used: {one_line(exc)}"
    skipped = {}
    keys = list(NORMAL_MAPS)
    while True:
        for key in keys:
            if key in asset.broken:
                skipped[key] = CheckResult("normal_green", "skip", str(asset.unusable(key)), file=asset.file_name(key))
        keys = [key for key in keys if key not in skipped]
        try:
            sums, slopes = _green_pass(asset, keys, prims)
            break
        except NotRun:
            if not any(key in asset.broken for key in keys):
                raise  # the height map or the flags: nothing to test against
    results = []
    for key in NORMAL_MAPS:
        if key in skipped:
            results.append(skipped[key])
            continue
        rel = asset.file_name(key)
        g = green_correlation(sums[key], slopes)
        slope = g["rms_slope_uv"] * k
        count = g["texels"]
        threshold = f">= {fmt(config.green_min_correlation)}"
        details = {key_: value for key_, value in g.items()}
        details["rms_slope"] = slope
        if count < 16 or slope < config.green_min_gradient:
            results.append(
                make_result(
                    "normal_green",
                    False,
                    f"{rel}: the height map is too flat here ({count} interior "
                    f"texels, RMS slope {fmt(slope)}) to test the green direction",
                    f"slope {fmt(slope)}",
                    threshold,
                    "nothing to do for a flat asset",
                    rel,
                    None,
                    details,
                    warn=True,
                )
            )
            continue
        corr = g["corr_y"]
        ok = corr >= config.green_min_correlation
        other = "dx" if convention == "gl" else "gl"
        figures = (
            ", ".join(
                f"{m} model: corr(n.y) {g[f'corr_y_{m}']:.3f}, corr(n.x) {g[f'corr_x_{m}']:.3f}"
                for m in ("surface", "uv")
                if f"corr_y_{m}" in g
            )
            + surface_note
        )
        if ok:
            msg = f"{rel}: green follows normal_y '{convention}' ({figures})"
        elif g["flipped"] >= config.green_min_correlation:
            msg = (
                f"{rel}: green channel is flipped ({figures}): the map follows '{other}' but {MANIFEST} "
                f"says normal_y '{convention}'"
            )
        else:
            msg = f"{rel}: the normal map's y does not follow the height map ({figures})"
        results.append(
            make_result(
                "normal_green",
                ok,
                msg,
                f"{corr:.3f} ({g['best']})",
                threshold,
                f"the green channel does not match conventions.normal_y: re-bake with "
                f"--normal-y {convention}, or flip the map's green and record normal_y "
                f"'{other}'; if x correlates weakly too, the normal map does not belong to "
                f"this height map",
                rel,
                corr,
                details,
            )
        )
    return results
