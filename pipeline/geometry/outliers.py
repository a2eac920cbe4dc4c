"""Stray-hit rejection on a baked height map: a pure numpy kernel.

A stray hit is a ray that found another part of the model (through a gap, past a thin part,
along a crease) instead of the surface above or below its own texel. Its height lies far
outside the map's bulk and does not join its neighbours' heights; a real peak lies outside the
bulk too, but the heights around it climb to it. The rule (measurements in docs/BAKING.md):

1. **Candidates** are texels beyond the fences ``p0.1 - FENCE * R`` and ``p99.9 + FENCE * R``,
   ``R = p99.9 - p0.1`` of the hit texels. Everything inside the fences is kept: a map's bulk,
   bimodal reliefs (bricks and mortar) included, is never touched.
2. Candidates are grouped into 8-connected **regions**. A region with a core (a texel whose
   3 x 3 neighbourhood is all candidates: the feature is at least three texels wide) is a
   peak or a patch of another surface, told apart by its boundary: it is rejected when more
   than half of the steps from it to the kept texels around it exceed ``STEP`` x its largest
   deviation from the map's median (it sits on a cliff), or when no kept texel touches it. A
   peak is entered by a slope: its boundary steps are small against its height.
3. A region without a core (a streak or a speck, one or two texels wide) is judged texel by
   texel against the hit texels of its ``(2 RADIUS + 1)²`` window (itself excluded): rejected
   when further than ``K_MAD * 1.4826 * MAD + FLOOR * R`` from their median. Rays that graze
   a crease make such streaks (1.9 R on the teapot at 2000 faces); a real feature that thin
   cannot be told from them by its heights (a cone's tip scores 3.5 robust deviations at any
   width, the teapot's crease 3.2), so thin features beyond the fences are not kept.

The decision for each texel depends on the full map only (never on tiles or threads). The work
is bounded by the candidates (a few per thousand texels): one partial sort of the hit heights and
one pass over the map for the fences, then only candidate texels and their neighbours are read
(regions are labelled over the candidates alone, see :func:`label_regions`); no SciPy.
"""

import numpy as np

FENCE = 0.5  # candidates lie beyond the robust range widened by this fraction of it each side
K_MAD = 2.5  # local threshold for thin regions, robust standard deviations (1.4826 MAD)
FLOOR = 0.25  # plus this fraction of the robust range (flat windows have MAD 0)
RADIUS = 2  # local window half-size, texels
STEP = 0.5  # a region's boundary step counts as a cliff above this fraction of its deviation
MIN_NEIGHBOURS = 4  # fewer hit texels in the window: the local test abstains
NEIGHBOURS_8 = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


def robust_range(height: np.ndarray, valid: np.ndarray, q: float = 0.1) -> tuple[float, float]:
    """The ``q`` and ``100 - q`` percentiles of ``height`` over ``valid`` texels.

    ``np.percentile`` of the float64 heights (linear interpolation), to the bit, from a partial
    sort of the heights in their own dtype: the order statistics are the same values, and the
    interpolation between them is numpy's own (``numpy.lib._function_base_impl._lerp``).

    Parameters
    ----------
    height : (H, W) float
        Object units.
    valid : (H, W) bool

    Returns
    -------
    lo, hi : float
        Object units; (0, 0) when no texel is valid.
    """
    vals = np.asarray(height)[valid]
    n = len(vals)
    if n == 0:
        return 0.0, 0.0
    virtual = (n - 1) * (np.asarray([q, 100.0 - q], dtype=np.float64) / 100)
    prev = np.floor(virtual)
    nxt = prev + 1
    top = virtual >= n - 1  # numpy takes the largest value there (index -1)
    prev[top], nxt[top] = -1, -1
    gamma = virtual - prev
    prev_i, next_i = prev.astype(np.intp) % n, nxt.astype(np.intp) % n
    part = np.partition(vals, np.unique(np.concatenate([prev_i, next_i])))
    a, b = part[prev_i].astype(np.float64), part[next_i].astype(np.float64)
    diff = b - a
    value = np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)
    return float(value[0]), float(value[1])


def label_regions(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, int]:
    """8-connected regions of a sparse set of texels, numbered as ``scipy.ndimage.label`` does.

    Union by smallest member over the pairs of neighbouring texels, with pointer jumping, until
    no label changes; regions are then numbered 1, 2, ... in the raster order of their first
    texel (SciPy's numbering). Work and memory grow with the texels given, not with the map.

    Parameters
    ----------
    rows, cols : (k,) int
        The texels, in raster order (as ``np.nonzero`` returns them), each once.
    shape : (H, W)

    Returns
    -------
    labels : (k,) int64
        Region of each texel, 1 .. n.
    n : int
        Number of regions.
    """
    H, W = shape
    k = len(rows)
    if k == 0:
        return np.zeros(0, dtype=np.int64), 0
    flat = np.asarray(rows, dtype=np.int64) * W + cols
    cols = np.asarray(cols, dtype=np.int64)
    a_list, b_list = [], []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):  # each neighbouring pair once
        ok = (cols + dc >= 0) & (cols + dc < W)
        target = flat + dr * W + dc
        at = np.minimum(np.searchsorted(flat, target), k - 1)
        found = ok & (flat[at] == target)
        a_list.append(np.flatnonzero(found))
        b_list.append(at[found])
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    root = np.arange(k, dtype=np.int64)
    while True:
        low = np.minimum(root[a], root[b])
        new = root.copy()
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        while True:  # pointer jumping: every texel to its root
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, root):
            break
        root = new
    # a root is its region's first texel in raster order: numbering the roots in order is SciPy's
    first, labels = np.unique(root, return_inverse=True)
    return labels.reshape(-1).astype(np.int64) + 1, len(first)


def stray_hits(
    height: np.ndarray,
    valid: np.ndarray,
    fence: float = FENCE,
    k_mad: float = K_MAD,
    floor: float = FLOOR,
    radius: int = RADIUS,
    step: float = STEP,
    noise: float = 0.0,
    robust: tuple[float, float] | None = None,
) -> tuple[np.ndarray, dict]:
    """Texels whose hits are stray (see the module docstring for the rule).

    Parameters
    ----------
    height : (H, W) float
        Baked heights, object units along the low-poly normal, + outward.
    valid : (H, W) bool
        Texels that hit.
    fence, k_mad, floor, radius, step : float
        The rule's constants (module defaults).
    noise : float
        Object units: heights closer than this are one height (the bake's float32 resolution,
        see :func:`pipeline.bake.hits.height_noise`); the robust range counts as at least this,
        so that a map of zeros and rounding noise (a low-poly equal to its high-poly) has no
        candidates.
    robust : (lo, hi), optional
        :func:`robust_range` of ``height`` over ``valid``, when the caller has it already.

    Returns
    -------
    rejected : (H, W) bool
        Texels to treat as misses (a subset of ``valid``).
    info : dict
        ``candidates``, ``rejected_local`` (thin-region texels), ``rejected_regions`` (texels of
        regions on a cliff, not already counted), ``regions``,
        ``fence`` ([low, high] object units), ``robust_range`` ([p0.1, p99.9]).
    """
    height = np.asarray(height)
    valid = np.asarray(valid, dtype=bool)
    H, W = height.shape
    rejected = np.zeros((H, W), dtype=bool)
    lo, hi = robust_range(height, valid) if robust is None else robust
    spread = hi - lo
    if spread <= 0:  # a flat map: measure against the largest height instead
        spread = float(np.abs(height[valid]).max()) if valid.any() else 0.0
    spread = max(spread, float(noise))
    info = {
        "candidates": 0,
        "rejected_local": 0,
        "rejected_regions": 0,
        "regions": 0,
        "fence": [lo - fence * spread, hi + fence * spread],
        "robust_range": [lo, hi],
    }
    if spread <= 0:
        return rejected, info
    cand = valid & ((height < lo - fence * spread) | (height > hi + fence * spread))
    n_cand = int(np.count_nonzero(cand))
    info["candidates"] = n_cand
    if n_cand == 0:
        return rejected, info

    r, c = np.nonzero(cand)
    lab, n_regions = label_regions(r, c, (H, W))
    info["regions"] = int(n_regions)
    # a core texel: its 3 x 3 neighbourhood, inside the map, is all candidates
    core = (r > 0) & (r < H - 1) & (c > 0) & (c < W - 1)
    rc, cc = np.clip(r, 1, H - 2), np.clip(c, 1, W - 2)
    for dr, dc in NEIGHBOURS_8:
        core &= cand[rc + dr, cc + dc]
    has_core = np.zeros(n_regions + 1, dtype=bool)
    has_core[lab[core]] = True
    thin = ~has_core[lab]

    # --- thin regions: each candidate against the hit texels of its window
    offsets = [(dr, dc) for dr in range(-radius, radius + 1) for dc in range(-radius, radius + 1) if dr or dc]
    window = np.full((n_cand, len(offsets)), np.nan)
    for j, (dr, dc) in enumerate(offsets):
        rr, cc = r + dr, c + dc
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        got = np.zeros(n_cand, dtype=bool)
        got[inside] = valid[rr[inside], cc[inside]]
        window[got, j] = height[rr[got], cc[got]]
    enough = np.count_nonzero(~np.isnan(window), axis=1) >= MIN_NEIGHBOURS
    h_c = height[r, c].astype(np.float64)
    local = np.zeros(n_cand, dtype=bool)
    judged = enough & thin
    if judged.any():
        wv = window[judged]
        med = np.nanmedian(wv, axis=1)
        mad = np.nanmedian(np.abs(wv - med[:, None]), axis=1)
        local[judged] = np.abs(h_c[judged] - med) > k_mad * 1.4826 * mad + floor * spread
    rejected[r[local], c[local]] = True
    info["rejected_local"] = int(np.count_nonzero(local))

    # --- regions (thin ones too: a speck on a cliff) that sit on a cliff
    centre = float(np.median(height[valid]))
    deviation = np.zeros(n_regions + 1)
    np.maximum.at(deviation, lab, np.abs(h_c - centre))
    steps_all = np.zeros(n_regions + 1)
    steps_big = np.zeros(n_regions + 1)
    for dr, dc in NEIGHBOURS_8:
        # pairs (a in a region, b = a + (dr, dc) kept)
        rr, cc = r + dr, c + dc
        pair = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        pair[pair] = valid[rr[pair], cc[pair]] & ~cand[rr[pair], cc[pair]]
        if not pair.any():
            continue
        lab_p = lab[pair]
        jump = np.abs(h_c[pair] - height[rr[pair], cc[pair]])
        steps_all += np.bincount(lab_p, minlength=n_regions + 1)
        steps_big += np.bincount(
            lab_p, weights=(jump > step * deviation[lab_p]).astype(np.float64), minlength=n_regions + 1
        )
    cliff = (steps_big > 0.5 * steps_all) | (steps_all == 0)
    cliff[0] = False
    on_cliff = cliff[lab]
    info["rejected_regions"] = int(np.count_nonzero(on_cliff & ~rejected[r, c]))
    rejected[r[on_cliff], c[on_cliff]] = True
    return rejected, info
