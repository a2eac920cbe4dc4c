"""The worker's side of ``parallax batch``: the task that bakes and checks one asset.

Tasks run in a Dask worker's thread pool. :class:`NativeLibraries` imports the native mesh
libraries on the worker's main thread when it starts: pymeshlab loaded first from another thread
corrupts the process's heap at exit (glibc aborts with "malloc_consolidate(): unaligned fastbin
chunk detected" in a static destructor of libmeshlab-common), seen after a few bakes.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from distributed.diagnostics.plugin import WorkerPlugin

from parallax.batch import incremental
from pipeline.asset.files import file_sha256
from pipeline.bake.rays import THREADS_ENV, available_cpus
from pipeline.errors import UserError

if TYPE_CHECKING:
    from distributed import Worker

    from parallax.batch.library import AssetEntry
    from pipeline.check.results import AssetReport

# Test-only: "NAME=MARKER" makes the worker baking NAME exit abruptly mid-bake (after the
# high-poly is loaded) when MARKER does not exist yet, creating it: a worker killed once.
# "NAME=" (no marker) kills it on every attempt.
CRASH_ENV = "PARALLAX_BATCH_TEST_CRASH"

# imported on the worker's main thread before any task (see the module docstring)
NATIVE_MODULES = ("pymeshlab", "fast_simplification")


def pipeline_api() -> tuple[Callable[..., dict[str, Any]], Callable[..., AssetReport]]:
    """``(bake, check_asset)``: the one place the batch imports the pipeline's entry points."""
    from pipeline.bake import bake
    from pipeline.check import check_asset

    return bake, check_asset


class NativeLibraries(WorkerPlugin):
    """Imports :data:`NATIVE_MODULES` when a worker starts, on its event-loop (main) thread."""

    name = "parallax-native-libraries"

    def setup(self, worker: Worker) -> None:
        import importlib

        for module in NATIVE_MODULES:
            try:
                importlib.import_module(module)
            except ImportError:  # the bake names what to install when it needs it
                pass


def bake_asset(entry: AssetEntry, out: str, threads: int | None = None) -> dict[str, Any]:
    """Bake one asset into ``OUT/NAME/``, check it and write its ``batch.json`` (a Dask task).

    Parameters
    ----------
    entry : parallax.batch.library.AssetEntry
    out : str
        Absolute output folder, shared with the driver.
    threads : int, optional
        Bake threads (``$PARALLAX_THREADS``); default: this worker's cores // its task slots.

    Returns
    -------
    dict
        Small: status ``baked`` or ``failed``, message, input hashes, key, timings, statistics,
        check summary and rows.
    """
    start = time.perf_counter()
    os.environ[THREADS_ENV] = str(threads or _worker_threads())
    worker = _worker_address()
    bake, check_asset = pipeline_api()
    folder = os.path.join(out, entry.name)
    try:
        hashes = incremental.hash_files(entry.inputs().values())
        key = incremental.asset_key(entry, hashes)
        manifest = bake(entry.bake_config(folder, quiet=True), log=_crash_hook(entry.name))
    except UserError as exc:
        return failed_result(entry, one_line(str(exc)), start, worker)
    t_bake = time.perf_counter() - start
    report = check_asset(folder)
    t_check = time.perf_counter() - start - t_bake
    result = {
        "name": entry.name,
        "status": "baked",
        "message": "",
        "worker": worker,
        "inputs": {role: {"path": path, "sha256": hashes.get(path)} for role, path in entry.inputs().items()},
        "key_sha256": incremental.key_digest(key),
        "baked_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "timings": {
            "bake_s": round(t_bake, 3),
            "check_s": round(t_check, 3),
            "total_s": round(time.perf_counter() - start, 3),
            "stages_s": manifest["stats"]["timings_s"],
        },
        "stats": asset_stats(manifest),
        "check": check_summary(report),
    }
    incremental.write_record(
        folder,
        {
            "key": key,
            "key_sha256": result["key_sha256"],
            "manifest_sha256": file_sha256(os.path.join(folder, "asset.json")),
            "result": result,
        },
    )
    return result


def asset_stats(manifest: dict[str, Any]) -> dict[str, Any]:
    """The numbers the report shows, from a manifest."""
    st = manifest["stats"]
    return {
        "resolution": manifest["resolution"][0],
        "coverage": st["coverage"],
        "miss_rate": st["miss_rate"],
        "charts": st["charts"],
        "height_min": manifest["height"]["min"],
        "height_max": manifest["height"]["max"],
        "bake_s": st["total_s"],
    }


def check_summary(report: AssetReport) -> dict[str, Any]:
    """Exit code, status counts and every row of a ``pipeline.check`` report, as plain data."""
    rows = [r.to_dict() for r in report.results]
    counts = {}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    return {
        "exit_code": report.exit_code,
        "counts": counts,
        "seconds": round(report.seconds, 3),
        "failed": [r["label"] for r in rows if r["status"] in ("fail", "error")],
        "rows": rows,
    }


def failed_result(entry: AssetEntry, message: str, start: float, worker: str | None) -> dict[str, Any]:
    """The result of an asset that failed: ``message`` and no statistics."""
    return {
        "name": entry.name,
        "status": "failed",
        "message": message,
        "worker": worker,
        "inputs": {role: {"path": path, "sha256": None} for role, path in entry.inputs().items()},
        "key_sha256": None,
        "baked_at": None,
        "timings": {"total_s": round(time.perf_counter() - start, 3)},
        "stats": None,
        "check": None,
    }


def _worker_address():
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None


def _worker_threads():
    """The worker's share of the machine: its cores // the tasks it runs at once."""
    try:
        from distributed import get_worker

        slots = max(1, int(get_worker().state.nthreads))
    except (ImportError, ValueError, AttributeError):
        slots = 1
    return max(1, available_cpus() // slots)


def _crash_hook(name):
    """The bake's log callback; with the test-only ``$PARALLAX_BATCH_TEST_CRASH`` it kills this
    process the first time NAME logs (see :data:`CRASH_ENV`)."""
    spec = os.environ.get(CRASH_ENV, "")
    target, _, marker = spec.partition("=")
    if not spec or target != name:
        return lambda line: None

    def log(line):
        if not marker:
            os._exit(70)
        if not os.path.exists(marker):
            with open(marker, "w") as f:
                f.write(f"{os.getpid()}\n")
            sys.stdout.flush()
            os._exit(70)

    return log


def one_line(text: object) -> str:
    """Whitespace collapsed, at most 300 characters: a message for one report line."""
    text = " ".join(str(text).split())
    return text if len(text) <= 300 else text[:297] + "..."
