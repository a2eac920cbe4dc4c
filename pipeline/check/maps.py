"""Checks of the baked maps' contents: finite values, the recorded height range, depth against
height, the packed texture, unit normals, coverage, misses and padding (docs/CHECKS.md).

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1.
"""

import numpy as np

from pipeline.check.asset import MANIFEST, NORMAL_MAPS, PADDED_MAPS, CheckedAsset
from pipeline.check.config import QUANTUM_16, CheckConfig
from pipeline.check.results import CheckResult, NotRun, fmt, make_result


def check_finite(asset: CheckedAsset, config: CheckConfig) -> list:
    """No NaN or Inf in any map."""
    results = []
    for key in asset.map_keys():
        rel = asset.file_name(key)
        try:
            pixels = asset.map(key)
        except NotRun as exc:
            results.append(CheckResult("finite", "skip", str(exc), file=rel))
            continue
        bad = ~np.isfinite(pixels)
        n = int(bad.any(axis=2).sum())
        msg = f"{rel}: no NaN or Inf"
        details = {}
        if n:
            r, c = np.argwhere(bad.any(axis=2))[0]
            msg = (f"{rel}: {n} texel(s) hold NaN or Inf ({int(np.isnan(pixels).sum())} NaN, "
                   f"{int(np.isinf(pixels).sum())} Inf values), first at row {r}, column {c}")
            details = {"texels": n, "first": [int(r), int(c)]}
        results.append(make_result("finite", n == 0, msg, str(n), "0",
                                   "a ray or division produced NaN/Inf: re-bake; if it persists, report the "
                                   "inputs (degenerate low-poly triangles are the usual cause)", rel, n, details))
    return results


def check_height_range(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The manifest's ``height.min/max`` equal the measured range of ``height.exr`` over covered texels
    that hit, and ``parallax.depth_of_zero_height`` / ``height_scale_uv`` follow from it.
    """
    manifest = asset.need_manifest()
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit()
    rel = asset.file_name("height")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    advice = "asset.json and height.exr disagree: re-bake (do not edit maps or the manifest by hand)"
    values = height[hit & np.isfinite(height)]
    if values.size == 0:
        return make_result("height_range", False, f"{rel}: no covered texel hit the high-poly, no height range",
                           advice="check the high/low pairing and --front/--back distances", file=rel)
    mmin, mmax = float(values.min()), float(values.max())
    scale = max(hmax - hmin, 1.0 if hmax == hmin else 0.0)
    tol = config.height_range_tolerance * scale
    err = max(abs(mmin - hmin), abs(mmax - hmax))
    problems = []
    if err > tol:
        problems.append(f"covered texels range over [{fmt(mmin)}, {fmt(mmax)}] but {MANIFEST} records "
                        f"[{fmt(hmin)}, {fmt(hmax)}]")
    par = manifest["parallax"]
    if hmax > hmin:
        d0 = min(max(hmax / (hmax - hmin), 0.0), 1.0)
        if abs(float(par["depth_of_zero_height"]) - d0) > 1e-6 + config.height_range_tolerance:
            problems.append(f"parallax.depth_of_zero_height is {fmt(par['depth_of_zero_height'])}, "
                            f"the range gives {fmt(d0)}")
    hs = (hmax - hmin) * float(par["uv_per_object_unit"])
    if abs(float(par["height_scale_uv"]) - hs) > 1e-6 * max(1.0, abs(hs)) + config.height_range_tolerance * abs(hs):
        problems.append(f"parallax.height_scale_uv is {fmt(par['height_scale_uv'])}, (max - min) * "
                        f"uv_per_object_unit gives {fmt(hs)}")
    return make_result("height_range", not problems, f"{rel}: " + ("; ".join(problems) or
                       f"range [{fmt(mmin)}, {fmt(mmax)}] matches {MANIFEST}"),
                       fmt(err), f"<= {fmt(tol)}", advice, rel, err,
                       {"measured": [mmin, mmax], "recorded": [hmin, hmax]})


def check_depth(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """``depth.png`` lies in [0, 1] and equals (h_max - h) / (h_max - h_min) of ``height.exr`` on covered
    texels that hit, within ``depth_tolerance`` (16-bit quantisation).
    """
    manifest = asset.need_manifest()
    depth = asset.map("depth")[:, :, 0].astype(np.float64)
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit() & np.isfinite(height) & np.isfinite(depth)
    rel = asset.file_name("depth")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    out_of_range = int(((depth < 0) | (depth > 1)).sum())
    if hmax > hmin:
        expected = np.clip((hmax - height) / (hmax - hmin), 0.0, 1.0)
    else:
        expected = np.zeros_like(height)
    err = np.abs(depth - expected)
    err[~hit] = 0.0
    worst = float(err.max()) if hit.any() else 0.0
    n_bad = int((err > config.depth_tolerance).sum())
    problems = []
    if out_of_range:
        problems.append(f"{out_of_range} texel(s) outside [0, 1]")
    if n_bad:
        r, c = np.unravel_index(int(np.argmax(err)), err.shape)
        problems.append(f"{n_bad} covered texel(s) differ from (h_max - h) / (h_max - h_min) of "
                        f"{asset.file_name('height')} by more than {fmt(config.depth_tolerance)} "
                        f"(worst {fmt(worst)} at row {r}, column {c}: depth {fmt(depth[r, c])}, "
                        f"expected {fmt(expected[r, c])})")
        if hit.sum() and n_bad > 0.5 * hit.sum():
            inverted = np.abs(depth - (1.0 - expected))[hit].max()
            if inverted <= config.depth_tolerance * 2:
                problems.append("depth looks inverted (white = highest): depth must be white = deep")
    msg = f"{rel}: " + ("; ".join(problems) or f"matches height within {fmt(worst)} on {int(hit.sum())} texels")
    return make_result("depth", not problems, msg, fmt(worst), f"<= {fmt(config.depth_tolerance)}",
                       "depth.png does not follow height.exr and the recorded range: re-bake; a tool that rewrote "
                       "depth.png may have rescaled, inverted or 8-bit quantised it", rel, worst,
                       {"texels_over": n_bad, "out_of_range": out_of_range})


def check_pack(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """``normal_depth.png`` is exactly ``normal.png`` (RGB) and ``depth.png`` (A)."""
    pack = asset.map("normal_depth")
    normal = asset.map("normal")
    depth = asset.map("depth")
    rel = asset.file_name("normal_depth")
    d_rgb = float(np.abs(pack[:, :, :3] - normal).max()) * 65535.0
    d_a = float(np.abs(pack[:, :, 3:] - depth).max()) * 65535.0
    worst = max(d_rgb, d_a)
    ok = worst <= 0.5
    msg = (f"{rel}: RGB equals {asset.file_name('normal')} and A equals {asset.file_name('depth')}" if ok else
           f"{rel}: differs from its sources by up to {d_rgb:.0f} (RGB vs {asset.file_name('normal')}) and "
           f"{d_a:.0f} (A vs {asset.file_name('depth')}) 16-bit steps")
    return make_result("pack", ok, msg, f"{worst:.0f} steps", "0 steps",
                       "the packed texture is stale or was rebuilt separately: re-bake", rel, worst)


def check_normal_unit(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every texel of each normal map decodes (n = 2 rgb - 1) to unit length within
    ``normal_length_tolerance`` and has tangent-space z > ``normal_min_z``.
    """
    results = []
    for key in NORMAL_MAPS:
        rel = asset.file_name(key)
        try:
            n = asset.normals(key)
        except NotRun as exc:
            results.append(CheckResult("normal_unit", "skip", str(exc), file=rel))
            results.append(CheckResult("normal_z", "skip", str(exc), file=rel))
            continue
        length_err = np.abs(np.sqrt((n * n).sum(axis=2)) - 1.0)
        worst = float(np.nanmax(length_err))
        bad = int((length_err > config.normal_length_tolerance).sum())
        msg = f"{rel}: all texels unit length within {fmt(worst)}"
        if bad:
            r, c = np.unravel_index(int(np.nanargmax(length_err)), length_err.shape)
            msg = (f"{rel}: {bad} texel(s) are not unit length (worst | |n| - 1 | = {fmt(worst)} at row {r}, "
                   f"column {c}, rgb {np.round(asset.map(key)[r, c], 4).tolist()})")
        results.append(make_result("normal_unit", bad == 0, msg, fmt(worst),
                                   f"<= {fmt(config.normal_length_tolerance)}",
                                   "the map was not normalised before encoding, was 8-bit quantised, resized or "
                                   "blurred: re-bake; never resample a normal map without renormalising", rel, worst,
                                   {"texels_over": bad}))
        z = n[:, :, 2]
        zmin = float(np.nanmin(z))
        bad = int((z <= config.normal_min_z).sum())
        fraction = bad / z.size
        ok = fraction <= config.normal_z_max_fraction
        msg = f"{rel}: every texel has z > {fmt(config.normal_min_z)} (min {fmt(zmin)})"
        if bad:
            r, c = np.unravel_index(int(np.nanargmin(z)), z.shape)
            msg = (f"{rel}: {bad} texel(s) ({fraction:.2%}) point into the surface (z <= {fmt(config.normal_min_z)}; "
                   f"min z = {fmt(zmin)} at row {r}, column {c})")
        threshold = f"z > {fmt(config.normal_min_z)}" + (
            f" on {1 - config.normal_z_max_fraction:.2%}" if config.normal_z_max_fraction else "")
        results.append(make_result("normal_z", ok, msg, fmt(zmin), threshold,
                                   "the blue channel is inverted or it is not a tangent-space map (object-space maps "
                                   "have z < 0): re-bake; a few such texels are rays that hit the high-poly's far "
                                   "side: shorten --front/--back or use a cage, or allow them with "
                                   "normal_z_max_fraction", rel, zmin, {"texels_over": bad, "fraction": fraction}))
    return results


def check_coverage(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The fraction of texels covered by the low-poly's charts is at least ``min_coverage`` and equals
    the manifest's ``stats.covered`` / ``stats.coverage``.
    """
    stats = asset.need_manifest()["stats"]
    covered = asset.covered()
    rel = asset.file_name("mask")
    n, total = int(covered.sum()), covered.size
    coverage = n / total
    problems = []
    if coverage < config.min_coverage:
        problems.append(f"covers {coverage:.1%} of the texels, below the minimum {config.min_coverage:.1%}")
    if stats["covered"] != n or stats["texels"] != total or abs(stats["coverage"] - coverage) > 0.5 / total:
        problems.append(f"{MANIFEST} stats say {stats['covered']} of {stats['texels']} texels covered "
                        f"({stats['coverage']}), the mask has {n} of {total}")
    return make_result("coverage", not problems, f"{rel}: " + ("; ".join(problems) or f"covers {coverage:.1%}"),
                       f"{coverage:.4f}", f">= {config.min_coverage}",
                       "the UV charts use little of the texture: repack the low-poly's UVs (or let parallax "
                       "unwrap with --unwrap force) or lower min_coverage for this asset", rel, coverage,
                       {"covered": n, "texels": total})


def check_misses(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """Covered texels whose ray missed the high-poly are at most ``max_miss_rate``; every miss is a
    covered texel and the count matches the manifest's ``stats``.
    """
    stats = asset.need_manifest()["stats"]
    covered, missed = asset.covered(), asset.missed()
    rel = asset.file_name("misses")
    n_cov, n_miss = int(covered.sum()), int(missed.sum())
    rate = n_miss / n_cov if n_cov else 0.0
    problems = []
    if rate > config.max_miss_rate:
        problems.append(f"{n_miss} of {n_cov} covered texels missed the high-poly ({rate:.2%} > "
                        f"{config.max_miss_rate:.2%})")
    outside = int((missed & ~covered).sum())
    if outside:
        problems.append(f"{outside} miss texel(s) lie outside {asset.file_name('mask')}")
    if stats["misses"] != n_miss or abs(stats["miss_rate"] - rate) > 0.5 / max(n_cov, 1):
        problems.append(f"{MANIFEST} stats say {stats['misses']} misses ({stats['miss_rate']}), the map has {n_miss}")
    return make_result("misses", not problems, f"{rel}: " + ("; ".join(problems) or f"miss rate {rate:.2%}"),
                       f"{rate:.4f}", f"<= {config.max_miss_rate}",
                       "rays did not reach the high-poly: raise --front/--back (ray distances), use a cage, "
                       "or check that the high and low meshes are aligned and at the same scale", rel, rate,
                       {"misses": n_miss, "covered": n_cov})


def map_background(asset: CheckedAsset, key: str) -> tuple:
    """The value a map keeps beyond the padding (docs/CONVENTIONS.md).

    Parameters
    ----------
    asset : CheckedAsset
    key : {'height', 'depth', 'normal', 'normal_derived', 'normal_depth'}

    Returns
    -------
    value : (C,) float64
        As decoded: height 0, the depth of height 0 (16-bit rounded), normal (0, 0, 1) encoded.
    tolerance : float
        Largest difference still "equal" (half a 16-bit step either way; 0 for the float EXR).
    """
    d0 = float(asset.need_manifest()["parallax"]["depth_of_zero_height"])
    d0 = float(np.rint(np.clip(d0, 0.0, 1.0) * 65535.0)) / 65535.0
    flat = np.array([0.5, 0.5, 1.0])
    value = {"height": np.array([0.0]), "depth": np.array([d0]), "normal": flat, "normal_derived": flat,
             "normal_depth": np.array([0.5, 0.5, 1.0, d0])}[key]
    tol = 0.0 if key == "height" else 1.01 * QUANTUM_16  # 0.5 rounds to either neighbouring code
    return value, tol


def check_padding(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every texel within ``padding`` texels (Euclidean) of a covered texel is filled, i.e. differs from
    the background, unless its nearest covered texel itself has the background value (or, for
    ``normal_derived``, the padded height is flat there: the map is derived after padding); texels
    further than padding + 1 keep the background.
    """
    from scipy.ndimage import distance_transform_edt
    manifest = asset.need_manifest()
    pad = int(manifest["padding"])
    covered = asset.covered()
    results = []
    if not covered.any():
        return [make_result("padding", False, f"{asset.file_name('mask')}: no covered texels to pad from",
                            file=asset.file_name("mask"))]
    dist, (ir, ic) = distance_transform_edt(~covered, return_indices=True)
    band = ~covered & (dist <= pad)
    beyond = ~covered & (dist > pad + 1)
    n_band, n_beyond = int(band.sum()), int(beyond.sum())

    def flat_height():
        h = asset.map("height")[:, :, 0]
        return (np.gradient(h, axis=0) == 0) & (np.gradient(h, axis=1) == 0)

    for key in PADDED_MAPS:
        rel = asset.file_name(key)
        try:
            pixels = asset.map(key).astype(np.float64)
        except NotRun as exc:
            results.append(CheckResult("padding", "skip", str(exc), file=rel))
            continue
        bg, tol = map_background(asset, key)
        is_bg = np.all(np.abs(pixels - bg) <= tol, axis=2)
        allowed_bg = is_bg[ir, ic]
        if key == "normal_derived":
            # derived from the padded height: flat where the copied heights are constant
            allowed_bg = allowed_bg | flat_height()
        unfilled = band & is_bg & ~allowed_bg
        polluted = beyond & ~is_bg
        f_unfilled = int(unfilled.sum()) / n_band if n_band else 0.0
        f_polluted = int(polluted.sum()) / n_beyond if n_beyond else 0.0
        problems = []
        if f_unfilled > config.padding_max_unfilled:
            r, c = np.argwhere(unfilled)[0]
            problems.append(f"{int(unfilled.sum())} of {n_band} texels within {pad} texels of a chart are not "
                            f"padded ({f_unfilled:.1%}; first at row {r}, column {c})")
        if f_polluted > config.padding_max_unfilled:
            r, c = np.argwhere(polluted)[0]
            problems.append(f"{int(polluted.sum())} of {n_beyond} texels beyond the padding are not the "
                            f"background ({f_polluted:.1%}; first at row {r}, column {c})")
        worst = max(f_unfilled, f_polluted)
        msg = f"{rel}: " + ("; ".join(problems) or (f"{n_band} texels padded to {pad} texels" if pad else
                                                    "no padding requested; background kept"))
        results.append(make_result("padding", not problems, msg, f"{worst:.4f}", f"<= {config.padding_max_unfilled}",
                                   "the map was not dilated (or was re-saved by a tool that cleared the "
                                   "background): re-bake; mip-maps will bleed the background into chart edges",
                                   rel, worst, {"unfilled": int(unfilled.sum()), "band": n_band,
                                            "beyond_not_background": int(polluted.sum()), "beyond": n_beyond}))
    return results

