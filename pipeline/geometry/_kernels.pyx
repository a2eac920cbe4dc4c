# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The geometry kernels the bake runs compiled (Cython, built at install): the raster's sample loop
(:func:`pipeline.geometry.raster.rasterize`), SciPy's exact Euclidean feature transform
(:func:`pipeline.geometry.padding.feature_transform`), and the high-poly's face cross products,
position welding and normal sums (:mod:`pipeline.geometry.normals`).

Every kernel releases the GIL (the bake runs them on one thread per core).

``fill_spans`` does the numpy path's float32 arithmetic in its order, with its rule for samples
several triangles cover (the one the sample is most inside, then the lower face), so the output is
the same to the bit (tests/test_raster_kernel.py); that holds only as compiled by setup.py (no
fast-math, ``-ffp-contract=off``).

``column_features`` / ``row_features`` are ``distance_transform_edt(~source, return_indices=True)``
(SciPy's ``ni_morphology.c``, ``_ComputeFT`` / ``_VoronoiFT``; Maurer, Qi & Raghavan, IEEE PAMI 25,
2003) line for line, in two passes:

1. down every column, each texel takes the nearest source in its column (ties: the lower row);
2. along every row, the Voronoi diagram of those column features (a lower envelope of parabolas)
   gives each texel its nearest source (ties: the site met first, the lower column).

Every quantity is an integer below 2**53 (squared texel distances times texel distances for maps up
to 2**17 texels a side), so SciPy's float64 arithmetic is exact and the int64 arithmetic here makes
the very same decisions: the features are identical, ties included (tests/test_padding.py checks it
against SciPy). Pass 1 is done as two sweeps over whole rows (cache-friendly) on a block of columns,
pass 2 per row; a block's output depends on its own inputs only, so the thread count never shows.

Indices are never negative (``wraparound=False``). Arrays may have any strides; bool arrays are
read and written as bytes (0 / 1).
"""

from libc.math cimport rint
from libc.stdint cimport int32_t, int64_t, uint64_t
from libc.stdlib cimport free, malloc


def fill_spans(const int64_t[:] span_face, const int64_t[:] span_y, const int64_t[:] xl, const int64_t[:] n,
               const float[:] a1, const float[:] a2, const float[:] c1, const float[:] c2, int64_t r0,
               int64_t width, int64_t[:] owner, float[:, :] bary):
    """Write the samples of every span into the dense tile.

    span_face, span_y, xl, n : (s,) int64 — face, row, first column and sample count of each span
    a1, a2, c1, c2 : (s,) float32 — b_i = c_i + a_i * x along the span's row (i = 1, 2)
    r0 : int — the tile's first row; width : int — samples per row
    owner : ((r1 - r0) * width,) int64, -1 where free (updated); bary : (same, 3) float32 (updated)
    """
    cdef float one = 1.0
    cdef Py_ssize_t s
    cdef int64_t f, g, base, k, x, i
    cdef float xf, b0, b1, b2, score, held
    with nogil:
        for s in range(n.shape[0]):
            f = span_face[s]
            base = (span_y[s] - r0) * width
            for k in range(n[s]):
                x = xl[s] + k
                xf = <float> x
                b1 = c1[s] + a1[s] * xf
                b2 = c2[s] + a2[s] * xf
                b0 = (one - b1) - b2
                i = base + x
                g = owner[i]
                if g >= 0:
                    # min(b0, min(b1, b2)), as Python evaluates it
                    score = b2 if b2 < b1 else b1
                    score = score if score < b0 else b0
                    held = bary[i, 2] if bary[i, 2] < bary[i, 1] else bary[i, 1]
                    held = held if held < bary[i, 0] else bary[i, 0]
                    if not (score > held or (score == held and f < g)):
                        continue
                owner[i] = f
                bary[i, 0] = b0
                bary[i, 1] = b1
                bary[i, 2] = b2


def column_features(const unsigned char[:, :] source, int32_t[:, :] feat, Py_ssize_t c0, Py_ssize_t c1):
    """Pass 1 on columns ``c0 <= c < c1``: ``feat[r, c]`` = row of the nearest ``source`` texel in
    column ``c`` (ties to the lower row), -1 where the column has none.

    source : (H, W) bool; feat : (H, W) int32, written.
    """
    cdef Py_ssize_t h = source.shape[0], r, c
    cdef int64_t a, b
    if c1 <= c0:
        return
    cdef int64_t *below = <int64_t *> malloc((c1 - c0) * sizeof(int64_t))
    if below == NULL:
        raise MemoryError()
    with nogil:
        # downwards: the last source at or above each texel
        for c in range(c0, c1):
            feat[0, c] = 0 if source[0, c] else -1
        for r in range(1, h):
            for c in range(c0, c1):
                feat[r, c] = <int32_t> r if source[r, c] else feat[r - 1, c]
        # upwards: the first source at or below, where it is strictly nearer than the one above
        for c in range(c1 - c0):
            below[c] = -1
        for r in range(h - 1, -1, -1):
            for c in range(c0, c1):
                if source[r, c]:
                    below[c - c0] = r
                else:
                    b = below[c - c0]
                    if b >= 0:
                        a = feat[r, c]
                        if a < 0 or b - r < r - a:
                            feat[r, c] = <int32_t> b
    free(below)


def row_features(const int32_t[:, :] feat, Py_ssize_t r0, Py_ssize_t r1, int32_t[:, :] near,
                 unsigned char[:, :] fill, int64_t p2):
    """Pass 2 on rows ``r0 <= r < r1``: the nearest source of every texel, as SciPy's _VoronoiFT.

    feat : (H, W) int32
        Column features from :func:`column_features` (row of the column's nearest source, or -1).
    near : (H, W) int32, written
        Flat index ``row * W + col`` of the nearest source (may be ``feat`` itself: each row is
        read whole before it is written).
    fill : (H, W) bool
        Or-ed with "the nearest source is within sqrt(p2) texels" (p2 < 0: left alone).
    """
    cdef Py_ssize_t w = feat.shape[1]
    cdef int64_t r, i, top, k, s, s2, i1, i2, a, b, c, u, v, wr, d1, d2
    if w == 0 or r1 <= r0:
        return
    cdef int64_t *g = <int64_t *> malloc(2 * w * sizeof(int64_t))
    if g == NULL:
        raise MemoryError()
    cdef int64_t *fr = g + w
    with nogil:
        for r in range(r0, r1):
            for i in range(w):
                fr[i] = feat[r, i]
            # the sites still on the lower envelope, in column order
            top = -1
            for i in range(w):
                if fr[i] < 0:
                    continue
                wr = (fr[i] - r) * (fr[i] - r)
                while top >= 1:
                    i1, i2 = g[top], g[top - 1]
                    a = i1 - i2
                    b = i - i1
                    c = a + b
                    u = (fr[i2] - r) * (fr[i2] - r)
                    v = (fr[i1] - r) * (fr[i1] - r)
                    if c * v - b * u - a * wr - a * b * c <= 0:
                        break
                    top -= 1
                top += 1
                g[top] = i
            if top < 0:  # no source in any column: SciPy leaves -1 (only for an empty source)
                for i in range(w):
                    near[r, i] = -1
                continue
            k = 0
            for i in range(w):
                s = g[k]
                d1 = (fr[s] - r) * (fr[s] - r) + (s - i) * (s - i)
                while k < top:
                    s2 = g[k + 1]
                    d2 = (fr[s2] - r) * (fr[s2] - r) + (s2 - i) * (s2 - i)
                    if d1 <= d2:
                        break
                    d1 = d2
                    k += 1
                s = g[k]
                near[r, i] = <int32_t> (fr[s] * w + s)
                if p2 >= 0 and d1 <= p2:
                    fill[r, i] = 1
    free(g)


def face_cross(const double[:, :] positions, const int64_t[:, :] faces, double[:, :] out):
    """``(p1 - p0) x (p2 - p0)`` of every face into ``out`` (m, 3) float64: the numpy path's
    subtractions and products in its order (:func:`pipeline.geometry.normals.face_cross`)."""
    cdef Py_ssize_t f
    cdef int64_t i0, i1, i2
    cdef double x1, y1, z1, x2, y2, z2
    with nogil:
        for f in range(faces.shape[0]):
            i0 = faces[f, 0]
            i1 = faces[f, 1]
            i2 = faces[f, 2]
            x1 = positions[i1, 0] - positions[i0, 0]
            y1 = positions[i1, 1] - positions[i0, 1]
            z1 = positions[i1, 2] - positions[i0, 2]
            x2 = positions[i2, 0] - positions[i0, 0]
            y2 = positions[i2, 1] - positions[i0, 1]
            z2 = positions[i2, 2] - positions[i0, 2]
            out[f, 0] = y1 * z2 - z1 * y2
            out[f, 1] = z1 * x2 - x1 * z2
            out[f, 2] = x1 * y2 - y1 * x2


def accumulate_corners(const int64_t[:, :] faces, const int64_t[:] group, const double[:, :] values,
                       double[:, :] sums):
    """Add every face's row of ``values`` (m, 3) into ``sums[group[v]]`` for each of its corners v:
    corner 0 of every face first, then corner 1, then corner 2, the order ``numpy.bincount`` adds
    them in :func:`pipeline.geometry.normals.smooth_normals` (so the float64 sums are the same to
    the bit). ``sums`` (k, 3) starts at zero."""
    cdef Py_ssize_t c, f
    cdef int64_t g
    with nogil:
        for c in range(3):
            for f in range(faces.shape[0]):
                g = group[faces[f, c]]
                sums[g, 0] += values[f, 0]
                sums[g, 1] += values[f, 1]
                sums[g, 2] += values[f, 2]


def weld_groups(const double[:, :] positions, int64_t[:] group):
    """Groups of vertices at equal positions, as :func:`pipeline.geometry.normals.weld_positions`
    (6 decimals) forms them: the same rounded coordinates (``rint((p - min) / scale * 1e6)``, in its
    order of operations) packed into the same 63-bit key, grouped with a hash table instead of a sort.
    Groups are numbered in order of first appearance (not weld_positions' lexicographic order):
    for sums over groups, where only which vertices share a group matters. Returns the group count.

    positions : (n, 3) float64; group : (n,) int64 (written).
    """
    cdef Py_ssize_t n = positions.shape[0], i, slot
    cdef double lo[3]
    cdef double hi[3]
    cdef double scale, v
    cdef int64_t key, q0, q1, q2, count = 0
    cdef Py_ssize_t size = 16
    cdef uint64_t h
    cdef int shift
    while size < 2 * n:
        size <<= 1
    shift = 64
    slot = size
    while slot > 1:
        slot >>= 1
        shift -= 1
    cdef int64_t *keys = <int64_t *> malloc(size * sizeof(int64_t))
    cdef int64_t *labels = <int64_t *> malloc(size * sizeof(int64_t))
    if keys == NULL or labels == NULL:
        free(keys)
        free(labels)
        raise MemoryError()
    with nogil:
        for i in range(3):
            lo[i] = positions[0, i]
            hi[i] = positions[0, i]
        for slot in range(1, n):
            for i in range(3):
                v = positions[slot, i]
                if v < lo[i]:
                    lo[i] = v
                if v > hi[i]:
                    hi[i] = v
        scale = hi[0] - lo[0]
        if hi[1] - lo[1] > scale:
            scale = hi[1] - lo[1]
        if hi[2] - lo[2] > scale:
            scale = hi[2] - lo[2]
        if scale == 0.0:
            scale = 1.0
        for slot in range(size):
            labels[slot] = -1
        for i in range(n):
            q0 = <int64_t> rint(((positions[i, 0] - lo[0]) / scale) * 1000000.0)
            q1 = <int64_t> rint(((positions[i, 1] - lo[1]) / scale) * 1000000.0)
            q2 = <int64_t> rint(((positions[i, 2] - lo[2]) / scale) * 1000000.0)
            key = (q0 << 42) | (q1 << 21) | q2
            h = (<uint64_t> key) * <uint64_t> 0x9E3779B97F4A7C15
            slot = <Py_ssize_t> (h >> shift)
            while labels[slot] >= 0 and keys[slot] != key:
                slot = (slot + 1) & (size - 1)
            if labels[slot] < 0:
                keys[slot] = key
                labels[slot] = count
                count += 1
            group[i] = labels[slot]
    free(keys)
    free(labels)
    return count
