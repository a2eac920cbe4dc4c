"""Bake and check a library on Dask: a LocalCluster of worker processes, or an existing cluster.

The driver (the ``parallax batch`` process) hashes the inputs, decides which assets are up to
date (``incremental``), and submits one task per asset to bake (``worker.bake_asset``). A task
takes paths, not meshes: workers read the inputs and write ``OUT/NAME/`` through shared paths and
return a small dict (status, message, statistics, check rows). The bake stages each asset beside
its folder and swaps it in (``pipeline.asset.output``), so a worker that dies mid-asset leaves no
half-written folder; its staging folder is cleaned up by the retry's bake, and by the driver
before and after the run.

Failures stay with their asset: a ``UserError`` (a broken mesh, an unusable option) makes the
asset ``failed`` with its one-line message, and is not retried (it would fail again). A worker
that dies (killed, out of memory) has its task run once more on another worker; a second death,
or an unexpected exception after one retry, makes the asset ``failed`` too.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional

from parallax.batch import incremental
from pipeline.bake.rays import available_cpus
from pipeline.errors import UserError

if TYPE_CHECKING:
    from parallax.batch.library import Library

ENGINE = "dask"
STATUSES = ("baked", "up-to-date", "failed")


@dataclass(frozen=True)
class RunOptions:
    """How ``parallax batch`` runs.

    Attributes
    ----------
    out : str
        Output folder: one asset folder per library entry, plus the reports.
    workers : int or None
        LocalCluster worker processes (default: the cores this process may use).
    memory_limit : str or int or None
        Per-worker memory limit, bytes or a Dask size string ('4GB'); default: total / workers.
        A worker over it is restarted by its nanny and its asset retried once.
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://host:8786``): run there instead.
    rebake_all : bool
        Bake every asset, up to date or not.
    threads : int or None
        Threads of each bake (rays, shading; default: cores // workers on a LocalCluster, the
        worker's cores // its task slots on a cluster).
    """

    out: str
    workers: Optional[int] = None
    memory_limit: object = None
    scheduler: Optional[str] = None
    rebake_all: bool = False
    threads: Optional[int] = None

    def __post_init__(self):
        if self.workers is not None and not (1 <= self.workers <= 1024):
            raise UserError(f"--workers {self.workers} is out of range: use 1 .. 1024")
        if self.threads is not None and self.threads < 1:
            raise UserError(f"threads {self.threads} must be at least 1")
        if self.scheduler is not None and self.workers is not None:
            raise UserError("--workers starts a local cluster: it cannot be combined with --scheduler")


def memory_bytes(value: str | int | None, workers: int) -> int:
    """Per-worker memory limit in bytes: ``value`` (bytes or '4GB', '500MiB'), default total / workers."""
    from dask.utils import parse_bytes
    from distributed.system import MEMORY_LIMIT

    if value in (None, "", "auto"):
        return int(MEMORY_LIMIT // workers)
    try:
        limit = int(parse_bytes(value)) if isinstance(value, str) else int(value)
    except (ValueError, TypeError):
        raise UserError(f"--memory-limit {value!r}: give bytes or a size such as 4GB or 512MiB") from None
    if limit < 64 * 2**20:
        raise UserError(f"--memory-limit {value!r} is under 64 MiB: a worker cannot bake in that")
    return limit


def run_library(
    library: Library, options: RunOptions, progress: Callable[[dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Bake and check every asset of ``library`` that is not up to date.

    Parameters
    ----------
    library : parallax.batch.library.Library
    options : RunOptions
    progress : callable(dict), optional
        Called in the driver with each asset's result as it is known (up-to-date ones first).

    Returns
    -------
    dict
        ``engine``, ``scheduler``, ``workers``, ``threads_per_bake``, ``memory_limit``,
        ``assets`` (one result dict per library entry, in library order), ``cleaned`` (what was
        done with leftovers of dead bakes, one line each), ``seconds``.
    """
    start = time.perf_counter()
    out = os.path.abspath(options.out)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create the output folder ({exc.strerror})", out) from None
    if not os.path.isdir(out):
        raise UserError("output path exists and is not a folder", out)
    names = library.names()
    progress = progress or (lambda result: None)
    with _lock(out):
        cleaned = incremental.remove_leftovers(out, names)
        hashes = incremental.hash_files([p for a in library.assets for p in a.inputs().values()])
        results, todo = {}, []
        for entry in library.assets:
            digest = incremental.key_digest(incremental.asset_key(entry, hashes))
            record = None if options.rebake_all else incremental.up_to_date(os.path.join(out, entry.name), digest)
            if record is None:
                todo.append(entry)
            else:
                results[entry.name] = _from_record(entry, record)
                progress(results[entry.name])
        engine = {
            "engine": ENGINE,
            "scheduler": options.scheduler or "local",
            "workers": 0,
            "threads_per_bake": None,
            "memory_limit": None,
        }
        if todo:
            engine.update(_run_dask(todo, out, options, results, progress))
        cleaned += incremental.remove_leftovers(out, names)
    return dict(
        engine,
        assets=[results[n] for n in names],
        cleaned=list(dict.fromkeys(cleaned)),
        seconds=time.perf_counter() - start,
    )


def _run_dask(entries, out, options, results, progress):
    import dask
    from dask.distributed import Client, as_completed

    # a task whose worker died is run once more; a second death raises KilledWorker
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        if options.scheduler:
            try:
                client = Client(options.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise UserError(f"cannot connect to the Dask scheduler ({exc})", options.scheduler) from None
            cluster, workers = None, len(client.scheduler_info().get("workers", {}))
            threads, memory = options.threads, None
        else:
            cores = available_cpus()
            workers = options.workers or min(cores, len(entries))
            threads = options.threads or max(1, cores // workers)
            memory = memory_bytes(options.memory_limit, workers)
            try:
                cluster = _local_cluster(workers, memory)
            except (RuntimeError, OSError, TimeoutError) as exc:
                raise UserError(f"cannot start a local Dask cluster of {workers} workers ({exc})", out) from None
            client = Client(cluster)
        try:
            from parallax.batch.worker import NativeLibraries, bake_asset

            client.register_plugin(NativeLibraries())
            futures = {}
            for entry in entries:
                future = client.submit(
                    bake_asset,
                    entry,
                    out,
                    threads,
                    key=f"bake-{entry.name}-{os.urandom(4).hex()}",
                    retries=1,
                    pure=False,
                )
                futures[future] = entry
            for future in as_completed(list(futures)):
                entry = futures[future]
                results[entry.name] = _collect(future, entry, memory)
                progress(results[entry.name])
                future.release()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return {"workers": workers, "threads_per_bake": threads, "memory_limit": memory}


def _local_cluster(workers, memory):
    import logging

    from dask.distributed import LocalCluster

    # failures are reported per asset; the workers' own log lines would only repeat them
    # no dashboard, and its HTTP server on a free port, not 8787 (another cluster may hold it)
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        memory_limit=memory,
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": ":0"},
        silence_logs=logging.CRITICAL,
    )


def _collect(future, entry, memory):
    from distributed.scheduler import KilledWorker

    from parallax.batch.worker import failed_result, one_line

    try:
        return future.result()
    except KilledWorker:
        limit = f" (memory limit {memory / 2**30:.3g} GiB per worker)" if memory else ""
        message = f"the worker died twice while baking this asset: killed or out of memory{limit}"
    except Exception as exc:  # the task's own bug, raised twice (retries=1): the others go on
        message = f"{type(exc).__name__}: {one_line(str(exc))}"
    return failed_result(entry, message, time.perf_counter(), worker=None)


def _from_record(entry, record):
    result = dict(record["result"])
    result.update(status="up-to-date", message="", timings=dict(result.get("timings", {})))
    result["inputs"] = {
        role: {"path": path, "sha256": record["key"]["inputs"].get(role)} for role, path in entry.inputs().items()
    }
    return result


def _lock(out):
    """An exclusive lock on ``OUT/.batch.lock``: two runs into one folder would race on its
    temporary folders."""
    import contextlib
    import fcntl

    @contextlib.contextmanager
    def held():
        with open(os.path.join(out, ".batch.lock"), "a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise UserError("another parallax batch is writing into this folder", out) from None
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    return held()
