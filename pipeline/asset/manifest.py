"""The asset manifest (``asset.json``): build, write atomically, load and validate.

Schema: docs/ASSET_FORMAT.md. Readers (viewer, check, diff) go through
:class:`pipeline.asset.folder.AssetFolder`; :func:`load_manifest` and :func:`asset_file` are its thin
dict-shaped front.
"""

from __future__ import annotations

import json
import os
import platform
import re
import sys

from pipeline.asset.files import atomic_write
from pipeline.errors import UserError

MANIFEST_NAME = "asset.json"


TOOL_DISTRIBUTIONS = (
    "numpy",
    "scipy",
    "trimesh",
    "embreex",
    "xatlas",
    "pymeshlab",
    "openimageio",
    "scikit-image",
    "isal",
)


def tool_versions() -> dict[str, str | None]:
    """Versions of this tool and the libraries that shape its output (:data:`TOOL_DISTRIBUTIONS`).

    Read from the names of the installed ``NAME-VERSION.dist-info`` folders, the first along
    ``sys.path`` as ``importlib.metadata`` finds them; ``importlib.metadata`` itself (its import
    and one e-mail header parse per distribution: 0.03-0.05 s of Python, the GIL held while the
    export's maps compress) only for a distribution installed otherwise (an ``.egg-info``).
    """
    from pipeline import __version__

    out: dict[str, str | None] = {"parallax": __version__, "python": platform.python_version()}
    found = _dist_info_versions()
    for dist in TOOL_DISTRIBUTIONS:
        version = found.get(_normalized(dist))
        if version is None:
            from importlib import metadata

            try:
                version = metadata.version(dist)
            except metadata.PackageNotFoundError:
                version = None
        out[dist] = version
    return out


def _normalized(name: str) -> str:
    # the wheel spec's escaping of a distribution's name in file names (PEP 427 / PEP 503)
    return re.sub(r"[-_.]+", "_", name).lower()


def _dist_info_versions() -> dict[str, str]:
    """Normalised distribution name -> version, from ``*.dist-info`` folder names on sys.path."""
    found: dict[str, str] = {}
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if not name.endswith(".dist-info"):
                continue
            dist, sep, version = name[: -len(".dist-info")].partition("-")
            if sep and version:
                found.setdefault(_normalized(dist), version)
    return found


def dumps(manifest: dict) -> str:
    """Deterministic JSON text (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_manifest(folder: str | os.PathLike, manifest: dict) -> str:
    """Write ``asset.json`` into ``folder`` atomically; returns its path."""
    path = os.path.join(folder, MANIFEST_NAME)
    return atomic_write(path, dumps(manifest).encode("utf-8"))


def manifest_path(source: str | os.PathLike) -> str:
    """``asset.json`` inside a folder, or the file itself."""
    source = os.fspath(source)
    return os.path.join(source, MANIFEST_NAME) if os.path.isdir(source) else source


def load_manifest(source: str | os.PathLike) -> dict:
    """Load a manifest and check its schema and version (through :class:`pipeline.asset.folder.AssetFolder`).

    Parameters
    ----------
    source : str or os.PathLike
        An asset folder or its ``asset.json``.

    Returns
    -------
    dict
        With an added key ``"_dir"``: the asset folder (absolute).

    Raises
    ------
    UserError
        Missing, unparsable, unknown schema or version.
    """
    from pipeline.asset.folder import AssetFolder

    asset = AssetFolder(source)
    return dict(asset.manifest, _dir=str(asset.folder))


def asset_file(manifest: dict, key: str) -> str:
    """Absolute path of the file listed under ``files[key]``, confined to the asset folder.

    Raises
    ------
    UserError
        No such entry, or its path leaves the asset folder (absolute, ``..`` or a symlink out).
    """
    from pipeline.asset.folder import confined_path

    try:
        rel = manifest["files"][key]["path"]
    except (KeyError, TypeError) as exc:
        raise UserError(f"manifest lists no {key!r} file", manifest_path(manifest["_dir"])) from exc
    return str(confined_path(manifest["_dir"], rel, f"files.{key}.path", manifest_path(manifest["_dir"])))
