"""What makes a baked asset up to date, and the record that remembers it.

An asset's *key* is everything that shapes its folder: the SHA-256 of every input mesh (content,
not path or time), the resolved bake options, the asset-format version
(``pipeline.conventions.SCHEMA_VERSION``) and the versions of the tool and the libraries that shape
the output (``pipeline.asset.manifest.tool_versions``). After a bake the key goes into
``OUT/NAME/batch.json`` (beside ``asset.json``, which ``parallax check`` does not mind) with the
check report. An asset is up to date when its stored key equals the current one and the folder
still passes its hashes: every file ``asset.json`` lists has the recorded size and SHA-256, and
``asset.json`` itself is the one the record was written for.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from pipeline.asset.files import atomic_write, file_sha256
from pipeline.asset.manifest import MANIFEST_NAME, tool_versions
from pipeline.conventions import SCHEMA_VERSION

if TYPE_CHECKING:
    from parallax.batch.library import AssetEntry

RECORD_NAME = "batch.json"
RECORD_VERSION = 1


def hash_files(paths: Iterable[str], threads: int = 4) -> dict[str, str | None]:
    """SHA-256 of several files, read side by side (hashlib releases the GIL).

    Parameters
    ----------
    paths : iterable of str
    threads : int

    Returns
    -------
    dict
        path -> hex digest, or None where the file cannot be read (the bake reports why).
    """
    unique = sorted(set(paths))

    def one(path):
        try:
            return file_sha256(path)
        except OSError:
            return None

    with ThreadPoolExecutor(max(1, min(threads, len(unique) or 1))) as pool:
        return dict(zip(unique, pool.map(one, unique)))


def asset_key(
    entry: AssetEntry, hashes: Mapping[str, str | None], versions: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The key of one asset (see the module docstring).

    Parameters
    ----------
    entry : parallax.batch.library.AssetEntry
    hashes : dict
        path -> SHA-256 (:func:`hash_files`) covering ``entry.inputs()``.
    versions : dict, optional
        Default :func:`pipeline.asset.manifest.tool_versions`.

    Returns
    -------
    dict
        JSON-serialisable: ``inputs`` (role -> SHA-256), ``options`` (paths left out: their
        content is in ``inputs``), ``schema_version``, ``versions``.
    """
    # paths: their content is in inputs; force decides what may be replaced, not what is written
    options = {k: v for k, v in entry.option_dict().items() if k not in ("low", "cage", "force")}
    options["name"] = entry.name
    return {
        "inputs": {role: hashes.get(path) for role, path in sorted(entry.inputs().items())},
        "options": options,
        "schema_version": SCHEMA_VERSION,
        "versions": dict(tool_versions() if versions is None else versions),
    }


def key_digest(key: Mapping[str, Any]) -> str:
    """SHA-256 of the key's canonical JSON (sorted keys): equal keys, equal digests."""
    return hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def read_record(folder: str) -> dict[str, Any] | None:
    """The ``batch.json`` of an asset folder, or None when missing or unreadable."""
    try:
        with open(os.path.join(folder, RECORD_NAME), encoding="utf-8") as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and record.get("record_version") == RECORD_VERSION else None


def write_record(folder: str, record: Mapping[str, Any]) -> None:
    """Write ``batch.json`` into ``folder`` atomically (temporary file + rename)."""
    record = dict(record, record_version=RECORD_VERSION)
    text = json.dumps(record, indent=1, sort_keys=True, allow_nan=False) + "\n"
    atomic_write(os.path.join(folder, RECORD_NAME), text.encode("utf-8"))


def folder_problem(folder: str, manifest_sha256: str | None = None) -> str | None:
    """Why an asset folder does not pass its hashes, or None when it does.

    Parameters
    ----------
    folder : str
    manifest_sha256 : str, optional
        Expected SHA-256 of ``asset.json`` itself.

    Returns
    -------
    str or None
    """
    manifest_file = os.path.join(folder, MANIFEST_NAME)
    try:
        if manifest_sha256 is not None and file_sha256(manifest_file) != manifest_sha256:
            return f"{MANIFEST_NAME} changed since the bake"
        with open(manifest_file, encoding="utf-8") as f:
            files = json.load(f)["files"]
        entries = [(e["path"], e["bytes"], e["sha256"]) for e in files.values()]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return f"no readable {MANIFEST_NAME}"
    for rel, size, _ in entries:
        if os.path.isabs(rel) or ".." in rel.replace("\\", "/").split("/"):
            return f"{rel}: listed path leaves the folder"
        path = os.path.join(folder, rel)
        if not os.path.isfile(path) or os.path.getsize(path) != size:
            return f"{rel}: missing or resized"
    digests = hash_files([os.path.join(folder, rel) for rel, _, _ in entries])
    for rel, _, sha in entries:
        if digests[os.path.join(folder, rel)] != sha:
            return f"{rel}: SHA-256 does not match {MANIFEST_NAME}"
    return None


def up_to_date(folder: str, digest: str) -> dict[str, Any] | None:
    """The stored record when ``folder`` holds a bake of key ``digest`` that passes its hashes.

    Returns
    -------
    dict or None
        The ``batch.json`` record, or None when the asset must be baked.
    """
    record = read_record(folder)
    if record is None or record.get("key_sha256") != digest:
        return None
    if folder_problem(folder, record.get("manifest_sha256")) is not None:
        return None
    return record


def temp_leftovers(out: str, names: Iterable[str]) -> list[str]:
    """Folders a dead bake of the library's assets left in ``out``.

    ``pipeline.bake`` stages each asset in ``OUT/.NAME.parallax-stage-*`` and swaps it in
    (``pipeline.asset.output``); older versions used ``OUT/.NAME.tmp-*`` and ``OUT/.NAME.old-*``.
    Only these patterns for the library's names count.

    Returns
    -------
    list of str
        Absolute paths.
    """
    from pipeline.asset.output import STAGE_TAG

    try:
        listing = os.listdir(out)
    except OSError:
        return []
    prefixes = tuple(f".{name}{tag}" for name in names for tag in (STAGE_TAG, ".tmp-", ".old-"))
    return sorted(
        os.path.join(out, e) for e in listing if e.startswith(prefixes) and os.path.isdir(os.path.join(out, e))
    )


def remove_leftovers(out: str, names: Iterable[str]) -> list[str]:
    """Clean up after dead bakes of the library's assets in ``out``; returns what was done.

    Staging folders go through ``pipeline.asset.output.recover_stale``: one whose owner died while
    writing is deleted, a complete one (its owner died during the swap) is restored, one whose
    owner still runs is left alone. Folders of the older naming are deleted. Call it while no bake
    of these assets runs (the driver does, before and after the cluster's work).

    Returns
    -------
    list of str
        One line per folder handled.
    """
    from pipeline.asset.output import STAGE_TAG, recover_stale

    done = []
    for name in names:
        done += recover_stale(os.path.join(out, name))
    staged = tuple(f".{name}{STAGE_TAG}" for name in names)
    for path in temp_leftovers(out, names):
        if not os.path.basename(path).startswith(staged):
            shutil.rmtree(path, ignore_errors=True)
            done.append(f"removed the unfinished bake {os.path.basename(path)}")
    return done
