"""The bake: high-poly -> low-poly maps and a packed asset. Orchestrates the stages.

Stages (each timed into ``stats.timings_s``): load, lowpoly, unwrap, tangents, raster, rays,
shading, padding, export. Kernels are pure functions in ``raster``, ``maps`` and ``padding``;
backends are ``meshio`` (own OBJ/PLY readers, trimesh), ``lowpoly`` (pymeshlab), ``unwrap``
(xatlas), ``rays`` (Embree).

How it stays fast and small: the atlas is cut into tiles of whole texel rows (about 64k samples
each), and a pool of one thread per core rasterises, traces (16-ray Embree packets) and shades
tile after tile, writing disjoint rows of the full-size state (float32 height, 16-bit encoded
normal, covering face, two masks). Numpy, Embree and zlib release the GIL in their loops. Then
one feature transform pads every map, depth and derived normals are made in row bands, and the
seven files are encoded side by side. Each texel's value depends on its own samples only, so
tile sizes and thread counts never show in the output (tests/test_bake_scale.py).
"""

import os
import shutil
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np

from pipeline.geometry import maps
from pipeline.bake.config import BakeConfig
from pipeline.conventions import MAP_FILES, SCHEMA, SCHEMA_VERSION, conventions
from pipeline.errors import UserError
from pipeline.bake.meshio import load_mesh, smooth_normals
from pipeline.geometry.padding import nearest_source, pad
from pipeline.geometry.raster import rasterize
from pipeline.bake import rays
from pipeline.bake.rays import RayScene, packet_lanes


class _Stages:
    """Wall time per stage, accumulated (tiles add up)."""

    def __init__(self, log):
        self.timings = {}
        self.log = log

    @contextmanager
    def __call__(self, name):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start

    @contextmanager
    def parallel(self):
        """A section run by several threads: yields a thread-safe stage timer; the section's wall
        time is shared out among its stages in proportion to the CPU time threads spent in each
        (``time.thread_time``: waiting for a core or the GIL does not count), so that the stage
        times still add up to the wall time."""
        busy = {}
        lock = threading.Lock()

        @contextmanager
        def timer(name):
            start = time.thread_time()
            try:
                yield
            finally:
                spent = time.thread_time() - start
                with lock:
                    busy[name] = busy.get(name, 0.0) + spent

        start = time.perf_counter()
        try:
            yield timer
        finally:
            wall = time.perf_counter() - start
            total = sum(busy.values())
            for name, spent in busy.items():
                self.timings[name] = self.timings.get(name, 0.0) + (wall * spent / total if total > 0 else 0.0)


def default_distances(scene, high_positions, low, probe=128):
    """Default ray distances (front, back) in object units, measured from the meshes.

    Probe points: the low-poly's vertices and its surface rasterised at ``probe``² texels. From
    each, the nearest high-poly hit along +N and -N, searched up to the high-poly's bounding-box
    diagonal. ``front`` is 1.25 x the largest distance among probes whose nearest hit lies
    outside (relief rising above a low-poly is rare in area but must be reached: bump peaks);
    ``back`` is 1.5 x the 95th percentile among probes whose nearest hit lies inside (the
    percentile ignores probes that see through a hole or a thin part to the far side). Each is at
    least 0.5 % of the diagonal.
    """
    diag = float(np.linalg.norm(high_positions.max(axis=0) - high_positions.min(axis=0)))
    _, face, bary = rasterize(low.uvs[low.faces], probe, probe)
    pts = np.concatenate([low.positions, maps.interpolate(low.positions, low.faces, face, bary)])
    nrm = maps.normalize(np.concatenate([low.normals, maps.interpolate(low.normals, low.faces, face, bary)]))
    ta, _, _ = scene.intersect(pts, nrm, diag)
    tb, _, _ = scene.intersect(pts, -nrm, diag)
    out = ta <= tb
    near = np.minimum(ta, tb)
    hit = np.isfinite(near)
    floor = 0.005 * diag
    sel_out, sel_in = near[hit & out], near[hit & ~out]
    front = max(floor, 1.25 * float(sel_out.max())) if len(sel_out) else floor
    back = max(floor, 1.5 * float(np.percentile(sel_in, 95))) if len(sel_in) else floor
    if not hit.any():
        front = back = 0.05 * diag
    return front, back


class LowPoly:
    """The prepared low-poly: unique vertices per (position, normal, uv), tangents, UVs."""

    def __init__(self, positions, normals, uvs, tangents, faces, info):
        self.positions = positions
        self.normals = normals
        self.uvs = uvs
        self.tangents = tangents
        self.faces = faces
        self.info = info


def prepare_low(cfg, high, stage, log):
    """Load or decimate the low-poly, give it normals, UVs and MikkTSpace tangents."""
    from pipeline.bake.unwrap import unwrap, uv_valid

    info = {}
    with stage("load"):
        if cfg.low:
            low = load_mesh(cfg.low, role="low-poly")
            positions, faces, normals, uvs = low.positions, low.faces, low.normals, low.uvs
            info.update(path=low.path, sha256=low.sha256, source="file",
                        vertices_in=int(len(positions)), faces_in=int(len(faces)))
            log(f"low-poly  {low.path}: {len(positions)} vertices, {len(faces)} faces")
    if not cfg.low:
        with stage("lowpoly"):
            from pipeline.bake.lowpoly import decimate

            positions, faces = decimate(high.positions, high.faces, cfg.target_faces)
            normals = uvs = None
            info.update(path=None, sha256=None, source="decimated", target_faces=cfg.target_faces)
            log(f"low-poly  decimated to {len(faces)} faces")

    if cfg.low_normals == "file" and normals is None:
        raise UserError("--low-normals file: the low-poly file has no vertex normals", cfg.low)
    if normals is None or cfg.low_normals == "smooth":
        normals = smooth_normals(positions, faces)
        info["normals_source"] = "smooth"
    else:
        info["normals_source"] = "file"

    source = np.arange(len(positions))  # input vertex of each prepared vertex (cage lookup)
    n_input = len(positions)
    with stage("unwrap"):
        ok, why = uv_valid(uvs, faces)
        if cfg.unwrap == "keep" and not ok:
            raise UserError(f"--unwrap keep: {why}", cfg.low)
        if cfg.unwrap == "force" or not ok:
            vmap, faces, uvs, ustats = unwrap(positions, faces, normals, cfg.resolution,
                                              max_chart_area=cfg.max_chart_area)
            positions, normals, source = positions[vmap], normals[vmap], source[vmap]
            info.update(uv_source="xatlas", uv_note=why if cfg.unwrap != "force" else "forced", **ustats)
            log(f"unwrap    xatlas: {ustats['charts']} charts, utilisation {ustats['atlas_utilization']:.1%}")
        else:
            info.update(uv_source="file", charts=None, atlas_utilization=None)
    # charts and utilisation are measured on the atlas itself for every UV source
    with stage("tangents"):
        from pipeline.geometry.tangents import generate_tangents  # imports scipy.sparse: timed here

        tm = generate_tangents(positions, normals, uvs, faces)
    info.update(vertices=int(len(tm.positions)), faces=int(len(tm.faces)),
                _source_index=source[np.asarray(tm.source_index)], _input_vertices=n_input)
    return LowPoly(np.asarray(tm.positions, np.float64), np.asarray(tm.normals, np.float64),
                   np.asarray(tm.uvs, np.float64), np.asarray(tm.tangents, np.float32),
                   np.asarray(tm.faces, np.int64), info)


def _chart_stats(uvs, faces, mask):
    """Chart count (UV-connected face groups) and atlas utilisation (covered texel fraction)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from pipeline.bake.meshio import weld_positions

    m = len(faces)
    # faces sharing a UV position are in one chart (vertices may be split for other reasons)
    uv_id = weld_positions(np.column_stack([uvs, np.zeros(len(uvs))]), decimals=7)
    rows = np.repeat(np.arange(m), 3)
    cols = uv_id[faces].ravel()
    n = int(uv_id.max()) + 1
    inc = coo_matrix((np.ones(3 * m), (rows, cols)), shape=(m, n)).tocsr()
    adj = inc @ inc.T
    count, _ = connected_components(adj, directed=False)
    return int(count), float(mask.mean())


SAMPLES_PER_TILE = 1 << 16  # sample slots (covered or not) per tile: small tiles stay in cache and
                            # keep every core busy; each is rasterised, traced and shaded by one thread
POST_ROWS = 64              # texel rows post-processed (depth, derived normals) per task


def bake(cfg: BakeConfig, log=None):
    """Bake ``cfg.high`` onto the low-poly and write the asset folder ``cfg.out``.

    Everything is written into a temporary folder beside ``cfg.out`` and renamed into place at
    the end, so a failed bake leaves nothing half-written.

    The atlas is processed in tiles of whole texel rows (at most ``cfg.tile`` rows and
    ``SAMPLES_PER_TILE`` samples), one thread per core taking tile after tile; every texel's
    samples fall in one tile and every per-texel result depends on that texel's samples only, so
    the maps do not depend on the tiling or the thread count. Full-size state is float32 height,
    the 16-bit encoded normal, the covering face and two masks (about 16 bytes per texel: 1.1 GB
    at 8192²); depth and derived normals are made in row bands.

    Parameters
    ----------
    cfg : BakeConfig
    log : callable(str), optional
        Progress lines (default: print unless ``cfg.quiet``).

    Returns
    -------
    dict
        The manifest written to ``asset.json``.
    """
    if log is None:
        log = (lambda s: None) if cfg.quiet else print
    stage = _Stages(log)
    t_start = time.perf_counter()

    with stage("load"):
        high = load_mesh(cfg.high, role="high-poly")
    log(f"high-poly {high.path}: {len(high.positions)} vertices, {len(high.faces)} faces")
    low = prepare_low(cfg, high, stage, log)

    cage = None
    if cfg.cage:
        with stage("load"):
            cage_mesh = load_mesh(cfg.cage, role="cage")
        cage = _match_cage(cage_mesh, low, cfg)

    with stage("load"):
        high_normals = high.normals if high.normals is not None else smooth_normals(high.positions, high.faces)
        high_normals = np.ascontiguousarray(high_normals, dtype=np.float32)
    with stage("rays"):
        scene = RayScene(high.positions, high.faces)
        front, back = cfg.front, cfg.back
        if front is None or back is None:
            dflt = default_distances(scene, high.positions, low)
            front = dflt[0] if front is None else float(front)
            back = dflt[1] if back is None else float(back)
        scene.rays_cast = 0

    res = cfg.resolution
    ss = cfg.supersample
    W = H = res
    texels = W * H
    grid = _TexelGrid(H, W, cfg.normal_y)
    shader = _SampleShader(low, cage, high.faces, high_normals, scene, front, back)

    uv_tri = low.uvs[low.faces]
    tile_rows = max(1, min(cfg.tile, SAMPLES_PER_TILE // (W * ss * ss)))
    tiles = list(range(0, H, tile_rows))

    def bake_tile(t0, timer):
        t1 = min(H, t0 + tile_rows)
        with timer("raster"):
            idx, face, bary = rasterize(uv_tri, W * ss, H * ss, row_range=(t0 * ss, t1 * ss))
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

    progress = _progress(cfg.quiet, len(tiles), f"baking {res}x{res}" + (f" ({ss}x{ss} samples)" if ss > 1 else ""))
    try:
        with stage.parallel() as timer, ThreadPoolExecutor(scene.threads) as pool:
            # tiles write disjoint texel rows; numpy and Embree release the GIL in their loops
            for _ in pool.map(lambda t0: bake_tile(t0, timer), tiles):
                progress.advance()
    finally:
        progress.close()

    with stage("shading"):
        covered, hit_t = grid.covered, grid.hit
        n_cov = int(np.count_nonzero(covered))
        n_miss = n_cov - int(np.count_nonzero(hit_t))
        if n_cov == 0:
            raise UserError("the low-poly covers no texel centre: its UVs are empty or degenerate", cfg.low)
        if n_miss == n_cov:
            raise UserError("every ray missed the high-poly: the low-poly does not overlap it "
                            f"(front {front:.4g}, back {back:.4g} object units; check the meshes' "
                            "placement or raise --front/--back)", cfg.low or cfg.high)
        h_min, h_max = maps.height_range(grid.height, hit_t)
        charts, utilization = _chart_stats(low.uvs, low.faces, covered)

    with stage("padding"):
        target, nearest = nearest_source(hit_t, cfg.padding, covered)
        pad(grid.height, target, nearest)
        pad(grid.normal, target, nearest)
        pad(grid.face, target, nearest)
        filled = hit_t.copy()
        filled.reshape(-1)[target] = True
        del target, nearest
    with stage("shading"):
        depth_zero = float(maps.height_to_depth(np.zeros(1), h_min, h_max)[0])
        depth, derived = _post_process(grid.height, grid.face, filled, low, h_min, h_max, depth_zero, cfg.normal_y)
        uvpu = maps.uv_per_object_unit(low.positions, low.uvs, low.faces)

    stats = {
        "texels": texels, "covered": n_cov, "coverage": n_cov / texels,
        "misses": n_miss, "miss_rate": n_miss / n_cov, "charts": charts,
        "atlas_utilization": utilization, "rays": int(scene.rays_cast),
        "samples_per_texel": ss * ss, "front": front, "back": back,
    }
    log(f"bake      coverage {stats['coverage']:.1%}, miss rate {stats['miss_rate']:.2%}, "
        f"height {h_min:.4g} .. {h_max:.4g}, {stats['rays']} rays")
    # _export times itself (its manifest holds the timings)
    return _export(cfg, high, low, cage, {
        "normal": grid.normal, "normal_derived": derived, "depth": depth, "height": grid.height,
        "mask": covered, "misses": covered & ~hit_t}, h_min, h_max, uvpu, depth_zero, stats,
        stage, t_start)


class _SampleShader:
    """Per-sample work: interpolate the low-poly, cast the two rays, shade the hits.

    Arrays are component planes, ``(k, s)`` float32 (contiguous rows: fast gathers and
    arithmetic). Every output depends only on the sample itself (its face, barycentrics and
    sample row), so results do not depend on how samples are grouped into tiles.
    """

    def __init__(self, low, cage, high_faces, high_normals, scene, front, back):
        # per face and attribute row (position, normal, tangent xyz, cage): the value at corner 0
        # and the edge differences, so a sample's value is v0 + b1 (v1 - v0) + b2 (v2 - v0)
        cols = [low.positions, low.normals, low.tangents[:, :3]] + ([cage] if cage is not None else [])
        corner = np.concatenate(cols, axis=1).astype(np.float64)[low.faces]  # (m, 3, k)
        self.coef = np.ascontiguousarray(np.stack([corner[:, 0], corner[:, 1] - corner[:, 0],
                                                   corner[:, 2] - corner[:, 0]]).transpose(0, 2, 1),
                                         dtype=np.float32)  # (3, k, m)
        self.face_w = np.ascontiguousarray(low.tangents[low.faces[:, 0], 3], dtype=np.float32)
        self.high_faces = np.ascontiguousarray(high_faces, dtype=np.int32)
        self.high_normals = np.ascontiguousarray(np.asarray(high_normals, dtype=np.float32).T)  # (3, n)
        self.scene = scene
        self.cage = cage is not None
        self.front, self.back = np.float32(front), np.float32(back)

    def __call__(self, face, bary, valid, stage):
        """Shade samples (``valid`` False: a packet's empty lane, traced as an empty segment).

        Returns
        -------
        h : (s,) float32
            Height along the unit low-poly normal (0 where no hit).
        hit : (s,) bool
        tn : (3, s) float32
            Unit tangent-space normal ((0, 0, 1) where no hit).
        """
        s = len(face)
        with stage("shading"):
            b1, b2 = np.ascontiguousarray(bary[:, 1]), np.ascontiguousarray(bary[:, 2])
            k = self.coef.shape[1]
            a = np.empty((k, s), dtype=np.float32)
            for j in range(k):
                row = a[j]
                np.take(self.coef[0, j], face, out=row)
                row += np.take(self.coef[1, j], face) * b1
                row += np.take(self.coef[2, j], face) * b2
            p, nrm, tan = a[0:3], a[3:6], a[6:9]
            n_unit = nrm / _length(nrm, fallback_axis=2)
            if self.cage:
                # the ray is the line through the sample and its cage point: out to the cage,
                # in up to `back` below the low surface; heights are projected onto N
                off = a[9:12] - p
                dist = np.sqrt(np.einsum("is,is->s", off, off))
                ok = dist > 1e-12
                d_out = np.where(ok, off / np.where(ok, dist, 1.0), n_unit)
                t_out = np.where(ok & valid, dist, -1.0).astype(np.float32)
                cos_a = np.einsum("is,is->s", d_out, n_unit)
            else:
                d_out, t_out, cos_a = n_unit, np.where(valid, self.front, np.float32(-1.0)), None
            d_in = -d_out
        with stage("rays"):
            # the hit nearest the low surface on the segment [P - back d, P + front d]: the first
            # hit outwards, then the first hit inwards no further than the outward one
            ta, fa, uva = self.scene.intersect(p.T, d_out.T, t_out, threads=1)
            tb, fb, uvb = self.scene.intersect(p.T, d_in.T, np.where(valid, np.minimum(self.back, ta), -1.0),
                                               threads=1)
        with stage("shading"):
            use_a = ta <= tb
            hit = np.isfinite(np.where(use_a, ta, tb))
            h = np.where(use_a, ta, -tb)
            if cos_a is not None:
                h *= cos_a
            h[~hit] = 0.0
            use_h = use_a[hit]
            hf = np.where(use_h, fa[hit], fb[hit])
            hu = np.where(use_h, uva[hit, 0], uvb[hit, 0])
            hv = np.where(use_h, uva[hit, 1], uvb[hit, 1])
            hc = np.ascontiguousarray(self.high_faces[hf].T)
            hn = np.take(self.high_normals, hc[0], axis=1)
            hn *= 1.0 - hu - hv
            hn += np.take(self.high_normals, hc[1], axis=1) * hu
            hn += np.take(self.high_normals, hc[2], axis=1) * hv
            hn /= _length(hn, fallback_axis=2)
            tn = np.zeros((3, s), dtype=np.float32)
            tn[2] = 1.0
            tn[:, hit] = maps.fold_to_hemisphere(
                maps.world_to_tangent_planar(hn, tan[:, hit], nrm[:, hit], self.face_w[face[hit]]))[0]
        return h.astype(np.float32, copy=False), hit, tn


def _length(v, fallback_axis=2):
    """Row-plane lengths of (3, s) vectors, for division; zero vectors get a length that turns
    them into the unit vector along ``fallback_axis`` (their component there is set to 1)."""
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    bad = ~(length > 1e-20)
    if bad.any():
        v[:, bad] = 0.0
        v[fallback_axis, bad] = 1.0
        length[bad] = 1.0
    return length


class _TexelGrid:
    """Full-size per-texel state, row 0 = top: what the maps are made of.

    Attributes
    ----------
    height : (H, W) float32
        Object units (0 where no sample hit).
    normal : (H, W, 3) uint16
        The encoded, quantized tangent-space normal (background (0, 0, 1)).
    face : (H, W) int32
        Low-poly face under the texel (the last covering sample's), -1 where none.
    covered, hit : (H, W) bool
        Some sample covered / some sample hit.
    """

    def __init__(self, H, W, normal_y):
        from pipeline.asset.images import quantize

        self.W, self.normal_y = W, normal_y
        self.height = np.zeros((H, W), dtype=np.float32)
        self.normal = np.empty((H, W, 3), dtype=np.uint16)
        self.normal[:] = quantize(maps.encode_normals(np.array([0.0, 0.0, 1.0]), normal_y), 16)
        self.face = np.full((H, W), -1, dtype=np.int32)
        self.covered = np.zeros((H, W), dtype=bool)
        self.hit = np.zeros((H, W), dtype=bool)

    def store(self, t0, t1, texel, face, samples, ss):
        """Reduce one tile's samples (texel = flat texel index of each) to its texels."""
        from pipeline.asset.images import quantize

        h, hit, tn = samples
        base = t0 * self.W
        n = (t1 - t0) * self.W
        height = self.height.reshape(-1)[base:base + n]
        normal = self.normal.reshape(-1, 3)[base:base + n]
        face_t = self.face.reshape(-1)[base:base + n]
        covered = self.covered.reshape(-1)[base:base + n]
        hit_t = self.hit.reshape(-1)[base:base + n]
        local = texel - base
        if ss == 1:
            covered[local] = True
            hit_t[local] = hit
            height[local] = h
            face_t[local] = face
            normal[local[hit]] = quantize(maps.encode_normals(tn[:, hit].T, self.normal_y), 16)
            return
        # N x N samples: mean height and normalised mean normal over the samples that hit
        lh = local[hit]
        hits = np.bincount(lh, minlength=n)
        got = np.flatnonzero(hits)
        covered[local] = True
        hit_t[got] = True
        face_t[local] = face
        height[got] = (np.bincount(lh, weights=h[hit], minlength=n)[got] / hits[got]).astype(np.float32)
        sums = np.stack([np.bincount(lh, weights=tn[k, hit], minlength=n)[got] for k in range(3)], axis=1)
        normal[got] = quantize(maps.encode_normals(maps.normalize(sums).astype(np.float32), self.normal_y), 16)


def _post_process(height, face, filled, low, h_min, h_max, depth_zero, normal_y):
    """Depth and derived normals from the padded height, in row tiles.

    Returns
    -------
    depth : (H, W) uint16
        Quantized depth (``depth_zero`` beyond the padding).
    derived : (H, W, 3) uint16
        Encoded, quantized normals derived from the height ((0, 0, 1) beyond the padding).
    """
    from pipeline.asset.images import quantize

    H, W = height.shape
    su_f, sv_f = maps.face_uv_scale(low.positions, low.uvs, low.faces)
    su_f, sv_f = np.append(su_f, 0.0), np.append(sv_f, 0.0)  # face -1 -> scale 0
    depth = np.empty((H, W), dtype=np.uint16)
    derived = np.empty((H, W, 3), dtype=np.uint16)

    def rows(r0):
        r1 = min(H, r0 + POST_ROWS)
        keep = filled[r0:r1]
        d = maps.height_to_depth(height[r0:r1], h_min, h_max)
        d[~keep] = depth_zero
        depth[r0:r1] = quantize(d, 16)
        # one row of halo each side: central differences across tile edges
        a, b = max(0, r0 - 1), min(H, r1 + 1)
        f = face[a:b]
        n = maps.derived_normals(height[a:b], su_f[f], sv_f[f], mask=filled[a:b],
                                 map_shape=(H, W))[r0 - a:r0 - a + (r1 - r0)]
        derived[r0:r1] = quantize(maps.encode_normals(n, normal_y), 16)

    with ThreadPoolExecutor(rays.available_cpus()) as pool:
        list(pool.map(rows, range(0, H, POST_ROWS)))
    return depth, derived


def _match_cage(cage_mesh, low, cfg):
    """Cage positions for each prepared low-poly vertex.

    The cage is the low-poly's own mesh with its vertices moved outwards (as xNormal and
    Substance expect): same vertex count and order as the loaded low-poly file.
    """
    n_in = low.info["_input_vertices"]
    if len(cage_mesh.positions) != n_in:
        raise UserError(f"the cage has {len(cage_mesh.positions)} vertices but the low-poly has {n_in}: "
                        "a cage must be the low-poly with its vertices moved (same vertices, same order)",
                        cfg.cage)
    cage = cage_mesh.positions[low.info["_source_index"]].astype(np.float64)
    if np.allclose(cage, low.positions):
        raise UserError("the cage coincides with the low-poly: push its vertices outwards", cfg.cage)
    return cage


class _progress:
    """A rich progress bar over tiles, or nothing when quiet."""

    def __init__(self, quiet, total, label):
        self.bar = None
        if not quiet and total > 1:
            from rich.progress import Progress

            self.bar = Progress(transient=True)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total)

    def advance(self):
        if self.bar:
            self.bar.advance(self.task)

    def close(self):
        if self.bar:
            self.bar.stop()


def _write_maps(folder, images, res):
    """Write the seven map files into ``folder``, in parallel; their ``files`` manifest entries.

    PNGs go through our streaming encoder (zlib releases the GIL, so files compress side by side
    on every core), the EXR through OpenImageIO. Packed and 8-bit maps are assembled row block by
    row block as they are written.
    """
    from concurrent.futures import ThreadPoolExecutor

    from pipeline.asset import images as imageio
    from pipeline.bake.meshio import file_sha256

    normal, depth = images["normal"], images["depth"]
    mask, misses = images["mask"], images["misses"]

    def png(key, channels, bits, rows):
        fname = MAP_FILES[key]
        sha, size = imageio.write_png_rows(os.path.join(folder, fname), res, res, channels, bits, rows)
        return key, {"path": fname, "sha256": sha, "bytes": size, "width": res, "height": res,
                     "channels": channels, "bits": bits, "format": "png"}

    def exr():
        fname = MAP_FILES["height"]
        path = imageio.write_exr(os.path.join(folder, fname), images["height"])
        return "height", {"path": fname, "sha256": file_sha256(path), "bytes": os.path.getsize(path),
                          "width": res, "height": res, "channels": 1, "bits": 32, "format": "exr"}

    jobs = [
        exr,
        lambda: png("normal_depth", 4, 16, lambda a, b: np.concatenate([normal[a:b], depth[a:b, :, None]], axis=2)),
        lambda: png("normal", 3, 16, lambda a, b: normal[a:b]),
        lambda: png("normal_derived", 3, 16, lambda a, b: images["normal_derived"][a:b]),
        lambda: png("depth", 1, 16, lambda a, b: depth[a:b]),
        lambda: png("mask", 1, 8, lambda a, b: mask[a:b].view(np.uint8) * np.uint8(255)),
        lambda: png("misses", 1, 8, lambda a, b: misses[a:b].view(np.uint8) * np.uint8(255)),
    ]
    with ThreadPoolExecutor(min(len(jobs), rays.available_cpus())) as pool:
        done = dict(pool.map(lambda job: job(), jobs))
    return {key: done[key] for key in ("normal", "normal_derived", "depth", "height", "normal_depth", "mask", "misses")}


def _write_cone(folder, depth_u16, res, files, stage):
    """Bake the relaxed cone map of the written depth map into ``cone.png``; its manifest block."""
    from pipeline.geometry import cone as cone_mod
    from pipeline.bake.meshio import file_sha256

    t0 = time.perf_counter()
    depth = depth_u16.astype(np.float32) / np.float32(65535.0)  # exactly what a shader samples
    ratio = cone_mod.relaxed_cone_map(depth, tile=False)
    path = os.path.join(folder, MAP_FILES["cone"])
    cone_mod.write_cone_png(path, ratio)
    files["cone"] = {"path": MAP_FILES["cone"], "sha256": file_sha256(path), "bytes": os.path.getsize(path),
                     "width": res, "height": res, "channels": 1, "bits": 16, "format": "png"}
    seconds = time.perf_counter() - t0
    stage.timings["cone"] = stage.timings.get("cone", 0.0) + seconds
    return {"file": MAP_FILES["cone"], "method": "relaxed cone stepping (Policarpo & Oliveira, GPU Gems 3 ch. 18)",
            "encoding": "value e = sqrt(ratio), 16-bit, rounded down; ratio = UV units of horizontal travel "
                        "per unit of normalised depth; sample at LOD 0 (see pipeline/cone.py)",
            "max_ratio": float(cone_mod.CONE_RATIO_MAX), "tile": False,
            "ratio_min": float(ratio.min()), "ratio_max": float(ratio.max())}


def _export(cfg, high, low, cage, images, h_min, h_max, uvpu, depth_zero, stats, stage, t_start):
    t_export = time.perf_counter()
    from pipeline.asset.gltf import write_glb
    from pipeline.asset.manifest import tool_versions, write_manifest
    from pipeline.bake.meshio import file_sha256

    name = cfg.name or os.path.splitext(os.path.basename(cfg.high))[0]
    out = os.path.abspath(cfg.out)
    parent = os.path.dirname(out) or "."
    os.makedirs(parent, exist_ok=True)
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError("output path exists and is not a folder", out)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.tmp-", dir=parent)
    try:
        files = _write_maps(tmp, images, cfg.resolution)
        cone_info = None
        if cfg.cone:
            cone_info = _write_cone(tmp, images["depth"], cfg.resolution, files, stage)
        parallax = {"height_scale_uv": (h_max - h_min) * uvpu, "uv_per_object_unit": uvpu,
                    "depth_of_zero_height": depth_zero}
        glb_name = f"{name}.glb"
        with open(os.path.join(tmp, MAP_FILES["normal"]), "rb") as f:
            normal_png = f.read()  # embedded as written: no second encode
        with open(os.path.join(tmp, MAP_FILES["depth"]), "rb") as f:
            depth_png = f.read()
        material = {
            "name": name,
            "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0,
                                     "roughnessFactor": 0.6},
            "normalTexture": {"index": "normal", "scale": 1.0},
            "extras": {"parallax": {
                # texture index: write_glb gives one texture per image, sorted by image name
                "depthTexture": {"index": sorted(("normal", "depth")).index("depth")},
                "convention": "depth: white = deep; depth = (height_max - height) / (height_max - height_min); "
                              "uv -= V.xy / V.z * depth * height_scale_uv",
                "height_scale_uv": parallax["height_scale_uv"],
                "height_min": h_min, "height_max": h_max, "normal_y": cfg.normal_y}},
        }
        write_glb(os.path.join(tmp, glb_name), low.positions, low.normals, low.uvs, low.tangents,
                  low.faces, images={"normal": normal_png, "depth": depth_png}, material=material,
                  name=name)
        path = os.path.join(tmp, glb_name)
        files["mesh"] = {"path": glb_name, "sha256": file_sha256(path), "bytes": os.path.getsize(path),
                         "format": "glb", "vertices": int(len(low.positions)), "faces": int(len(low.faces))}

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
            "height": {"min": h_min, "max": h_max, "units": "object"},
            "parallax": parallax,
            "cone": cone_info,
            "stats": stats,
            "files": files,
            "tools": tool_versions(),
        }
        # timings last: everything but writing the manifest and the final rename is counted
        stage.timings["export"] = time.perf_counter() - t_export
        stats["timings_s"] = {k: round(v, 4) for k, v in stage.timings.items()}
        stats["total_s"] = round(time.perf_counter() - t_start, 4)
        write_manifest(tmp, manifest)
        if os.path.isdir(out):
            old = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.old-", dir=parent)
            os.rename(out, os.path.join(old, "x"))
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    manifest["_dir"] = out
    return manifest
