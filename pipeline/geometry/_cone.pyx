# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The compiled kernel of :func:`pipeline.geometry.cone.relaxed_cone_map` (Cython, built at install):
the search of ``pipeline/geometry/cone_kernel.py`` (numba, the fallback where this extension is not
built), with its bounds in float32, 4 sources per instruction (``_cone_simd.h``). The algorithm and
its proof are in ``docs/CONE.md``.

The ratios are the numba kernel's to the bit (tests/test_cone_kernel.py). A ratio is the minimum of
the exact float64 tests of the sides the search reaches (``_leaf``: the same float64 operations in
the same order, IEEE as compiled by setup.py, no fast-math, ``-ffp-contract=off``), and the float32
bounds that steer and prune the search (block keys, limits, the leaf pre-test) only ever err towards
keeping a block, so the search reaches every side whose exact test could lower a ratio: why each
bound does is in the header. The order the search visits blocks in (and so which of two equal sides
a texel records for its neighbours' first bounds) may differ from numba's; the minimum does not.

Where float64 remains it follows numba: a division by zero gives inf / NaN as numba's
``error_model="numpy"`` does (``cdivision``: no ZeroDivisionError); ``min`` / ``max`` as Python and
numba evaluate them (the first argument unless the second is strictly past it, so a NaN second
argument is never taken); ``%`` on the unwrapped (possibly negative) texel offsets floors as in
Python. Every other integer division has operands that are never negative. Where numba's kernel
picks "this value or inf" branch-free, this one takes ``max(value, +0 or inf)`` (``_or_inf``): the
same double, since every value picked so is a sum of squares, or one over a positive square, so +0
or more (NaN only where inf is picked). ``band`` runs without the GIL (cone.py runs bands on one
thread per core).

Arrays as in cone_kernel.py: ``depth`` (H, W) float32 normalised depth, ``sides`` (H, W) uint8
descending side bits (1 = +column, 2 = -column, 4 = +row, 8 = -row), ``pyramid`` the per-direction
shallowest-side pyramid of ``cone._side_pyramid``; texel offsets are unwrapped (a texel of the copy of
the map ``kr`` periods down and ``kc`` across is (r + kr * H, c + kc * W)). Ratios are float64, UV
units per unit depth. The 2-D arrays, the pyramid and the distance tables must be C-contiguous (as
cone.py makes them), and H, W under 2**22 (texel coordinates exact in float32; cone.py checks).
"""

from libc.math cimport INFINITY, sqrt
from libc.stdint cimport int64_t, uint8_t
from libc.stdlib cimport calloc, free, malloc

cdef extern from *:
    """
    #include <math.h>
    static const double cone_floors[2] = {INFINITY, 0.0};
    /* ok ? a : inf, for a >= +0 (or NaN where !ok), without a branch: max(a, ok ? +0 : inf). The
       outcomes are data-dependent and mispredict; GCC compiles a ternary on doubles as a jump (and
       may sink the division that computes a into it), numba (LLVM) as a select. */
    static inline double cone_or_inf(int ok, double a) {
        double least = cone_floors[ok != 0];
        return a > least ? a : least;
    }
    """
    double _or_inf "cone_or_inf"(bint ok, double a) noexcept nogil


# the float32 bounds of the search (why they keep the ratios exact: the header and docs/CONE.md)
cdef extern from "_cone_simd.h":
    enum: G "CONE_G"  # texels of a row searched together: one walk of the pyramid serves them all
    float _down_f "cone_down_f"(double x) noexcept nogil
    float _up_f "cone_up_f"(double x) noexcept nogil
    void _col_parts "cone_col_parts"(float lo, float hi, const float *srcf, float inv2, float *part,
                                     int *valid) noexcept nogil
    bint _child "cone_child"(const float *cp, const int *cv, const float *rp, const int *rv, const float *m,
                             const float *ds, const float *lim, float *key, float *least) noexcept nogil
    unsigned _leaf_pass "cone_leaf_pass"(float da, unsigned bits, float cdc, bint by_row, float cl, float rx,
                                         const float *srcf, const float *ds, const float *lim,
                                         float invw) noexcept nogil


cdef inline double _fmin(double a, double b) noexcept nogil:
    """Python's / numba's ``min(a, b)``: ``b`` only where it is strictly less."""
    return b if b < a else a


cdef inline double _fmax(double a, double b) noexcept nogil:
    """Python's / numba's ``max(a, b)``: ``b`` only where it is strictly greater."""
    return b if b > a else a


cdef inline int64_t _imin(int64_t a, int64_t b) noexcept nogil:
    return b if b < a else a


cdef inline int64_t _imax(int64_t a, int64_t b) noexcept nogil:
    return b if b > a else a


cdef inline int64_t _iabs(int64_t a) noexcept nogil:
    return -a if a < 0 else a


cdef inline int64_t _pymod(int64_t a, int64_t n) noexcept nogil:
    """``a % n`` for n > 0 as Python floors it (a may be negative)."""
    cdef int64_t r = a % n
    return r + n if r < 0 else r


cdef inline double _gap2(double lo, double hi, double x) noexcept nogil:
    """Squared distance from x to the interval [lo, hi] (0 inside)."""
    cdef double g = _fmax(_fmax(lo - x, x - hi), 0.0)
    return g * g


cdef inline double _side_ratio(const float *depth, const uint8_t *sides, int64_t w, double ds, int64_t dr,
                               int64_t dc, int64_t rm, int64_t cm, const double *c_across,
                               const double *c_along, const double *r_across, const double *r_along,
                               double limit) noexcept nogil:
    """cone_kernel.side_ratio: the exact ratio limit on a source of depth ``ds`` from the descending
    sides of texel (rm, cm), seen at offset (dr, dc); inf where none constrains or where its square
    is not below ``limit``."""
    cdef uint8_t s = sides[rm * w + cm]
    cdef double gap = ds - <double> depth[rm * w + cm]
    cdef int64_t adr = _iabs(dr), adc = _iabs(dc)
    cdef bint by_column = (((s & 1) != 0) & (dc >= 0)) | (((s & 2) != 0) & (dc <= 0))
    cdef bint by_row = (((s & 4) != 0) & (dr >= 0)) | (((s & 8) != 0) & (dr <= 0))
    cdef double dist2 = _fmin(_or_inf(by_column, c_across[adc] + c_along[adr]),
                              _or_inf(by_row, r_along[adc] + r_across[adr]))
    if (gap > 0.0) & (dist2 < limit * (gap * gap)):
        return sqrt(dist2) / gap
    return INFINITY


cdef inline double _block_key(const float *pyramid, const int64_t *offsets, const int64_t *cols,
                              int64_t level, int64_t i, int64_t j, int64_t kr, int64_t kc, int64_t rs,
                              int64_t cs, double ds, int64_t h, int64_t w) noexcept nogil:
    """cone_kernel.block_key: a lower bound on the squared ratio limit any side in block
    (level, i, j) of the copy (kr, kc) puts on source (rs, cs) (inf: none can)."""
    cdef int64_t r0 = (i << level) + kr * h
    cdef int64_t r1 = _imin((i + 1) << level, h) + kr * h  # (exclusive)
    cdef int64_t c0 = (j << level) + kc * w
    cdef int64_t c1 = _imin((j + 1) << level, w) + kc * w
    cdef int64_t base = offsets[level] + 4 * (i * cols[level] + j)
    cdef double x = cs + 0.5
    cdef double y = rs + 0.5
    cdef double iw2 = 1.0 / <double> (w * w)
    cdef double ih2 = 1.0 / <double> (h * h)
    cdef double across_r = _gap2(r0, r1, y) * ih2
    cdef double across_c = _gap2(c0, c1, x) * iw2
    cdef double g0 = ds - <double> pyramid[base]
    cdef double g1 = ds - <double> pyramid[base + 1]
    cdef double g2 = ds - <double> pyramid[base + 2]
    cdef double g3 = ds - <double> pyramid[base + 3]
    cdef double k0 = (_gap2(_imax(c0, cs) + 1, c1, x) * iw2 + across_r) / (g0 * g0)
    cdef double k1 = (_gap2(c0, _imin(c1 - 1, cs), x) * iw2 + across_r) / (g1 * g1)
    cdef double k2 = (_gap2(_imax(r0, rs) + 1, r1, y) * ih2 + across_c) / (g2 * g2)
    cdef double k3 = (_gap2(r0, _imin(r1 - 1, rs), y) * ih2 + across_c) / (g3 * g3)
    k0 = _or_inf((c1 > cs) & (g0 > 0.0), k0)
    k1 = _or_inf((c0 <= cs) & (g1 > 0.0), k1)
    k2 = _or_inf((r1 > rs) & (g2 > 0.0), k2)
    k3 = _or_inf((r0 <= rs) & (g3 > 0.0), k3)
    return _fmin(_fmin(k0, k1), _fmin(k2, k3))


cdef inline void _parts(int64_t lo, int64_t hi, double x, int64_t s, double inv2, float *part,
                        int *valid) noexcept nogil:
    """cone_kernel._parts of a row span, rounded to float32 (the header's bounds): ``part`` =
    (across, plus, minus), ``valid`` = (hi > s, lo <= s)."""
    part[0] = <float> (_gap2(lo, hi, x) * inv2)
    part[1] = <float> (_gap2(_imax(lo, s) + 1, hi, x) * inv2)
    part[2] = <float> (_gap2(lo, _imin(hi - 1, s), x) * inv2)
    valid[0] = hi > s
    valid[1] = lo <= s


cdef inline double _leaf(const float *depth, const uint8_t *sides, int64_t w, double ds, int64_t rm,
                         int64_t cm, int64_t dr, int64_t dc, double col_across, double col_along,
                         double row_across, double row_along, double limit) noexcept nogil:
    """cone_kernel._leaf: _side_ratio with the distance table values already looked up."""
    cdef uint8_t s = sides[rm * w + cm]
    cdef double gap = ds - <double> depth[rm * w + cm]
    cdef bint by_column = (((s & 1) != 0) & (dc >= 0)) | (((s & 2) != 0) & (dc <= 0))
    cdef bint by_row = (((s & 4) != 0) & (dr >= 0)) | (((s & 8) != 0) & (dr <= 0))
    cdef double dist2 = _fmin(_or_inf(by_column, col_across + col_along),
                              _or_inf(by_row, row_along + row_across))
    if (gap > 0.0) & (dist2 < limit * (gap * gap)):
        return sqrt(dist2) / gap
    return INFINITY


cdef inline int64_t _pack(int64_t level, int64_t i, int64_t j, int64_t kr, int64_t kc) noexcept nogil:
    """A block as one int64: level (6 bits), copy offsets + 1 (2 bits each), row, column (26 bits each)."""
    return (((((level << 2) | (kr + 1)) << 2) | (kc + 1)) << 52) | (i << 26) | j


cdef inline void _release(void *a, void *b, void *c, void *d, void *e, void *f) noexcept nogil:
    """Free the band's six work buffers (any may be NULL)."""
    free(a)
    free(b)
    free(c)
    free(d)
    free(e)
    free(f)


def band(const float[:, ::1] depth, const uint8_t[:, ::1] sides, const float[::1] pyramid,
         const int64_t[::1] offsets, const int64_t[::1] rows, const int64_t[::1] cols, bint tile,
         double max_ratio, double slack, int64_t r_start, int64_t r_stop, const double[::1] c_across,
         const double[::1] c_along, const double[::1] r_across, const double[::1] r_along,
         double[:, ::1] out):
    """Relaxed cone ratios (float64) of the texels in rows [r_start, r_stop) into ``out`` (H, W)
    float64; the arguments are cone_kernel.band's (cone.py calls either the same way)."""
    cdef int64_t h = depth.shape[0], w = depth.shape[1]
    cdef int64_t top = offsets.shape[0] - 1
    cdef int64_t copies = 1 if tile else 0
    cdef double iw2 = 1.0 / <double> (w * w)
    cdef double ih2 = 1.0 / <double> (h * h)
    cdef const float *dp = &depth[0, 0]
    cdef const uint8_t *sp_ = &sides[0, 0]
    cdef const float *pyr = &pyramid[0]
    cdef const int64_t *offs = &offsets[0]
    cdef const int64_t *rws = &rows[0]
    cdef const int64_t *cls = &cols[0]
    cdef const double *cac = &c_across[0]
    cdef const double *cal = &c_along[0]
    cdef const double *rac = &r_across[0]
    cdef const double *ral = &r_along[0]
    cdef double *o = &out[0, 0]
    cdef double lowest = 4.0
    cdef int64_t d
    for d in range(4):
        lowest = _fmin(lowest, <double> pyr[offs[top] + d])
    cdef int64_t cap = 16 * (top + 2) + 256
    # the previous row's constraining texels (unwrapped), and the stack: a block packed (see _pack),
    # its key for each source, and their minimum (the order)
    cdef int64_t *arg_r = <int64_t *> calloc(w, sizeof(int64_t))
    cdef int64_t *arg_c = <int64_t *> calloc(w, sizeof(int64_t))
    cdef uint8_t *arg_ok = <uint8_t *> calloc(w, sizeof(uint8_t))
    cdef int64_t *st_b = <int64_t *> malloc(cap * sizeof(int64_t))
    cdef float *st_k = <float *> malloc(cap * G * sizeof(float))
    cdef float *st_m = <float *> malloc(cap * sizeof(float))
    if arg_r == NULL or arg_c == NULL or arg_ok == NULL or st_b == NULL or st_k == NULL or st_m == NULL:
        _release(arg_r, arg_c, arg_ok, st_b, st_k, st_m)
        raise MemoryError()
    cdef float ck[4][G]
    cdef float cm4[4]
    cdef int64_t cb4[4]
    cdef float kk[G]
    cdef float ds32[G]
    cdef float limf[G]  # limit rounded up to float32 (a block is kept when a key is below it)
    cdef float mdir[4]
    cdef float srcf[G]
    cdef float invw = <float> (1.0 / <double> w)
    cdef float iw2f = <float> iw2
    cdef unsigned pmask
    cdef int64_t src[G]
    cdef double ds[G]
    cdef double best[G]
    cdef double limit[G]
    cdef uint8_t fnd[G]
    cdef int64_t br[G]
    cdef int64_t bc[G]
    cdef float cpart[2][3][G]  # _parts of the 2 child column spans, [span][part][source]
    cdef int cvalid[2][2][G]
    cdef float rpart[2][3]  # and of the 2 row spans (one for all sources)
    cdef int rvalid[2][2]
    cdef int64_t rs, cg, c0s, g, t, ra, ca, i, j, kr, kc, k, sp, start, size, level, bb, m26
    cdef int64_t rm0, cm0, dr0, rm, cm, a, b, dc, child, rb, cb, r0, rm_, r1, c0, cm_, c1, n, ii, jj, base
    cdef bint left_ok, up, ok, keep
    cdef uint8_t sb
    cdef int64_t left_r, left_c
    cdef double y, q, reach, rg, span, lo, hi, lo_c, hi_c, cl, rx
    cdef float m
    m26 = (<int64_t> 1 << 26) - 1
    with nogil:
        for rs in range(r_start, r_stop):
            left_ok = False
            left_r = 0
            left_c = 0
            y = rs + 0.5
            up = rs > r_start
            for cg in range((w + G - 1) // G):  # (range(0, w, G): Cython wants a literal step)
                c0s = cg * G
                # the group's sources (a short last group repeats the last column)
                for g in range(G):
                    src[g] = _imin(c0s + g, w - 1)
                    ds[g] = <double> dp[rs * w + src[g]]
                    ds32[g] = dp[rs * w + src[g]]
                    srcf[g] = <float> src[g]
                    best[g] = max_ratio
                    fnd[g] = False
                    br[g] = 0
                    bc[g] = 0
                # first true upper bounds: the sides constraining the texel left of the group and
                # those above it, tried on every source
                for t in range(G + 1):
                    if t == 0:
                        ok = left_ok
                        ra = left_r
                        ca = left_c
                    else:
                        ok = arg_ok[src[t - 1]] and up
                        ra = arg_r[src[t - 1]]
                        ca = arg_c[src[t - 1]]
                    if ok:
                        for g in range(G):
                            q = _side_ratio(dp, sp_, w, ds[g], ra - rs, ca - src[g], _pymod(ra, h),
                                            _pymod(ca, w), cac, cal, rac, ral, INFINITY)
                            if q < best[g]:
                                best[g] = q
                                fnd[g] = True
                                br[g] = ra
                                bc[g] = ca
                # per source: its limit, and its window of reach = best * (ds - lowest) UV
                reach = 0.0
                for g in range(G):
                    rg = best[g] * (ds[g] - lowest)
                    limit[g] = best[g] * best[g] * slack if rg > 0.0 else 0.0
                    limf[g] = _up_f(limit[g])
                    reach = _fmax(reach, rg)
                sp = 0
                if reach > 0.0:
                    span = reach * <double> _imax(h, w)
                    start = 1
                    while start < top and <double> (<int64_t> 1 << start) < span:
                        start += 1
                    size = <int64_t> 1 << start
                    for kr in range(-copies, copies + 1):
                        lo = _fmax(rs + 0.5 - reach * <double> h - 1.0 - <double> (kr * h), 0.0)
                        hi = _fmin(rs + 0.5 + reach * <double> h + 1.0 - <double> (kr * h), h - 1.0)
                        if lo > hi:
                            continue
                        for i in range((<int64_t> lo) // size, (<int64_t> hi) // size + 1):
                            for kc in range(-copies, copies + 1):
                                lo_c = _fmax(src[0] + 0.5 - reach * <double> w - 1.0 - <double> (kc * w), 0.0)
                                hi_c = _fmin(src[G - 1] + 0.5 + reach * <double> w + 1.0 - <double> (kc * w),
                                             w - 1.0)
                                if lo_c > hi_c:
                                    continue
                                for j in range((<int64_t> lo_c) // size, (<int64_t> hi_c) // size + 1):
                                    keep = False
                                    m = INFINITY
                                    for g in range(G):
                                        kk[g] = _down_f(_block_key(pyr, offs, cls, start, i, j, kr, kc, rs, src[g],
                                                                   ds[g], h, w))
                                        keep = keep | (kk[g] < limf[g])
                                        m = _fmin(m, kk[g])
                                    if keep:
                                        k = sp
                                        while k > 0 and st_m[k - 1] < m:
                                            st_b[k] = st_b[k - 1]
                                            st_m[k] = st_m[k - 1]
                                            for g in range(G):
                                                st_k[k * G + g] = st_k[(k - 1) * G + g]
                                            k -= 1
                                        st_b[k] = _pack(start, i, j, kr, kc)
                                        st_m[k] = m
                                        for g in range(G):
                                            st_k[k * G + g] = kk[g]
                                        sp += 1
                # depth-first over the pyramid, nearest bound first (the least of the sources' keys)
                while sp > 0:
                    sp -= 1
                    keep = False
                    for g in range(G):
                        keep = keep | (st_k[sp * G + g] < limf[g])
                    if not keep:
                        continue
                    bb = st_b[sp]
                    level = bb >> 56
                    i = (bb >> 26) & m26
                    j = bb & m26
                    kr = ((bb >> 54) & 3) - 1
                    kc = ((bb >> 52) & 3) - 1
                    if level == 1:
                        rm0 = 2 * i
                        cm0 = 2 * j
                        dr0 = rm0 + kr * h - rs
                        for a in range(2):
                            rm = rm0 + a
                            if rm >= h:
                                break
                            cl = cal[_iabs(dr0 + a)]
                            rx = rac[_iabs(dr0 + a)]
                            for b in range(2):
                                cm = cm0 + b
                                if cm >= w:
                                    break
                                sb = sp_[rm * w + cm]
                                pmask = _leaf_pass(dp[rm * w + cm], sb, <float> (cm + kc * w),
                                                   (((sb & 4) != 0) & (dr0 + a >= 0)) | (((sb & 8) != 0) & (dr0 + a <= 0)),
                                                   <float> cl, <float> rx, srcf, ds32, limf, invw)
                                for g in range(G):
                                    if not (pmask >> g) & 1:
                                        continue
                                    dc = cm0 + b + kc * w - src[g]
                                    q = _leaf(dp, sp_, w, ds[g], rm, cm, dr0 + a, dc, cac[_iabs(dc)], cl, rx,
                                              ral[_iabs(dc)], limit[g])
                                    if q < best[g]:
                                        best[g] = q
                                        fnd[g] = True
                                        br[g] = rs + dr0 + a
                                        bc[g] = src[g] + dc
                                        limit[g] = q * q * slack
                                        limf[g] = _up_f(limit[g])
                        continue
                    child = level - 1
                    rb = rws[child]
                    cb = cls[child]
                    ra = 2 * i
                    ca = 2 * j
                    r0 = (ra << child) + kr * h
                    rm_ = _imin((ra + 1) << child, h) + kr * h
                    r1 = _imin((ra + 2) << child, h) + kr * h
                    c0 = (ca << child) + kc * w
                    cm_ = _imin((ca + 1) << child, w) + kc * w
                    c1 = _imin((ca + 2) << child, w) + kc * w
                    # the 4 children share 2 row spans (one set for all sources) and 2 column spans
                    _parts(r0, rm_, y, rs, ih2, &rpart[0][0], &rvalid[0][0])
                    _parts(rm_, r1, y, rs, ih2, &rpart[1][0], &rvalid[1][0])
                    _col_parts(<float> c0, <float> cm_, srcf, iw2f, &cpart[0][0][0], &cvalid[0][0][0])
                    _col_parts(<float> cm_, <float> c1, srcf, iw2f, &cpart[1][0][0], &cvalid[1][0][0])
                    n = 0
                    for a in range(2):
                        ii = ra + a
                        if ii >= rb:
                            break
                        for b in range(2):
                            jj = ca + b
                            if jj >= cb:
                                break
                            base = offs[child] + 4 * (ii * cb + jj)
                            for d in range(4):
                                mdir[d] = pyr[base + d]
                            if _child(&cpart[b][0][0], &cvalid[b][0][0], &rpart[a][0], &rvalid[a][0], mdir, ds32, limf,
                                      kk, &m):
                                k = n
                                while k > 0 and cm4[k - 1] < m:
                                    cm4[k] = cm4[k - 1]
                                    cb4[k] = cb4[k - 1]
                                    for g in range(G):
                                        ck[k][g] = ck[k - 1][g]
                                    k -= 1
                                cm4[k] = m
                                cb4[k] = _pack(child, ii, jj, kr, kc)
                                for g in range(G):
                                    ck[k][g] = kk[g]
                                n += 1
                    for k in range(n):
                        st_b[sp] = cb4[k]
                        st_m[sp] = cm4[k]
                        for g in range(G):
                            st_k[sp * G + g] = ck[k][g]
                        sp += 1
                for g in range(G):
                    o[rs * w + src[g]] = best[g]
                    arg_ok[src[g]] = fnd[g]
                    arg_r[src[g]] = br[g]
                    arg_c[src[g]] = bc[g]
                left_ok = fnd[G - 1]
                left_r = br[G - 1]
                left_c = bc[G - 1]
    _release(arg_r, arg_c, arg_ok, st_b, st_k, st_m)
