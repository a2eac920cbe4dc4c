"""The compiled kernels a bake uses (numba: the ray packet loop, the per-sample shading, the raster's
sample loop, the padding transform), loaded on a background thread while the bake prepares its meshes.

Loading numba and its cached kernels costs about 0.6 s of CPU once per process (numba's own import,
and its type registries, which import scipy.linalg to look for BLAS), whoever calls a kernel first.
Started once the high-poly is read, that work runs beside the low-poly's preparation, the normals,
the BVH build and the distance probes; the tiles wait for what is left of it (stage ``kernels``):
three threads sharing the GIL while numba imports traced slower than two waiting. Until a kernel
is ready, callers that do not wait take their numpy / ctypes path, which gives the same answers to
the bit (tests/test_rays.py, tests/test_shading_kernel.py, tests/test_raster_kernel.py), so which
path ran never shows in the output. Where numba is missing those paths are all there is.
"""

from __future__ import annotations

import threading
from types import ModuleType

import numpy as np

LOADING = threading.Event()
"""Set while the background thread loads the kernels: callers do not wait for them meanwhile."""

_started: threading.Thread | None = None
_modules: dict = {}  # name -> the kernel module, False where numba is missing
_lock = threading.Lock()
_PATHS = {"shading": "pipeline.bake.shading_kernel", "raster": "pipeline.geometry.raster_kernel"}


def _module(name):
    """The kernel module ``name`` once loaded, else None (loading in the background, or numba missing)."""
    found = _modules.get(name)
    if found is None:
        if LOADING.is_set():
            return None
        with _lock:
            found = _modules.get(name)
            if found is None:
                found = _modules[name] = _import(name)
    return found or None


def _import(name):
    import importlib

    try:
        return importlib.import_module(_PATHS[name])
    except ImportError:
        return False


def shading_kernel() -> ModuleType | None:
    """:mod:`pipeline.bake.shading_kernel` once loaded, else None (loading in the background, or
    numba missing)."""
    return _module("shading")


def raster_kernel() -> ModuleType | None:
    """:mod:`pipeline.geometry.raster_kernel` once loaded, else None."""
    return _module("raster")


def _warm_shading(module) -> None:
    """Load the shading kernels' cached code (their first call) on a few samples."""
    s, m = 4, 1
    a = np.zeros((9, s), np.float32)
    coef = np.zeros((3, 9, m), np.float32)
    face = np.zeros(s, np.int64)
    b = np.zeros(s, np.float32)
    valid = np.ones(s, bool)
    d_out, t_out, cos_a = np.zeros((3, s), np.float32), np.zeros(s, np.float32), np.zeros(s, np.float32)
    module.sample_rays(coef, face, b, b, valid, np.float32(1.0), False, a, d_out, t_out, cos_a)


def _warm_raster(module) -> None:
    """Load the raster kernel's cached code on one span."""
    one = np.ones(1, np.int64)
    f = np.zeros(1, np.float32)
    module.fill_spans(
        one * 0, one * 0, one * 0, one, f, f, f, f, 0, 1, np.full(1, -1, np.int64), np.zeros((1, 3), np.float32)
    )


def _load() -> None:
    from pipeline.bake import rays

    try:
        rays.load_kernel()
        for name, warm in (("shading", _warm_shading), ("raster", _warm_raster)):
            module = _import(name)
            if module:
                warm(module)
            with _lock:
                _modules[name] = module
        from pipeline.geometry import padding

        padding.feature_transform(np.zeros((2, 2), bool), threads=1)
    except Exception:  # never a traceback from this thread: the first caller that
        pass  # needs a kernel loads it again in its own thread, where an error is reported as usual
    finally:
        LOADING.clear()


def wait() -> None:
    """Wait for the background loading to finish (nothing to wait for if it never started)."""
    if _started is not None:
        _started.join()


def load_in_background() -> None:
    """Start loading the kernels on a daemon thread (once per process)."""
    global _started
    if _started is None:
        LOADING.set()
        _started = threading.Thread(target=_load, name="parallax-kernels", daemon=True)
        _started.start()
