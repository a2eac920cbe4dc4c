"""The ``parallax`` command: subcommands registered by the modules that own them.

Each module in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its parsers and sets
``func`` (``func(args) -> int``). The CLI only turns arguments into configuration; the work is done
by library functions, so tests call ``main([...])`` directly.
"""

import argparse
import importlib
import sys

from pipeline import __version__
from pipeline.errors import UserError

COMMAND_MODULES = (
    "parallax.bake_commands",   # bake, demo
    "parallax.view_commands",          # view, render, compare
    "parallax.check_commands",  # check, diff
)


def build_parser():
    parser = argparse.ArgumentParser(
        prog="parallax",
        description="Bake parallax-mapping assets from high-poly meshes, view and check them.")
    parser.add_argument("--version", action="version", version=f"parallax {__version__}")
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


def main(argv=None):
    """Run the CLI; returns the process exit code (0 ok, 1 a check failed, 2 could not run)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
