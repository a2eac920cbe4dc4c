"""The engine exports by name, and the one entry point that runs them into a folder.

Each engine module has ``ENGINE`` (its name) and ``write(asset, out, ...) -> dict`` returning
``files`` (file name -> kind, for :mod:`pipeline.export.verify`), ``settings`` (the converted
values it wrote) and optionally ``warnings``. Files go to a temporary folder beside the output
first and are moved in one by one once an engine has written all of them, so a failure leaves
nothing half-written, and files of the user's already in the output folder stay untouched.
"""

import os
import shutil
import tempfile
from dataclasses import dataclass, field

from pipeline.errors import UserError
from pipeline.export import bevy, blender, godot, three, unity, unreal
from pipeline.export.source import AssetSource

ENGINES = {module.ENGINE: module for module in (godot, unity, unreal, bevy, three, blender)}
ENGINE_NAMES = tuple(ENGINES)


@dataclass(frozen=True)
class EngineExport:
    """What one engine export wrote.

    Attributes
    ----------
    engine : str
    folder : str
        Absolute folder holding the files.
    files : dict
        File name -> kind (``png16``, ``exr``, ``ktx2``, ``glb``, ``tres``, ``yaml``, ``json``,
        ``python``, ``rust``, ``html``, ``text``).
    settings : dict
        The engine's converted values.
    warnings : list of str
    """

    engine: str
    folder: str
    files: dict
    settings: dict
    warnings: list = field(default_factory=list)


def engines(spec: str) -> tuple:
    """``'all'`` or one engine name -> the engine names to run."""
    if spec == "all":
        return ENGINE_NAMES
    if spec not in ENGINES:
        raise UserError(f"unknown engine {spec!r}: use one of {', '.join(ENGINE_NAMES)} or all")
    return (spec,)


def export(folder: str | os.PathLike, engine: str, out: str | os.PathLike) -> list:
    """Export the asset folder for ``engine`` (a name or ``'all'``) into ``out``.

    One engine writes its files into ``out``; ``'all'`` writes ``out/<engine>/`` for each.

    Returns
    -------
    list of EngineExport
    """
    names = engines(engine)
    asset = AssetSource.open(folder)
    out = os.path.abspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError("output path exists and is not a folder", out)
    results = []
    for name in names:
        dest = os.path.join(out, name) if engine == "all" else out
        results.append(_export_one(asset, name, dest))
    return results


def _export_one(asset: AssetSource, name: str, dest: str) -> EngineExport:
    parent = os.path.dirname(dest)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(dest)}.{name}.tmp-", dir=parent)
    try:
        report = ENGINES[name].write(asset, tmp)
        os.makedirs(dest, exist_ok=True)
        for file in report["files"]:
            os.replace(os.path.join(tmp, file), os.path.join(dest, file))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return EngineExport(name, dest, dict(report["files"]), dict(report["settings"]), list(report.get("warnings", [])))
