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
    h, w = depth.shape
    top = offsets.size - 1
    copies = 1 if tile else 0
    lowest = 4.0  # the shallowest descending side of the map
    for d in range(4):
        lowest = min(lowest, np.float64(pyramid[offsets[top] + d]))
    arg_r = np.zeros(w, np.int64)  # the previous row's constraining texels (unwrapped)
    arg_c = np.zeros(w, np.int64)
    arg_ok = np.zeros(w, np.bool_)
    cap = 16 * (top + 2) + 256  # the start window holds at most 7 x 7 blocks
    st_l = np.empty(cap, np.int64)
    st_i = np.empty(cap, np.int64)
    st_j = np.empty(cap, np.int64)
    st_kr = np.empty(cap, np.int64)
    st_kc = np.empty(cap, np.int64)
    st_key = np.empty(cap, np.float64)
    ck = np.empty(4, np.float64)
    ci = np.empty(4, np.int64)
    cj = np.empty(4, np.int64)
    for rs in range(r_start, r_stop):
        left_ok = False
        left_r = 0
        left_c = 0
        for cs in range(w):
            ds = np.float64(depth[rs, cs])
            best = max_ratio
            found = False
            best_r = 0
            best_c = 0
            # first true upper bounds: the sides that constrain the neighbours baked before this texel
            for seed in range(2):
                if seed == 0:
                    ok, ra, ca = left_ok, left_r, left_c
                else:
                    ok, ra, ca = (arg_ok[cs] and rs > r_start), arg_r[cs], arg_c[cs]
                if ok:
                    q = side_ratio(
                        depth, sides, ds, ra - rs, ca - cs, ra % h, ca % w, c_across, c_along, r_across, r_along, np.inf
                    )
                    if q < best:
                        best, found, best_r, best_c = q, True, ra, ca
            limit = best * best * slack
            # depth-first over the pyramid, nearest bound first; a block whose bound is not below the
            # best found (up to rounding) is dropped: no side in it can give less. No side farther than
            # reach = best * (ds - shallowest side) UV can, so the search starts from the blocks of the
            # level whose blocks are about that size that meet the window of that reach around the
            # source (the top block where that is the whole map)
            sp = 0
            reach = best * (ds - lowest)
            if not reach > 0.0:
                out[rs, cs] = best
                left_ok, left_r, left_c = found, best_r, best_c
                arg_ok[cs], arg_r[cs], arg_c[cs] = found, best_r, best_c
                continue
            span = reach * max(h, w)
            start = 1
            while start < top and (1 << start) < span:
                start += 1
            size = 1 << start
            for kr in range(-copies, copies + 1):
                lo = max(rs + 0.5 - reach * h - 1.0 - kr * h, 0.0)  # the window, in this copy's rows
                hi = min(rs + 0.5 + reach * h + 1.0 - kr * h, h - 1.0)
                if lo > hi:
                    continue
                for i in range(int(lo) // size, int(hi) // size + 1):
                    for kc in range(-copies, copies + 1):
                        lo_c = max(cs + 0.5 - reach * w - 1.0 - kc * w, 0.0)
                        hi_c = min(cs + 0.5 + reach * w + 1.0 - kc * w, w - 1.0)
                        if lo_c > hi_c:
                            continue
                        for j in range(int(lo_c) // size, int(hi_c) // size + 1):
                            key = block_key(pyramid, offsets, cols, start, i, j, kr, kc, rs, cs, ds, h, w)
                            if key < limit:  # (kept sorted, largest key first: the nearest is popped first)
                                k = sp
                                while k > 0 and st_key[k - 1] < key:
                                    st_l[k], st_i[k], st_j[k] = st_l[k - 1], st_i[k - 1], st_j[k - 1]
                                    st_kr[k], st_kc[k], st_key[k] = st_kr[k - 1], st_kc[k - 1], st_key[k - 1]
                                    k -= 1
                                st_l[k], st_i[k], st_j[k], st_kr[k], st_kc[k], st_key[k] = start, i, j, kr, kc, key
                                sp += 1
            while sp > 0:
                sp -= 1
                if not st_key[sp] < limit:
                    continue
                level, i, j, kr, kc = st_l[sp], st_i[sp], st_j[sp], st_kr[sp], st_kc[sp]
                if level == 1:
                    for a in range(2):
                        rm = 2 * i + a
                        if rm >= h:
                            break
                        for b in range(2):
                            cm = 2 * j + b
                            if cm >= w:
                                break
                            dr, dc = rm + kr * h - rs, cm + kc * w - cs
                            q = side_ratio(
                                depth, sides, ds, dr, dc, rm, cm, c_across, c_along, r_across, r_along, limit
                            )
                            if q < best:
                                best, found, best_r, best_c = q, True, rs + dr, cs + dc
                                limit = best * best * slack
                    continue
                child = level - 1
                n = 0
                for a in range(2):
                    ii = 2 * i + a
                    if ii >= rows[child]:
                        break
                    for b in range(2):
                        jj = 2 * j + b
                        if jj >= cols[child]:
                            break
                        key = block_key(pyramid, offsets, cols, child, ii, jj, kr, kc, rs, cs, ds, h, w)
                        if key < limit:
                            # insertion by key, largest first: the nearest block is popped first
                            k = n
                            while k > 0 and ck[k - 1] < key:
                                ck[k], ci[k], cj[k] = ck[k - 1], ci[k - 1], cj[k - 1]
                                k -= 1
                            ck[k], ci[k], cj[k] = key, ii, jj
                            n += 1
                for k in range(n):
                    st_l[sp], st_i[sp], st_j[sp], st_kr[sp], st_kc[sp], st_key[sp] = child, ci[k], cj[k], kr, kc, ck[k]
                    sp += 1
            out[rs, cs] = best
            left_ok, left_r, left_c = found, best_r, best_c
            arg_ok[cs], arg_r[cs], arg_c[cs] = found, best_r, best_c
