"""Files that appear whole or not at all: write to a temporary name beside the target, then rename.

A rename within one folder is atomic on POSIX and Windows (``os.replace``), so a reader (or a
crash) never sees half a file. ``tempfile`` creates files 0600 and folders 0700; what we publish
gets the permissions an ordinary ``open``/``mkdir`` would give (0666 / 0777 less the umask).
"""

import hashlib
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO

_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process umask, read without changing it where the OS allows (Linux ``/proc``)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _umask_lock:  # elsewhere the only way to read it is to set it: briefly, under a lock
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _tmp_name(path: str) -> tuple[str, str, str]:
    folder, base = os.path.split(os.path.abspath(path))
    # the real extension last: writers (OpenImageIO) choose the format from it
    return folder, f".{base}.tmp-", os.path.splitext(base)[1]


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary path beside ``path`` to write; renamed onto ``path`` when the block succeeds.

    On an exception the temporary file is removed and ``path`` is left as it was. The folder
    must exist.

    Yields
    ------
    str
        The temporary file's path (same folder and extension as ``path``; the file exists, empty).
    """
    path = os.fspath(path)
    folder, prefix, suffix = _tmp_name(path)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """``open(path, mode)`` that publishes the file only when the block succeeds (see ``atomic_path``)."""
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as f:
        yield f


def atomic_write(path: str | os.PathLike, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically, creating its folder; returns the path."""
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path, "wb") as f:
        f.write(data)
    return path


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
