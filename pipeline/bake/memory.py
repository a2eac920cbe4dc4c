"""How a bake asks for memory: no transparent huge pages for numpy, and freed memory kept for reuse.

Both are process-wide settings, switched for the duration of the bakes running in the process
(:func:`bake_memory`, reference-counted: the last bake to finish restores them). Why, and the
measurements: docs/PERFORMANCE.md ("Fresh memory costs system time here").

- numpy asks the kernel for 2 MiB pages on every array of 4 MiB or more
  (``madvise(MADV_HUGEPAGE)``). On the virtual machines measured the first touch of such pages
  costs system time that swings from nothing to more than the work itself: the same 4096² sphere
  bake took 3.5-4.1 s with them off, 7.5-8.4 s with them on (shading 0.6 -> 1.6 s, hits 0.3 ->
  1.4 s, half the CPU in the kernel). A bake streams through its arrays about once, so fewer TLB
  misses never pay that back.
- glibc's malloc maps every block above 32 MiB (a 2048² float64 map, a 4096² float32 one) afresh
  and unmaps it when freed, so each of a bake's full-size temporaries is fresh memory whose every
  page faults on first touch. With ``mmap`` off and trimming deferred, freed blocks are reused
  from the heap: 4096² sphere bakes 3.86-3.96 s against 4.23-4.28 s, alternated, for 12 % more
  peak memory (0.54 against 0.48 GB). Only where the C library is glibc; elsewhere nothing changes.
"""

from __future__ import annotations

import ctypes
import platform
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

# mallopt parameters (glibc malloc.h) and the values glibc starts with
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4
KEEP = {M_MMAP_MAX: 0, M_TRIM_THRESHOLD: 1 << 34, M_TOP_PAD: 256 << 20}
GLIBC_DEFAULTS = {M_MMAP_MAX: 65536, M_TRIM_THRESHOLD: 128 << 10, M_TOP_PAD: 128 << 10}

_lock = threading.Lock()
_users = 0
_pages_before = True


def _huge_page_switch():
    """numpy's ``_set_madvise_hugepage(bool) -> previous``, or None where this numpy has none."""
    core = getattr(np, "_core", None) or np.core
    return getattr(core.multiarray, "_set_madvise_hugepage", None)


def _glibc():
    """The C library through ctypes where it is glibc with ``mallopt``, else None."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


@contextmanager
def bake_memory() -> Iterator[None]:
    """numpy's huge pages off and freed memory kept (glibc) while the block runs; both restored
    when the last of concurrent blocks ends (then freed memory goes back to the system)."""
    global _users, _pages_before
    switch, libc = _huge_page_switch(), _glibc()
    with _lock:
        if _users == 0:
            if switch is not None:
                _pages_before = switch(False)
            if libc is not None:
                for param, value in KEEP.items():
                    libc.mallopt(param, value)
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0:
                if switch is not None:
                    switch(_pages_before)
                if libc is not None:
                    for param, value in GLIBC_DEFAULTS.items():
                        libc.mallopt(param, value)
                    libc.malloc_trim(0)
