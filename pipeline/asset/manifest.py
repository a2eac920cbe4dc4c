"""The asset manifest (``asset.json``): build, write atomically, load and validate.

Schema: docs/ASSET_FORMAT.md. Readers (viewer, check, diff) go through
:class:`pipeline.asset.folder.AssetFolder`; :func:`load_manifest` and :func:`asset_file` are its thin
dict-shaped front.
"""

from __future__ import annotations

import json
import os
import platform

from pipeline.asset.files import atomic_write
from pipeline.errors import UserError

MANIFEST_NAME = "asset.json"


def tool_versions() -> dict[str, str | None]:
    """Versions of this tool and the libraries that shape its output."""
    from importlib import metadata

    from pipeline import __version__

    out: dict[str, str | None] = {"parallax": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "trimesh", "embreex", "xatlas", "pymeshlab", "openimageio", "scikit-image", "isal"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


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
