"""Writing the asset folder: the map files, the cone map, the GLB and ``asset.json``.

Everything is written into a temporary folder beside the output and renamed into place at the
end, so a failed bake leaves nothing half-written and an existing asset is replaced whole.
"""

import hashlib
import mmap
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.asset.files import file_sha256
from pipeline.asset.output import staged_output
from pipeline.bake import rays
from pipeline.bake.atlas import BakedMaps
from pipeline.bake.config import BakeConfig
from pipeline.bake.meshio import Mesh
from pipeline.bake.prepare import LowPoly
from pipeline.bake.timing import Stages
from pipeline.conventions import MAP_FILES, SCHEMA, SCHEMA_VERSION, conventions


def write_maps(folder: str, images: dict, res: int) -> dict:
    """Write the seven map files into ``folder``, in parallel; their ``files`` manifest entries.

    PNGs go through our streaming encoder, the EXR through ours (pipeline/asset/exr_write.py);
    deflate, the compiled row filter and sha256 release the GIL, so files compress side by side
    on every core. Packed and 8-bit maps are assembled row block by row block as they are written
    (the packed RGBA by the compiled filter, from the normal and the depth, with no copy).

    Parameters
    ----------
    folder : str
    images : dict of str to ndarray
        As :class:`~pipeline.bake.atlas.BakedMaps` ``images``.
    res : int
        Map side, texels.
    """
    from pipeline.asset import images as imageio

    normal, depth = images["normal"], images["depth"]
    mask, misses = images["mask"], images["misses"]

    def png(key, channels, bits, rows):
        fname = MAP_FILES[key]
        sha, size = imageio.write_png_rows(os.path.join(folder, fname), res, res, channels, bits, rows)
        return key, {
            "path": fname,
            "sha256": sha,
            "bytes": size,
            "width": res,
            "height": res,
            "channels": channels,
            "bits": bits,
            "format": "png",
        }

    def exr():
        fname = MAP_FILES["height"]
        path = imageio.write_exr(os.path.join(folder, fname), images["height"])
        return "height", {
            "path": fname,
            "sha256": file_sha256(path),
            "bytes": os.path.getsize(path),
            "width": res,
            "height": res,
            "channels": 1,
            "bits": 32,
            "format": "exr",
        }

    jobs = [
        exr,
        lambda: png("normal_depth", 4, 16, lambda a, b: (normal[a:b], depth[a:b])),
        lambda: png("normal", 3, 16, lambda a, b: normal[a:b]),
        lambda: png("normal_derived", 3, 16, lambda a, b: images["normal_derived"][a:b]),
        lambda: png("depth", 1, 16, lambda a, b: depth[a:b]),
        lambda: png("mask", 1, 8, lambda a, b: mask[a:b].view(np.uint8) * np.uint8(255)),
        lambda: png("misses", 1, 8, lambda a, b: misses[a:b].view(np.uint8) * np.uint8(255)),
    ]
    with ThreadPoolExecutor(min(len(jobs), rays.available_cpus())) as pool:
        done = dict(pool.map(lambda job: job(), jobs))
    return {key: done[key] for key in ("normal", "normal_derived", "depth", "height", "normal_depth", "mask", "misses")}


def write_cone(folder: str, depth_u16: np.ndarray, res: int, files: dict, stage: Stages) -> dict:
    """Bake the relaxed cone map of the written depth map into ``cone.png``; its manifest block.

    Adds the file's entry to ``files`` and its time to stage ``cone``.
    """
    from pipeline.asset.cone_png import write_cone_png
    from pipeline.geometry import cone as cone_mod

    t0 = time.perf_counter()
    depth = depth_u16.astype(np.float32) / np.float32(65535.0)  # exactly what a shader samples
    ratio = cone_mod.relaxed_cone_map(depth, tile=False)
    path = os.path.join(folder, MAP_FILES["cone"])
    write_cone_png(path, ratio)
    files["cone"] = {
        "path": MAP_FILES["cone"],
        "sha256": file_sha256(path),
        "bytes": os.path.getsize(path),
        "width": res,
        "height": res,
        "channels": 1,
        "bits": 16,
        "format": "png",
    }
    stage.add("cone", time.perf_counter() - t0)
    return {
        "file": MAP_FILES["cone"],
        "method": "relaxed cone stepping (Policarpo & Oliveira, GPU Gems 3 ch. 18)",
        "encoding": "value e = sqrt(ratio), 16-bit, rounded down; ratio = UV units of horizontal travel "
        "per unit of normalised depth; sample at LOD 0 (see docs/CONE.md)",
        "max_ratio": float(cone_mod.CONE_RATIO_MAX),
        "tile": False,
        "ratio_min": float(ratio.min()),
        "ratio_max": float(ratio.max()),
    }


def _material(name: str, cfg: BakeConfig, baked: BakedMaps) -> dict:
    """The GLB's glTF material: the normal map, and the depth map with its scale in ``extras``."""
    return {
        "name": name,
        "pbrMetallicRoughness": {
            "baseColorFactor": [0.8, 0.8, 0.8, 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": 0.6,
        },
        # normal_depth.png: RGB = the normal map, A = depth. glTF tools renumber texture indices
        # (an index in extras goes stale) and prune images no material slot uses, but they keep
        # the normal texture, its alpha included, and material extras (docs/ENGINES.md).
        "normalTexture": {"index": "normal_depth", "scale": 1.0},
        "extras": {
            "parallax": {
                "depthIn": "normalTexture.alpha",
                "convention": "depth: white = deep; depth = (height_max - height) / (height_max - height_min); "
                "uv -= V.xy / V.z * depth * height_scale_uv",
                "height_scale_uv": (baked.h_max - baked.h_min) * baked.uv_per_unit,
                "depth_of_zero_height": baked.depth_zero,
                "uv_per_object_unit": baked.uv_per_unit,
                "height_min": baked.h_min,
                "height_max": baked.h_max,
                "normal_y": cfg.normal_y,
            }
        },
    }


def export(
    cfg: BakeConfig, *, high: Mesh, low: LowPoly, baked: BakedMaps, stats: dict, stage: Stages, t_start: float
) -> dict:
    """Write the asset folder ``cfg.out`` (maps, optional cone map, GLB, ``asset.json``).

    Parameters
    ----------
    cfg : BakeConfig
    high : Mesh
        The high-poly (its summary goes into the manifest).
    low : LowPoly
        The prepared low-poly: the GLB's mesh.
    baked : BakedMaps
        The padded maps and their ranges.
    stats : dict
        Manifest ``stats`` so far (timings are added here).
    stage : Stages
        Stage times; ``export`` (everything but the cone map, stage ``cone``, writing the
        manifest and the final rename) is added here.
    t_start : float
        ``time.perf_counter()`` at the start of the bake, for ``stats.total_s``.

    Returns
    -------
    dict
        The manifest, plus ``_dir``: the absolute output folder.
    """
    t_export = time.perf_counter()
    from pipeline.asset.gltf_write import write_glb
    from pipeline.asset.manifest import tool_versions, write_manifest

    name = cfg.name or os.path.splitext(os.path.basename(cfg.high))[0]
    # staged beside the output and swapped in (pipeline/asset/output.py: what may be replaced,
    # and how a kill at any moment leaves the old asset or the new one)
    log = (lambda s: None) if cfg.quiet else print
    with staged_output(cfg.out, force=cfg.force, inputs=(cfg.high, cfg.low, cfg.cage), log=log) as staging:
        tmp = staging.path
        files = write_maps(tmp, baked.images, cfg.resolution)
        cone_info = None
        if cfg.cone:
            cone_info = write_cone(tmp, baked.images["depth"], cfg.resolution, files, stage)
        parallax = {
            "height_scale_uv": (baked.h_max - baked.h_min) * baked.uv_per_unit,
            "uv_per_object_unit": baked.uv_per_unit,
            "depth_of_zero_height": baked.depth_zero,
        }
        glb_name = f"{name}.glb"
        path = os.path.join(tmp, glb_name)
        glb_digest = hashlib.sha256()
        # the packed PNG embedded as written (no second encode), mapped rather than read: a copy
        # in fresh memory costs page faults (0.3 s of system time for 38 MB at 4096² on a VM)
        with open(os.path.join(tmp, MAP_FILES["normal_depth"]), "rb") as f:
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as normal_depth_png:
                write_glb(
                    path,
                    low.positions,
                    low.normals,
                    low.uvs,
                    low.tangents,
                    low.faces,
                    images={"normal_depth": normal_depth_png},
                    material=_material(name, cfg, baked),
                    name=name,
                    digest=glb_digest,
                )
        files["mesh"] = {
            "path": glb_name,
            "sha256": glb_digest.hexdigest(),
            "bytes": os.path.getsize(path),
            "format": "glb",
            "vertices": int(len(low.positions)),
            "faces": int(len(low.faces)),
        }
        if cfg.reference:  # the high-poly for `parallax compare` (pipeline/bake/reference.py)
            from pipeline.bake.reference import write_reference

            files["reference"] = write_reference(tmp, high.positions, high.faces, cfg.reference_faces)

        low_info = {k: v for k, v in low.info.items() if not k.startswith("_")}
        config = cfg.to_dict()
        config.update(front=stats["front"], back=stats["back"])
        manifest = {
            "schema": SCHEMA,
            "version": SCHEMA_VERSION,
            "name": name,
            "mesh": glb_name,
            "resolution": [cfg.resolution, cfg.resolution],
            "padding": cfg.padding,
            "inputs": {
                "high": high.summary(),
                "low": low_info,
                "cage": None if cfg.cage is None else {"path": cfg.cage, "sha256": file_sha256(cfg.cage)},
            },
            "config": config,
            "conventions": conventions(cfg.normal_y),
            "height": {"min": baked.h_min, "max": baked.h_max, "units": "object"},
            "parallax": parallax,
            "cone": cone_info,
            "stats": stats,
            "warnings": stats.pop("warnings", []),
            "files": files,
            "tools": tool_versions(),
        }
        # timings last: everything but writing the manifest and the final rename is counted
        # the cone map is a stage of its own (write_cone timed it): not counted twice
        stage.timings["export"] = time.perf_counter() - t_export - stage.timings.get("cone", 0.0)
        stats["timings_s"] = {k: round(v, 4) for k, v in stage.timings.items()}
        stats["total_s"] = round(time.perf_counter() - t_start, 4)
        write_manifest(tmp, manifest)
    manifest["_dir"] = staging.out
    return manifest
