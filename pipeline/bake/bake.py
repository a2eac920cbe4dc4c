"""The bake: high-poly -> low-poly maps and a packed asset. Orchestrates the stages.

Stages (each timed into ``stats.timings_s``): load, lowpoly, unwrap, tangents (``prepare``), bvh
(waiting for Embree's build), probes (``distances``), raster, rays, shading (``atlas``,
``sampling``), hits, padding, export (``export``). Kernels are pure functions in
``pipeline.geometry``; backends are ``meshio`` (own OBJ/PLY readers, trimesh), ``lowpoly``
(pymeshlab), ``unwrap`` (xatlas), ``rays`` (Embree).

Each texel's value depends on its own samples only, so tile sizes and thread counts never show
in the output (tests/test_bake_scale.py).
"""

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.bake.atlas import Rays, finish_maps, sample_atlas
from pipeline.bake.config import BakeConfig
from pipeline.bake.diagnostics import input_warnings, result_warnings
from pipeline.bake.distances import probe_distances
from pipeline.bake.export import export
from pipeline.bake.memory import bake_memory
from pipeline.bake.meshio import load_mesh
from pipeline.bake.prepare import high_normals, load_cage, prepare_low
from pipeline.bake.rays import RayScene
from pipeline.bake.timing import Stages


def bake(cfg: BakeConfig, log: Callable[[str], None] | None = None) -> dict:
    """Bake ``cfg.high`` onto the low-poly and write the asset folder ``cfg.out``.

    Everything is written into a temporary folder beside ``cfg.out`` and renamed into place at
    the end, so a failed bake leaves nothing half-written. Full-size state is about 16 bytes per
    texel (1.1 GB at 8192²); the atlas is sampled in tiles and post-processed in row bands.
    The process's memory settings are the bake's meanwhile
    (:func:`pipeline.bake.memory.bake_memory`).

    Parameters
    ----------
    cfg : BakeConfig
    log : callable(str), optional
        Progress lines (default: print unless ``cfg.quiet``).

    Returns
    -------
    dict
        The manifest written to ``asset.json``, plus ``_dir``: the absolute output folder.
    """
    with bake_memory():
        return _bake(cfg, log)


def _bake(cfg: BakeConfig, log: Callable[[str], None] | None = None) -> dict:
    """The body of :func:`bake`."""
    if log is None:
        log = (lambda s: None) if cfg.quiet else print
    stage = Stages()
    t_start = time.perf_counter()
    with stage("load"):
        high = load_mesh(cfg.high, role="high-poly")
    log(f"high-poly {high.path}: {len(high.positions)} vertices, {len(high.faces)} faces")
    # Embree builds the BVH on its own thread (the call releases the GIL: 0.6 s for a million
    # faces) while the low-poly and the high-poly's normals are prepared.
    builder = ThreadPoolExecutor(1, thread_name_prefix="parallax-bvh")
    scene_job = builder.submit(RayScene, high.positions, high.faces)
    builder.shutdown(wait=False)
    low = prepare_low(cfg, high, stage, log)
    warnings = input_warnings(high.positions, low, low.info.get("source", "file"))
    cage = load_cage(cfg, low, stage)
    with stage("load"):
        normals = high_normals(high)
    with stage("bvh"):
        # what is left of the build when the low-poly is ready (not tracing: Embree's ceiling in
        # bench/bench_rays.py is measured on a built scene)
        scene = scene_job.result()
    with stage("probes"):
        # the probes also measure the high-poly's winding, for the facing test of every hit
        measured = probe_distances(scene, high.positions, low, face_normals=high.face_cross)
        front = measured[0] if cfg.front is None else float(cfg.front)
        back = measured[1] if cfg.back is None else float(cfg.back)
        orientation = measured[2] if cfg.reject_strays else 1.0
        # no facing test when asked, or when the high-poly's faces are wound both ways
        face_n = high.face_cross.astype(np.float32) if cfg.reject_strays and orientation else None
        probe_rays, scene.rays_cast = scene.rays_cast, 0
    rays = Rays(scene, high.faces, normals, front, back, face_n, orientation, high.positions)

    grid = sample_atlas(cfg, low, cage, rays, stage)
    baked = finish_maps(cfg, low, grid, rays, stage, cage)
    ss = cfg.supersample
    stats = dict(
        baked.stats,
        rays=int(scene.rays_cast),
        probe_rays=int(probe_rays),
        samples_per_texel=ss * ss,
        front=front,
        back=back,
        high_winding={1.0: "outward", -1.0: "inward", 0.0: "mixed"}[measured[2]],
        xatlas_utilization=low.info.get("atlas_utilization"),
        unwrap_s=low.info.get("unwrap_s"),
    )
    log(
        f"bake      coverage {stats['coverage']:.1%}, miss rate {stats['miss_rate']:.2%} "
        f"(rays {stats['ray_miss_rate']:.2%}, {stats['fallback_closest']} closest-point fallbacks), "
        f"height {baked.h_min:.4g} .. {baked.h_max:.4g}, {stats['rays']} rays"
    )
    log(
        f"hits      {stats['backfacing_samples']} samples on faces turned away dropped, "
        f"{stats['rejected_strays']} stray texels rejected"
    )
    warnings += result_warnings(stats)
    for w in warnings:
        log(f"warning: {w['message']}")
    stats["warnings"] = warnings
    # export times itself (its manifest holds the timings)
    return export(cfg, high=high, low=low, baked=baked, stats=stats, stage=stage, t_start=t_start)
