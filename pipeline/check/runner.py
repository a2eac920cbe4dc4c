"""``parallax check`` as a library call: run every check on a baked asset folder.

A baked asset (docs/ASSET_FORMAT.md) is checked by :func:`check_asset`, which runs every function
in :data:`CHECKS` (plus any extra checks the caller passes, such as the golden-render regression
that the command line adds from the render side) and returns an :class:`AssetReport` of
:class:`CheckResult` rows. Every check can fail, and every failure message starts with the file
concerned. docs/CHECKS.md describes each check, its default threshold and what to do when it
fails.

A check that cannot run because something it needs is broken (a file failed an earlier check)
reports ``skip`` naming the cause; a bug inside a check reports ``error``. Exit codes: 0 every
check passed (warnings allowed), 1 a check failed, 2 a check could not run at all (``error``).
"""

import dataclasses
import os
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Optional, Union

from pipeline.check.asset import MANIFEST, CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.files import check_decode, check_files, check_formats, check_manifest
from pipeline.check.green import check_normal_green
from pipeline.check.maps import (
    check_coverage,
    check_depth,
    check_finite,
    check_height_range,
    check_misses,
    check_normal_unit,
    check_pack,
    check_padding,
)
from pipeline.check.mesh import check_glb_material, check_glb_tangents, check_glb_tangents_regenerated, check_glb_uvs
from pipeline.check.results import AssetReport, CheckResult, NotRun
from pipeline.check.structure import check_glb_structure
from pipeline.check.validator import check_gltf_validator
from pipeline.errors import UserError

CHECKS = (
    check_manifest,
    check_files,
    check_formats,
    check_decode,
    check_finite,
    check_height_range,
    check_depth,
    check_pack,
    check_normal_unit,
    check_normal_green,
    check_coverage,
    check_misses,
    check_padding,
    check_glb_structure,
    check_gltf_validator,
    check_glb_tangents,
    check_glb_uvs,
    check_glb_tangents_regenerated,
    check_glb_material,
)
"""Every check in the order they run; each is ``f(asset: CheckedAsset, config) -> CheckResult or list``."""


def check_name(fn: Callable) -> str:
    """The row name of check function ``fn`` (``check_padding`` -> ``padding``; partials by their function)."""
    while hasattr(fn, "func"):  # functools.partial
        fn = fn.func
    return fn.__name__.removeprefix("check_")


def run_check(fn: Callable, asset: CheckedAsset, config: CheckConfig, **kwargs: object) -> list:
    """Run one check, turning NotRun into ``skip`` and an unexpected exception into ``error``.

    Parameters
    ----------
    fn : callable
        ``fn(asset, config, **kwargs) -> CheckResult or list of CheckResult``.
    asset : CheckedAsset
    config : CheckConfig
    **kwargs
        Passed to ``fn``.

    Returns
    -------
    list of CheckResult
        Each with ``seconds`` = the check's wall time shared equally by its rows.
    """
    start = time.perf_counter()
    try:
        out = fn(asset, config, **kwargs)
        out = list(out) if isinstance(out, (list, tuple)) else [out]
    except NotRun as exc:
        out = [CheckResult(check_name(fn), "skip", f"not run: {exc}")]
    except Exception as exc:  # a bug in a check must not hide the other checks' results
        out = [
            CheckResult(
                check_name(fn),
                "error",
                f"{type(exc).__name__}: {exc}",
                advice="this is a bug in parallax check: please report it with the asset",
                details={"traceback": traceback.format_exc(limit=6)},
            )
        ]
    share = (time.perf_counter() - start) / max(len(out), 1)
    return [dataclasses.replace(row, seconds=share) for row in out]


def check_asset(
    folder: Union[str, os.PathLike],
    config: Optional[CheckConfig] = None,
    extra: Sequence[Callable] = (),
    band_rows: Optional[int] = None,
) -> AssetReport:
    """Run every check on a baked asset folder.

    Parameters
    ----------
    folder : str or os.PathLike
        Asset folder (``parallax bake --out``).
    config : CheckConfig, optional
        Thresholds (default: ``CheckConfig()``).
    extra : sequence of callable
        More checks ``f(asset, config)`` run after :data:`CHECKS` when the manifest is usable,
        e.g. ``functools.partial(check_golden, golden=DIR, update=False)`` (``parallax check
        --golden``; the render side provides ``check_golden``, this package never imports it).
    band_rows : int, optional
        Rows per band when maps are streamed (:class:`CheckedAsset`; the results do not depend
        on it, only memory and time do).

    Returns
    -------
    AssetReport

    Raises
    ------
    UserError
        ``folder`` does not exist or is not a folder (exit 2: could not run).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError("asset folder not found" if not folder.exists() else "is not a folder", folder)
    config = config or CheckConfig()
    asset = CheckedAsset(folder, band_rows=band_rows)
    start = time.perf_counter()
    checks = CHECKS
    results = run_check(checks[0], asset, config)
    if asset.manifest is None:
        results += [CheckResult(check_name(fn), "skip", f"not run: {MANIFEST} could not be used") for fn in checks[1:]]
    else:
        for fn in tuple(checks[1:]) + tuple(extra):
            results += run_check(fn, asset, config)
    return AssetReport(str(folder), tuple(results), time.perf_counter() - start)
