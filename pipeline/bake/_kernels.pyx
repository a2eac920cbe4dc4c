# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The bake's compiled kernels (Cython, built at install): the ray packet loop of
:mod:`pipeline.bake.rays` and the per-sample shading of :class:`pipeline.bake.sampling.SampleShader`.

Every kernel releases the GIL (the bake's tiles run on one thread per core) and does its twin's
float32 / float64 operations (the numpy path's, the ctypes path's packets) in the same order, so the
results are the same to the bit (tests/test_rays.py, tests/test_shading_kernel.py). That holds only as compiled by setup.py:
no fast-math, and ``-ffp-contract=off`` (no ``a * b + c`` fused into one rounding). Constants are
float32 where numpy takes a Python float as float32 (NEP 50); ``fold_to_hemisphere``'s scale is a
float64 (a numpy float64 scalar divided by a float32 array) and stays float64 here.

Indices are never negative (``wraparound=False``) except the face -1 of ``post_rows``, wrapped by
hand as numpy does; division by zero gives IEEE infinities, as numpy's (``cdivision``). Arrays may
have any strides; bool arrays are read as bytes (0 / 1).
"""

from libc.math cimport INFINITY, fabsf, isfinite, sqrt, sqrtf
from libc.stdint cimport int32_t, int64_t, uint16_t, uint32_t, uintptr_t

# rtcIntersect16(valid, scene, rayhit, args), called through the address ctypes found (rays._load): no
# Embree headers or library at build time; every argument is a pointer, as in all of Embree's 64-bit ABIs
ctypedef void (*intersect16_t)(void *, void *, void *, void *) noexcept nogil

cdef uint32_t INVALID = 0xFFFFFFFF  # RTC_INVALID_GEOMETRY_ID
cdef enum:
    LANES = 16  # floats in one 64-byte row of RTCRayHit16 (rays.py's packets)


# ---------------------------------------------------------------------------------------- rays


cdef inline void empty_lane(float *p, Py_ssize_t j) noexcept nogil:
    """Lane ``j`` of a packet as padding: at the origin along +z with tfar -1 < tnear, so Embree
    skips it."""
    p[0 * LANES + j] = 0.0
    p[1 * LANES + j] = 0.0
    p[2 * LANES + j] = 0.0
    p[4 * LANES + j] = 0.0
    p[5 * LANES + j] = 0.0
    p[6 * LANES + j] = 1.0
    p[8 * LANES + j] = -1.0


def intersect_packets(uintptr_t fn, uintptr_t valid, uintptr_t scene, uintptr_t base, Py_ssize_t count,
                      Py_ssize_t stride):
    """Call ``fn(valid, scene, base + i * stride, NULL)`` for packets ``0 <= i < count`` (addresses)."""
    cdef intersect16_t call = <intersect16_t> fn
    cdef Py_ssize_t i
    with nogil:
        for i in range(count):
            call(<void *> valid, <void *> scene, <void *> (base + i * stride), NULL)


cdef inline void packet_fixed(float *p) noexcept nogil:
    """The ray fields of an ``RTCRayHit16`` that Embree never writes."""
    cdef uint32_t *ints = <uint32_t *> p
    cdef Py_ssize_t j
    for j in range(LANES):
        p[3 * LANES + j] = 0.0  # tnear
        p[7 * LANES + j] = 0.0  # time
        ints[9 * LANES + j] = INVALID  # mask: every bit
        ints[10 * LANES + j] = 0  # id
        ints[11 * LANES + j] = 0  # flags


def trace_slots(uintptr_t fn, uintptr_t valid, uintptr_t scene, float[:, ::1] packet, const float[:, :] o,
                const float[:, :] d, const float[:] tfar, const int64_t[:] slots, Py_ssize_t s0, Py_ssize_t s1,
                float[:] t_out, int64_t[:] prim_out, float[:, :] uv_out):
    """Trace the packets of lane slots ``s0 <= s < s1`` (multiples of 16) through one reused
    ``RTCRayHit16`` buffer, and write each ray's answer.

    ``slots[s]`` is the ray in lane slot ``s`` (-1: an empty lane, traced at the origin along +z
    with ``tfar = -1``, hitting nothing): exactly the packets ``rays._DirectScene.trace`` builds
    from lanes laid out that way, so the answers are the same to the bit. An empty ``slots``
    means ray ``s`` in slot ``s`` (rays in order, the last packet padded).

    Parameters
    ----------
    fn, valid, scene : int
        Addresses of ``rtcIntersect16``, of the 16 valid flags (all -1) and of the scene.
    packet : (21, 16) float32, C-contiguous, 64-byte aligned
        Work buffer, rows as ``rays._ORG_X`` ...
    o, d : (3, k) float32
    tfar : (k,) float32
    slots : (n,) int64, or (0,): in order
    t_out : (k,) float32
        Hit distance, inf where missed (written).
    prim_out : (k,) int64
        Hit face, -1 where missed (written).
    uv_out : (2, k) float32
        Barycentrics of the hit, 0 where missed (written).
    """
    if packet.shape[0] < 21 or packet.shape[1] != LANES:
        raise ValueError("packet must be a (21, 16) float32 buffer")
    cdef intersect16_t call = <intersect16_t> fn
    cdef float *p = &packet[0, 0]
    cdef uint32_t *ints = <uint32_t *> p  # the same rows read as the hit's integer fields
    cdef Py_ssize_t k = tfar.shape[0], j, base
    cdef bint ordered = slots.shape[0] == 0
    cdef int64_t r
    with nogil:
        packet_fixed(p)
        for base in range(s0, s1, 16):  # a packet (LANES rays) at a time; a literal step: a C loop
            for j in range(LANES):
                if ordered:
                    r = base + j if base + j < k else -1
                else:
                    r = slots[base + j]
                if r >= 0:
                    p[0 * LANES + j] = o[0, r]
                    p[1 * LANES + j] = o[1, r]
                    p[2 * LANES + j] = o[2, r]
                    p[4 * LANES + j] = d[0, r]
                    p[5 * LANES + j] = d[1, r]
                    p[6 * LANES + j] = d[2, r]
                    p[8 * LANES + j] = tfar[r]
                else:
                    empty_lane(p, j)
                ints[18 * LANES + j] = INVALID  # geomID
                ints[19 * LANES + j] = INVALID  # instID
            call(<void *> valid, <void *> scene, <void *> p, NULL)
            for j in range(LANES):
                if ordered:
                    r = base + j if base + j < k else -1
                else:
                    r = slots[base + j]
                if r < 0:
                    continue
                if ints[18 * LANES + j] == INVALID:
                    t_out[r] = INFINITY
                    prim_out[r] = -1
                    uv_out[0, r] = 0.0
                    uv_out[1, r] = 0.0
                else:
                    t_out[r] = p[8 * LANES + j]
                    prim_out[r] = ints[17 * LANES + j]
                    uv_out[0, r] = p[15 * LANES + j]
                    uv_out[1, r] = p[16 * LANES + j]



cdef Py_ssize_t trace_packet(intersect16_t call, void *valid, void *scene, float *p, const float *ox,
                             const float *oy, const float *oz, const float *dx, const float *dy,
                             const float *dz, float sign, const float *tfar, Py_ssize_t base, Py_ssize_t n,
                             float *t_out, int64_t *prim_out, float *u_out, float *v_out) noexcept nogil:
    """One packet (``packet_fixed`` done): rays ``base <= r < base + n`` (``n <= 16``) in lanes
    ``r - base``, the rest empty (at the origin along +z, tfar -1 < tnear: ``trace_slots``' padding);
    origins ``o``, directions ``sign * d`` (planes). The answers go to the outputs; ``tfar`` may be
    ``t_out`` itself (read before the call). Returns the rays with ``tfar >= 0``."""
    cdef uint32_t *ints = <uint32_t *> p
    cdef Py_ssize_t j, r, cast = 0
    cdef float tf
    for j in range(n):
        r = base + j
        tf = tfar[r]
        cast += tf >= 0
        p[0 * LANES + j] = ox[r]
        p[1 * LANES + j] = oy[r]
        p[2 * LANES + j] = oz[r]
        p[4 * LANES + j] = sign * dx[r]
        p[5 * LANES + j] = sign * dy[r]
        p[6 * LANES + j] = sign * dz[r]
        p[8 * LANES + j] = tf
    for j in range(n, LANES):
        empty_lane(p, j)
    for j in range(LANES):
        ints[18 * LANES + j] = INVALID  # geomID
        ints[19 * LANES + j] = INVALID  # instID
    call(valid, scene, <void *> p, NULL)
    for j in range(n):
        r = base + j
        if ints[18 * LANES + j] == INVALID:
            t_out[r] = INFINITY
            prim_out[r] = -1
            u_out[r] = 0.0
            v_out[r] = 0.0
        else:
            t_out[r] = p[8 * LANES + j]
            prim_out[r] = ints[17 * LANES + j]
            u_out[r] = p[15 * LANES + j]
            v_out[r] = p[16 * LANES + j]
    return cast


def trace_legs(uintptr_t fn, uintptr_t valid, uintptr_t scene, float[:, ::1] packet, const float[:, ::1] o,
               const float[:, ::1] d, const float[::1] tfar, const unsigned char[::1] keep, float back,
               float[::1] ta, int64_t[::1] fa, float[:, :] uva, float[::1] tb, int64_t[::1] fb,
               float[:, :] uvb):
    """The bake's two legs of each sample's ray in one call: out along ``d`` to ``tfar``, then in
    along ``-d`` to ``min(back, ta)`` where ``keep`` (else ``tfar`` -1: an empty segment). Each leg's
    rays are in order, 16 a packet, the last padded: the packets ``trace_slots`` builds with an
    empty ``slots`` from ``d``, ``tfar`` and from ``-d``, ``np.where(keep, np.minimum(back, ta), -1)``,
    so the answers are the same to the bit. Each packet's inward leg is traced right after its
    outward one (the same rays, the same part of the BVH, still in cache).

    packet : (21, 16) float32, C-contiguous, 64-byte aligned (work buffer)
    o, d : (3, k) float32; tfar : (k,) float32; keep : (k,) bool; back : float32
    ta, tb : (k,) float32 (inf: missed); fa, fb : (k,) int64 (-1: missed); uva, uvb : (2, k)
    float32, contiguous rows (0: missed), written. Returns the rays traced with ``tfar >= 0``
    (both legs).
    """
    cdef Py_ssize_t k = tfar.shape[0], i, base, n, cast = 0
    if packet.shape[0] < 21 or packet.shape[1] != LANES:
        raise ValueError("packet must be a (21, 16) float32 buffer")
    if (o.shape[0] < 3 or d.shape[0] < 3 or o.shape[1] != k or d.shape[1] != k or keep.shape[0] != k
            or ta.shape[0] != k or fa.shape[0] != k or tb.shape[0] != k or fb.shape[0] != k
            or uva.shape[0] != 2 or uva.shape[1] != k or uvb.shape[0] != 2 or uvb.shape[1] != k):
        raise ValueError("trace_legs: arrays of different lengths")
    if uva.strides[1] != sizeof(float) or uvb.strides[1] != sizeof(float):
        raise ValueError("trace_legs: uva and uvb need contiguous rows")
    if k == 0:
        return 0
    cdef intersect16_t call = <intersect16_t> fn
    cdef float *p = &packet[0, 0]
    cdef const float *ox = &o[0, 0]
    cdef const float *oy = &o[1, 0]
    cdef const float *oz = &o[2, 0]
    cdef const float *dx = &d[0, 0]
    cdef const float *dy = &d[1, 0]
    cdef const float *dz = &d[2, 0]
    cdef float x
    with nogil:
        packet_fixed(p)
        for base in range(0, k, 16):
            n = k - base if k - base < LANES else LANES
            cast += trace_packet(call, <void *> valid, <void *> scene, p, ox, oy, oz, dx, dy, dz, 1.0, &tfar[0],
                                 base, n, &ta[0], &fa[0], &uva[0, 0], &uva[1, 0])
            for i in range(base, base + n):  # np.minimum(back, ta) is back where back < ta, else ta
                x = ta[i]
                tb[i] = (back if back < x else x) if keep[i] else <float> -1.0
            cast += trace_packet(call, <void *> valid, <void *> scene, p, ox, oy, oz, dx, dy, dz, -1.0, &tb[0],
                                 base, n, &tb[0], &fb[0], &uvb[0, 0], &uvb[1, 0])
    return cast


# ------------------------------------------------------------------------------------- shading


cdef float TINY = 1e-20  # _length's and world_to_tangent_planar's zero-length test
cdef float DET_MIN = 1e-12  # world_to_tangent_planar's degenerate frame
cdef float DIST_MIN = 1e-12  # a cage point on the sample
cdef float Z_MIN = 1.0 / 256.0  # maps.Z_MIN
cdef double FOLD = sqrt(1.0 - (1.0 / 256.0) * (1.0 / 256.0))  # float64, as maps.fold_to_hemisphere


def sample_rays(const float[:, :, :] coef, const int64_t[:] face, const float[:] b1, const float[:] b2,
                const unsigned char[:] valid, float front, bint cage, float[:, :] a, float[:, :] d_out,
                float[:] t_out, float[:] cos_a):
    """Interpolate the low-poly at the samples and make the outward rays.

    coef : (3, k, m) float32; face : (s,) int64; b1, b2 : (s,) float32; valid : (s,) bool
    front : float32; cage : bool (rows 9:12 of ``coef`` are the cage)
    a : (k, s) float32, written (rows 3:6, the normal, as the numpy path leaves them: a zero
    normal becomes +z); d_out : (3, s), t_out : (s,), cos_a : (s,) float32, written.
    """
    cdef Py_ssize_t k = coef.shape[1], s = face.shape[0], i, j
    cdef int64_t f
    cdef float nx, ny, nz, length, ux, uy, uz, ox, oy, oz, dist, dx, dy, dz
    with nogil:
        for i in range(s):
            f = face[i]
            for j in range(k):
                a[j, i] = (coef[0, j, f] + coef[1, j, f] * b1[i]) + coef[2, j, f] * b2[i]
            nx, ny, nz = a[3, i], a[4, i], a[5, i]
            length = sqrtf((nx * nx + ny * ny) + nz * nz)
            if not (length > TINY):
                nx, ny, nz = 0.0, 0.0, 1.0
                a[3, i], a[4, i], a[5, i] = nx, ny, nz
                length = 1.0
            ux, uy, uz = nx / length, ny / length, nz / length
            if cage:
                ox, oy, oz = a[9, i] - a[0, i], a[10, i] - a[1, i], a[11, i] - a[2, i]
                dist = sqrtf((ox * ox + oy * oy) + oz * oz)
                if dist > DIST_MIN:
                    dx, dy, dz = ox / dist, oy / dist, oz / dist
                    t_out[i] = dist if valid[i] else <float> -1.0
                else:
                    dx, dy, dz = ux, uy, uz
                    t_out[i] = -1.0
                cos_a[i] = (dx * ux + dy * uy) + dz * uz
            else:
                dx, dy, dz = ux, uy, uz
                t_out[i] = front if valid[i] else <float> -1.0
            d_out[0, i], d_out[1, i], d_out[2, i] = dx, dy, dz


def shade_hits(const float[:, :] a, const int64_t[:] face, const float[:] face_w, float[:] ta,
               const int64_t[:] fa, const float[:, :] uva, float[:] tb, const int64_t[:] fb,
               const float[:, :] uvb, bint cage, const float[:] cos_a, const int32_t[:, :] high_faces,
               const float[:, :] high_normals, const float[:, :] face_n, bint use_facing, float[:] h_out,
               unsigned char[:] hit_out, float[:, :] tn_out):
    """Pick each sample's hit, its height and its tangent-space normal; the count of samples whose
    only hits faced away from the low surface.

    a : (k, s) float32 from :func:`sample_rays`; face_w : (m,) float32 tangent signs
    ta, tb : (s,) float32 (inf: no hit; changed in place by the facing test); fa, fb : (s,) int64
    uva, uvb : (s, 2) float32; high_faces : (n, 3) int32; high_normals : (3, v) float32
    face_n : (3, n) float32 oriented high-poly face normals (used when ``use_facing``)
    h_out : (s,) float32; hit_out : (s,) bool; tn_out : (3, s) float32, written.
    """
    cdef Py_ssize_t s = face.shape[0], i
    cdef Py_ssize_t backfacing = 0
    cdef int64_t g
    cdef int32_t c0, c1, c2
    cdef bint had, use_a, hit, bad
    cdef float nx, ny, nz, h, hu, hv, w0, mx, my, mz, length, tx, ty, tz, w
    cdef float cx, cy, cz, bx, by, bz, rx, ry, rz, qx, qy, qz, det, ox, oy, oz, xy
    cdef double scale
    with nogil:
        for i in range(s):
            nx, ny, nz = a[3, i], a[4, i], a[5, i]
            if use_facing:
                had = isfinite(ta[i]) or isfinite(tb[i])
                if isfinite(ta[i]):
                    g = fa[i]
                    if (face_n[0, g] * nx + face_n[1, g] * ny) + face_n[2, g] * nz <= 0.0:
                        ta[i] = INFINITY
                if isfinite(tb[i]):
                    g = fb[i]
                    if (face_n[0, g] * nx + face_n[1, g] * ny) + face_n[2, g] * nz <= 0.0:
                        tb[i] = INFINITY
                if had and not (isfinite(ta[i]) or isfinite(tb[i])):
                    backfacing += 1
            use_a = ta[i] <= tb[i]
            hit = isfinite(ta[i] if use_a else tb[i])
            hit_out[i] = hit
            if not hit:
                h_out[i] = 0.0
                tn_out[0, i], tn_out[1, i], tn_out[2, i] = 0.0, 0.0, 1.0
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
            w0 = (<float> 1.0 - hu) - hv
            mx = (high_normals[0, c0] * w0 + high_normals[0, c1] * hu) + high_normals[0, c2] * hv
            my = (high_normals[1, c0] * w0 + high_normals[1, c1] * hu) + high_normals[1, c2] * hv
            mz = (high_normals[2, c0] * w0 + high_normals[2, c1] * hu) + high_normals[2, c2] * hv
            length = sqrtf((mx * mx + my * my) + mz * mz)
            if not (length > TINY):
                mx, my, mz = 0.0, 0.0, 1.0
                length = 1.0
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
            bad = fabsf(det) < DET_MIN
            if not bad:
                ox, oy, oz = ox / det, oy / det, oz / det
            length = sqrtf((ox * ox + oy * oy) + oz * oz)
            if bad or not (length > TINY):
                ox, oy, oz = 0.0, 0.0, 1.0
            else:
                ox, oy, oz = ox / length, oy / length, oz / length
            # maps.fold_to_hemisphere
            if oz < Z_MIN:
                xy = sqrtf(ox * ox + oy * oy)
                if xy > TINY:
                    scale = FOLD / <double> (TINY if TINY > xy else xy)  # max(xy, TINY)
                    oz = Z_MIN
                else:
                    scale = 0.0
                    oz = 1.0
                ox = <float> (<double> ox * scale)
                oy = <float> (<double> oy * scale)
            tn_out[0, i], tn_out[1, i], tn_out[2, i] = ox, oy, oz
    return backfacing


cdef inline float clip01(float x) noexcept nogil:
    """``min(max(x, 0), 1)`` as Python evaluates it (a NaN stays NaN)."""
    x = <float> 0.0 if <float> 0.0 > x else x
    return <float> 1.0 if <float> 1.0 < x else x


cdef inline uint16_t q16(float x) noexcept nogil:
    """``pipeline.asset.images.quantize(x, 16)`` of one float32: clip, x 65535, round half to even.

    ``(y + 2**23) - 2**23`` is ``rintf(y)`` for 0 <= y < 2**23 (IEEE round to nearest, ties to
    even), without the libm call ``rintf`` is on x86-64's baseline (no SSE4.1 ``roundss``).
    """
    cdef float y = clip01(x) * <float> 65535.0
    return <uint16_t> ((y + <float> 8388608.0) - <float> 8388608.0)


def store_texels(const int64_t[:] local, const int64_t[:] face, const float[:] h, const unsigned char[:] hit,
                 const float[:, :] tn, bint flip_green, float[:] height, uint16_t[:, :] normal,
                 int32_t[:] face_t, unsigned char[:] covered, unsigned char[:] hit_t):
    """``TexelGrid.store`` with one sample a texel: scatter the samples into their texels, the
    normal encoded (``n * 0.5 + 0.5``, green flipped for 'dx') and quantized to 16 bits as
    ``pipeline.asset.images.quantize`` does (clip, x 65535, round half to even).

    local : (s,) int64 texel index within the tile's rows; face : (s,) int64; h : (s,) float32;
    hit : (s,) bool; tn : (3, s) float32; height, face_t (int32), covered, hit_t : (n,) views of
    the tile's rows; normal : (n, 3) uint16 (written where hit).
    """
    cdef Py_ssize_t i, c
    cdef int64_t t
    cdef float v
    cdef float half = 0.5
    with nogil:
        for i in range(local.shape[0]):
            t = local[i]
            covered[t] = 1
            hit_t[t] = hit[i]
            height[t] = h[i]
            face_t[t] = <int32_t> face[i]
            if hit[i]:
                for c in range(3):
                    v = tn[c, i]
                    if c == 1 and flip_green:
                        v = -v
                    normal[t, c] = q16(v * half + half)


def post_rows(const float[:, :] height, const int32_t[:, :] face, const unsigned char[:, :] filled,
              const double[:] su_f, const double[:] sv_f, double h_min, double h_max, double depth_zero,
              bint flip_green, Py_ssize_t r0, Py_ssize_t r1, uint16_t[:, :] depth, uint16_t[:, :, :] derived):
    """``sampling.post_process`` on rows ``r0 <= r < r1``: quantized depth and encoded, quantized
    derived normals, as ``maps.height_to_depth`` and ``maps.derived_normals`` compute them
    (float64 slopes, central differences inside the map and one-sided at its borders).

    height : (H, W) float32; face : (H, W) int32 (-1: none); filled : (H, W) bool
    su_f, sv_f : (m + 1,) float64 per-face scales, the last 0 (face -1)
    depth : (H, W) uint16; derived : (H, W, 3) uint16, written on the rows.
    """
    cdef Py_ssize_t H = height.shape[0], W = height.shape[1], r, c
    cdef Py_ssize_t m = su_f.shape[0]
    cdef double span = h_max - h_min
    cdef float dz = <float> depth_zero
    cdef float half = 0.5
    cdef double rows = <double> H, cols = <double> W
    cdef double h0, x, dc, dr, su, sv, gx, gy, inv
    cdef int64_t f
    cdef float nx, ny, nz
    with nogil:
        for r in range(r0, r1):
            for c in range(W):
                if not filled[r, c]:
                    depth[r, c] = q16(dz)
                    derived[r, c, 0] = q16(<float> 0.0 * half + half)
                    derived[r, c, 1] = q16(<float> 0.0 * half + half)
                    derived[r, c, 2] = q16(<float> 1.0 * half + half)
                    continue
                h0 = <double> height[r, c]
                if span <= 0:
                    depth[r, c] = q16(<float> 0.0)
                else:
                    x = (h_max - h0) / span
                    x = 0.0 if 0.0 > x else x  # min(max(x, 0.0), 1.0)
                    x = 1.0 if 1.0 < x else x
                    depth[r, c] = q16(<float> x)
                if W < 2:
                    dc = 0.0
                elif c == 0:
                    dc = <double> height[r, 1] - h0
                elif c == W - 1:
                    dc = h0 - <double> height[r, W - 2]
                else:
                    dc = (<double> height[r, c + 1] - <double> height[r, c - 1]) * 0.5
                if H < 2:
                    dr = 0.0
                elif r == 0:
                    dr = <double> height[1, c] - h0
                elif r == H - 1:
                    dr = h0 - <double> height[H - 2, c]
                else:
                    dr = (<double> height[r + 1, c] - <double> height[r - 1, c]) * 0.5
                f = face[r, c]
                if f < 0:  # -1: no face, the scales' last entry (numpy's negative index)
                    f = f + m
                su = su_f[f]
                sv = sv_f[f]
                gx = dc * (cols / su) if su > 0 else 0.0
                gy = dr * (-rows / sv) if sv > 0 else 0.0
                inv = 1.0 / sqrt((1.0 + gx * gx) + gy * gy)
                nx, ny, nz = <float> (-gx * inv), <float> (-gy * inv), <float> inv
                if flip_green:
                    ny = -ny
                derived[r, c, 0] = q16(nx * half + half)
                derived[r, c, 1] = q16(ny * half + half)
                derived[r, c, 2] = q16(nz * half + half)
