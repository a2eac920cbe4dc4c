"""A baked asset folder (docs/ASSET_FORMAT.md): its manifest and the files it lists.

Every reader of asset folders (``parallax check``, ``parallax diff``, the viewer) goes through
:class:`AssetFolder`, so the manifest is parsed, validated and resolved one way.

Confinement: a path read from a manifest (or from a glTF file's URIs, :func:`confined_path`) must
be relative and, after resolving symlinks, inside the folder; anything else is refused with a
:class:`~pipeline.errors.UserError` naming the manifest key, before the outside file is opened.
So a tampered ``asset.json`` cannot make a reader (or the glTF-Validator) read, hash or echo a file
the user did not give.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Optional, Union, cast

import numpy as np

from pipeline.asset.manifest import manifest_path
from pipeline.conventions import MAP_FILES, NORMAL_Y, SCHEMA, SCHEMA_VERSION
from pipeline.errors import UserError

KNOWN_VERSIONS = (SCHEMA_VERSION,)
OPTIONAL_FILE_KEYS = ("cone",)  # written only on request (bake --cone)
REQUIRED_FILE_KEYS = tuple(k for k in ("mesh",) + tuple(MAP_FILES) if k not in OPTIONAL_FILE_KEYS)

# key -> (channels, bits, format) every bake writes (docs/ASSET_FORMAT.md)
MAP_FORMATS = {
    "normal": (3, 16, "png"),
    "normal_derived": (3, 16, "png"),
    "depth": (1, 16, "png"),
    "height": (1, 32, "exr"),
    "normal_depth": (4, 16, "png"),
    "mask": (1, 8, "png"),
    "misses": (1, 8, "png"),
    "cone": (1, 16, "png"),
}


class ManifestError(UserError):
    """``asset.json`` is unusable.

    Attributes
    ----------
    kind : {'missing', 'json', 'object', 'schema', 'version', 'keys'}
        What is wrong (readers choose their advice by it).
    found : str or None
        ``"<schema> v<version>"`` as the manifest states them, once it parsed as an object.
    """

    def __init__(self, message: str, path: Union[str, os.PathLike], kind: str, found: Optional[str] = None) -> None:
        super().__init__(message, path)
        self.kind = kind
        self.found = found


def confined_path(
    root: Union[str, os.PathLike], rel: object, what: str, path: Optional[Union[str, os.PathLike]] = None
) -> Path:
    """``root / rel`` when it stays inside ``root`` after resolving symlinks, else refuse.

    Parameters
    ----------
    root : str or os.PathLike
        The folder the file must lie in.
    rel : str
        The path as written in the manifest or glTF file.
    what : str
        Where ``rel`` was read, for the message (``files.normal.path``, ``images[0].uri``).
    path : str or os.PathLike, optional
        The file ``rel`` was read from, named by the error (default ``root``).

    Returns
    -------
    pathlib.Path
        The resolved path (absolute, symlinks followed), inside ``root``.

    Raises
    ------
    UserError
        ``rel`` is not a non-empty string, is absolute, or resolves outside ``root``. The
        message names ``what`` and never opens the file it points at.
    """
    where = root if path is None else path
    if not isinstance(rel, str) or not rel or "\0" in rel:
        raise UserError(f"{what} is {rel!r}, not a file name", where)
    if Path(rel).is_absolute() or os.path.isabs(rel):
        raise UserError(
            f"{what} {rel!r} leaves the asset folder: it is absolute (paths must be relative names inside the folder)",
            where,
        )
    base = Path(root).resolve()
    resolved = (base / rel).resolve()
    if not resolved.is_relative_to(base):
        raise UserError(
            f"{what} {rel!r} leaves the asset folder (it resolves outside {base}; paths must be "
            "relative names inside the folder)",
            where,
        )
    return resolved


def read_manifest(path: Union[str, os.PathLike]) -> dict:
    """Parse ``asset.json`` and check its schema name and version.

    Parameters
    ----------
    path : str or os.PathLike
        The manifest file.

    Returns
    -------
    dict

    Raises
    ------
    ManifestError
        Missing, not JSON, not an object, another schema or an unknown version.
    """
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"not found in {path.parent}: not a baked asset folder", path, "missing")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ManifestError(f"cannot be read ({exc.strerror or exc})", path, "json") from None
    try:
        manifest = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"does not parse as JSON ({' '.join(str(exc).split())})", path, "json") from None
    if not isinstance(manifest, dict):
        raise ManifestError("is not a JSON object", path, "object")
    schema, version = manifest.get("schema"), manifest.get("version")
    found = f"{schema} v{version}"
    if schema != SCHEMA:
        raise ManifestError(f"schema is {schema!r}, not {SCHEMA!r}: not a {SCHEMA} manifest", path, "schema", found)
    if version not in KNOWN_VERSIONS or isinstance(version, bool):
        raise ManifestError(
            f"schema version {version!r} is not known to this parallax (knows {', '.join(map(str, KNOWN_VERSIONS))})",
            path,
            "version",
            found,
        )
    return manifest


def manifest_problems(manifest: dict) -> list:
    """The keys a complete bake's manifest lacks or has wrong (what check and diff read).

    Parameters
    ----------
    manifest : dict
        A parsed manifest of the right schema and version.

    Returns
    -------
    list of str
        Dotted key names, with the rule broken where it is not just the type; empty when the
        manifest has resolution, padding, mesh, conventions.normal_y, height.min/max, the
        parallax numbers, stats and a ``files`` entry with a ``path`` for every required file.
    """
    problems = []

    def need(obj, key, kind, where):
        value = obj.get(key) if isinstance(obj, dict) else None
        if not isinstance(value, kind) or isinstance(value, bool):
            problems.append(f"{where}{key}")
            return None
        return value

    res = need(manifest, "resolution", list, "")
    if res is not None and not (len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
        problems.append("resolution (must be [width, height])")
    pad = need(manifest, "padding", int, "")
    if pad is not None and pad < 0:
        problems.append("padding (must be >= 0)")
    need(manifest, "mesh", str, "")
    conv = need(manifest, "conventions", dict, "")
    if conv is not None and conv.get("normal_y") not in NORMAL_Y:
        problems.append(f"conventions.normal_y (is {conv.get('normal_y')!r}, must be one of {', '.join(NORMAL_Y)})")
    height = need(manifest, "height", dict, "")
    if height is not None:
        for key in ("min", "max"):
            need(height, key, (int, float), "height.")
    par = need(manifest, "parallax", dict, "")
    if par is not None:
        for key in ("height_scale_uv", "uv_per_object_unit", "depth_of_zero_height"):
            need(par, key, (int, float), "parallax.")
    stats = need(manifest, "stats", dict, "")
    if stats is not None:
        for key in ("texels", "covered", "misses"):
            need(stats, key, int, "stats.")
        for key in ("coverage", "miss_rate"):
            need(stats, key, (int, float), "stats.")
    files = need(manifest, "files", dict, "")
    if files is not None:
        for key in REQUIRED_FILE_KEYS:
            if not isinstance(files.get(key), dict) or not isinstance(files[key].get("path"), str):
                problems.append(f"files.{key}")
        for key in OPTIONAL_FILE_KEYS:
            if key in files and (not isinstance(files[key], dict) or not isinstance(files[key].get("path"), str)):
                problems.append(f"files.{key}")
    return problems


class AssetFolder:
    """A baked asset folder with its manifest parsed; files resolved inside the folder only.

    Parameters
    ----------
    source : str or os.PathLike
        The folder ``parallax bake --out`` wrote, or its ``asset.json``.
    complete : bool
        Also require every key a complete bake writes (:func:`manifest_problems`): what
        ``parallax check`` and ``parallax diff`` need. The viewer reads partial manifests.

    Attributes
    ----------
    folder : pathlib.Path
        The asset folder, absolute.
    manifest_path : pathlib.Path
    manifest : dict
        The parsed ``asset.json``.

    Raises
    ------
    ManifestError
        The manifest is missing, unparsable, of another schema or version, or (``complete``)
        lacks keys.
    """

    def __init__(self, source: Union[str, os.PathLike], complete: bool = False) -> None:
        self.manifest_path = Path(os.path.abspath(manifest_path(source)))
        self.folder = self.manifest_path.parent
        self.manifest = read_manifest(self.manifest_path)
        self._maps: dict[str, np.ndarray] = {}
        if complete:
            problems = manifest_problems(self.manifest)
            if problems:
                raise ManifestError(
                    f"missing or invalid key(s): {', '.join(problems)}",
                    self.manifest_path,
                    "keys",
                    f"{self.manifest.get('schema')} v{self.manifest.get('version')}",
                )

    @property
    def name(self) -> str:
        """The asset's name (the folder's name when the manifest has none)."""
        return self.manifest.get("name") or self.folder.name

    @property
    def resolution(self) -> tuple:
        """``(width, height)`` of the maps, texels."""
        w, h = self.manifest["resolution"]
        return int(w), int(h)

    @property
    def normal_y(self) -> str:
        """Green convention of the normal maps: 'gl' (+Y up) or 'dx'."""
        return self.manifest.get("conventions", {}).get("normal_y", "gl")

    def has_file(self, key: str) -> bool:
        """Whether the manifest lists file ``key`` (``mesh`` also through the top-level ``mesh``)."""
        files = self.manifest.get("files")
        listed = isinstance(files, dict) and isinstance(files.get(key), dict) and "path" in files[key]
        return listed or (key == "mesh" and isinstance(self.manifest.get("mesh"), str))

    def file_key(self, key: str) -> str:
        """The manifest key the path of file ``key`` is read from (``files.<key>.path`` or ``mesh``)."""
        files = self.manifest.get("files")
        if isinstance(files, dict) and isinstance(files.get(key), dict) and "path" in files[key]:
            return f"files.{key}.path"
        return "mesh" if key == "mesh" else f"files.{key}.path"

    def file_name(self, key: str) -> str:
        """File ``key``'s path as the manifest lists it (relative to the folder; not checked).

        Falls back to the top-level ``mesh`` for the mesh and to the standard name of
        ``pipeline.conventions.MAP_FILES`` for a map the manifest does not list.
        """
        files = self.manifest.get("files")
        entry = files.get(key) if isinstance(files, dict) else None
        if isinstance(entry, dict) and isinstance(entry.get("path"), str):
            return entry["path"]
        if key == "mesh":
            return cast(str, self.manifest.get("mesh"))  # read_manifest checked it is a string
        return MAP_FILES[key]

    def file_path(self, key: str) -> Path:
        """The file ``key`` lists, resolved inside the folder.

        Returns
        -------
        pathlib.Path
            Absolute, symlinks resolved; it may not exist.

        Raises
        ------
        UserError
            The manifest lists no such file, or its path leaves the folder (absolute, ``..``,
            or a symlink pointing outside); the message names the manifest key.
        """
        if not self.has_file(key):
            raise UserError(f"manifest lists no {key!r} file", self.manifest_path)
        return confined_path(self.folder, self.file_name(key), self.file_key(key), self.manifest_path)

    def read_map(self, key: str) -> np.ndarray:
        """Decoded map ``key``, checked against the manifest's resolution; cached.

        Returns
        -------
        (H, W, C) float32
            PNG scaled to [0, 1], EXR as stored; row 0 = top = v 1 (docs/CONVENTIONS.md); C
            from :data:`MAP_FORMATS`.

        Raises
        ------
        UserError
            Path outside the folder, unreadable or undecodable file, or a size / channel count
            other than ``resolution`` x :data:`MAP_FORMATS` (the message says which).
        """
        if key not in self._maps:
            from pipeline.asset.images import read_image

            path = self.file_path(key)
            pixels = read_image(path)
            w, h = self.resolution
            channels = MAP_FORMATS[key][0]
            if pixels.shape != (h, w, channels):
                raise UserError(
                    f"{pixels.shape[1]}x{pixels.shape[0]}x{pixels.shape[2]}, expected {w}x{h}x{channels}", path
                )
            self._maps[key] = pixels
        return self._maps[key]

    def read_map_rows(self, key: str, band_rows: int) -> Iterator[tuple[int, np.ndarray]]:
        """Map ``key`` decoded in bands of rows, checked against the manifest; nothing cached.

        What :meth:`read_map` gives, one band at a time (memory: one band, whatever the map's size).

        Parameters
        ----------
        key : str
        band_rows : int
            Rows per band.

        Returns
        -------
        iterator of (r0, pixels)
            ``pixels`` : (r1 - r0, W, C) float32, rows ``r0 <= r < r1``, as :meth:`read_map`.

        Raises
        ------
        UserError
            As :meth:`read_map`: the path, size or channel count before the first band, a
            decoding error at the band it happens in.
        """
        from pipeline.asset.images import read_image_rows

        path = self.file_path(key)
        bands = read_image_rows(path, band_rows)
        w, h = self.resolution
        channels = MAP_FORMATS[key][0]
        if bands.shape != (h, w, channels):
            bands.close()
            hh, ww, cc = bands.shape
            raise UserError(f"{ww}x{hh}x{cc}, expected {w}x{h}x{channels}", path)
        return iter(bands)
