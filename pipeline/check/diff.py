"""``parallax diff OLD NEW``: compare two bakes of the same asset map by map, with tolerances.

For CI when the pipeline or its settings change: every map of NEW is compared with OLD on the texels
both cover (and both hit), giving max / mean absolute differences (depth, height as a fraction of
OLD's height range, encoded normal rgb) and percentiles of the angle between decoded normals. Rows
use :class:`pipeline.check.results.CheckResult`, so the table / JSON / JUnit writers of
:mod:`pipeline.check.report` print them.
"""

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np

from pipeline.asset.folder import AssetFolder, ManifestError
from pipeline.asset.manifest import MANIFEST_NAME as MANIFEST
from pipeline.check.config import DiffConfig
from pipeline.check.results import CheckResult
from pipeline.errors import UserError


@dataclass(frozen=True)
class DiffReport:
    """Rows comparing ``new`` against ``old``.

    Attributes
    ----------
    old, new : str
        Asset folders.
    results : tuple of CheckResult
    seconds : float
    """

    old: str
    new: str
    results: tuple
    seconds: float = 0.0

    @property
    def path(self) -> str:
        """``OLD -> NEW``, the report's title."""
        return f"{self.old} -> {self.new}"

    def count(self, status: str) -> int:
        """Number of rows with ``status``."""
        return sum(r.status == status for r in self.results)

    @property
    def exit_code(self) -> int:
        """0 within tolerance, 1 over tolerance, 2 a comparison crashed (an ``error`` row)."""
        if self.count("error"):
            return 2
        return 1 if self.count("fail") else 0

    def to_dict(self) -> dict:
        """The report as JSON-serialisable values."""
        return {
            "old": self.old,
            "new": self.new,
            "exit_code": self.exit_code,
            "seconds": round(self.seconds, 3),
            "summary": {s: self.count(s) for s in ("pass", "warn", "skip", "fail", "error")},
            "results": [r.to_dict() for r in self.results],
        }


def _open(folder):
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError("asset folder not found" if not folder.exists() else "is not a folder", folder)
    try:
        return AssetFolder(folder, complete=True)
    except ManifestError as exc:
        raise UserError(f"cannot compare: {MANIFEST}: {exc.message}", folder) from None


def _load(asset, key):
    try:
        return asset.read_map(key).astype(np.float64)
    except UserError as exc:
        raise UserError(
            f"cannot compare: {asset.file_name(key)} is unusable: {' '.join(exc.message.split())}", asset.folder
        ) from None


def _mask(asset, key):
    return _load(asset, key)[:, :, 0] > 0.5


def abs_difference(old: np.ndarray, new: np.ndarray, where: np.ndarray) -> tuple:
    """Max and mean of ``|new - old|`` over ``where`` texels (all channels).

    Parameters
    ----------
    old, new : (H, W, C) float
    where : (H, W) bool

    Returns
    -------
    (max, mean) : (float, float)
        0 when ``where`` is empty.
    """
    if not where.any():
        return 0.0, 0.0
    d = np.abs(new - old)[where]
    return float(d.max()), float(d.mean())


def normal_angles(old: np.ndarray, new: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Angles between decoded unit normals ``n = 2 rgb - 1`` of two normal maps, degrees.

    Parameters
    ----------
    old, new : (H, W, 3) float
        Encoded rgb in [0, 1], the same green convention.
    where : (H, W) bool

    Returns
    -------
    (k,) float64
        One angle per ``where`` texel (vectors normalised first; zero vectors count as 180 deg).
    """
    a = old[where] * 2.0 - 1.0
    b = new[where] * 2.0 - 1.0
    den = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.where(den > 0, (a * b).sum(axis=1) / np.where(den > 0, den, 1.0), -1.0)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _row(name, file, ok, message, measured, threshold, value, details, advice):
    return CheckResult(name, "pass" if ok else "fail", message, measured, threshold, advice, file, value, details)


def diff_assets(
    old: Union[str, os.PathLike], new: Union[str, os.PathLike], config: Optional[DiffConfig] = None
) -> DiffReport:
    """Compare two baked asset folders.

    Parameters
    ----------
    old, new : str or os.PathLike
        Asset folders (``parallax bake --out``) of the same asset.
    config : DiffConfig, optional

    Returns
    -------
    DiffReport

    Raises
    ------
    UserError
        A folder is missing, its manifest is unusable or a map cannot be read (exit 2).
    """
    config = config or DiffConfig()
    start = time.perf_counter()
    a, b = _open(old), _open(new)
    rows = []
    advice = (
        "the new bake differs from the old one beyond tolerance: inspect the maps (parallax compare), "
        "and when the change is intended, accept it by updating the reference bake or the tolerances"
    )
    if a.resolution != b.resolution:
        rows.append(
            _row(
                "resolution",
                MANIFEST,
                False,
                f"{MANIFEST}: resolution changed from "
                f"{a.resolution[0]}x{a.resolution[1]} to {b.resolution[0]}x{b.resolution[1]}; maps "
                "are not compared",
                f"{b.resolution[0]}x{b.resolution[1]}",
                f"{a.resolution[0]}x{a.resolution[1]}",
                None,
                {},
                "compare bakes made at the same resolution",
            )
        )
        return DiffReport(str(old), str(new), tuple(rows), time.perf_counter() - start)
    if a.normal_y != b.normal_y:
        rows.append(
            _row(
                "conventions",
                MANIFEST,
                False,
                f"{MANIFEST}: normal_y changed from {a.normal_y!r} to {b.normal_y!r}",
                b.normal_y,
                a.normal_y,
                None,
                {},
                advice,
            )
        )

    cov_a, cov_b = _mask(a, "mask"), _mask(b, "mask")
    miss_a, miss_b = _mask(a, "misses"), _mask(b, "misses")
    total = cov_a.size
    for key, x, y, tol in (
        ("mask", cov_a, cov_b, config.mask_max_changed),
        ("misses", miss_a, miss_b, config.misses_max_changed),
    ):
        changed = int((x != y).sum())
        frac = changed / total
        rel = a.file_name(key)
        rows.append(
            _row(
                "changed",
                rel,
                frac <= tol,
                f"{rel}: {changed} of {total} texels changed ({frac:.3%}; old {int(x.sum())}, new {int(y.sum())} set)",
                f"{frac:.5f}",
                f"<= {tol}",
                frac,
                {"changed": changed, "old": int(x.sum()), "new": int(y.sum())},
                advice,
            )
        )

    both = cov_a & cov_b & ~miss_a & ~miss_b
    n_both = int(both.sum())
    rng = float(a.manifest["height"]["max"]) - float(a.manifest["height"]["min"])
    scale = rng if rng > 0 else 1.0
    for key, unit, tmax, tmean in (
        ("depth", 1.0, config.depth_max_abs, config.depth_mean_abs),
        ("height", scale, config.height_max_abs, config.height_mean_abs),
    ):
        rel = a.file_name(key)
        dmax, dmean = abs_difference(_load(a, key), _load(b, key), both)
        dmax, dmean = dmax / unit, dmean / unit
        ok = dmax <= tmax and dmean <= tmean
        what = "" if key == "depth" else " of the old height range"
        rows.append(
            _row(
                "abs",
                rel,
                ok,
                f"{rel}: |new - old| max {dmax:.4g}, mean {dmean:.3g}{what} on {n_both} texels",
                f"max {dmax:.4g}, mean {dmean:.3g}",
                f"max <= {tmax}, mean <= {tmean}",
                dmax,
                {
                    "max": dmax,
                    "mean": dmean,
                    "texels": n_both,
                    "height_range_old": rng,
                    "height_range_new": float(b.manifest["height"]["max"]) - float(b.manifest["height"]["min"]),
                },
                advice,
            )
        )
    for key in ("normal", "normal_derived"):
        rel = a.file_name(key)
        old_n, new_n = _load(a, key), _load(b, key)
        dmax, dmean = abs_difference(old_n, new_n, both)
        rows.append(
            _row(
                "abs",
                rel,
                dmax <= config.normal_max_abs and dmean <= config.normal_mean_abs,
                f"{rel}: |new - old| rgb max {dmax:.4g}, mean {dmean:.3g} on {n_both} texels",
                f"max {dmax:.4g}, mean {dmean:.3g}",
                f"max <= {config.normal_max_abs}, mean <= {config.normal_mean_abs}",
                dmax,
                {"max": dmax, "mean": dmean},
                advice,
            )
        )
        if a.normal_y != b.normal_y:
            new_n = new_n.copy()
            new_n[:, :, 1] = 1.0 - new_n[:, :, 1]  # compare the same geometric direction
        ang = normal_angles(old_n, new_n, both)
        p50, p99, amax = (np.percentile(ang, [50, 99]).tolist() + [float(ang.max())]) if ang.size else (0.0, 0.0, 0.0)
        ok = p50 <= config.normal_p50_deg and p99 <= config.normal_p99_deg and amax <= config.normal_max_deg
        rows.append(
            _row(
                "angle",
                rel,
                ok,
                f"{rel}: normal angle p50 {p50:.3f}, p99 {p99:.3f}, max {amax:.3f} deg on {n_both} texels",
                f"p50 {p50:.3g}, p99 {p99:.3g}, max {amax:.3g} deg",
                f"<= {config.normal_p50_deg}, {config.normal_p99_deg}, {config.normal_max_deg} deg",
                p99,
                {"p50": p50, "p99": p99, "max": amax, "texels": n_both},
                advice,
            )
        )
    return DiffReport(str(old), str(new), tuple(rows), time.perf_counter() - start)
