"""Baked asset folders shared by the check and diff tests: the bumpy cube baked once per session
and option set, and small edits of an asset's manifest."""

import hashlib
import json

from helpers.data import mesh_file
from helpers.meshes import scaled_cube_obj

_BAKED = {}


def bake_once(tmp_path_factory, name="cube", **options):
    """Bake the bumpy cube once per session and per option set; returns the asset folder."""
    key = (name, tuple(sorted(options.items())))
    if key not in _BAKED:
        from pipeline.bake import bake
        from pipeline.bake.config import BakeConfig

        root = tmp_path_factory.mktemp(f"baked-{name}")
        low = scaled_cube_obj(root)
        cfg = BakeConfig(
            high=str(mesh_file("bumpy-cube.obj")),
            low=str(low),
            out=str(root / "asset"),
            resolution=128,
            padding=8,
            front=2.5,
            back=0.5,
            quiet=True,
            **options,
        )
        bake(cfg)
        _BAKED[key] = root / "asset"
    return _BAKED[key]


def manifest(folder):
    return json.loads((folder / "asset.json").read_text())


def save_manifest(folder, data):
    (folder / "asset.json").write_text(json.dumps(data, indent=2))


def rehash(folder, *keys):
    """Record the current size and SHA-256 of files ``keys`` in the manifest."""
    data = manifest(folder)
    for key in keys:
        path = folder / data["files"][key]["path"]
        raw = path.read_bytes()
        data["files"][key]["sha256"] = hashlib.sha256(raw).hexdigest()
        data["files"][key]["bytes"] = len(raw)
    save_manifest(folder, data)
