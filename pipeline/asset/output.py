"""Who may write where: the rules for replacing an asset folder, and the kill-safe swap.

A bake writes only into a folder that is missing, empty, or a parallax asset (its ``asset.json``
has ``"schema": "parallax-asset"``). In an asset folder it replaces the files that asset's
manifest lists and keeps everything else (a user's ``NOTES.txt``, a subfolder). Any other folder
is refused unless ``force`` is given; even then never the current folder (or one holding it), a
filesystem root, the home folder, or a folder holding one of the bake's inputs.

How the new asset replaces the old one, so that a kill at any instant leaves the old asset or the
new one, never neither:

1. The new files are written into a staging folder beside the output,
   ``.<name>.parallax-stage-<token>``, holding a lock file (``.parallax-lock``) its owner keeps
   ``flock``-ed until the swap. The OS drops the lock when the owner dies, however it dies.
2. The swap runs with the parent folder ``flock``-ed (one swap or clean-up at a time per parent)
   and SIGINT / SIGTERM / SIGHUP held back. The lock file is removed first: from then on the
   staging folder is a complete asset. The user's extra files are hard-linked into it, the two
   folders are exchanged in one atomic ``renameat2(RENAME_EXCHANGE)`` (Linux; elsewhere two
   renames), extra folders are moved across, and the old asset, now under the staging name, is
   deleted.
3. Before staging, a later bake looks at the leftovers beside its output. A staging folder whose
   lock file can be locked lost its owner while writing: it holds only our files and is deleted.
   One without a lock file (a complete asset whose owner died during a swap) is RESTORED: renamed
   to the output when the output is missing, else the user's extra entries in it that the output
   lacks are moved back into the output before it is removed.

Pure filesystem logic: nothing here knows how an asset is baked.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import secrets
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from pipeline.asset.files import current_umask
from pipeline.conventions import SCHEMA
from pipeline.errors import UserError

try:
    import fcntl
except ImportError:  # not POSIX: no locks, so leftovers are never judged stale (never deleted)
    fcntl = None

MANIFEST_NAME = "asset.json"
STAGE_TAG = ".parallax-stage-"
LOCK_NAME = ".parallax-lock"
_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s is not None)


def validate_name(name: str, what: str = "--name") -> str:
    """A plain file name: no folder separators, not '.' or '..', not empty, no NUL.

    Raises
    ------
    UserError
        Naming what is wrong, so a name never writes outside the asset folder.
    """
    text = str(name)
    if not text.strip():
        raise UserError(f"{what} is empty: give a plain file name such as brick_wall")
    bad = [c for c in ("/", "\\", "\0") if c in text] + ([os.sep] if os.sep not in "/\\" and os.sep in text else [])
    if bad or os.path.isabs(text) or text in (".", ".."):
        raise UserError(
            f"{what} {text!r} is not a plain file name: it must not contain '/' or '\\' or be "
            "'.' or '..' (the files are written inside --out)"
        )
    return text


def asset_owned_files(folder: str) -> set[str] | None:
    """Names of the entries a parallax asset folder's manifest lists (itself included), or None
    when ``folder`` is not a parallax asset (no readable ``asset.json`` with our ``schema``).

    Only plain names count: a manifest listing ``../x`` never makes ``x`` ours."""
    try:  # O_NOFOLLOW: a manifest that is a link to elsewhere is never read, nor ours
        fd = os.open(os.path.join(folder, MANIFEST_NAME), os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        with os.fdopen(fd, "rb") as f:
            doc = json.loads(f.read(1 << 24).decode("utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        return None
    names = {MANIFEST_NAME}
    if isinstance(doc.get("mesh"), str):
        names.add(doc["mesh"])
    files = doc.get("files")
    for entry in files.values() if isinstance(files, dict) else ():
        if isinstance(entry, dict) and isinstance(entry.get("path"), str):
            names.add(entry["path"])
    return {n for n in names if n and "/" not in n and "\\" not in n and n not in (".", "..")}


def _listing(folder: str) -> list[str]:
    try:
        return sorted(os.listdir(folder))
    except FileNotFoundError:
        return []


def _within(path: str, folder: str) -> bool:
    """``path`` is ``folder`` or inside it (both absolute, symlinks resolved)."""
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def _summary(names: Sequence[str], limit: int = 6) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_output(out: str, *, force: bool = False, inputs: Sequence[str | None] = ()) -> str:
    """Check that ``out`` may receive an asset; returns its absolute path. Creates nothing.

    Parameters
    ----------
    out : str
        The output folder as the user gave it.
    force : bool
        Allow replacing a folder that is not a parallax asset (its entries are deleted).
    inputs : sequence of str or None
        Files the bake reads: never inside a folder that ``force`` would delete.

    Raises
    ------
    UserError
        ``out`` empty, a file, under a file, in a read-only folder, or a folder we do not own.
    """
    if out is None or not str(out).strip():
        raise UserError("--out is empty: give the asset folder to write, e.g. --out out/brick_wall")
    out = os.path.abspath(os.fspath(out))
    if os.path.islink(out) and os.path.isdir(out):
        out = os.path.realpath(out)  # a link to the asset folder: the swap happens where it points
    if os.path.lexists(out) and not os.path.isdir(out):
        raise UserError(
            "--out exists and is not a folder: give a folder path (a new or empty folder, or an earlier asset)", out
        )
    # the nearest existing ancestor must be a writable folder
    probe = os.path.dirname(out)
    while not os.path.lexists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise UserError(f"--out lies under {probe!r}, which is a file, not a folder: choose another --out", out)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UserError("cannot write the asset: the folder is read-only or not writable (choose another --out)", probe)
    if os.path.isdir(out):
        _refuse_unless_owned(out, force, inputs)
    return out


def _refuse_unless_owned(out: str, force: bool, inputs: Sequence[str | None]) -> None:
    try:
        entries = _listing(out)
    except OSError as exc:
        raise UserError(f"cannot look into --out ({exc.strerror or exc}): choose another --out", out) from None
    if not entries or asset_owned_files(out) is not None:
        return
    if not force:
        raise UserError(
            f"--out is a folder that is not a parallax asset (no asset.json with "
            f'"schema": "{SCHEMA}") and holds {len(entries)} entries ({_summary(entries)}): '
            "a bake writes only into a new, empty or asset folder; choose another --out, "
            f"or pass --force to delete these {len(entries)} entries and replace the folder",
            out,
        )
    home = os.path.expanduser("~")
    if _within(os.getcwd(), out):
        raise UserError("--force refused: --out is the current folder or holds it; give a subfolder", out)
    if os.path.realpath(out) in (os.path.realpath(os.sep), os.path.realpath(home)) or os.path.dirname(
        os.path.realpath(out)
    ) == os.path.realpath(out):
        raise UserError("--force refused: --out is a filesystem root or the home folder", out)
    for path in inputs:
        if path and _within(os.path.abspath(path), out):
            raise UserError(f"--force refused: --out holds the input {path!r}; choose another --out", out)


# ---------------------------------------------------------------------------------------------
# locks and the atomic exchange


@contextmanager
def _folder_lock(folder: str) -> Iterator[None]:
    """``flock`` on the folder itself: one swap or clean-up at a time in it (no lock file left)."""
    if fcntl is None:
        yield
        return
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold back SIGINT / SIGTERM / SIGHUP for the block and deliver them after it.

    Python runs signal handlers in the main thread between bytecodes, so swapping the handlers
    for a recorder is what keeps a swap from being cut in half (outside the main thread the
    handlers cannot be changed and the block runs as is: the clean-up then restores)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []
    saved = {s: signal.getsignal(s) for s in _SIGNALS}
    for s in _SIGNALS:
        signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        for signum in pending[:1]:
            signal.raise_signal(signum)


_RENAME_EXCHANGE = 2
_renameat2 = None


def _exchange(a: str, b: str) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    global _renameat2
    if not sys.platform.startswith("linux"):
        return False
    if _renameat2 is None:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fn = libc.renameat2
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            fn.restype = ctypes.c_int
            _renameat2 = fn
        except (OSError, AttributeError):
            _renameat2 = False
    if not _renameat2:
        return False
    at_fdcwd = -100
    if _renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), a)


# ---------------------------------------------------------------------------------------------
# stale staging folders


def _owner_alive(stage: str) -> bool | None:
    """True: its owner still writes it; False: it died while writing; None: no lock file (the
    folder is complete: its owner died during a swap)."""
    if fcntl is None:
        return True
    try:
        fd = os.open(os.path.join(stage, LOCK_NAME), os.O_RDWR)
    except FileNotFoundError:
        return None
    except OSError:
        return True  # cannot tell: leave it alone
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def recover_stale(out: str, log: Callable[[str], None] | None = None) -> list[str]:
    """Restore or remove the staging folders beside ``out`` whose owners are gone.

    Call with the parent folder locked (:func:`staged_output` does). Returns what was done,
    one line per folder."""
    out = os.path.abspath(out)
    parent, base = os.path.split(out)
    done = []
    for name in _listing(parent):
        if not name.startswith(f".{base}{STAGE_TAG}"):
            continue
        stage = os.path.join(parent, name)
        if not os.path.isdir(stage) or os.path.islink(stage):
            continue
        alive = _owner_alive(stage)
        if alive:
            continue
        owned = asset_owned_files(stage)
        if alive is False or owned is None:
            shutil.rmtree(stage, ignore_errors=True)  # only our own partial files (or a --force victim)
            done.append(f"removed the unfinished bake {name}")
            continue
        if not os.path.isdir(out) or not _listing(out):
            os.rename(stage, out)
            done.append(f"restored the asset {out} from {name}")
            continue
        moved = _move_extras(stage, out, owned)
        shutil.rmtree(stage, ignore_errors=True)
        done.append(f"removed the leftover {name}" + (f" (moved back {_summary(moved)})" if moved else ""))
    done += _recover_legacy(out)
    if log:
        for line in done:
            log(f"output    {line}")
    return done


LEGACY_AGE_S = 3600  # leftovers of earlier versions carry no lock: only old ones are judged dead


def _recover_legacy(out: str) -> list[str]:
    """Leftovers of earlier versions' two-rename swap: ``.<name>.tmp-*`` (a staging folder) and
    ``.<name>.old-*/x`` (the asset it replaced). One that holds a complete asset is restored when
    the output is missing; otherwise it is removed, once it is an hour old."""
    import time

    parent, base = os.path.split(out)
    done = []
    for name in _listing(parent):
        if not name.startswith((f".{base}.tmp-", f".{base}.old-")):
            continue
        path = os.path.join(parent, name)
        try:
            if not os.path.isdir(path) or os.path.islink(path) or time.time() - os.stat(path).st_mtime < LEGACY_AGE_S:
                continue
        except OSError:
            continue
        inner = os.path.join(path, "x")
        candidate = inner if name.startswith(f".{base}.old-") and os.path.isdir(inner) else path
        restore = asset_owned_files(candidate) is not None and not (os.path.isdir(out) and _listing(out))
        if restore:
            os.rename(candidate, out)
        shutil.rmtree(path, ignore_errors=True)  # already gone when it was the asset itself
        done.append(
            f"restored the asset {out} from {name}" if restore else f"removed the leftover {name} of an earlier version"
        )
    return done


def _move_extras(src: str, dst: str, owned: set[str]) -> list[str]:
    """Move the entries of ``src`` that are not in ``owned`` (and not in ``dst``) into ``dst``."""
    moved = []
    have = set(_listing(dst))
    for name in _listing(src):
        if name in owned or name == LOCK_NAME or name in have:
            continue
        os.rename(os.path.join(src, name), os.path.join(dst, name))
        moved.append(name)
    return moved


# ---------------------------------------------------------------------------------------------
# staging


class StagedOutput:
    """The staging folder of one bake: write the new asset into ``path``; ``commit`` swaps it in."""

    def __init__(self, out: str, force: bool, inputs: Sequence[str | None], log: Callable[[str], None] | None) -> None:
        self.out = out
        self.parent, self.base = os.path.split(out)
        self.force, self.inputs, self.log = force, inputs, log
        self.path = None
        self._lock_fd = None

    def open(self) -> None:
        os.makedirs(self.parent, exist_ok=True)  # ordinary mode: umask applies
        with _folder_lock(self.parent):
            recover_stale(self.out, self.log)
            path = os.path.join(self.parent, f".{self.base}{STAGE_TAG}{os.getpid()}-{secrets.token_hex(4)}")
            os.mkdir(path)  # 0777 less the umask, like any folder the user makes
            self.path = path
            self._lock_fd = os.open(os.path.join(path, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o600)
            if fcntl is not None:
                fcntl.flock(self._lock_fd, fcntl.LOCK_EX)

    def discard(self) -> None:
        if self.path and os.path.isdir(self.path):
            shutil.rmtree(self.path, ignore_errors=True)
        self._unlock()

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def commit(self) -> None:
        """Swap the staged asset in (see the module docstring)."""
        _publish_modes(self.path)
        with _signals_held(), _folder_lock(self.parent):
            if os.path.isdir(self.out):  # it may have changed while we baked
                _refuse_unless_owned(self.out, self.force, self.inputs)
            elif os.path.lexists(self.out):
                raise UserError("--out exists and is not a folder", self.out)
            os.unlink(os.path.join(self.path, LOCK_NAME))
            self._unlock()
            # from here the staging folder is a complete asset: a kill leaves it for recover_stale
            old_entries = _listing(self.out) if os.path.isdir(self.out) else []
            if not old_entries:  # missing or empty: one rename (POSIX replaces an empty folder)
                os.rename(self.path, self.out)
                self.path = None
                return
            owned = asset_owned_files(self.out)
            new_names = set(_listing(self.path))
            if owned is None:  # --force on a folder that is not ours: it is deleted whole
                print(
                    f"warning: --force: deleting the {len(old_entries)} entries of {self.out}: {_summary(old_entries)}",
                    file=sys.stderr,
                )
                extras = []
            else:
                extras = [n for n in old_entries if n not in owned and n not in new_names]
            later = []
            for name in extras:  # files appear in both folders at once: nothing to lose on a kill
                src = os.path.join(self.out, name)
                if os.path.isfile(src) and not os.path.islink(src):
                    try:
                        os.link(src, os.path.join(self.path, name))
                        continue
                    except OSError:
                        pass
                later.append(name)
            if _exchange(self.path, self.out):
                old = self.path
            else:
                old = os.path.join(self.parent, f".{self.base}{STAGE_TAG}{os.getpid()}-{secrets.token_hex(4)}")
                os.rename(self.out, old)
                os.rename(self.path, self.out)
            self.path = None
            for name in later:
                os.rename(os.path.join(old, name), os.path.join(self.out, name))
            shutil.rmtree(old, ignore_errors=True)


def _publish_modes(folder: str) -> None:
    """Give the staged folder and its files ordinary permissions (tempfile makes them 0700 / 0600)."""
    mask = current_umask()
    os.chmod(folder, 0o777 & ~mask)
    for name in _listing(folder):
        path = os.path.join(folder, name)
        if name != LOCK_NAME and os.path.isfile(path) and not os.path.islink(path):
            os.chmod(path, 0o666 & ~mask)


@contextmanager
def staged_output(
    out: str, *, force: bool = False, inputs: Sequence[str | None] = (), log: Callable[[str], None] | None = None
) -> Iterator[StagedOutput]:
    """Stage a new asset beside ``out`` and swap it in when the block succeeds.

    Write every file of the new asset into ``staged.path``. On an exception (or a signal) the
    staging folder is deleted and ``out`` is left as it was.

    Parameters
    ----------
    out : str
        The output folder (checked with :func:`check_output`).
    force, inputs
        See :func:`check_output`.
    log : callable(str), optional
        Told what stale leftovers were restored and what ``force`` deletes.

    Yields
    ------
    StagedOutput
        ``.path``: the staging folder; ``.out``: the absolute output folder.
    """
    out = check_output(out, force=force, inputs=inputs)
    staged = StagedOutput(out, force, inputs, log)
    try:
        try:
            staged.open()
            yield staged
            staged.commit()
        except OSError as exc:
            raise _write_error(exc, out) from exc
        except UserError as exc:  # a writer's message about a file in the hidden staging folder
            if not (staged.path and exc.path and exc.path.startswith(staged.path + os.sep)):
                raise
            full = " (the disk is full)" if _nearly_full(staged.parent) else ""
            raise UserError(
                f"cannot write the asset{full}: {os.path.basename(exc.path)}: {exc.message}; "
                "the previous contents of --out are kept",
                out,
            ) from exc
    finally:
        staged.discard()


def _nearly_full(folder: str) -> bool:
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < (1 << 20)


def _write_error(exc: OSError, out: str) -> UserError:
    """An OSError while writing the asset, as a message a user can act on."""
    what = {
        errno.ENOSPC: "the disk is full",
        errno.EROFS: "the filesystem is read-only",
        errno.EACCES: "permission denied",
        errno.EPERM: "permission denied",
        errno.EDQUOT: "the disk quota is exceeded",
        errno.ENAMETOOLONG: "the path is too long",
        errno.EXDEV: "--out is a mount point (give a folder inside it)",
        errno.EBUSY: "--out is busy or a mount point (give a folder inside it)",
    }.get(exc.errno)
    where = f" ({exc.filename})" if exc.filename else ""
    return UserError(
        f"cannot write the asset: {what or exc.strerror or exc}{where}; the previous contents of --out are kept", out
    )
