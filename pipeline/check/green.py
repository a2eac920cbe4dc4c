"""The normal-map green check: does the normal map's y follow the slope of the height map in the
direction ``conventions.normal_y`` says? (docs/CHECKS.md, ``normal_green``.)

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1, so
``dv = -drow / H`` and ``du = dcol / W``.
"""

import math
from typing import Optional

import numpy as np

from pipeline.check.asset import MANIFEST, NORMAL_MAPS, CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, NotRun, fmt, make_result, one_line
from pipeline.errors import UserError


def height_gradient(height: np.ndarray, valid: np.ndarray) -> tuple:
    """Central-difference gradient of a height map in UV space.

    Parameters
    ----------
    height : (H, W) float64
        Row 0 = v 1 (docs/CONVENTIONS.md).
    valid : (H, W) bool
        Texels whose height is meaningful.

    Returns
    -------
    dh_du, dh_dv : (H, W) float64
        Object units per UV unit; ``dh_dv`` > 0 where the surface rises towards the TOP of the image.
    interior : (H, W) bool
        Texels where both are defined (the texel and its 4 neighbours valid).
    """
    h_, w_ = height.shape
    interior = np.zeros_like(valid)
    interior[1:-1, 1:-1] = (valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1]
                            & valid[1:-1, :-2] & valid[1:-1, 2:])
    dh_du = np.zeros_like(height)
    dh_dv = np.zeros_like(height)
    dh_du[:, 1:-1] = (height[:, 2:] - height[:, :-2]) * 0.5 * w_    # dc = 1 texel = 1 / W in u
    dh_dv[1:-1, :] = -(height[2:, :] - height[:-2, :]) * 0.5 * h_   # dr = 1 texel = -1 / H in v
    return dh_du, dh_dv, interior


def _pearson(a, b):
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else float("nan")


def surface_normals(asset: CheckedAsset, height: np.ndarray, valid: np.ndarray) -> tuple:
    """Tangent-space normals of the displaced low-poly ``P + h N`` predicted from the height map.

    The low-poly is rasterised again from the GLB (positions, normals, tangents per covered texel);
    each texel's surface point is S = P + h * normalize(N) with h from ``height``; S_u and S_v are
    central differences along columns (+u) and rows (dv = -1 / H per row); the object-space normal
    w * (S_u x S_v) (w flips it back on mirrored charts, where T x B = -N) is expressed in the
    pixel tangent frame exactly as the bake does (``pipeline.maps.world_to_tangent``). Unlike the
    UV-gradient model this keeps the h * dN/du term, which dominates on coarse, curved low-polys.

    Parameters
    ----------
    asset : CheckedAsset
    height : (H, W) float64
        Object units, + outward; row 0 = v 1.
    valid : (H, W) bool
        Texels whose height is meaningful.

    Returns
    -------
    normals : (H, W, 3) float64
        Unit predicted tangent-space normals (+y = +B), zero outside ``interior``.
    interior : (H, W) bool
        Texels covered by the rasterised mesh with all 4 neighbours valid and covered too.
    """
    from pipeline.asset.gltf import read_glb
    from pipeline.geometry import maps
    from pipeline.geometry.raster import rasterize

    prims = read_glb(asset.file_path("mesh"))
    w_, h_ = asset.resolution
    flat = h_ * w_
    p = np.zeros((flat, 3))
    nrm = np.zeros((flat, 3))
    tan = np.zeros((flat, 3))
    sign = np.zeros(flat)
    covered = np.zeros(flat, bool)
    for prim in prims:
        if prim.uvs is None or prim.normals is None or prim.tangents is None:
            raise NotRun(f"{asset.file_name('mesh')} lacks TEXCOORD_0, NORMAL or TANGENT")
        f = np.asarray(prim.faces, np.int64)
        idx, face, bary = rasterize(prim.uvs[f].astype(np.float64), w_, h_)
        p[idx] = maps.interpolate(prim.positions.astype(np.float64), f, face, bary)
        nrm[idx] = maps.interpolate(prim.normals.astype(np.float64), f, face, bary)
        tan[idx] = maps.interpolate(prim.tangents[:, :3].astype(np.float64), f, face, bary)
        sign[idx] = np.where(prim.tangents[f[face, 0], 3] < 0, -1.0, 1.0)
        covered[idx] = True
    ok = valid & covered.reshape(h_, w_)
    interior = np.zeros_like(ok)
    interior[1:-1, 1:-1] = ok[1:-1, 1:-1] & ok[:-2, 1:-1] & ok[2:, 1:-1] & ok[1:-1, :-2] & ok[1:-1, 2:]
    surface = (p + np.where(ok.reshape(-1), height.reshape(-1), 0.0)[:, None] * maps.normalize(nrm)).reshape(h_, w_, 3)
    s_u = np.zeros_like(surface)
    s_v = np.zeros_like(surface)
    s_u[:, 1:-1] = (surface[:, 2:] - surface[:, :-2]) * 0.5
    s_v[1:-1, :] = -(surface[2:, :] - surface[:-2, :]) * 0.5
    n_obj = np.cross(s_u, s_v).reshape(-1, 3) * sign[:, None]
    sel = interior.reshape(-1)
    out = np.zeros((flat, 3))
    if sel.any():
        out[sel] = maps.world_to_tangent(maps.normalize(n_obj[sel]), tan[sel], nrm[sel], sign[sel])
    return out.reshape(h_, w_, 3), interior


def green_correlation(normals: np.ndarray, height: np.ndarray, valid: np.ndarray,
                      surface: Optional[tuple] = None) -> dict:
    """How well a normal map's x and y follow the slope of a height map.

    Two models of the normal a height map implies: ``uv`` (a flat tangent plane: n proportional
    to (-dh/du, -dh/dv, 1), how ``normal_derived.png`` is made) and, when ``surface`` is given,
    ``surface`` (the displaced low-poly, :func:`surface_normals`: what a bake from the high-poly
    should match).

    Parameters
    ----------
    normals : (H, W, 3) float64
        Decoded tangent-space normals with +y = +bitangent (+v).
    height : (H, W) float64
        Object units, + outward; row 0 = v 1.
    valid : (H, W) bool
        Texels where both are meaningful (covered and hit).
    surface : ((H, W, 3) float64, (H, W) bool), optional
        Predicted normals and their interior mask from :func:`surface_normals`.

    Returns
    -------
    dict
        Per model ``m``: ``corr_y_m`` (Pearson correlation of n.y with the model's y over its
        interior texels), ``corr_x_m`` and ``texels_m``; ``best`` (model with the largest
        ``corr_y``), ``corr_y``, ``corr_x`` and ``texels`` of that model, ``flipped`` (the largest
        correlation of -n.y), and ``rms_slope_uv`` (object units per UV unit) of the height map.
    """
    dh_du, dh_dv, interior = height_gradient(np.where(valid, height, 0.0), valid)
    models = {"uv": (np.stack([-dh_du, -dh_dv], axis=2), interior)}
    if surface is not None:
        models["surface"] = (surface[0][:, :, :2], surface[1])
    out = {}
    finite = np.isfinite(normals).all(axis=2)
    for name, (pred, mask) in models.items():
        sel = mask & finite
        out[f"texels_{name}"] = int(sel.sum())
        if sel.sum() < 2:
            out[f"corr_y_{name}"] = out[f"corr_x_{name}"] = float("nan")
            continue
        out[f"corr_y_{name}"] = _pearson(normals[:, :, 1][sel], pred[:, :, 1][sel])
        out[f"corr_x_{name}"] = _pearson(normals[:, :, 0][sel], pred[:, :, 0][sel])
    scores = {m: out[f"corr_y_{m}"] for m in models if math.isfinite(out[f"corr_y_{m}"])}
    best = max(scores, key=scores.get) if scores else "uv"
    out.update(best=best, corr_y=out[f"corr_y_{best}"], corr_x=out[f"corr_x_{best}"],
               texels=out[f"texels_{best}"],
               flipped=max((-v for v in scores.values()), default=float("nan")))
    sel = interior
    out["rms_slope_uv"] = math.sqrt(float((dh_du[sel] ** 2 + dh_dv[sel] ** 2).mean())) if sel.any() else 0.0
    return out


def check_normal_green(asset: CheckedAsset, config: CheckConfig) -> list:
    """The green channel's direction agrees with ``conventions.normal_y``.

    A surface h(u, v) over the tangent plane has tangent-space normal proportional to
    (-dh/du, -dh/dv, 1) (per object unit): B points along +v, so where the surface rises towards
    +v (the top of the image) the normal tilts towards -B, and n.y and dh/dv have opposite signs.
    The check correlates the decoded n.y (in the +B frame, i.e. after undoing ``dx``) with the y
    of the normal the height map implies, under two models (:func:`green_correlation`): the flat
    UV gradient and the displaced low-poly surface (:func:`surface_normals`); the better one must
    reach ``green_min_correlation``. A flipped green negates every correlation.
    """
    results = []
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit() & np.isfinite(height)
    k = float(asset.need_manifest()["parallax"].get("uv_per_object_unit") or 1.0)
    convention = asset.normal_y
    surface, surface_note = None, ""
    try:
        if not asset.glb().problems:
            surface = surface_normals(asset, height, hit)
        else:
            surface_note = f"; surface model not used: {asset.file_name('mesh')} is not valid"
    except (NotRun, UserError) as exc:
        surface_note = f"; surface model not used: {one_line(exc)}"
    for key in NORMAL_MAPS:
        rel = asset.file_name(key)
        try:
            n = asset.normals(key)
        except NotRun as exc:
            results.append(CheckResult("normal_green", "skip", str(exc), file=rel))
            continue
        g = green_correlation(n, height, hit, surface)
        slope = g["rms_slope_uv"] * k
        count = g["texels"]
        threshold = f">= {fmt(config.green_min_correlation)}"
        details = {key_: value for key_, value in g.items()}
        details["rms_slope"] = slope
        if count < 16 or slope < config.green_min_gradient:
            results.append(make_result("normal_green", False,
                                       f"{rel}: the height map is too flat here ({count} interior "
                                       f"texels, RMS slope {fmt(slope)}) to test the green direction",
                                       f"slope {fmt(slope)}", threshold, "nothing to do for a flat asset", rel,
                                       None, details, warn=True))
            continue
        corr = g["corr_y"]
        ok = corr >= config.green_min_correlation
        other = "dx" if convention == "gl" else "gl"
        figures = ", ".join(f"{m} model: corr(n.y) {g[f'corr_y_{m}']:.3f}, corr(n.x) {g[f'corr_x_{m}']:.3f}"
                            for m in ("surface", "uv") if f"corr_y_{m}" in g) + surface_note
        if ok:
            msg = f"{rel}: green follows normal_y '{convention}' ({figures})"
        elif g["flipped"] >= config.green_min_correlation:
            msg = (f"{rel}: green channel is flipped ({figures}): the map follows '{other}' but {MANIFEST} "
                   f"says normal_y '{convention}'")
        else:
            msg = f"{rel}: the normal map's y does not follow the height map ({figures})"
        results.append(make_result("normal_green", ok, msg, f"{corr:.3f} ({g['best']})", threshold,
                                   f"the green channel does not match conventions.normal_y: re-bake with "
                                   f"--normal-y {convention}, or flip the map's green and record normal_y "
                                   f"'{other}'; if x correlates weakly too, the normal map does not belong to "
                                   f"this height map", rel, corr, details))
    return results

