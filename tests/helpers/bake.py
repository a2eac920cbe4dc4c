"""Read-back helpers for bake tests: resample a baked asset's low-poly per texel, compare directions."""

import os

import numpy as np


def texel_frames(asset_dir, manifest):
    """Rasterise the baked GLB's low-poly again: per covered texel P, N, T, w and the flat index.

    Returns
    -------
    dict with index (k,), P (k,3), N (k,3) (interpolated, not normalised), T (k,3), w (k,)
    """
    from pipeline.asset.gltf import read_glb
    from pipeline.geometry import maps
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
    """Angle in degrees between matching rows of (..., 3) arrays (any lengths)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
