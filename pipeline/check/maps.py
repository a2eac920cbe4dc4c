"""Checks of the baked maps' contents: finite values, the recorded height range, depth against
height, the packed texture, unit normals, coverage, misses and padding (docs/CHECKS.md).

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1.
"""

from typing import Optional

import numpy as np

from pipeline.check.asset import MANIFEST, NORMAL_MAPS, PADDED_MAPS, CheckedAsset, decode_normals
from pipeline.check.config import QUANTUM_16, CheckConfig
from pipeline.check.results import CheckResult, NotRun, fmt, make_result


class Extreme:
    """The largest (or smallest) value over bands, NaN ignored, and the first texel (row-major)
    that holds it: ``np.nanmax`` / ``np.nanargmax`` of the whole image, band by band.

    Attributes
    ----------
    value : float
        NaN until a band held a number.
    where : (int, int) or None
        (row, column) in the image.
    """

    def __init__(self, largest: bool = True) -> None:
        self.largest = largest
        self.value = float("nan")
        self.where: Optional[tuple] = None

    def update(self, values: np.ndarray, r0: int) -> Optional[tuple]:
        """Take band ``values`` (rows, W) starting at image row ``r0``; returns the band's
        (row, column) of a new extreme, else None."""
        if values.size == 0 or np.isnan(values).all():
            return None
        v = float(np.nanmax(values) if self.largest else np.nanmin(values))
        if self.where is not None and not (v > self.value if self.largest else v < self.value):
            return None
        r, c = np.unravel_index(int(np.nanargmax(values) if self.largest else np.nanargmin(values)), values.shape)
        self.value, self.where = v, (r0 + int(r), int(c))
        return int(r), int(c)


def check_finite(asset: CheckedAsset, config: CheckConfig) -> list:
    """No NaN or Inf in any map."""
    results = []
    for key in asset.map_keys():
        rel = asset.file_name(key)
        n = n_nan = n_inf = 0
        first = None
        try:
            for band in asset.bands(key):
                pixels = band.maps[0]
                bad = ~np.isfinite(pixels).all(axis=2)
                count = int(bad.sum())
                if count:
                    n += count
                    n_nan += int(np.isnan(pixels).sum())
                    n_inf += int(np.isinf(pixels).sum())
                    if first is None:
                        r, c = np.argwhere(bad)[0]
                        first = (band.r0 + int(r), int(c))
        except NotRun as exc:
            results.append(CheckResult("finite", "skip", str(exc), file=rel))
            continue
        msg = f"{rel}: no NaN or Inf"
        details = {}
        if n:
            r, c = first
            msg = f"{rel}: {n} texel(s) hold NaN or Inf ({n_nan} NaN, {n_inf} Inf values), first at row {r}, column {c}"
            details = {"texels": n, "first": [r, c]}
        results.append(
            make_result(
                "finite",
                n == 0,
                msg,
                str(n),
                "0",
                "a ray or division produced NaN/Inf: re-bake; if it persists, report the "
                "inputs (degenerate low-poly triangles are the usual cause)",
                rel,
                n,
                details,
            )
        )
    return results


def check_height_range(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The manifest's ``height.min/max`` equal the measured range of ``height.exr`` over covered texels
    that hit, and ``parallax.depth_of_zero_height`` / ``height_scale_uv`` follow from it.
    """
    manifest = asset.need_manifest()
    hit = asset.hit()
    lows, highs = [], []
    for band in asset.bands("height"):
        height = band.maps[0][:, :, 0]
        values = height[hit[band.r0 : band.r1] & np.isfinite(height)]
        if values.size:
            lows.append(values.min())
            highs.append(values.max())
    del hit
    rel = asset.file_name("height")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    advice = "asset.json and height.exr disagree: re-bake (do not edit maps or the manifest by hand)"
    if not lows:
        return make_result(
            "height_range",
            False,
            f"{rel}: no covered texel hit the high-poly, no height range",
            advice="check the high/low pairing and --front/--back distances",
            file=rel,
        )
    mmin, mmax = float(min(lows)), float(max(highs))
    scale = max(hmax - hmin, 1.0 if hmax == hmin else 0.0)
    tol = config.height_range_tolerance * scale
    err = max(abs(mmin - hmin), abs(mmax - hmax))
    problems = []
    if err > tol:
        problems.append(
            f"covered texels range over [{fmt(mmin)}, {fmt(mmax)}] but {MANIFEST} records [{fmt(hmin)}, {fmt(hmax)}]"
        )
    par = manifest["parallax"]
    if hmax > hmin:
        d0 = min(max(hmax / (hmax - hmin), 0.0), 1.0)
        if abs(float(par["depth_of_zero_height"]) - d0) > 1e-6 + config.height_range_tolerance:
            problems.append(
                f"parallax.depth_of_zero_height is {fmt(par['depth_of_zero_height'])}, the range gives {fmt(d0)}"
            )
    hs = (hmax - hmin) * float(par["uv_per_object_unit"])
    if abs(float(par["height_scale_uv"]) - hs) > 1e-6 * max(1.0, abs(hs)) + config.height_range_tolerance * abs(hs):
        problems.append(
            f"parallax.height_scale_uv is {fmt(par['height_scale_uv'])}, (max - min) * "
            f"uv_per_object_unit gives {fmt(hs)}"
        )
    return make_result(
        "height_range",
        not problems,
        f"{rel}: " + ("; ".join(problems) or f"range [{fmt(mmin)}, {fmt(mmax)}] matches {MANIFEST}"),
        fmt(err),
        f"<= {fmt(tol)}",
        advice,
        rel,
        err,
        {"measured": [mmin, mmax], "recorded": [hmin, hmax]},
    )


def check_depth(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """``depth.png`` lies in [0, 1] and equals (h_max - h) / (h_max - h_min) of ``height.exr`` on covered
    texels that hit, within ``depth_tolerance`` (16-bit quantisation).
    """
    manifest = asset.need_manifest()
    covered_hit = asset.hit()
    rel = asset.file_name("depth")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    out_of_range = n_bad = n_hit = 0
    worst = Extreme()
    at_worst = (0.0, 0.0)  # depth, expected at the worst texel
    inverted = []
    for band in asset.bands("depth", "height"):
        depth = band.maps[0][:, :, 0].astype(np.float64)
        height = band.maps[1][:, :, 0].astype(np.float64)
        hit = covered_hit[band.r0 : band.r1] & np.isfinite(height) & np.isfinite(depth)
        out_of_range += int(((depth < 0) | (depth > 1)).sum())
        if hmax > hmin:
            expected = np.clip((hmax - height) / (hmax - hmin), 0.0, 1.0)
        else:
            expected = np.zeros_like(height)
        err = np.abs(depth - expected)
        err[~hit] = 0.0
        at = worst.update(err, band.r0)
        if at is not None:
            at_worst = (float(depth[at]), float(expected[at]))
        n_bad += int((err > config.depth_tolerance).sum())
        n_hit += int(hit.sum())
        if hit.any():
            inverted.append(np.abs(depth - (1.0 - expected))[hit].max())
    del covered_hit
    max_err = worst.value if n_hit else 0.0
    problems = []
    if out_of_range:
        problems.append(f"{out_of_range} texel(s) outside [0, 1]")
    if n_bad:
        r, c = worst.where
        problems.append(
            f"{n_bad} covered texel(s) differ from (h_max - h) / (h_max - h_min) of "
            f"{asset.file_name('height')} by more than {fmt(config.depth_tolerance)} "
            f"(worst {fmt(max_err)} at row {r}, column {c}: depth {fmt(at_worst[0])}, "
            f"expected {fmt(at_worst[1])})"
        )
        if n_hit and n_bad > 0.5 * n_hit:
            if max(inverted) <= config.depth_tolerance * 2:
                problems.append("depth looks inverted (white = highest): depth must be white = deep")
    msg = f"{rel}: " + ("; ".join(problems) or f"matches height within {fmt(max_err)} on {n_hit} texels")
    return make_result(
        "depth",
        not problems,
        msg,
        fmt(max_err),
        f"<= {fmt(config.depth_tolerance)}",
        "depth.png does not follow height.exr and the recorded range: re-bake; a tool that rewrote "
        "depth.png may have rescaled, inverted or 8-bit quantised it",
        rel,
        max_err,
        {"texels_over": n_bad, "out_of_range": out_of_range},
    )


def check_pack(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """``normal_depth.png`` is exactly ``normal.png`` (RGB) and ``depth.png`` (A)."""
    rgb, alpha = [], []
    for band in asset.bands("normal_depth", "normal", "depth"):
        pack, normal, depth = band.maps
        rgb.append(np.abs(pack[:, :, :3] - normal).max())
        alpha.append(np.abs(pack[:, :, 3:] - depth).max())
    rel = asset.file_name("normal_depth")
    d_rgb = float(np.max(rgb)) * 65535.0  # np.max: a NaN anywhere is the result, as over the whole map
    d_a = float(np.max(alpha)) * 65535.0
    worst = max(d_rgb, d_a)
    ok = worst <= 0.5
    msg = (
        f"{rel}: RGB equals {asset.file_name('normal')} and A equals {asset.file_name('depth')}"
        if ok
        else f"{rel}: differs from its sources by up to {d_rgb:.0f} (RGB vs {asset.file_name('normal')}) and "
        f"{d_a:.0f} (A vs {asset.file_name('depth')}) 16-bit steps"
    )
    return make_result(
        "pack",
        ok,
        msg,
        f"{worst:.0f} steps",
        "0 steps",
        "the packed texture is stale or was rebuilt separately: re-bake",
        rel,
        worst,
    )


def check_normal_unit(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every texel of each normal map decodes (n = 2 rgb - 1) to unit length within
    ``normal_length_tolerance`` and has tangent-space z > ``normal_min_z``.
    """
    results = []
    w, h = asset.resolution
    for key in NORMAL_MAPS:
        rel = asset.file_name(key)
        longest, lowest = Extreme(), Extreme(largest=False)
        rgb_at_longest = None
        bad_length = bad_z = 0
        try:
            for band in asset.bands(key):
                n = decode_normals(band.maps[0], asset.normal_y)
                length_err = np.abs(np.sqrt((n * n).sum(axis=2)) - 1.0)
                at = longest.update(length_err, band.r0)
                if at is not None:
                    rgb_at_longest = band.maps[0][at]
                bad_length += int((length_err > config.normal_length_tolerance).sum())
                z = n[:, :, 2]
                lowest.update(z, band.r0)
                bad_z += int((z <= config.normal_min_z).sum())
        except NotRun as exc:
            results.append(CheckResult("normal_unit", "skip", str(exc), file=rel))
            results.append(CheckResult("normal_z", "skip", str(exc), file=rel))
            continue
        worst = longest.value
        bad = bad_length
        msg = f"{rel}: all texels unit length within {fmt(worst)}"
        if bad:
            r, c = longest.where
            msg = (
                f"{rel}: {bad} texel(s) are not unit length (worst | |n| - 1 | = {fmt(worst)} at row {r}, "
                f"column {c}, rgb {np.round(rgb_at_longest, 4).tolist()})"
            )
        results.append(
            make_result(
                "normal_unit",
                bad == 0,
                msg,
                fmt(worst),
                f"<= {fmt(config.normal_length_tolerance)}",
                "the map was not normalised before encoding, was 8-bit quantised, resized or "
                "blurred: re-bake; never resample a normal map without renormalising",
                rel,
                worst,
                {"texels_over": bad},
            )
        )
        zmin = lowest.value
        bad = bad_z
        fraction = bad / (w * h)
        ok = fraction <= config.normal_z_max_fraction
        msg = f"{rel}: every texel has z > {fmt(config.normal_min_z)} (min {fmt(zmin)})"
        if bad:
            r, c = lowest.where
            msg = (
                f"{rel}: {bad} texel(s) ({fraction:.2%}) point into the surface (z <= {fmt(config.normal_min_z)}; "
                f"min z = {fmt(zmin)} at row {r}, column {c})"
            )
        threshold = f"z > {fmt(config.normal_min_z)}" + (
            f" on {1 - config.normal_z_max_fraction:.2%}" if config.normal_z_max_fraction else ""
        )
        results.append(
            make_result(
                "normal_z",
                ok,
                msg,
                fmt(zmin),
                threshold,
                "the blue channel is inverted or it is not a tangent-space map (object-space maps "
                "have z < 0): re-bake; a few such texels are rays that hit the high-poly's far "
                "side: shorten --front/--back or use a cage, or allow them with "
                "normal_z_max_fraction",
                rel,
                zmin,
                {"texels_over": bad, "fraction": fraction},
            )
        )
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
        problems.append(
            f"{MANIFEST} stats say {stats['covered']} of {stats['texels']} texels covered "
            f"({stats['coverage']}), the mask has {n} of {total}"
        )
    return make_result(
        "coverage",
        not problems,
        f"{rel}: " + ("; ".join(problems) or f"covers {coverage:.1%}"),
        f"{coverage:.4f}",
        f">= {config.min_coverage}",
        "the UV charts use little of the texture: repack the low-poly's UVs (or let parallax "
        "unwrap with --unwrap force) or lower min_coverage for this asset",
        rel,
        coverage,
        {"covered": n, "texels": total},
    )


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
        problems.append(
            f"{n_miss} of {n_cov} covered texels missed the high-poly ({rate:.2%} > {config.max_miss_rate:.2%})"
        )
    outside = int((missed & ~covered).sum())
    if outside:
        problems.append(f"{outside} miss texel(s) lie outside {asset.file_name('mask')}")
    if stats["misses"] != n_miss or abs(stats["miss_rate"] - rate) > 0.5 / max(n_cov, 1):
        problems.append(f"{MANIFEST} stats say {stats['misses']} misses ({stats['miss_rate']}), the map has {n_miss}")
    return make_result(
        "misses",
        not problems,
        f"{rel}: " + ("; ".join(problems) or f"miss rate {rate:.2%}"),
        f"{rate:.4f}",
        f"<= {config.max_miss_rate}",
        "rays did not reach the high-poly: raise --front/--back (ray distances), use a cage, "
        "or check that the high and low meshes are aligned and at the same scale",
        rel,
        rate,
        {"misses": n_miss, "covered": n_cov},
    )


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
    value = {
        "height": np.array([0.0]),
        "depth": np.array([d0]),
        "normal": flat,
        "normal_derived": flat,
        "normal_depth": np.array([0.5, 0.5, 1.0, d0]),
    }[key]
    tol = 0.0 if key == "height" else 1.01 * QUANTUM_16  # 0.5 rounds to either neighbouring code
    return value, tol


class PackedFlags:
    """An (H, W) bool map kept as bits (``np.packbits`` along rows: 1 bit a texel).

    ``padding`` holds one per padded map, and looks texels up anywhere in the image.
    """

    def __init__(self, height: int, width: int) -> None:
        self.width = width
        self.bits = np.zeros((height, (width + 7) // 8), np.uint8)

    def put(self, r0: int, flags: np.ndarray) -> None:
        """Set rows ``r0 <= r < r0 + len(flags)`` from (rows, W) bool ``flags``."""
        self.bits[r0 : r0 + len(flags)] = np.packbits(flags, axis=1)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        """(r1 - r0, W) bool."""
        return np.unpackbits(self.bits[r0:r1], axis=1, count=self.width).astype(bool)

    def at(self, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The flags at texels (r, c) (int arrays of one shape), bool of that shape."""
        return ((self.bits[r, c >> 3] >> (7 - (c & 7)).astype(np.uint8)) & 1).astype(bool)


def _background_flags(asset, key):
    """Texels of map ``key`` equal to its background (:func:`map_background`), streamed; PackedFlags."""
    w, h = asset.resolution
    bg, tol = map_background(asset, key)
    flags = PackedFlags(h, w)
    for band in asset.bands(key):
        flags.put(band.r0, np.all(np.abs(band.maps[0].astype(np.float64) - bg) <= tol, axis=2))
    return flags


def _flat_height(asset):
    """Where ``np.gradient`` of the float32 height is 0 along both axes, streamed with one row of
    halo (a band's central differences are then exactly the whole image's); PackedFlags."""
    w, h = asset.resolution
    flat = PackedFlags(h, w)
    for band in asset.bands("height", halo=1):
        window = band.maps[0][:, :, 0]
        core = band.core
        flat.put(band.r0, (np.gradient(window, axis=0)[core] == 0) & (np.gradient(window, axis=1)[core] == 0))
    return flat


def check_padding(asset: CheckedAsset, config: CheckConfig) -> list:
    """Every texel within ``padding`` texels (Euclidean) of a covered texel is filled, i.e. differs from
    the background, unless its nearest covered texel itself has the background value (or, for
    ``normal_derived``, the padded height is flat there: the map is derived after padding); texels
    further than padding + 1 keep the background.

    The distance transform runs band by band with ``padding + 2`` rows of halo: a texel within
    padding + 1 of a covered texel has that texel within the halo, so its distance and nearest
    covered texel are the whole image's, and a texel further away stays further in the band.
    """
    from scipy.ndimage import distance_transform_edt

    manifest = asset.need_manifest()
    pad = int(manifest["padding"])
    covered = asset.covered()
    if not covered.any():
        return [
            make_result(
                "padding",
                False,
                f"{asset.file_name('mask')}: no covered texels to pad from",
                file=asset.file_name("mask"),
            )
        ]
    skipped, is_bg = {}, {}
    for key in PADDED_MAPS:
        try:
            is_bg[key] = _background_flags(asset, key)
        except NotRun as exc:
            skipped[key] = CheckResult("padding", "skip", str(exc), file=asset.file_name(key))
    flat = _flat_height(asset) if "normal_derived" in is_bg else None
    counts = {key: {"unfilled": 0, "polluted": 0, "first_unfilled": None, "first_polluted": None} for key in is_bg}
    n_band = n_beyond = 0
    h = covered.shape[0]
    halo = pad + 2
    step = max(asset.band_rows, 2 * halo)
    for r0 in range(0, h, step):
        r1 = min(h, r0 + step)
        w0, w1 = max(0, r0 - halo), min(h, r1 + halo)
        uncovered = ~covered[r0:r1]
        window = covered[w0:w1]
        if window.any():
            dist, (ir, ic) = distance_transform_edt(~window, return_indices=True)
            core = slice(r0 - w0, r1 - w0)
            dist, ir, ic = dist[core], ir[core] + w0, ic[core]
            band = uncovered & (dist <= pad)
            beyond = uncovered & (dist > pad + 1)
            del dist
        else:  # no covered texel within the halo: every texel is beyond the padding
            ir = ic = None
            band = np.zeros_like(uncovered)
            beyond = uncovered
        n_band += int(band.sum())
        n_beyond += int(beyond.sum())
        for key, flags in is_bg.items():
            bg = flags.rows(r0, r1)
            allowed_bg = flags.at(ir, ic) if ir is not None else np.zeros_like(bg)
            if key == "normal_derived":
                # derived from the padded height: flat where the copied heights are constant
                allowed_bg = allowed_bg | flat.rows(r0, r1)
            tally = counts[key]
            for name, where in (("unfilled", band & bg & ~allowed_bg), ("polluted", beyond & ~bg)):
                k = int(where.sum())
                if k:
                    tally[name] += k
                    if tally[f"first_{name}"] is None:
                        r, c = np.argwhere(where)[0]
                        tally[f"first_{name}"] = (r0 + int(r), int(c))
    results = []
    for key in PADDED_MAPS:
        if key in skipped:
            results.append(skipped[key])
            continue
        rel = asset.file_name(key)
        tally = counts[key]
        n_unfilled, n_polluted = tally["unfilled"], tally["polluted"]
        f_unfilled = n_unfilled / n_band if n_band else 0.0
        f_polluted = n_polluted / n_beyond if n_beyond else 0.0
        problems = []
        if f_unfilled > config.padding_max_unfilled:
            r, c = tally["first_unfilled"]
            problems.append(
                f"{n_unfilled} of {n_band} texels within {pad} texels of a chart are not "
                f"padded ({f_unfilled:.1%}; first at row {r}, column {c})"
            )
        if f_polluted > config.padding_max_unfilled:
            r, c = tally["first_polluted"]
            problems.append(
                f"{n_polluted} of {n_beyond} texels beyond the padding are not the "
                f"background ({f_polluted:.1%}; first at row {r}, column {c})"
            )
        worst = max(f_unfilled, f_polluted)
        msg = f"{rel}: " + (
            "; ".join(problems)
            or (f"{n_band} texels padded to {pad} texels" if pad else "no padding requested; background kept")
        )
        results.append(
            make_result(
                "padding",
                not problems,
                msg,
                f"{worst:.4f}",
                f"<= {config.padding_max_unfilled}",
                "the map was not dilated (or was re-saved by a tool that cleared the "
                "background): re-bake; mip-maps will bleed the background into chart edges",
                rel,
                worst,
                {"unfilled": n_unfilled, "band": n_band, "beyond_not_background": n_polluted, "beyond": n_beyond},
            )
        )
    return results
