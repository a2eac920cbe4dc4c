"""The atlas bake: tiles of whole texel rows sampled by a pool of threads, then padded maps.

The atlas is cut into tiles of whole texel rows (about 64k samples each), and a pool of one
thread per core rasterises, traces (16-ray Embree packets) and shades tile after tile, writing
disjoint rows of the full-size state (:class:`~pipeline.bake.sampling.TexelGrid`). Numpy, Embree
and zlib release the GIL in their loops. Then one feature transform pads every map and depth and
derived normals are made in row bands.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pipeline.bake.config import BakeConfig
from pipeline.bake.kernels import raster_kernel
from pipeline.bake.prepare import LowPoly, chart_stats
from pipeline.bake.rays import RayScene, packet_lanes
from pipeline.bake.sampling import SampleShader, TexelGrid, post_process
from pipeline.bake.timing import Progress, Stages, StageTimer
from pipeline.errors import UserError
from pipeline.geometry import maps
from pipeline.geometry.padding import nearest_source, pad
from pipeline.geometry.raster import rasterize

SAMPLES_PER_TILE = 1 << 16  # sample slots (covered or not) per tile: small tiles stay in cache and
# keep every core busy; each is rasterised, traced and shaded by one thread


@dataclass(frozen=True)
class Rays:
    """What the rays of a bake are cast against, and how far.

    Attributes
    ----------
    scene : RayScene
        The high-poly.
    high_faces : (m, 3) int
        The high-poly's triangles (for interpolating its normals at hits).
    high_normals : (n, 3) float32
        The high-poly's unit vertex normals.
    front, back : float
        Object units along the low-poly normal, outwards / inwards.
    high_face_normals : (m, 3) float32, optional
        The high-poly's face normals: hits on faces turned away from the low surface are
        dropped (None: every hit counts).
    orientation : float
        +1, or -1 for a high-poly whose faces wind inside out (measured by the probes).
    high_positions : (n, 3) float, optional
        The high-poly's vertices (for the closest-point fallback of misses).
    """

    scene: RayScene
    high_faces: np.ndarray
    high_normals: np.ndarray
    front: float
    back: float
    high_face_normals: np.ndarray | None = None
    orientation: float = 1.0
    high_positions: np.ndarray | None = None


def sample_atlas(cfg: BakeConfig, low: LowPoly, cage: np.ndarray | None, rays: Rays, stage: Stages) -> TexelGrid:
    """Rasterise, trace and shade every texel's samples, tile by tile on every core.

    Tiles are at most ``cfg.tile`` rows and ``SAMPLES_PER_TILE`` samples; every texel's samples
    fall in one tile, so the result does not depend on the tiling or the thread count.

    Returns
    -------
    TexelGrid
        Full-size per-texel state, unpadded.
    """
    res, ss = cfg.resolution, cfg.supersample
    W = H = res
    grid = TexelGrid(H, W, cfg.normal_y)
    shader = SampleShader(
        low,
        cage,
        rays.high_faces,
        rays.high_normals,
        rays.scene,
        rays.front,
        rays.back,
        rays.high_face_normals,
        rays.orientation,
    )
    uv_tri = low.uvs[low.faces]
    tile_rows = max(1, min(cfg.tile, SAMPLES_PER_TILE // (W * ss * ss)))
    tiles = list(range(0, H, tile_rows))

    def bake_tile(t0: int, timer: StageTimer) -> None:
        t1 = min(H, t0 + tile_rows)
        with timer("raster"):
            idx, face, bary = rasterize(uv_tri, W * ss, H * ss, row_range=(t0 * ss, t1 * ss), kernel=raster_kernel())
        if len(idx):
            with timer("shading"):
                rows = idx // (W * ss)
                texel = (rows // ss) * W + (idx - rows * (W * ss)) // ss
                # samples laid out in 16-ray packets, each sample row starting a packet: a ray's
                # packet neighbours (and so its answer in exact ties) never depend on the tiling
                lane = packet_lanes(rows, len(idx))
                n = (int(lane[-1]) + 16) // 16 * 16
                face_p = np.zeros(n, dtype=face.dtype)
                bary_p = np.zeros((n, 3), dtype=np.float32)
                bary_p[:, 0] = 1.0
                valid = np.zeros(n, dtype=bool)
                face_p[lane], bary_p[lane], valid[lane] = face, bary, True
            h, hit, tn = shader(face_p, bary_p, valid, timer)
            with timer("shading"):
                grid.store(t0, t1, texel, face, (h[lane], hit[lane], tn[:, lane]), ss)

    progress = Progress(cfg.quiet, len(tiles), f"baking {res}x{res}" + (f" ({ss}x{ss} samples)" if ss > 1 else ""))
    try:
        with stage.parallel() as timer, ThreadPoolExecutor(rays.scene.threads) as pool:
            # tiles write disjoint texel rows; numpy and Embree release the GIL in their loops
            for _ in pool.map(lambda t0: bake_tile(t0, timer), tiles):
                progress.advance()
    finally:
        progress.close()
    grid.backfacing = shader.backfacing
    return grid


@dataclass(frozen=True)
class BakedMaps:
    """The padded maps of a bake and the numbers the manifest needs.

    Attributes
    ----------
    images : dict of str to ndarray
        ``normal`` (H, W, 3) uint16 encoded, ``normal_derived`` (H, W, 3) uint16, ``depth``
        (H, W) uint16, ``height`` (H, W) float32 object units, ``mask`` and ``misses`` (H, W) bool.
    h_min, h_max : float
        Height range over texels that hit, object units.
    depth_zero : float
        Normalised depth of height 0 (the low surface).
    uv_per_unit : float
        UV units per object unit of the low-poly.
    stats : dict
        Coverage, misses, charts and atlas utilisation (manifest ``stats``).
    """

    images: dict
    h_min: float
    h_max: float
    depth_zero: float
    uv_per_unit: float
    stats: dict


def finish_maps(
    cfg: BakeConfig, low: LowPoly, grid: TexelGrid, rays: Rays, stage: Stages, cage: np.ndarray | None = None
) -> BakedMaps:
    """Accept hits, check coverage, pad every map by ``cfg.padding`` texels, derive depth and
    height normals."""
    with stage("hits"):
        from pipeline.bake.hits import accept_hits

        n_miss_rays = int(np.count_nonzero(grid.covered & ~grid.hit))
        hit_stats = accept_hits(
            grid,
            low,
            rays.high_positions,
            rays.high_faces,
            rays.high_normals,
            max(rays.front, rays.back),
            cfg.reject_strays,
            cfg.miss_fallback,
            cfg.normal_y,
            cage,
        )
    with stage("shading"):
        covered, hit_t = grid.covered, grid.hit
        texels = covered.size
        n_cov = int(np.count_nonzero(covered))
        n_miss = n_cov - int(np.count_nonzero(hit_t))
        if n_cov == 0:
            raise UserError("the low-poly covers no texel centre: its UVs are empty or degenerate", cfg.low)
        if n_miss_rays == n_cov or n_miss == n_cov:
            raise UserError(
                "every ray missed the high-poly: the low-poly does not overlap it "
                f"(front {rays.front:.4g}, back {rays.back:.4g} object units; check the meshes' "
                "placement or raise --front/--back)",
                cfg.low or cfg.high,
            )
        h_min, h_max = maps.height_range(grid.height, hit_t)
        charts, utilization = chart_stats(low.uvs, low.faces, covered)

    with stage("padding"):
        target, nearest = nearest_source(hit_t, cfg.padding, covered, threads=rays.scene.threads)
        pad(grid.height, target, nearest)
        pad(grid.normal, target, nearest)
        pad(grid.face, target, nearest)
        filled = hit_t.copy()
        filled.reshape(-1)[target] = True
        del target, nearest
    with stage("shading"):
        depth_zero = float(maps.height_to_depth(np.zeros(1), h_min, h_max)[0])
        depth, derived = post_process(grid.height, grid.face, filled, low, h_min, h_max, depth_zero, cfg.normal_y)
        grid.face = None  # 4 bytes a texel no map needs from here (1 GB at 16384²), before the export
        del filled
        uvpu = maps.uv_per_object_unit(low.positions, low.uvs, low.faces)

    stats = {
        "texels": texels,
        "covered": n_cov,
        "coverage": n_cov / texels,
        "misses": n_miss,
        "miss_rate": n_miss / n_cov,
        "charts": charts,
        "atlas_utilization": utilization,
        "ray_misses": n_miss_rays,
        "ray_miss_rate": n_miss_rays / n_cov,
        "backfacing_samples": int(getattr(grid, "backfacing", 0)),
        **hit_stats.to_dict(),
    }
    images = {
        "normal": grid.normal,
        "normal_derived": derived,
        "depth": depth,
        "height": grid.height,
        "mask": covered,
        "misses": covered & ~hit_t,
    }
    return BakedMaps(images, h_min, h_max, depth_zero, uvpu, stats)
