# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The compiled kernel of the PNG encoder (Cython, built at install): the UP row filter of 16-bit rows,
fused with the interleaving of up to two source arrays and the byte order
(:func:`pipeline.asset.images.write_png_rows`).

numpy takes four passes over the pixels for the same bytes (a concatenation of the normal and the
depth, a copy to big-endian, the subtraction, the copy of the last row): 0.06 s of a 2048² RGBA
map's 0.15 s encode, against one pass here. The kernel releases the GIL (maps are written from one
thread per core). Integer arithmetic only: the bytes are those of the numpy path (tests/test_png_kernel.py).
"""

from libc.stdint cimport uint8_t, uint16_t


def up_filter16(const uint16_t[:, ::1] first, Py_ssize_t c1, const uint16_t[:, ::1] second, Py_ssize_t c2,
                uint16_t[::1] above, uint8_t[:, ::1] lines):
    """PNG rows of filter type UP from native 16-bit samples; ``above`` becomes the last row.

    first : (n, W * c1) uint16 — channels 0 .. c1 - 1 of each pixel, pixel-interleaved
    second : (n, W * c2) uint16 — channels c1 .. c1 + c2 - 1 (c2 = 0: unused, any (n, 0) array)
    above : (W * (c1 + c2),) uint16 — the samples of the row above the first (zeros above row 0)
    lines : (n, 1 + 2 W (c1 + c2)) uint8 — written: filter byte 2, then per sample the big-endian
    bytes each minus the byte above it, modulo 256 (PNG spec section 9.2: filters act on bytes)
    """
    cdef Py_ssize_t n = lines.shape[0]
    cdef Py_ssize_t c = c1 + c2
    cdef Py_ssize_t w = (lines.shape[1] - 1) // (2 * c) if c > 0 else 0
    cdef Py_ssize_t y, x, k, j
    cdef uint16_t v, u
    if first.shape[0] != n or first.shape[1] != w * c1 or above.shape[0] != w * c:
        raise ValueError("up_filter16: the rows, the row above and the lines disagree in size")
    if c2 and (second.shape[0] != n or second.shape[1] != w * c2):
        raise ValueError("up_filter16: the second source disagrees in size")
    with nogil:
        for y in range(n):
            lines[y, 0] = 2
            for x in range(w):
                for k in range(c):
                    if k < c1:
                        v = first[y, x * c1 + k]
                    else:
                        v = second[y, x * c2 + k - c1]
                    j = x * c + k
                    u = above[j]
                    lines[y, 1 + 2 * j] = <uint8_t> ((v >> 8) - (u >> 8))
                    lines[y, 2 + 2 * j] = <uint8_t> ((v & 0xFF) - (u & 0xFF))
                    above[j] = v
