"""The asset manifest (``asset.json``): build, write atomically, load and validate.

Schema: docs/ASSET_FORMAT.md. Readers (viewer, check, diff) go through :func:`load_manifest`.
"""

import json
import os
import platform
import tempfile

from pipeline.conventions import SCHEMA, SCHEMA_VERSION
from pipeline.errors import UserError

MANIFEST_NAME = "asset.json"


def tool_versions():
    """Versions of this tool and the libraries that shape its output."""
    from importlib import metadata

    from pipeline import __version__

    out = {"parallax": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "trimesh", "embreex", "xatlas", "pymeshlab", "openimageio",
                 "scikit-image", "isal"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def dumps(manifest):
    """Deterministic JSON text (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_manifest(folder, manifest):
    """Write ``asset.json`` into ``folder`` atomically; returns its path."""
    path = os.path.join(folder, MANIFEST_NAME)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=folder)
    with os.fdopen(fd, "w") as f:
        f.write(dumps(manifest))
    os.replace(tmp, path)
    return path


def manifest_path(source):
    """``asset.json`` inside a folder, or the file itself."""
    source = os.fspath(source)
    return os.path.join(source, MANIFEST_NAME) if os.path.isdir(source) else source


def load_manifest(source):
    """Load and minimally validate a manifest.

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
    path = manifest_path(source)
    if not os.path.isfile(path):
        raise UserError("no asset.json here: not a baked asset folder", path)
    try:
        with open(path) as f:
            manifest = json.load(f)
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot parse manifest ({exc})", path) from exc
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA:
        raise UserError(f"not a {SCHEMA} manifest (schema = {manifest.get('schema') if isinstance(manifest, dict) else None!r})", path)
    if manifest.get("version") != SCHEMA_VERSION:
        raise UserError(f"unknown manifest version {manifest.get('version')!r} (this tool reads {SCHEMA_VERSION})", path)
    manifest["_dir"] = os.path.dirname(os.path.abspath(path))
    return manifest


def asset_file(manifest, key):
    """Absolute path of the file listed under ``files[key]``."""
    try:
        rel = manifest["files"][key]["path"]
    except KeyError as exc:
        raise UserError(f"manifest lists no {key!r} file", manifest_path(manifest["_dir"])) from exc
    return os.path.join(manifest["_dir"], rel)
