"""Stray-hit rejection on a baked height map: pure numpy / scipy kernel.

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

The decision for each texel depends on the full map only (never on tiles or threads).
"""

import numpy as np

FENCE = 0.5  # candidates lie beyond the robust range widened by this fraction of it each side
K_MAD = 2.5  # local threshold for thin regions, robust standard deviations (1.4826 MAD)
FLOOR = 0.25  # plus this fraction of the robust range (flat windows have MAD 0)
RADIUS = 2  # local window half-size, texels
STEP = 0.5  # a region's boundary step counts as a cliff above this fraction of its deviation
MIN_NEIGHBOURS = 4  # fewer hit texels in the window: the local test abstains


def robust_range(height: np.ndarray, valid: np.ndarray, q: float = 0.1) -> tuple[float, float]:
    """The ``q`` and ``100 - q`` percentiles of ``height`` over ``valid`` texels.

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
    if len(vals) == 0:
        return 0.0, 0.0
    lo, hi = np.percentile(vals.astype(np.float64), [q, 100.0 - q])
    return float(lo), float(hi)


def stray_hits(
    height: np.ndarray,
    valid: np.ndarray,
    fence: float = FENCE,
    k_mad: float = K_MAD,
    floor: float = FLOOR,
    radius: int = RADIUS,
    step: float = STEP,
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

    Returns
    -------
    rejected : (H, W) bool
        Texels to treat as misses (a subset of ``valid``).
    info : dict
        ``candidates``, ``rejected_local`` (thin-region texels), ``rejected_regions`` (texels of
        regions on a cliff, not already counted), ``regions``,
        ``fence`` ([low, high] object units), ``robust_range`` ([p0.1, p99.9]).
    """
    from scipy import ndimage

    height = np.asarray(height)
    valid = np.asarray(valid, dtype=bool)
    H, W = height.shape
    rejected = np.zeros((H, W), dtype=bool)
    lo, hi = robust_range(height, valid)
    spread = hi - lo
    if spread <= 0:  # a flat map: measure against the largest height instead
        spread = float(np.abs(height[valid]).max()) if valid.any() else 0.0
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
    labels, n_regions = ndimage.label(cand, structure=np.ones((3, 3), dtype=bool))
    info["regions"] = int(n_regions)
    core = ndimage.binary_erosion(cand, structure=np.ones((3, 3), dtype=bool))
    has_core = np.zeros(n_regions + 1, dtype=bool)
    has_core[labels[core]] = True
    thin = ~has_core[labels[r, c]]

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
    np.maximum.at(deviation, labels[r, c], np.abs(h_c - centre))
    kept = valid & ~cand
    steps_all = np.zeros(n_regions + 1)
    steps_big = np.zeros(n_regions + 1)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if not (dr or dc):
                continue
            # pairs (a in a region, b = a + (dr, dc) kept), on the overlapping slices
            a_r = slice(max(0, -dr), H - max(0, dr))
            a_c = slice(max(0, -dc), W - max(0, dc))
            b_r = slice(max(0, dr), H - max(0, -dr))
            b_c = slice(max(0, dc), W - max(0, -dc))
            pair = (labels[a_r, a_c] > 0) & kept[b_r, b_c]
            if not pair.any():
                continue
            lab = labels[a_r, a_c][pair]
            jump = np.abs(height[a_r, a_c][pair].astype(np.float64) - height[b_r, b_c][pair])
            steps_all += np.bincount(lab, minlength=n_regions + 1)
            steps_big += np.bincount(
                lab, weights=(jump > step * deviation[lab]).astype(np.float64), minlength=n_regions + 1
            )
    cliff = (steps_big > 0.5 * steps_all) | (steps_all == 0)
    cliff[0] = False
    by_region = cliff[labels] & cand
    info["rejected_regions"] = int(np.count_nonzero(by_region & ~rejected))
    rejected |= by_region
    return rejected, info
