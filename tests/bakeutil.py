"""Helpers for bake tests: write meshes, bake into temp folders, resample the low-poly per texel."""

import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
MESHES = DATA / "meshes"


def write_obj(path, positions, faces, uvs=None, normals=None):
    """A plain OBJ (1-based indices); UVs v up; optional per-vertex normals."""
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in positions]
    if uvs is not None:
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in uvs]
    if normals is not None:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in normals]
    for a, b, c in np.asarray(faces) + 1:
        if uvs is not None and normals is not None:
            lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")
        elif uvs is not None:
            lines.append(f"f {a}/{a} {b}/{b} {c}/{c}")
        else:
            lines.append(f"f {a} {b} {c}")
    Path(path).write_text("\n".join(lines) + "\n")
    return str(path)


def texel_frames(asset_dir, manifest):
    """Rasterise the baked GLB's low-poly again: per covered texel P, N, T, w and the flat index.

    Returns
    -------
    dict with index (k,), P (k,3), N (k,3) (interpolated, not normalised), T (k,3), w (k,)
    """
    from pipeline.geometry import maps
    from pipeline.asset.gltf import read_glb
    from pipeline.geometry.raster import rasterize

    prim = read_glb(os.path.join(asset_dir, manifest["mesh"]))[0]
    w_, h_ = manifest["resolution"]
    idx, face, bary = rasterize(prim.uvs[prim.faces].astype(np.float64), w_, h_)
    f = prim.faces
    return {
        "index": idx,
        "P": maps.interpolate(prim.positions.astype(np.float64), f, face, bary),
        "N": maps.interpolate(prim.normals.astype(np.float64), f, face, bary),
        "T": maps.interpolate(prim.tangents[:, :3].astype(np.float64), f, face, bary),
        "w": prim.tangents[f[face, 0], 3],
    }


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
