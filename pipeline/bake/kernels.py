"""The compiled kernels a bake uses: two Cython extensions built at install (setup.py).

:mod:`pipeline.bake._kernels` holds the ray packet loop and the per-sample shading,
:mod:`pipeline.geometry._kernels` the raster's sample loop and the padding transform. Loading both
takes about a millisecond, and the ray kernel's check against the ctypes path (a one-triangle scene,
``rays.load_kernel``) 1.5 ms more, done by the first trace. Where the extensions were not built, the
numpy / ctypes / SciPy paths are all there is, with the same results (tests/test_shading_kernel.py,
tests/test_raster_kernel.py, tests/test_padding.py). numba is not on the bake's path: only the cone
map's fallback kernel (where ``pipeline.geometry._cone`` is not built) and the PNG decoder's PAETH
rows use it.
"""

from __future__ import annotations

import threading
from types import ModuleType

_modules: dict = {}  # name -> the extension module, False where it was not built
_lock = threading.Lock()
_PATHS = {"shading": "pipeline.bake._kernels", "raster": "pipeline.geometry._kernels"}


def _module(name):
    """The extension ``name`` is in, or None where it was not built."""
    found = _modules.get(name)
    if found is None:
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
    """:mod:`pipeline.bake._kernels` (``sample_rays``, ``shade_hits``, ``store_texels``,
    ``post_rows``), or None where the extension was not built."""
    return _module("shading")


def raster_kernel() -> ModuleType | None:
    """:mod:`pipeline.geometry._kernels` (``fill_spans``), or None where it was not built."""
    return _module("raster")
