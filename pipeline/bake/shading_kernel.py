"""The compiled per-sample shading of :class:`pipeline.bake.sampling.SampleShader` (numba): the same
float32 operations in the same order as its numpy path, one sample at a time, so the results are
the same to the bit (tests/test_shading_kernel.py) in one pass over memory instead of about forty.

Where numpy mixes a float32 array with a Python float, the float is taken as float32 (NEP 50): the
thresholds below are float32 constants for that reason; ``fold_to_hemisphere``'s scale is a
float64 (a numpy float64 scalar divided by a float32 array) and is kept float64 here.
Imported only by the sampler, compiled once and cached next to this file (``__pycache__``).
"""

import math

import numba
import numpy as np

njit = numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False, error_model="numpy")

_TINY = np.float32(1e-20)  # _length's and world_to_tangent_planar's zero-length test
_DET_MIN = np.float32(1e-12)  # world_to_tangent_planar's degenerate frame
_DIST_MIN = np.float32(1e-12)  # a cage point on the sample
_Z_MIN = np.float32(1.0 / 256.0)  # maps.Z_MIN
_FOLD = math.sqrt(1.0 - (1.0 / 256.0) * (1.0 / 256.0))  # float64, as maps.fold_to_hemisphere


@njit
def sample_rays(coef, face, b1, b2, valid, front, cage, a, d_out, t_out, cos_a):
    """Interpolate the low-poly at the samples and make the outward rays.

    coef : (3, k, m) float32; face : (s,) int; b1, b2 : (s,) float32; valid : (s,) bool
    front : float32; cage : bool (rows 9:12 of ``coef`` are the cage)
    a : (k, s) float32, written (rows 3:6, the normal, as the numpy path leaves them: a zero
    normal becomes +z); d_out : (3, s), t_out : (s,), cos_a : (s,) float32, written.
    """
    k = coef.shape[1]
    for i in range(len(face)):
        f = face[i]
        for j in range(k):
            a[j, i] = (coef[0, j, f] + coef[1, j, f] * b1[i]) + coef[2, j, f] * b2[i]
        nx, ny, nz = a[3, i], a[4, i], a[5, i]
        length = np.float32(math.sqrt((nx * nx + ny * ny) + nz * nz))
        if not (length > _TINY):
            nx, ny, nz = np.float32(0.0), np.float32(0.0), np.float32(1.0)
            a[3, i], a[4, i], a[5, i] = nx, ny, nz
            length = np.float32(1.0)
        ux, uy, uz = nx / length, ny / length, nz / length
        if cage:
            ox, oy, oz = a[9, i] - a[0, i], a[10, i] - a[1, i], a[11, i] - a[2, i]
            dist = np.float32(math.sqrt((ox * ox + oy * oy) + oz * oz))
            if dist > _DIST_MIN:
                dx, dy, dz = ox / dist, oy / dist, oz / dist
                t_out[i] = dist if valid[i] else np.float32(-1.0)
            else:
                dx, dy, dz = ux, uy, uz
                t_out[i] = np.float32(-1.0)
            cos_a[i] = (dx * ux + dy * uy) + dz * uz
        else:
            dx, dy, dz = ux, uy, uz
            t_out[i] = front if valid[i] else np.float32(-1.0)
        d_out[0, i], d_out[1, i], d_out[2, i] = dx, dy, dz


@njit
def shade_hits(
    a,
    face,
    face_w,
    ta,
    fa,
    uva,
    tb,
    fb,
    uvb,
    cage,
    cos_a,
    high_faces,
    high_normals,
    face_n,
    use_facing,
    h_out,
    hit_out,
    tn_out,
):
    """Pick each sample's hit, its height and its tangent-space normal; the count of samples whose
    only hits faced away from the low surface.

    a : (k, s) float32 from :func:`sample_rays`; face_w : (m,) float32 tangent signs
    ta, tb : (s,) float32 (inf: no hit; changed in place by the facing test); fa, fb : (s,) int64
    uva, uvb : (s, 2) float32; high_faces : (n, 3) int32; high_normals : (3, v) float32
    face_n : (3, n) float32 oriented high-poly face normals (used when ``use_facing``)
    h_out : (s,) float32; hit_out : (s,) bool; tn_out : (3, s) float32, written.
    """
    backfacing = 0
    for i in range(len(face)):
        nx, ny, nz = a[3, i], a[4, i], a[5, i]
        if use_facing:
            had = np.isfinite(ta[i]) or np.isfinite(tb[i])
            if np.isfinite(ta[i]):
                g = fa[i]
                if (face_n[0, g] * nx + face_n[1, g] * ny) + face_n[2, g] * nz <= 0.0:
                    ta[i] = np.inf
            if np.isfinite(tb[i]):
                g = fb[i]
                if (face_n[0, g] * nx + face_n[1, g] * ny) + face_n[2, g] * nz <= 0.0:
                    tb[i] = np.inf
            if had and not (np.isfinite(ta[i]) or np.isfinite(tb[i])):
                backfacing += 1
        use_a = ta[i] <= tb[i]
        hit = np.isfinite(ta[i] if use_a else tb[i])
        hit_out[i] = hit
        if not hit:
            h_out[i] = np.float32(0.0)
            tn_out[0, i], tn_out[1, i], tn_out[2, i] = np.float32(0.0), np.float32(0.0), np.float32(1.0)
            continue
        h = ta[i] if use_a else -tb[i]
        if cage:
            h = h * cos_a[i]
        h_out[i] = h
        if use_a:
            g, hu, hv = fa[i], uva[i, 0], uva[i, 1]
        else:
            g, hu, hv = fb[i], uvb[i, 0], uvb[i, 1]
        c0, c1, c2 = high_faces[g, 0], high_faces[g, 1], high_faces[g, 2]
        w0 = (np.float32(1.0) - hu) - hv
        mx = (high_normals[0, c0] * w0 + high_normals[0, c1] * hu) + high_normals[0, c2] * hv
        my = (high_normals[1, c0] * w0 + high_normals[1, c1] * hu) + high_normals[1, c2] * hv
        mz = (high_normals[2, c0] * w0 + high_normals[2, c1] * hu) + high_normals[2, c2] * hv
        length = np.float32(math.sqrt((mx * mx + my * my) + mz * mz))
        if not (length > _TINY):
            mx, my, mz = np.float32(0.0), np.float32(0.0), np.float32(1.0)
            length = np.float32(1.0)
        mx, my, mz = mx / length, my / length, mz / length
        # maps.world_to_tangent_planar
        tx, ty, tz = a[6, i], a[7, i], a[8, i]
        w = face_w[face[i]]
        cx, cy, cz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        bx, by, bz = w * cx, w * cy, w * cz
        rx, ry, rz = by * nz - bz * ny, bz * nx - bx * nz, bx * ny - by * nx
        qx, qy, qz = ty * bz - tz * by, tz * bx - tx * bz, tx * by - ty * bx
        det = (tx * rx + ty * ry) + tz * rz
        ox = (mx * rx + my * ry) + mz * rz
        oy = (mx * cx + my * cy) + mz * cz
        oz = (mx * qx + my * qy) + mz * qz
        bad = abs(det) < _DET_MIN
        if not bad:
            ox, oy, oz = ox / det, oy / det, oz / det
        length = np.float32(math.sqrt((ox * ox + oy * oy) + oz * oz))
        if bad or not (length > _TINY):
            ox, oy, oz = np.float32(0.0), np.float32(0.0), np.float32(1.0)
        else:
            ox, oy, oz = ox / length, oy / length, oz / length
        # maps.fold_to_hemisphere
        if oz < _Z_MIN:
            xy = np.float32(math.sqrt(ox * ox + oy * oy))
            if xy > _TINY:
                scale = _FOLD / np.float64(max(xy, _TINY))
                oz = _Z_MIN
            else:
                scale = 0.0
                oz = np.float32(1.0)
            ox = np.float32(np.float64(ox) * scale)
            oy = np.float32(np.float64(oy) * scale)
        tn_out[0, i], tn_out[1, i], tn_out[2, i] = ox, oy, oz
    return backfacing


@njit
def store_texels(local, face, h, hit, tn, flip_green, height, normal, face_t, covered, hit_t):
    """``TexelGrid.store`` with one sample a texel: scatter the samples into their texels, the
    normal encoded (``n * 0.5 + 0.5``, green flipped for 'dx') and quantized to 16 bits as
    ``pipeline.asset.images.quantize`` does (clip, x 65535, round half to even).

    local : (s,) int64 texel index within the tile's rows; face : (s,) int; h : (s,) float32;
    hit : (s,) bool; tn : (3, s) float32; height, face_t, covered, hit_t : (n,) views of the
    tile's rows; normal : (n, 3) uint16 (written where hit).
    """
    half = np.float32(0.5)
    top = np.float32(65535.0)
    for i in range(len(local)):
        t = local[i]
        covered[t] = True
        hit_t[t] = hit[i]
        height[t] = h[i]
        face_t[t] = face[i]
        if hit[i]:
            for c in range(3):
                v = tn[c, i]
                if c == 1 and flip_green:
                    v = -v
                e = v * half + half
                e = min(max(e, np.float32(0.0)), np.float32(1.0))
                normal[t, c] = np.uint16(np.rint(e * top))


@njit
def _q16(x):
    """``pipeline.asset.images.quantize(x, 16)`` of one float32: clip, x 65535, round half to even."""
    x = min(max(x, np.float32(0.0)), np.float32(1.0))
    return np.uint16(np.rint(x * np.float32(65535.0)))


@njit
def post_rows(height, face, filled, su_f, sv_f, h_min, h_max, depth_zero, flip_green, r0, r1, depth, derived):
    """``sampling.post_process`` on rows ``r0 <= r < r1``: quantized depth and encoded, quantized
    derived normals, as ``maps.height_to_depth`` and ``maps.derived_normals`` compute them
    (float64 slopes, central differences inside the map and one-sided at its borders).

    height : (H, W) float32; face : (H, W) int32 (-1: none); filled : (H, W) bool
    su_f, sv_f : (m + 1,) float64 per-face scales, the last 0 (face -1)
    depth : (H, W) uint16; derived : (H, W, 3) uint16, written on the rows.
    """
    H, W = height.shape
    span = h_max - h_min
    dz = np.float32(depth_zero)
    half = np.float32(0.5)
    rows, cols = np.float64(H), np.float64(W)
    for r in range(r0, r1):
        for c in range(W):
            if not filled[r, c]:
                depth[r, c] = _q16(dz)
                derived[r, c, 0] = _q16(np.float32(0.0) * half + half)
                derived[r, c, 1] = _q16(np.float32(0.0) * half + half)
                derived[r, c, 2] = _q16(np.float32(1.0) * half + half)
                continue
            h0 = np.float64(height[r, c])
            if span <= 0:
                depth[r, c] = _q16(np.float32(0.0))
            else:
                depth[r, c] = _q16(np.float32(min(max((h_max - h0) / span, 0.0), 1.0)))
            if W < 2:
                dc = 0.0
            elif c == 0:
                dc = np.float64(height[r, 1]) - h0
            elif c == W - 1:
                dc = h0 - np.float64(height[r, W - 2])
            else:
                dc = (np.float64(height[r, c + 1]) - np.float64(height[r, c - 1])) * 0.5
            if H < 2:
                dr = 0.0
            elif r == 0:
                dr = np.float64(height[1, c]) - h0
            elif r == H - 1:
                dr = h0 - np.float64(height[H - 2, c])
            else:
                dr = (np.float64(height[r + 1, c]) - np.float64(height[r - 1, c])) * 0.5
            f = face[r, c]
            su = su_f[f]
            sv = sv_f[f]
            gx = dc * (cols / su) if su > 0 else 0.0
            gy = dr * (-rows / sv) if sv > 0 else 0.0
            inv = 1.0 / math.sqrt((1.0 + gx * gx) + gy * gy)
            nx, ny, nz = np.float32(-gx * inv), np.float32(-gy * inv), np.float32(inv)
            if flip_green:
                ny = -ny
            derived[r, c, 0] = _q16(nx * half + half)
            derived[r, c, 1] = _q16(ny * half + half)
            derived[r, c, 2] = _q16(nz * half + half)
