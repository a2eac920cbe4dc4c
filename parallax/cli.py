"""The ``parallax`` command: subcommands registered by the modules that own them.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its parsers and sets
``func`` (``func(args) -> int``). The CLI only turns arguments into configuration; the work is done
by library functions, so tests call ``main([...])`` directly.

What reaches the user is decided here, once: a :class:`~pipeline.errors.UserError` is one line
``error: <path>: <message>`` (exit 2); SIGINT, SIGTERM and SIGHUP stop the command with one line
(exit 128 + the signal number: 130, 143, 129; outputs are swapped in whole, so the old ones are
kept); running out of memory is one line naming the likely cause; anything else is a bug, shown
as ``error: unexpected <Type>: <message>`` with the traceback only under ``--debug`` (or
``PARALLAX_DEBUG=1``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
import traceback

from pipeline import __version__
from pipeline.errors import UserError

COMMAND_MODULES = (
    "parallax.bake_commands",  # bake, demo
    "parallax.view_commands",  # view, render, compare
    "parallax.check_commands",  # check, diff
    "parallax.export_commands",  # export
    "parallax.batch_commands",  # batch
)

EXIT_UNEXPECTED = 2


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread like SIGINT's KeyboardInterrupt (so every
    ``finally`` and staging clean-up runs)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="parallax", description="Bake parallax-mapping assets from high-poly meshes, view and check them."
    )
    parser.add_argument("--version", action="version", version=f"parallax {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="show the Python traceback of an unexpected error (anywhere on the line)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # a real missing dependency inside the module
                raise
            continue
        module.register(sub)
    return parser


def _split_debug(argv):
    """``--debug`` is accepted anywhere before ``--``: returns (argv without it, found)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    end = argv.index("--") if "--" in argv else len(argv)
    found = "--debug" in argv[:end]
    return [a for i, a in enumerate(argv) if not (i < end and a == "--debug")], found


def _signal_name(signum):
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class _StopSignals:
    """SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread for the command's run."""

    def __enter__(self):
        self.saved = {}
        if threading.current_thread() is threading.main_thread():
            for name in ("SIGTERM", "SIGHUP"):
                signum = getattr(signal, name, None)
                if signum is not None:
                    self.saved[signum] = signal.signal(signum, self._raise)
        return self

    @staticmethod
    def _raise(signum, frame):
        raise Interrupted(signum)

    def __exit__(self, *exc):
        for signum, handler in self.saved.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        return False


def _report_unexpected(exc, debug):
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    text = " ".join(str(exc).split()) or "(no message)"
    if len(text) > 300:
        text = text[:300] + " ..."
    print(f"error: unexpected {type(exc).__name__}: {text} (rerun with --debug for the traceback)", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (0 ok, 1 a check failed, 2 could not run,
    128 + N stopped by signal N)."""
    argv, debug = _split_debug(argv)
    debug = debug or os.environ.get("PARALLAX_DEBUG", "") not in ("", "0")
    try:
        parser = build_parser()
        args = parser.parse_args(argv)  # bad arguments: argparse's usage line, SystemExit(2)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        with _StopSignals():
            return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            traceback.print_exception(exc, file=sys.stderr)
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
        print(
            f"interrupted by {_signal_name(signum)}: stopped; outputs are replaced whole, so any earlier "
            "output is kept",
            file=sys.stderr,
        )
        return 128 + int(signum)
    except MemoryError as exc:
        if debug:
            traceback.print_exception(exc, file=sys.stderr)
        print(
            "error: out of memory: the input (a mesh, an image or --resolution) is too large for this "
            "machine; use a smaller --resolution or --size, or a smaller file",
            file=sys.stderr,
        )
        return 2
    except ImportError as exc:  # a dependency missing from this environment
        if debug:
            traceback.print_exception(exc, file=sys.stderr)
        missing = getattr(exc, "name", None) or "a package"
        print(
            f"error: missing dependency: {' '.join(str(exc).split())} (install {missing} into this "
            "environment, e.g. pip install -e '.[viewer]'; rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # `parallax ... | head`: the reader left; say nothing more (exit as SIGPIPE would)
        try:  # the interpreter's final flush of stdout must not fail again (Python docs, signal module)
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return 141
    except Exception as exc:  # noqa: BLE001 - the one place a bug becomes a message, not a traceback
        _report_unexpected(exc, debug)
        return EXIT_UNEXPECTED


if __name__ == "__main__":
    sys.exit(main())
