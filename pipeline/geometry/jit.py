"""numba, imported once for every compiled kernel of the package, without its BLAS probe.

Every kernel module imports numba from here (``from pipeline.geometry.jit import numba``), never
directly: this module's import is where numba's start-up is paid, and the one place that makes it
cheaper.

numba looks for a BLAS when its CPU target first loads its registries (``numba.np.arraymath``:
``_HAVE_BLAS = _check_blas()``, which imports ``scipy.linalg.cython_blas``). With SciPy 1.17 that
import is 0.3-0.4 s of CPU (``scipy.linalg`` loads SciPy's array-API layer, which imports
``numpy.f2py`` and ``numpy.testing`` by cloning numpy's namespace), paid by every bake before its
first tile. No kernel here calls BLAS (no ``np.dot``, ``@`` or ``np.linalg`` in compiled code), so
the probe is answered "no BLAS" (an import that fails) while the registries load; numba then uses its
own loops for the two functions that would have used BLAS (``np.correlate`` / ``np.convolve``), and
SciPy itself is untouched for anyone who imports it later. Measured in docs/PERFORMANCE.md.
"""

from __future__ import annotations

import sys
import threading

_PROBE = "scipy.linalg.cython_blas"
_lock = threading.Lock()


def _load():
    with _lock:
        blocked = _PROBE not in sys.modules
        if blocked:
            # None in sys.modules makes `import scipy.linalg.cython_blas` raise ImportError
            sys.modules[_PROBE] = None
        try:
            import numba
            from numba.core.registry import cpu_target

            # load the registries (and so the probe) now, while it is answered
            cpu_target.target_context.refresh()
        finally:
            if blocked and _PROBE in sys.modules and sys.modules[_PROBE] is None:
                del sys.modules[_PROBE]
    return numba


numba = _load()

__all__ = ["numba"]
