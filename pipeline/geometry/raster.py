"""Rasterise triangles in UV space to texel (or sub-texel sample) centres. Pure numpy.

Sample grid: a map of ``width x height`` samples; sample (row r, column c) has its centre at
``u = (c + 0.5) / width``, ``v = 1 - (r + 0.5) / height`` (row 0 = top = v 1; see
docs/CONVENTIONS.md). With supersampling the grid is simply ``N`` times finer.

Method: scanline spans. Each barycentric coordinate is an affine function of the pixel position,
``b_i(x, y) = A_i x + B_i y + C_i``; for each (face, row) the samples with every ``b_i >= -eps``
form one run of columns, found exactly from the three half-planes, so only covered samples are
generated and their barycentrics follow by adding ``A_i`` per column.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

# A sample exactly on a shared edge belongs to one triangle; this slack (in barycentric units)
# keeps samples on edges from falling through the crack between two triangles by rounding.
EDGE_EPS = 1e-7


def uv_to_pixel(uvs: np.ndarray, width: int, height: int) -> np.ndarray:
    """UV (v up) -> continuous pixel coordinates where sample centres are integers.

    Returns
    -------
    xy : (..., 2) float64
        x = column, y = row (row 0 at the top).
    """
    uvs = np.asarray(uvs, dtype=np.float64)
    x = uvs[..., 0] * width - 0.5
    y = (1.0 - uvs[..., 1]) * height - 0.5
    return np.stack([x, y], axis=-1)


def _barycentric_planes(tri):
    """(m, 3, 2) pixel-space corners -> (m, 3, 3) rows (A, B, C) with b_i = A x + B y + C."""
    x0, y0 = tri[:, 0, 0], tri[:, 0, 1]
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    # b1 = ((x - x0) e2y - (y - y0) e2x) / det ; b2 = ((y - y0) e1x - (x - x0) e1y) / det
    a1, bb1 = e2[:, 1] * inv, -e2[:, 0] * inv
    a2, bb2 = -e1[:, 1] * inv, e1[:, 0] * inv
    c1 = -(a1 * x0 + bb1 * y0)
    c2 = -(a2 * x0 + bb2 * y0)
    planes = np.empty((len(tri), 3, 3))
    planes[:, 1] = np.stack([a1, bb1, c1], axis=1)
    planes[:, 2] = np.stack([a2, bb2, c2], axis=1)
    planes[:, 0] = -planes[:, 1] - planes[:, 2]
    planes[:, 0, 2] += 1.0
    return planes, ok


def rasterize(
    uv_triangles: np.ndarray,
    width: int,
    height: int,
    row_range: tuple[int, int] | None = None,
    max_samples: int = 1 << 23,
    kernel: ModuleType | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Find the triangle and barycentric coordinates of every covered sample centre.

    Parameters
    ----------
    uv_triangles : (m, 3, 2) float
        UV coordinates of each face's corners (OpenGL origin, v up).
    width, height : int
        Sample grid size.
    row_range : (int, int), optional
        Only rows ``r0 <= r < r1`` (tiles bound memory). Default: all rows.
    max_samples : int
        Samples generated per batch (memory bound of the numpy path).
    kernel : module, optional
        :mod:`pipeline.geometry._kernels` (its ``fill_spans``; the caller passes it where the
        extension was built): the samples in one compiled pass. The same output to the bit.

    Returns
    -------
    index : (k,) int64
        Flat sample index ``r * width + c``, sorted ascending, each at most once.
    face : (k,) int64
        The covering face. Where triangles overlap in UV space (or share an edge) the one the
        sample is most inside (largest minimum barycentric) wins; ties go to the lower face.
    bary : (k, 3) float32
        Barycentric coordinates of the sample centre in that face (sum 1; each >= -EDGE_EPS).
    """
    tri = uv_to_pixel(uv_triangles, width, height)
    r0, r1 = (0, height) if row_range is None else row_range
    planes, ok = _barycentric_planes(tri)
    ymin = np.clip(np.ceil(tri[:, :, 1].min(axis=1) - 1e-9), r0, r1).astype(np.int64)
    ymax = np.clip(np.floor(tri[:, :, 1].max(axis=1) + 1e-9), r0 - 1, r1 - 1).astype(np.int64)
    ny = np.where(ok, np.maximum(ymax - ymin + 1, 0), 0)
    faces = np.nonzero(ny)[0]
    if len(faces) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.float32)

    # ---- spans: one per (face, row) ------------------------------------------------------
    span_face = np.repeat(faces, ny[faces])
    offsets = np.cumsum(ny[faces]) - ny[faces]
    span_y = ymin[span_face] + (np.arange(len(span_face)) - np.repeat(offsets, ny[faces]))
    p = planes[span_face]  # (s, 3, 3)
    a = p[:, :, 0]
    rest = p[:, :, 1] * span_y[:, None] + p[:, :, 2]  # b_i at x = 0 on this row
    # b_i >= -eps  <=>  a_i x >= -eps - rest_i
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = (-EDGE_EPS - rest) / a
    lo = np.where(a > 0, bound, -np.inf).max(axis=1)
    hi = np.where(a < 0, bound, np.inf).min(axis=1)
    flat_out = ((a == 0) & (rest < -EDGE_EPS)).any(axis=1)
    xl = np.clip(np.ceil(lo), 0, width)
    xr = np.clip(np.floor(hi), -1, width - 1)
    n = np.where(flat_out, 0, np.maximum(xr - xl + 1, 0)).astype(np.int64)
    keep = n > 0
    span_face, span_y, a, rest, xl, n = (
        span_face[keep],
        span_y[keep],
        a[keep],
        rest[keep],
        xl[keep].astype(np.int64),
        n[keep],
    )

    # ---- samples, in batches of whole spans, scattered into a dense tile ------------------
    base_index = r0 * width
    size = (r1 - r0) * width
    owner = np.full(size, -1, dtype=np.int64)
    dense_bary = np.zeros((size, 3), dtype=np.float32)
    if kernel is not None:
        kernel.fill_spans(
            span_face,
            span_y,
            xl,
            n,
            a[:, 1].astype(np.float32),
            a[:, 2].astype(np.float32),
            (rest[:, 1] + 0.0).astype(np.float32),
            (rest[:, 2] + 0.0).astype(np.float32),
            r0,
            width,
            owner,
            dense_bary,
        )
        local = np.flatnonzero(owner >= 0)
        return local + base_index, owner[local], dense_bary[local]
    csum = np.cumsum(n)
    start = 0
    while start < len(n):
        base = csum[start - 1] if start else 0
        stop = max(int(np.searchsorted(csum, base + max_samples, side="right")), start + 1)
        sl = slice(start, stop)
        start = stop
        nn = n[sl]
        total = int(nn.sum())
        k = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(nn) - nn, nn)
        x = np.repeat(xl[sl], nn) + k
        xf = x.astype(np.float32)
        b1 = np.repeat((rest[sl, 1] + 0.0).astype(np.float32), nn) + np.repeat(a[sl, 1].astype(np.float32), nn) * xf
        b2 = np.repeat((rest[sl, 2] + 0.0).astype(np.float32), nn) + np.repeat(a[sl, 2].astype(np.float32), nn) * xf
        b0 = 1.0 - b1 - b2
        idx = np.repeat((span_y[sl] - r0) * width, nn) + x
        fid = np.repeat(span_face[sl], nn)
        # samples this batch covers more than once, or that an earlier batch already owns,
        # are settled by score (most inside wins, then the lower face); the rest are written
        count = np.bincount(idx, minlength=size)
        clash = (count[idx] > 1) | (owner[idx] >= 0)
        free = ~clash
        fi = idx[free]
        owner[fi] = fid[free]
        dense_bary[fi, 0] = b0[free]
        dense_bary[fi, 1] = b1[free]
        dense_bary[fi, 2] = b2[free]
        if clash.any():
            ci = np.flatnonzero(clash)
            cidx, cfid = idx[ci], fid[ci]
            cb = np.stack([b0[ci], b1[ci], b2[ci]], axis=1)
            score = cb.min(axis=1)
            prior = owner[cidx] >= 0
            # earlier batches' owners compete too
            pidx = np.unique(cidx[prior])
            if len(pidx):
                cidx = np.concatenate([cidx, pidx])
                cfid = np.concatenate([cfid, owner[pidx]])
                cb = np.concatenate([cb, dense_bary[pidx]])
                score = np.concatenate([score, dense_bary[pidx].min(axis=1)])
            order = np.lexsort((cfid, -score, cidx))
            cidx, cfid, cb = cidx[order], cfid[order], cb[order]
            first = np.ones(len(cidx), dtype=bool)
            first[1:] = cidx[1:] != cidx[:-1]
            owner[cidx[first]] = cfid[first]
            dense_bary[cidx[first]] = cb[first]

    local = np.flatnonzero(owner >= 0)
    return local + base_index, owner[local], dense_bary[local]
