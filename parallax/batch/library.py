"""The library file of ``parallax batch``: TOML -> validated, frozen :class:`Library`.

A library is a ``[defaults]`` table of bake options and an ``[[asset]]`` array, each with a
``name`` (its folder under ``--out``), a ``high`` mesh and any bake option overriding the
defaults. Option keys are ``parallax bake``'s flags with underscores (``target_faces``,
``normal_y``, ...); relative paths are relative to the TOML file. Everything a bake would reject
is rejected here, for every entry, before anything is baked.
"""

import dataclasses
import os
import re
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.bake.config import BakeConfig
from pipeline.errors import UserError

# BakeConfig fields a library may not set: the batch decides them per asset
NOT_OPTIONS = ("high", "out", "name", "quiet")
PATH_OPTIONS = ("low", "cage")
# file names the batch writes into the output folder: an asset may not be called that
RESERVED_NAMES = ("library.json", "junit.xml", "report.html", ".batch.lock")


def _option_types():
    """Bake option name -> the Python type a TOML value must have (from BakeConfig's hints)."""
    hints = typing.get_type_hints(BakeConfig)
    out = {}
    for f in dataclasses.fields(BakeConfig):
        if f.name in NOT_OPTIONS:
            continue
        kind = hints[f.name]
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        out[f.name] = args[0] if args else kind
    return out


OPTION_TYPES = _option_types()
"""Every option a library may set (``[defaults]`` or an ``[[asset]]``), with its type."""


@dataclass(frozen=True)
class AssetEntry:
    """One asset of a library, resolved: defaults merged, paths absolute, options validated.

    Attributes
    ----------
    name : str
        Folder name under the output folder and the GLB's stem; a plain file name.
    index : int
        1-based position in the library's ``[[asset]]`` array (for messages).
    high : str
        Absolute path of the high-poly mesh.
    options : tuple of (str, value)
        Resolved bake options (every key of :data:`OPTION_TYPES`; ``low``/``cage`` absolute or
        None), sorted by key.
    """

    name: str
    index: int
    high: str
    options: tuple

    @property
    def label(self) -> str:
        return f"[[asset]] {self.index} ({self.name!r})"

    def option_dict(self) -> dict[str, Any]:
        return dict(self.options)

    def inputs(self) -> dict[str, str]:
        """Role -> absolute path of every mesh the bake reads (``high``, and ``low``/``cage`` if set)."""
        opts = self.option_dict()
        out = {"high": self.high}
        for role in PATH_OPTIONS:
            if opts.get(role):
                out[role] = opts[role]
        return out

    def bake_config(self, out: str | os.PathLike, quiet: bool = True) -> BakeConfig:
        """The BakeConfig that bakes this asset into the folder ``out``."""
        return BakeConfig(high=self.high, out=str(out), name=self.name, quiet=quiet, **self.option_dict())


@dataclass(frozen=True)
class Library:
    """A parsed library file.

    Attributes
    ----------
    path : str
        Absolute path of the TOML file.
    defaults : tuple of (str, value)
        The ``[defaults]`` table as written (paths resolved).
    assets : tuple of AssetEntry
        In file order; names unique (case-insensitively, for case-insensitive file systems).
    """

    path: str
    defaults: tuple
    assets: tuple

    def names(self) -> list[str]:
        return [a.name for a in self.assets]


def load_library(path: str | os.PathLike) -> Library:
    """Read and validate a library file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Library

    Raises
    ------
    UserError
        The file is missing, not TOML, or an entry is invalid (unknown or mistyped option, bad
        value, missing ``name``/``high``, duplicate or unsafe name); the message names the entry.
    """
    path = os.path.abspath(os.fspath(path))
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise UserError("library file not found", path) from None
    except IsADirectoryError:
        raise UserError("library file is a folder", path) from None
    except OSError as exc:
        raise UserError(f"cannot read library file ({exc.strerror})", path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"not valid TOML: {exc}", path) from None
    return parse_library(doc, path)


def parse_library(doc: dict[str, Any], path: str | os.PathLike) -> Library:
    """Validate a decoded library document (see :func:`load_library`); ``path`` locates relative
    paths and is named in messages."""
    path = os.path.abspath(os.fspath(path))
    base = os.path.dirname(path)
    unknown = sorted(set(doc) - {"defaults", "asset"})
    if unknown:
        raise UserError(
            f"unknown top-level key {unknown[0]!r}: a library has a [defaults] table and [[asset]] entries", path
        )
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise UserError("[defaults] must be a table of bake options", path)
    defaults = _options(defaults, "[defaults]", path, base)
    entries = doc.get("asset")
    if entries is None:
        raise UserError("no [[asset]] entries: add at least one with name and high", path)
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise UserError("asset must be an array of tables: write each entry as [[asset]]", path)
    assets = []
    seen = {}
    for index, raw in enumerate(entries, 1):
        entry = _entry(raw, index, defaults, path, base)
        folded = entry.name.casefold()
        if folded in seen:
            raise UserError(
                f"{entry.label}: duplicate name: {seen[folded].label} is called "
                f"{seen[folded].name!r} (names are folder names and must differ, ignoring case)",
                path,
            )
        seen[folded] = entry
        assets.append(entry)
    return Library(path, tuple(sorted(defaults.items())), tuple(assets))


def check_name(name: object) -> str | None:
    """The reason ``name`` cannot be an asset folder name, or None when it can."""
    if not isinstance(name, str) or not name.strip():
        return "name must be a non-empty string"
    if name != name.strip():
        return "name must not start or end with spaces"
    if "/" in name or "\\" in name or os.path.isabs(name):
        return "name must be a plain file name, without '/' or '\\'"
    if name.startswith("."):
        return "name must not start with '.' (hidden and temporary folders do)"
    if re.search(r"[\x00-\x1f\x7f]", name):
        return "name must not contain control characters"
    if name in RESERVED_NAMES:
        return f"name {name!r} is a file the batch writes: choose another"
    if len(name.encode()) > 200:
        return "name is longer than 200 bytes"
    return None


def _entry(raw, index, defaults, path, base):
    label = f"[[asset]] {index}"
    name = raw.get("name")
    problem = check_name(name) if "name" in raw else "needs a name"
    if problem:
        raise UserError(f"{label}: {problem}", path)
    label = f"{label} ({name!r})"
    high = raw.get("high")
    if not isinstance(high, str) or not high:
        raise UserError(f'{label}: needs high = "MESH" (the high-poly mesh path)', path)
    own = _options({k: v for k, v in raw.items() if k not in ("name", "high")}, label, path, base)
    options = dict(defaults)
    if "low" in own:  # a given low-poly replaces the decimation, as --low does
        options.pop("target_faces", None)
    options.update(own)
    full = {f.name: f.default for f in dataclasses.fields(BakeConfig) if f.name in OPTION_TYPES}
    full.update(options)
    if full["cage"] and not full["low"]:
        raise UserError(f"{label}: cage needs low (a cage is the low-poly with its vertices moved)", path)
    entry = AssetEntry(name, index, _resolve(high, base), tuple(sorted(full.items())))
    try:
        entry.bake_config(os.path.join(base, name))
    except UserError as exc:
        raise UserError(f"{label}: {exc}", path) from None
    return entry


def _options(table, label, path, base):
    """Type-check a table of bake options; resolve path options against ``base``."""
    out = {}
    if "low" in table and "target_faces" in table:
        raise UserError(f"{label}: give low or target_faces, not both (as --low and --target-faces)", path)
    for key, value in table.items():
        if key not in OPTION_TYPES:
            hint = " (it is set per [[asset]])" if key in ("name", "high") else ""
            raise UserError(
                f"{label}: unknown option {key!r}{hint}; options are " + ", ".join(sorted(OPTION_TYPES)), path
            )
        kind = OPTION_TYPES[key]
        ok = isinstance(value, kind) and (kind is bool or not isinstance(value, bool))
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if not ok:
            raise UserError(f"{label}: {key} must be {_TYPE_WORDS[kind]}, not {value!r}", path)
        out[key] = _resolve(value, base) if key in PATH_OPTIONS else value
    return out


_TYPE_WORDS = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _resolve(value, base):
    return str(Path(base, os.path.expanduser(value)).resolve()) if value else value
