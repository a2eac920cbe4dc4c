"""The compiled kernels a bake uses (numba: the ray packet loop, the padding transform), loaded on a
background thread while the meshes load.

Loading numba and its cached kernels costs about 0.4 s of CPU once per process (numba's own import
and type registries), whoever calls a kernel first. Started at the top of a bake, that work runs
beside the mesh reading and BVH build (which mostly release the GIL) instead of inside the first
stage that traces a ray. Nothing depends on it: a kernel's first call waits for numba's compiler
lock, and where numba is missing the backends' pure-Python paths are used.
"""

import threading

import numpy as np

_started: threading.Thread | None = None


def _load() -> None:
    try:
        from pipeline.bake import rays
        from pipeline.geometry import padding

        rays._direct_library()  # its self-test traces through the compiled packet kernel
        padding.feature_transform(np.zeros((2, 2), bool), threads=1)
    except ImportError:  # the backends say so themselves when they need what is missing
        pass


def load_in_background() -> None:
    """Start loading the kernels on a daemon thread (once per process)."""
    global _started
    if _started is None:
        _started = threading.Thread(target=_load, name="parallax-kernels", daemon=True)
        _started.start()
