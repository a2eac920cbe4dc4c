"""Per-sample and per-texel work of the bake: shade samples, reduce them to texels, derive the maps.

Arrays of samples are component planes, ``(k, s)`` float32; texel state is full-size, row 0 at
the top (v = 1). Every texel's value depends on its own samples only, so how samples are grouped
into tiles or bands never shows in the output (tests/test_bake_scale.py).
"""

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from pipeline.bake import rays
from pipeline.bake.rays import RayScene
from pipeline.bake.timing import StageTimer
from pipeline.geometry import maps

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly

_LOCK = threading.Lock()
POST_ROWS = 64  # texel rows post-processed (depth, derived normals) per task


class SampleShader:
    """Per-sample work: interpolate the low-poly, cast the two rays, shade the hits.

    Arrays are component planes, ``(k, s)`` float32 (contiguous rows: fast gathers and
    arithmetic). Every output depends only on the sample itself (its face, barycentrics and
    sample row), so results do not depend on how samples are grouped into tiles.
    """

    def __init__(
        self,
        low: "LowPoly",
        cage: np.ndarray | None,
        high_faces: np.ndarray,
        high_normals: np.ndarray,
        scene: RayScene,
        front: float,
        back: float,
        high_face_normals: np.ndarray | None = None,
        orientation: float = 1.0,
    ) -> None:
        # per face and attribute row (position, normal, tangent xyz, cage): the value at corner 0
        # and the edge differences, so a sample's value is v0 + b1 (v1 - v0) + b2 (v2 - v0)
        cols = [low.positions, low.normals, low.tangents[:, :3]] + ([cage] if cage is not None else [])
        corner = np.concatenate(cols, axis=1).astype(np.float64)[low.faces]  # (m, 3, k)
        self.coef = np.ascontiguousarray(
            np.stack([corner[:, 0], corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0]]).transpose(0, 2, 1),
            dtype=np.float32,
        )  # (3, k, m)
        self.face_w = np.ascontiguousarray(low.tangents[low.faces[:, 0], 3], dtype=np.float32)
        self.high_faces = np.ascontiguousarray(high_faces, dtype=np.int32)
        self.high_normals = np.ascontiguousarray(np.asarray(high_normals, dtype=np.float32).T)  # (3, n)
        self.scene = scene
        self.cage = cage is not None
        self.front, self.back = np.float32(front), np.float32(back)
        # (3, m) high-poly face normals times the orientation sign, for the facing test of hits
        self.face_n = (
            None
            if high_face_normals is None
            else np.ascontiguousarray((np.asarray(high_face_normals, np.float32) * np.float32(orientation)).T)
        )
        self.backfacing = 0  # samples whose only hits faced away from the low surface (made misses)

    def __call__(
        self, face: np.ndarray, bary: np.ndarray, valid: np.ndarray, stage: StageTimer
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Shade samples (``valid`` False: a packet's empty lane, traced as an empty segment).

        Returns
        -------
        h : (s,) float32
            Height along the unit low-poly normal (0 where no hit).
        hit : (s,) bool
        tn : (3, s) float32
            Unit tangent-space normal ((0, 0, 1) where no hit).
        """
        from pipeline.bake.kernels import shading_kernel

        kernel = shading_kernel()  # the compiled path once loaded: the same results to the bit
        if kernel is not None:
            return self._shade_compiled(kernel, face, bary, valid, stage)
        return self._shade_numpy(face, bary, valid, stage)

    def _shade_compiled(self, kernel, face, bary, valid, stage):
        """:meth:`__call__` by the compiled kernels (:mod:`pipeline.bake._kernels`)."""
        s = len(face)
        with stage("shading"):
            b1, b2 = np.ascontiguousarray(bary[:, 1]), np.ascontiguousarray(bary[:, 2])
            a = np.empty((self.coef.shape[1], s), dtype=np.float32)
            d_out = np.empty((3, s), dtype=np.float32)
            t_out = np.empty(s, dtype=np.float32)
            cos_a = np.empty(s, dtype=np.float32)
            kernel.sample_rays(self.coef, face, b1, b2, valid, self.front, self.cage, a, d_out, t_out, cos_a)
        with stage("rays"):
            # out to t_out, then in to min(back, ta): one compiled call, no numpy between the legs
            ta, fa, uva, tb, fb, uvb = self.scene.intersect_legs(
                a[0:3], d_out, t_out, valid, self.back, out=_ray_buffers(s)
            )
        with stage("shading"):
            h = np.empty(s, dtype=np.float32)
            hit = np.empty(s, dtype=bool)
            tn = np.empty((3, s), dtype=np.float32)
            facing = self.face_n is not None
            n_back = kernel.shade_hits(
                a,
                face,
                self.face_w,
                ta,
                fa,
                uva,
                tb,
                fb,
                uvb,
                self.cage,
                cos_a,
                self.high_faces,
                self.high_normals,
                self.face_n if facing else np.zeros((3, 1), np.float32),
                facing,
                h,
                hit,
                tn,
            )
            if n_back:
                with _LOCK:
                    self.backfacing += n_back
        return h, hit, tn

    def _shade_numpy(self, face, bary, valid, stage):
        """:meth:`__call__` in numpy (the reference the compiled path matches bit for bit)."""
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
            tb, fb, uvb = self.scene.intersect(p.T, d_in.T, np.where(valid, np.minimum(self.back, ta), -1.0), threads=1)
        with stage("shading"):
            if self.face_n is not None:
                # a hit belongs to this part's surface only if that surface faces the way the low
                # surface does: an outward ray leaves the solid, an inward one enters it. A hit on
                # a face turned away is another part seen through a gap or past a thin part.
                ta, tb, n_back = _facing(ta, fa, tb, fb, nrm, self.face_n)
                if n_back:
                    with _LOCK:
                        self.backfacing += n_back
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
                maps.world_to_tangent_planar(hn, tan[:, hit], nrm[:, hit], self.face_w[face[hit]])
            )[0]
        return h.astype(np.float32, copy=False), hit, tn


_RAY_BUFFERS = threading.local()


def _ray_buffers(s):
    """The calling thread's outputs for :meth:`RayScene.intersect_legs`, sized for ``s`` samples:
    reused from tile to tile (``shade_hits`` is done with them before the thread's next tile), so
    the ray kernel writes to memory already mapped rather than faulting in fresh pages each tile.
    """
    bufs = getattr(_RAY_BUFFERS, "bufs", None)
    if bufs is None or len(bufs[0]) < s:
        bufs = _RAY_BUFFERS.bufs = tuple(
            np.empty(shape, dtype)
            for shape, dtype in (
                (s, np.float32),
                (s, np.int64),
                ((2, s), np.float32),
                (s, np.float32),
                (s, np.int64),
                ((2, s), np.float32),
            )
        )
    return tuple(b[..., :s] for b in bufs)


def _facing(ta, fa, tb, fb, nrm, face_n):
    """Drop hits on faces turned away from the low surface (their t becomes inf).

    ``face_n`` (3, m): oriented high-poly face normals; ``nrm`` (3, s): low-poly normals. Returns
    the new ``ta``, ``tb`` and the number of samples left without a hit by the test.
    """
    had = np.isfinite(ta) | np.isfinite(tb)
    for t, f in ((ta, fa), (tb, fb)):
        got = np.flatnonzero(np.isfinite(t))
        if len(got):
            fn = face_n[:, f[got]]
            away = np.einsum("is,is->s", fn, nrm[:, got]) <= 0.0
            t[got[away]] = np.inf
    return ta, tb, int(np.count_nonzero(had & ~(np.isfinite(ta) | np.isfinite(tb))))


def _length(v, fallback_axis=2):
    """Row-plane lengths of (3, s) vectors, for division; zero vectors get a length that turns
    them into the unit vector along ``fallback_axis`` (their component there is set to 1).
    """
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    bad = ~(length > 1e-20)
    if bad.any():
        v[:, bad] = 0.0
        v[fallback_axis, bad] = 1.0
        length[bad] = 1.0
    return length


class TexelGrid:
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

    def __init__(self, H: int, W: int, normal_y: str) -> None:
        from pipeline.asset.images import quantize

        self.W, self.normal_y = W, normal_y
        self.height = np.zeros((H, W), dtype=np.float32)
        self.normal = np.empty((H, W, 3), dtype=np.uint16)
        self.normal[:] = quantize(maps.encode_normals(np.array([0.0, 0.0, 1.0]), normal_y), 16)
        self.face = np.full((H, W), -1, dtype=np.int32)
        self.covered = np.zeros((H, W), dtype=bool)
        self.hit = np.zeros((H, W), dtype=bool)
        self.backfacing = 0  # samples whose hits all faced away (set by the atlas bake)

    def store(
        self,
        t0: int,
        t1: int,
        texel: np.ndarray,
        face: np.ndarray,
        samples: tuple[np.ndarray, np.ndarray, np.ndarray],
        ss: int,
    ) -> None:
        """Reduce one tile's samples (texel = flat texel index of each) to its texels."""
        from pipeline.asset.images import quantize

        h, hit, tn = samples
        base = t0 * self.W
        n = (t1 - t0) * self.W
        height = self.height.reshape(-1)[base : base + n]
        normal = self.normal.reshape(-1, 3)[base : base + n]
        face_t = self.face.reshape(-1)[base : base + n]
        covered = self.covered.reshape(-1)[base : base + n]
        hit_t = self.hit.reshape(-1)[base : base + n]
        local = texel - base
        if ss == 1:
            from pipeline.bake.kernels import shading_kernel

            kernel = shading_kernel()
            if kernel is not None:  # the same bits in one pass
                kernel.store_texels(
                    local, face, h, hit, tn, self.normal_y == "dx", height, normal, face_t, covered, hit_t
                )
                return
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


def post_process(
    height: np.ndarray,
    face: np.ndarray,
    filled: np.ndarray,
    low: "LowPoly",
    h_min: float,
    h_max: float,
    depth_zero: float,
    normal_y: str,
) -> tuple[np.ndarray, np.ndarray]:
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
    from pipeline.bake.kernels import shading_kernel

    kernel = shading_kernel()  # the same bits in one pass per row band

    def rows(r0):
        r1 = min(H, r0 + POST_ROWS)
        if kernel is not None:
            kernel.post_rows(
                height,
                face,
                filled,
                su_f,
                sv_f,
                float(h_min),
                float(h_max),
                float(depth_zero),
                normal_y == "dx",
                r0,
                r1,
                depth,
                derived,
            )
            return
        keep = filled[r0:r1]
        d = maps.height_to_depth(height[r0:r1], h_min, h_max)
        d[~keep] = depth_zero
        depth[r0:r1] = quantize(d, 16)
        # one row of halo each side: central differences across tile edges
        a, b = max(0, r0 - 1), min(H, r1 + 1)
        f = face[a:b]
        n = maps.derived_normals(height[a:b], su_f[f], sv_f[f], mask=filled[a:b], map_shape=(H, W))[
            r0 - a : r0 - a + (r1 - r0)
        ]
        derived[r0:r1] = quantize(maps.encode_normals(n, normal_y), 16)

    with ThreadPoolExecutor(rays.available_cpus()) as pool:
        list(pool.map(rows, range(0, H, POST_ROWS)))
    return depth, derived
