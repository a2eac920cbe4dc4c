"""The compiled kernel of :func:`pipeline.geometry.cone.relaxed_cone_map` (numba; the algorithm and its
proof are in ``docs/CONE.md``). Imported only when a cone map is baked, so that importing the
geometry package stays cheap; compiled once and cached next to this file (``__pycache__``).

Arrays: ``depth`` (H, W) float32 normalised depth, ``sides`` (H, W) uint8 descending side bits
(1 = +column, 2 = -column, 4 = +row, 8 = -row), ``pyramid`` the per-direction shallowest-side pyramid
of ``cone._side_pyramid``; texel offsets are unwrapped (a texel of the copy of the map ``kr`` periods
down and ``kc`` across is (r + kr * H, c + kc * W)). Ratios are float64, UV units per unit depth.
"""

import math

import numpy as np

from pipeline.geometry.jit import numba

# error_model='numpy': no zero-division checks in the inner loops (no divisor here can be zero)
njit = numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False, error_model="numpy")
inline = numba.njit(cache=True, nogil=True, fastmath=False, boundscheck=False, error_model="numpy", inline="always")


@inline
def side_ratio(depth, sides, ds, dr, dc, rm, cm, c_across, c_along, r_across, r_along, limit):
    """Exact ratio limit on a source of depth ``ds`` from the descending sides of the map's texel
    (rm, cm), seen at offset (dr, dc) (target - source, unwrapped); inf where none constrains, or
    where its square is clearly not below ``limit`` (the caller's best squared, with slack)."""
    s = sides[rm, cm]
    gap = ds - np.float64(depth[rm, cm])
    adr, adc = abs(dr), abs(dc)
    # branch-free up to the final test (the outcomes are data-dependent and mispredict)
    by_column = (((s & 1) != 0) & (dc >= 0)) | (((s & 2) != 0) & (dc <= 0))
    by_row = (((s & 4) != 0) & (dr >= 0)) | (((s & 8) != 0) & (dr <= 0))
    dist2 = min(
        c_across[adc] + c_along[adr] if by_column else np.inf, r_along[adc] + r_across[adr] if by_row else np.inf
    )
    if (gap > 0.0) & (dist2 < limit * (gap * gap)):
        return math.sqrt(dist2) / gap
    return np.inf


@inline
def _gap2(lo, hi, x):
    """Squared distance from x to the interval [lo, hi] (0 inside)."""
    g = max(max(lo - x, x - hi), 0.0)
    return g * g


@inline
def block_key(pyramid, offsets, cols, level, i, j, kr, kc, rs, cs, ds, h, w):
    """Lower bound on the squared ratio limit any side in block (level, i, j) of the copy (kr, kc)
    puts on source (rs, cs) (inf: none can). Per direction: the squared UV distance from the source
    centre to where that direction's usable sides lie, over (ds - their shallowest depth)**2. A side
    counts only where the source centre is on its texel's side of it: +column sides of texels at
    column >= the source's, lying on the lines u = c + 1 (texels), -column sides of texels at
    column <= the source's, on u = c; rows alike."""
    r0 = (i << level) + kr * h
    r1 = min((i + 1) << level, h) + kr * h  # (exclusive)
    c0 = (j << level) + kc * w
    c1 = min((j + 1) << level, w) + kc * w
    base = offsets[level] + 4 * (i * cols[level] + j)
    x = cs + 0.5  # the source centre, in texels
    y = rs + 0.5
    iw2 = 1.0 / (w * w)
    ih2 = 1.0 / (h * h)
    across_r = _gap2(r0, r1, y) * ih2  # column sides span the block's rows
    across_c = _gap2(c0, c1, x) * iw2
    # branch-free (the outcomes are data-dependent and mispredict): a direction that cannot count
    # gets an infinite key
    g0 = ds - np.float64(pyramid[base])
    g1 = ds - np.float64(pyramid[base + 1])
    g2 = ds - np.float64(pyramid[base + 2])
    g3 = ds - np.float64(pyramid[base + 3])
    k0 = (_gap2(max(c0, cs) + 1, c1, x) * iw2 + across_r) / (g0 * g0)
    k1 = (_gap2(c0, min(c1 - 1, cs), x) * iw2 + across_r) / (g1 * g1)
    k2 = (_gap2(max(r0, rs) + 1, r1, y) * ih2 + across_c) / (g2 * g2)
    k3 = (_gap2(r0, min(r1 - 1, rs), y) * ih2 + across_c) / (g3 * g3)
    k0 = k0 if (c1 > cs) & (g0 > 0.0) else np.inf
    k1 = k1 if (c0 <= cs) & (g1 > 0.0) else np.inf
    k2 = k2 if (r1 > rs) & (g2 > 0.0) else np.inf
    k3 = k3 if (r0 <= rs) & (g3 > 0.0) else np.inf
    return min(min(k0, k1), min(k2, k3))


@inline
def _parts(lo, hi, x, s, inv2):
    """The distance terms of block_key along one axis, for a block spanning texels [lo, hi) and a
    source at index s (centre x), ``inv2`` = 1 / size**2: the squared UV distance across the span,
    to where its usable + sides lie, to where its usable - sides lie, and whether + and - sides can
    count. A block's 4 children share 2 row spans and 2 column spans, so a parent computes 4 sets,
    not 16."""
    across = _gap2(lo, hi, x) * inv2
    plus = _gap2(max(lo, s) + 1, hi, x) * inv2
    minus = _gap2(lo, min(hi - 1, s), x) * inv2
    return across, plus, minus, hi > s, lo <= s


@inline
def _dir_key(n, m, ds, ok):
    """One direction's term of block_key: squared distance ``n`` over (ds - shallowest side ``m``)**2;
    inf where the direction cannot count (``ok`` false, or no side shallower than the source)."""
    g = ds - np.float64(m)
    k = n / (g * g)
    return k if ok & (g > 0.0) else np.inf


@inline
def _leaf(depth, sides, ds, rm, cm, dr, dc, col_across, col_along, row_across, row_along, limit):
    """side_ratio with the distance table values already looked up: a 2 x 2 block's texels share
    their rows' and columns' values (4 lookups for the 4 texels, not 16)."""
    s = sides[rm, cm]
    gap = ds - np.float64(depth[rm, cm])
    by_column = (((s & 1) != 0) & (dc >= 0)) | (((s & 2) != 0) & (dc <= 0))
    by_row = (((s & 4) != 0) & (dr >= 0)) | (((s & 8) != 0) & (dr <= 0))
    dist2 = min(col_across + col_along if by_column else np.inf, row_along + row_across if by_row else np.inf)
    if (gap > 0.0) & (dist2 < limit * (gap * gap)):
        return math.sqrt(dist2) / gap
    return np.inf


@inline
def _pack(level, i, j, kr, kc):
    """A block as one int64: level (6 bits), copy offsets + 1 (2 bits each), row, column (26 bits each)."""
    return (((level << 2 | (kr + 1)) << 2 | (kc + 1)) << 52) | (i << 26) | j


@inline
def _unpack(b):
    """_pack's inverse: (level, i, j, kr, kc)."""
    m = (1 << 26) - 1
    return b >> 56, (b >> 26) & m, b & m, ((b >> 54) & 3) - 1, ((b >> 52) & 3) - 1


#: texels of a row searched together: one walk of the pyramid serves them all (their cones touch the
#: height field at nearly the same places, so the union of the blocks they need is barely larger than
#: each one's; the walk's control flow, pyramid loads and row distance terms are shared)
_GROUP = 4


@njit
def band(
    depth,
    sides,
    pyramid,
    offsets,
    rows,
    cols,
    tile,
    max_ratio,
    slack,
    r_start,
    r_stop,
    c_across,
    c_along,
    r_across,
    r_along,
    out,
):
    """Relaxed cone ratios (float64) of the texels in rows [r_start, r_stop) into ``out``."""
    G = _GROUP
    h, w = depth.shape
    top = offsets.size - 1
    copies = 1 if tile else 0
    iw2 = 1.0 / (w * w)
    ih2 = 1.0 / (h * h)
    lowest = 4.0  # the shallowest descending side of the map
    for d in range(4):
        lowest = min(lowest, np.float64(pyramid[offsets[top] + d]))
    arg_r = np.zeros(w, np.int64)  # the previous row's constraining texels (unwrapped)
    arg_c = np.zeros(w, np.int64)
    arg_ok = np.zeros(w, np.bool_)
    cap = 16 * (top + 2) + 256  # a group's start window: at most 8 x 8 blocks; the walk adds 3 a level
    # the stack: a block packed (see _pack), its key for each source, and their minimum (the order)
    st_b = np.empty(cap, np.int64)
    st_k = np.empty((cap, G), np.float64)
    st_m = np.empty(cap, np.float64)
    ck = np.empty((4, G), np.float64)
    cm4 = np.empty(4, np.float64)
    cb4 = np.empty(4, np.int64)
    kk = np.empty(G, np.float64)
    src = np.empty(G, np.int64)
    ds = np.empty(G, np.float64)
    best = np.empty(G, np.float64)
    limit = np.empty(G, np.float64)
    fnd = np.empty(G, np.bool_)
    br = np.empty(G, np.int64)
    bc = np.empty(G, np.int64)
    cpart = np.empty((2, G, 3), np.float64)  # _parts of the 2 child column spans, per source
    cvalid = np.empty((2, G, 2), np.bool_)
    for rs in range(r_start, r_stop):
        left_ok = False
        left_r = 0
        left_c = 0
        y = rs + 0.5
        up = rs > r_start
        for c0s in range(0, w, G):
            # the group's sources (a short last group repeats the last column: same texel, same answer)
            for g in range(G):
                src[g] = min(c0s + g, w - 1)
                ds[g] = np.float64(depth[rs, src[g]])
                best[g] = max_ratio
                fnd[g] = False
                br[g] = 0
                bc[g] = 0
            # first true upper bounds: the sides that constrain the texel left of the group and those above
            # it (baked in this band), tried on every source: any side bounds any source's ratio
            for t in range(G + 1):
                if t == 0:
                    ok, ra, ca = left_ok, left_r, left_c
                else:
                    ok, ra, ca = arg_ok[src[t - 1]] and up, arg_r[src[t - 1]], arg_c[src[t - 1]]
                if ok:
                    for g in range(G):
                        q = side_ratio(
                            depth,
                            sides,
                            ds[g],
                            ra - rs,
                            ca - src[g],
                            ra % h,
                            ca % w,
                            c_across,
                            c_along,
                            r_across,
                            r_along,
                            np.inf,
                        )
                        if q < best[g]:
                            best[g], fnd[g], br[g], bc[g] = q, True, ra, ca
            # per source, as for one texel: its limit, and its window of reach = best * (ds - lowest) UV; a
            # source with nothing to search gets limit 0 (no key is below it). The start blocks meet the
            # union of the windows, and a block is kept while any source's key is below its limit (each
            # source drops exactly what its own search would)
            reach = 0.0
            for g in range(G):
                rg = best[g] * (ds[g] - lowest)
                limit[g] = best[g] * best[g] * slack if rg > 0.0 else 0.0
                reach = max(reach, rg)
            sp = 0
            if reach > 0.0:
                span = reach * max(h, w)
                start = 1
                while start < top and (1 << start) < span:
                    start += 1
                size = 1 << start
                for kr in range(-copies, copies + 1):
                    lo = max(rs + 0.5 - reach * h - 1.0 - kr * h, 0.0)
                    hi = min(rs + 0.5 + reach * h + 1.0 - kr * h, h - 1.0)
                    if lo > hi:
                        continue
                    for i in range(int(lo) // size, int(hi) // size + 1):
                        for kc in range(-copies, copies + 1):
                            lo_c = max(src[0] + 0.5 - reach * w - 1.0 - kc * w, 0.0)
                            hi_c = min(src[G - 1] + 0.5 + reach * w + 1.0 - kc * w, w - 1.0)
                            if lo_c > hi_c:
                                continue
                            for j in range(int(lo_c) // size, int(hi_c) // size + 1):
                                keep = False
                                m = np.inf
                                for g in range(G):
                                    kk[g] = block_key(
                                        pyramid, offsets, cols, start, i, j, kr, kc, rs, src[g], ds[g], h, w
                                    )
                                    keep |= kk[g] < limit[g]
                                    m = min(m, kk[g])
                                if keep:
                                    k = sp
                                    while k > 0 and st_m[k - 1] < m:
                                        st_b[k], st_m[k] = st_b[k - 1], st_m[k - 1]
                                        for g in range(G):
                                            st_k[k, g] = st_k[k - 1, g]
                                        k -= 1
                                    st_b[k], st_m[k] = _pack(start, i, j, kr, kc), m
                                    for g in range(G):
                                        st_k[k, g] = kk[g]
                                    sp += 1
            # depth-first over the pyramid, nearest bound first (the least of the sources' keys)
            while sp > 0:
                sp -= 1
                keep = False
                for g in range(G):
                    keep |= st_k[sp, g] < limit[g]
                if not keep:
                    continue
                level, i, j, kr, kc = _unpack(st_b[sp])
                if level == 1:
                    rm0 = 2 * i
                    cm0 = 2 * j
                    dr0 = rm0 + kr * h - rs
                    for a in range(2):
                        rm = rm0 + a
                        if rm >= h:
                            break
                        cl = c_along[abs(dr0 + a)]
                        rx = r_across[abs(dr0 + a)]
                        for b in range(2):
                            cm = cm0 + b
                            if cm >= w:
                                break
                            for g in range(G):
                                dc = cm0 + b + kc * w - src[g]
                                q = _leaf(
                                    depth,
                                    sides,
                                    ds[g],
                                    rm,
                                    cm,
                                    dr0 + a,
                                    dc,
                                    c_across[abs(dc)],
                                    cl,
                                    rx,
                                    r_along[abs(dc)],
                                    limit[g],
                                )
                                if q < best[g]:
                                    best[g], fnd[g], br[g], bc[g] = q, True, rs + dr0 + a, src[g] + dc
                                    limit[g] = q * q * slack
                    continue
                child = level - 1
                rb = rows[child]
                cb = cols[child]
                ra = 2 * i
                ca = 2 * j
                r0 = (ra << child) + kr * h
                rm_ = min((ra + 1) << child, h) + kr * h
                r1 = min((ra + 2) << child, h) + kr * h
                c0 = (ca << child) + kc * w
                cm_ = min((ca + 1) << child, w) + kc * w
                c1 = min((ca + 2) << child, w) + kc * w
                # the 4 children share 2 row spans (one set for all sources: the same row) and 2 column spans
                ar0, rp0, rn0, vrp0, vrn0 = _parts(r0, rm_, y, rs, ih2)
                ar1, rp1, rn1, vrp1, vrn1 = _parts(rm_, r1, y, rs, ih2)
                for g in range(G):
                    x = src[g] + 0.5
                    cpart[0, g, 0], cpart[0, g, 1], cpart[0, g, 2], cvalid[0, g, 0], cvalid[0, g, 1] = _parts(
                        c0, cm_, x, src[g], iw2
                    )
                    cpart[1, g, 0], cpart[1, g, 1], cpart[1, g, 2], cvalid[1, g, 0], cvalid[1, g, 1] = _parts(
                        cm_, c1, x, src[g], iw2
                    )
                n = 0
                for a in range(2):
                    ii = ra + a
                    if ii >= rb:
                        break
                    ar, rp, rn, vrp, vrn = (ar0, rp0, rn0, vrp0, vrn0) if a == 0 else (ar1, rp1, rn1, vrp1, vrn1)
                    for b in range(2):
                        jj = ca + b
                        if jj >= cb:
                            break
                        base = offsets[child] + 4 * (ii * cb + jj)
                        m0 = pyramid[base]
                        m1 = pyramid[base + 1]
                        m2 = pyramid[base + 2]
                        m3 = pyramid[base + 3]
                        keep = False
                        m = np.inf
                        for g in range(G):
                            ac, cp, cn = cpart[b, g, 0], cpart[b, g, 1], cpart[b, g, 2]
                            k0 = min(
                                min(
                                    _dir_key(cp + ar, m0, ds[g], cvalid[b, g, 0]),
                                    _dir_key(cn + ar, m1, ds[g], cvalid[b, g, 1]),
                                ),
                                min(_dir_key(rp + ac, m2, ds[g], vrp), _dir_key(rn + ac, m3, ds[g], vrn)),
                            )
                            kk[g] = k0
                            keep |= k0 < limit[g]
                            m = min(m, k0)
                        if keep:
                            k = n
                            while k > 0 and cm4[k - 1] < m:
                                cm4[k], cb4[k] = cm4[k - 1], cb4[k - 1]
                                for g in range(G):
                                    ck[k, g] = ck[k - 1, g]
                                k -= 1
                            cm4[k], cb4[k] = m, _pack(child, ii, jj, kr, kc)
                            for g in range(G):
                                ck[k, g] = kk[g]
                            n += 1
                for k in range(n):
                    st_b[sp], st_m[sp] = cb4[k], cm4[k]
                    for g in range(G):
                        st_k[sp, g] = ck[k, g]
                    sp += 1
            for g in range(G):
                out[rs, src[g]] = best[g]
                arg_ok[src[g]], arg_r[src[g]], arg_c[src[g]] = fnd[g], br[g], bc[g]
            left_ok, left_r, left_c = fnd[G - 1], br[G - 1], bc[G - 1]
