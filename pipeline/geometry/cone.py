"""Relaxed cone step maps (Policarpo and Oliveira, "Relaxed Cone Stepping for Relief Mapping",
GPU Gems 3, ch. 18), baked from a depth map on the CPU.

The height field
----------------
Texture space is (u, v, z): u, v in [0, 1] UV units and z the normalised depth of
``docs/CONVENTIONS.md`` (0 = highest, 1 = deepest, z grows away from the viewer). The depth map is
read as a field of **texel columns**: texel (row r, column c) of an ``(H, W)`` map is the solid box
``u in [c/W, (c+1)/W] x (texel rows r .. r+1) x z in [depth[r, c], 1]``, i.e. depth sampled
nearest-neighbour. A ray *enters* the surface where it passes from empty space into a column and
*exits* where it passes from a column back into empty space; exits happen only through the vertical
side wall between a texel ``a`` and a 4-neighbour ``b`` that is deeper (``depth[b] > depth[a]``),
crossed from ``a`` to ``b`` at a ray depth ``z`` in ``(depth[a], depth[b])``.

What a cone ratio is
--------------------
The cone of texel ``s`` has its apex at the texel's surface point (u_s, v_s, depth[s]) (the texel
centre) and opens upwards, towards z = 0: it holds the points whose horizontal UV distance from
(u_s, v_s) is at most ``ratio * (depth[s] - z)``. The **relaxed** cone is the widest one such that
no ray starting on the cone's axis above the apex (any start depth in [0, depth[s]), any direction)
exits the height field while inside the cone: such a ray crosses the surface at most once inside it,
so a cone step never carries a ray past the far side of the first thing it hits, and a binary search
between the last two steps finds the first intersection (the chapter's rule; unlike a conservative
cone map, the cone may hold geometry). From the exit rule above,

    ratio(s) = min(max_ratio, min over descending walls (a -> b) with depth[a] < depth[s] and the
               centre of s on a's side of the wall of  dist_uv(centre of s, wall) / (depth[s] - depth[a]))

where ``dist_uv`` is the Euclidean distance in UV units, ``sqrt(du**2 + dv**2)``, from the centre
of ``s`` to the wall's segment (a texel edge). Because u and v are measured in UV units (a texel is
1/W by 1/H), non-square maps need no special handling anywhere: the ratio is "UV units of
horizontal travel per unit of normalised depth", the units of the parallax offset
``V.xy / V.z * height_scale_uv`` per unit depth. It does not depend on ``height_scale_uv``: scaling
depth scales rays and cones alike. Texels with nothing above them to constrain them (flat maps, the
highest texels) get ``max_ratio``; every ratio is at least ``min(max_ratio, 0.5 / min(W, H))`` (half
a texel per unit depth: the nearest side a ray can leave by is half a texel from a centre), so a cone
step never stalls. (Rays starting anywhere above the texel inside the cone, not only on its axis,
cross the same sides the same way, so they cannot leave the height field inside it either.)

How the shader uses it (relaxed cone stepping, then binary search; chapter 18, listing 18-5)
-------------------------------------------------------------------------------------------
The cone map has the depth map's size and row order: upload it like ``depth.png`` (rows flipped,
so GL's t = v). With ``V`` the tangent-space direction towards the eye, ``s = height_scale_uv``::

    vec3 ds = vec3(-V.xy / V.z * s, 1.0);   // uv and depth change per unit of depth
    float ray_ratio = length(ds.xy);         // UV units per unit depth, like the cone ratio
    vec3 p = vec3(uv, 0.0);
    for (i < cone_steps) {
        float d = depth_at(p.xy);
        float e = cone_at(p.xy);             // the texture value in [0, 1]
        float c = e * e;                     // the ratio (sqrt encoding, see encode_cone)
        float h = max(d - p.z, 0.0);         // 0 once inside: the ray stops
        p += ds * (c * h / (ray_ratio + c)); // to where the ray meets the cone's surface
    }
    // then a binary search over the last step: inside <=> p.z >= depth_at(p.xy)

The step is where the ray, at depth p.z with ``ray_ratio`` UV per unit depth, meets the cone of
ratio ``c`` whose apex is ``h`` below it: ``ray_ratio * t = c * (h - t)``. Sample the cone map at
LOD 0 with NEAREST filtering (a mip or a bilinear blend of ratios is not a ratio that holds).

The bake is exact for the model above: nearest-sampled depth and the cone's apex at the texel
centre. The shader puts the apex under ``p.xy``, anywhere in the texel, and may sample depth
bilinearly; both move the true exits by under a texel, so a grazing ray can clip through a sliver
of a corner (the chapter's GPU bake, which samples at texel centres, has the same approximation).
Measured in ``tests/test_cone.py`` on a 64 x 64 map, 4000 random rays, nearest depth, 16 cone
steps + 8 binary steps: 0.4 % of the rays skip a corner (by 0.8 texel, median), 99.1 % land within
0.5 texel of a fine linear search, the median error is under 0.01 texel; a march that keeps to the
apex-at-centre cones (or to the texel's edge where it is outside its cone) never skips.

Storage (``cone.png``)
----------------------
``encode_cone`` stores ``e = sqrt(ratio)`` (the chapter's sqrt encoding: more precision for the
small ratios that matter) as a 16-bit grey PNG, rounded **down** to the 16-bit grid so the decoded
``e * e`` never exceeds the baked ratio (GLSL's float conversion of the normalised value may add a
relative 1e-7). ``max_ratio`` is therefore at most 1 (the chapter's cap: a ratio of 1 already moves
a ray ``1 / (1 + ray_ratio)`` of the way to the surface in one step).

Algorithm and complexity
------------------------
A brute force compares every texel with every descending side: O(N^2) for N = H * W texels. This
module finds the same minimum, exactly, by branch and bound:

1. Sides: a 4-bit mask per texel of its descending sides (O(N)).
2. First true upper bounds ``b`` (each an actual ratio limit, so never below the answer): the 8
   neighbours; recursively, the exact cone map of the half-resolution depth (2 x 2 means), whose
   constraining texel is looked up again at full resolution (the 4 x 4 texels around it); then
   spread between texels (a texel tries the constraining texels of the texels 4 and 1 texels away
   and the neighbours of its own), as nearby cones touch the height field at nearby places. 41
   vectorised candidate evaluations per texel, O(N) each.
3. A dual-tree search over (block of source texels, block of target texels) pairs, source and
   target pyramids of 64 x 64 down to single texels: a pair is dropped when a lower bound on every
   ratio it could give (gap between the blocks / (deepest source - shallowest target texel whose
   descending sides face away from the sources), per axis) cannot beat the bound of any of its
   sources; otherwise it is split (sources and targets alternately); texel pairs that survive are
   evaluated exactly. It prunes well only with a bound close to the answer, so it tries
   ``min(b, 1.1 x the half-resolution ratio)`` first and verifies: a texel whose best surviving
   ratio is <= the bound tried is exact (every pair dropped was >= it); the others are searched
   again with 1.5 x the bound (never above ``b``, which then ends it).

Cost: O(N) for the sides, pyramids and first bounds, plus O(N * k) pairs for the search, k the
number of candidate sides near each cone's surface (where the lower bounds cannot tell them from
the answer): a few tens on real maps, growing slowly with resolution on smooth maps, O(N) in the
worst case (every side almost on every cone). Python loops run over levels and chunks of pairs
(memory stays bounded), never over texels. Measured on this 2-core machine (bench/bench_cone.py,
godot bricks and bevy cube depth maps, tiled): 256² 0.4 s, 512² 1.3 s, 1024² 6 s (peak 190 MiB
of numpy arrays), 2048² 33 s (820 MiB).
"""

import math

import numpy as np

from pipeline.asset.images import read_image, write_png

#: the largest ratio the 16-bit sqrt encoding stores (UV units per unit depth)
CONE_RATIO_MAX = 1.0

_NONE = np.float32(4.0)  # wall depth meaning "no descending side here": deeper than any texel
_PLUS_C, _MINUS_C, _PLUS_R, _MINUS_R = 1, 2, 4, 8  # side bits of descending_sides
_SOURCE_TILE = 64  # source texels per side of the search's first blocks (a power of two)
_LOCAL_RADIUS = 1  # texels: the exact neighbourhood search giving the first true upper bounds
_COARSE_MIN_SIZE = 64  # below this (min side) no half-resolution first bounds
_TRANSFER_WINDOW = (-1, 0, 1, 2)  # fine texels (per axis) tried around a half-resolution cone's touch
_PROPAGATION_STEPS = (4, 1)  # texels: jump-flooding steps spreading the first upper bounds
_PROPAGATION_DIRECTIONS = 4  # of the 8 (axes first)
_GUESS_FACTOR = 1.1  # x the half-resolution ratios: the search's first (verified) bound
_RETRY_FACTOR = 1.5  # x the bound tried, for texels whose first try failed
_CHUNK = 1 << 16  # parent pairs expanded at once (x4 children)
_SLACK = 1.0 + 1e-5  # pruning margin (float32 bounds): a pair within rounding of the threshold is kept


def _check_depth(depth):
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape[0] < 1 or depth.shape[1] < 1:
        raise ValueError(f"depth must be a 2-D (H, W) array, not shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating) and not np.issubdtype(depth.dtype, np.integer):
        raise ValueError(f"depth must be a float array, not {depth.dtype}")
    depth = depth.astype(np.float32)
    if not np.all(np.isfinite(depth)) or depth.min() < 0.0 or depth.max() > 1.0:
        raise ValueError("depth must be finite and in [0, 1] (0 = highest, 1 = deepest)")
    return depth


def descending_sides(depth, tile=True):
    """Which sides of each texel column descend (the 4-neighbour across the side is deeper).

    Parameters
    ----------
    depth : (H, W) float32
        Normalised depth, 0 = highest, 1 = deepest; row 0 is v = 1.
    tile : bool
        Neighbours across the map's border wrap (True) or are the edge texel itself (False: no side
        on the border descends).

    Returns
    -------
    sides : (H, W) uint8
        Bit mask: 1 = the +column side (towards +u), 2 = -column (-u), 4 = +row (-v),
        8 = -row (+v), set where the neighbour across that side is strictly deeper. A ray leaves
        the height field only through such a side, from this texel's column into the neighbour's.
    """
    if tile:
        neighbours = (np.roll(depth, -1, axis=1), np.roll(depth, 1, axis=1),
                      np.roll(depth, -1, axis=0), np.roll(depth, 1, axis=0))
    else:
        p = np.pad(depth, 1, mode="edge")
        neighbours = (p[1:-1, 2:], p[1:-1, :-2], p[2:, 1:-1], p[:-2, 1:-1])
    sides = np.zeros(depth.shape, dtype=np.uint8)
    for bit, nb in zip((_PLUS_C, _MINUS_C, _PLUS_R, _MINUS_R), neighbours):
        sides |= np.where(nb > depth, bit, 0).astype(np.uint8)
    return sides


class _SideDistances:
    """Exact ratio limits of source texels from the descending sides of target texels.

    Squared UV distances from a texel centre to the sides of a texel ``|dr|`` rows and ``|dc|``
    columns away come from tables (``reach`` = the largest offsets, rows and columns).
    """

    def __init__(self, width, height, reach):
        a_r = np.arange(reach[0] + 1, dtype=np.float64)
        a_c = np.arange(reach[1] + 1, dtype=np.float64)
        # a -+column side is |dc| + 1/2 columns across and max(|dr| - 1/2, 0) rows along; rows alike
        self.c_across, self.c_along = ((a_c + 0.5) / width) ** 2, (np.maximum(a_r - 0.5, 0.0) / height) ** 2
        self.r_across, self.r_along = ((a_r + 0.5) / height) ** 2, (np.maximum(a_c - 0.5, 0.0) / width) ** 2

    def ratio(self, d_src, d_tgt, sides, dr, dc):
        """Ratio limit (float64, inf where nothing constrains) on sources of depth ``d_src`` from targets
        of depth ``d_tgt`` with :func:`descending_sides` ``sides`` at offsets ``dr, dc`` (target - source).

        A side counts only when the source's centre lies on the target's side of it (+column needs
        ``dc >= 0``, -column ``dc <= 0``, +row ``dr >= 0``, -row ``dr <= 0``: a ray from the source goes
        out of the target's column through it) and only when the target is higher than the source.
        """
        dr, dc = np.asarray(dr), np.asarray(dc)
        adr, adc = np.abs(dr), np.abs(dc)
        along_c = (dc >= 0).astype(np.uint8) * _PLUS_C | (dc <= 0).astype(np.uint8) * _MINUS_C
        along_r = (dr >= 0).astype(np.uint8) * _PLUS_R | (dr <= 0).astype(np.uint8) * _MINUS_R
        dist2 = np.where(sides & along_c, np.take(self.c_across, adc) + np.take(self.c_along, adr), np.inf)
        np.minimum(dist2, np.where(sides & along_r, np.take(self.r_along, adc) + np.take(self.r_across, adr),
                                   np.inf), out=dist2)
        gap = np.asarray(d_src, dtype=np.float64) - d_tgt
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(gap > 0, np.sqrt(dist2) / gap, np.inf)


class _Bounds:
    """Per texel (flat, row-major): the smallest ratio found so far, a true upper bound on its cone
    ratio (``max_ratio`` at first), and the offset (rows, columns) of the texel that gave it
    (0, 0 while none did). ``offer_offsets`` evaluates one candidate texel per texel exactly."""

    def __init__(self, depth, sides, tile, max_ratio):
        self.h, self.w = h, w = depth.shape
        self.tile = tile
        self.depth = depth.ravel().astype(np.float64)
        self.sides = sides.ravel()
        self.rows = np.repeat(np.arange(h, dtype=np.int32), w)
        self.cols = np.tile(np.arange(w, dtype=np.int32), h)
        # offsets of up to 2 periods (farther texels cannot beat max_ratio <= 1 UV per unit depth)
        self.limit = (2 * h, 2 * w)
        k_r, k_c = np.arange(-2 * h, 3 * h), np.arange(-2 * w, 3 * w)
        if tile:
            self.row_index, self.col_index = (k_r % h * w).astype(np.int32), (k_c % w).astype(np.int32)
        else:
            self.row_index = (np.clip(k_r, 0, h - 1) * w).astype(np.int32)
            self.col_index = np.clip(k_c, 0, w - 1).astype(np.int32)
            self.row_ok, self.col_ok = (k_r >= 0) & (k_r < h), (k_c >= 0) & (k_c < w)
        self.ratio = np.full(h * w, float(max_ratio))
        self.dr = np.zeros(h * w, dtype=np.int32)
        self.dc = np.zeros(h * w, dtype=np.int32)
        self.distances = _SideDistances(w, h, self.limit)

    @property
    def found(self):
        return (self.dr != 0) | (self.dc != 0)

    def offer(self, ratio, dr, dc):
        """Keep ``ratio`` (true ratio limits from the texels at offsets dr, dc) where smaller."""
        better = ratio < self.ratio
        np.copyto(self.ratio, ratio, where=better)
        np.copyto(self.dr, dr, where=better)
        np.copyto(self.dc, dc, where=better)

    def offer_offsets(self, dr, dc):
        """Evaluate, for every texel, the texel at offset (dr, dc) (ints or flat int arrays)."""
        dr = np.clip(dr, -self.limit[0], self.limit[0]).astype(np.int32)
        dc = np.clip(dc, -self.limit[1], self.limit[1]).astype(np.int32)
        r = self.rows + dr + 2 * self.h
        c = self.cols + dc + 2 * self.w
        target = np.take(self.row_index, r) + np.take(self.col_index, c)
        ratio = self.distances.ratio(self.depth, np.take(self.depth, target), np.take(self.sides, target), dr, dc)
        if not self.tile:
            ratio[~(np.take(self.row_ok, r) & np.take(self.col_ok, c))] = np.inf
        self.offer(ratio, dr, dc)


def _reduce(a, op, levels):
    """``levels + 1`` arrays: ``a`` (sides divisible by 2**levels) and its 2 x 2 block reductions by
    the binary ufunc ``op`` (np.minimum or np.maximum)."""
    out = [a]
    for _ in range(levels):
        a = out[-1]
        out.append(op(op(a[0::2, 0::2], a[0::2, 1::2]), op(a[1::2, 0::2], a[1::2, 1::2])))
    return out


class _Search:
    """Branch-and-bound minimum over (source texel, wall) pairs; see the module docstring."""

    def __init__(self, depth, sides, tile, reach):
        self.depth = depth
        self.h, self.w = depth.shape
        self.levels = int(math.log2(_SOURCE_TILE))
        t = _SOURCE_TILE
        if tile:
            # the copies of the map within ``reach`` UV of it: a side farther from a texel than its
            # bound * depth cannot beat the bound, and reach is the largest of those
            self.pr = min(math.ceil(reach * self.h + 0.5) + 1, 2 * self.h)
            self.pc = min(math.ceil(reach * self.w + 0.5) + 1, 2 * self.w)
        else:
            self.pr = self.pc = 0
        # the target domain: the map, and for tiling its copies around it, in blocks of t x t
        th = -(-(self.h + 2 * self.pr) // t) * t
        tw = -(-(self.w + 2 * self.pc) // t) * t
        self.target_shape = (th, tw)
        self.target_cols = [tw >> l for l in range(self.levels + 1)]
        # level 0 is read from the map itself: index tables wrap the copies (tile) or point past
        # the map to a texel without descending sides (clamp)
        rows, cols = np.arange(th) - self.pr, np.arange(tw) - self.pc
        if tile:
            self.depth_flat, self.sides_flat = depth.ravel(), sides.ravel()
            self.row_of = (rows % self.h * self.w).astype(np.int32)
            self.col_of = (cols % self.w).astype(np.int32)
        else:
            self.depth_flat = np.pad(depth, ((0, 1), (0, 1)), constant_values=_NONE).ravel()
            self.sides_flat = np.pad(sides, ((0, 1), (0, 1))).ravel()
            self.row_of = (np.minimum(rows, self.h) * (self.w + 1)).astype(np.int32)
            self.col_of = np.minimum(cols, self.w).astype(np.int32)
        self.source_stride = self.w if tile else self.w + 1
        # coarser levels: per block the shallowest texel with a descending +c, -c or either side
        # (stacked), and likewise for +r, -r: a pair counts only the sides its rays can leave by
        self.target_c, self.target_r = [None], [None]
        for stacked, bits in ((self.target_c, (_PLUS_C, _MINUS_C, _PLUS_C | _MINUS_C)),
                              (self.target_r, (_PLUS_R, _MINUS_R, _PLUS_R | _MINUS_R))):
            pyramids = []
            for bit in bits:
                plane = np.full((th, tw), _NONE, dtype=np.float32)
                plane[:self.h + 2 * self.pr, :self.w + 2 * self.pc] = np.pad(
                    np.where(sides & bit, depth, _NONE), ((self.pr, self.pr), (self.pc, self.pc)), mode="wrap")
                pyramids.append(_reduce(plane, np.minimum, self.levels))
            for level in range(1, self.levels + 1):
                stacked.append(np.concatenate([p[level].ravel() for p in pyramids]))
        self._tables = {}
        self.sh, self.sw = -(-self.h // t) * t, -(-self.w // t) * t
        self.distances = _SideDistances(self.w, self.h, (th + self.sh, tw + self.sw))

    def _source_stats(self, bound, active):
        """Per level, 4 float32 arrays over its blocks: deepest d, largest g, smallest g, largest g * d."""
        d = np.full((self.sh, self.sw), -1.0, dtype=np.float32)
        g = np.ones((self.sh, self.sw), dtype=np.float32)
        d[:self.h, :self.w] = np.where(active, self.depth, -1.0)
        # float32 bounds rounded up: pruning against them stays safe
        g[:self.h, :self.w] = np.where(active, np.nextafter(bound.astype(np.float32), np.float32(np.inf)), 1.0)
        reach = np.where(d >= 0, g * d * np.float32(1 + 1e-6), -1.0).astype(np.float32)
        stats = []
        for dd, gmax, gmin, rr in zip(_reduce(d, np.maximum, self.levels), _reduce(g, np.maximum, self.levels),
                                      _reduce(g, np.minimum, self.levels), _reduce(reach, np.maximum, self.levels)):
            stats.append((dd.ravel(), gmax.ravel(), gmin.ravel(), rr.ravel()))
        return stats

    def _table(self, ls, lt, axis):
        """Lookup tables along one axis for pairs (source block at level ls, target block at lt),
        indexed by ``k = (target index << lt) - (source index << ls) + offset``: the squared UV gap
        between the source texel centres and the target block's edges (float32), and which of the
        axis's two sides rays from the source can leave a target texel by (+ side when some offset
        is >= 0, - side when some is <= 0) as a bit mask (level 0) or an offset into the stacked
        target pyramid (0: + only, 1: - only, 2: both).

        Returns
        -------
        gap2 : float32 array, which : int32 array, offset : int
        """
        key = (ls, lt, axis)
        if key not in self._tables:
            bs, bt = 1 << ls, 1 << lt
            pad, size, span = (self.pr, self.h, self.sh) if axis == 0 else (self.pc, self.w, self.sw)
            k = np.arange(-span, self.target_shape[axis] + 1, dtype=np.float64) - pad
            gap = np.maximum(np.maximum(k - (bs - 0.5), (0.5 - bt) - k), 0.0) / size
            plus, minus = k + (bt - 1) >= 0, k - (bs - 1) <= 0
            if lt == 0:
                bits = (_PLUS_C, _MINUS_C) if axis == 1 else (_PLUS_R, _MINUS_R)
                which = np.where(plus, bits[0], 0) | np.where(minus, bits[1], 0)
            else:
                blocks = (self.target_shape[0] >> lt) * (self.target_shape[1] >> lt)
                which = np.where(plus & minus, 2, np.where(plus, 0, 1)) * blocks
            self._tables[key] = ((gap * gap).astype(np.float32), which.astype(np.int32), span)
        return self._tables[key]

    def _prune(self, pairs, ls, lt, stats):
        si, sj, ti, tj = pairs
        gap_r, which_r, off_r = self._table(ls, lt, 0)
        gap_c, which_c, off_c = self._table(ls, lt, 1)
        ir = (ti << lt) - (si << ls) + off_r
        ic = (tj << lt) - (sj << ls) + off_c
        dist2 = np.take(gap_r, ir) + np.take(gap_c, ic)
        # the shallowest texel in the target block with a side the pair's rays can leave by
        if lt == 0:
            target = np.take(self.row_of, ti) + np.take(self.col_of, tj)
            exits = np.take(self.sides_flat, target) & (np.take(which_r, ir) | np.take(which_c, ic))
            m = np.where(exits != 0, np.take(self.depth_flat, target), _NONE)
        else:
            block = ti * self.target_cols[lt] + tj
            m = np.minimum(np.take(self.target_c[lt], np.take(which_c, ic) + block),
                           np.take(self.target_r[lt], np.take(which_r, ir) + block))
        source = si * (self.sw >> ls) + sj
        # largest g_s * (d_s - m) over the block's sources: what the block distance must reach
        d_max, g_max, g_min, reach = stats[ls]
        need = np.take(d_max, source) - m
        need *= np.take(g_max, source)
        if ls > 0:  # (for one texel both bounds are g * (d - m))
            np.minimum(need, np.take(reach, source) - m * np.take(g_min, source), out=need)
        keep = need > 0
        keep &= dist2 < need * need * np.float32(_SLACK)
        return pairs.take(np.flatnonzero(keep), axis=1)

    def _evaluate(self, pairs, best):
        si, sj, ti, tj = pairs
        dr, dc = ti - self.pr - si, tj - self.pc - sj
        # target texel in the map (padded targets hold copies when tiling; none survive otherwise)
        target = np.take(self.row_of, ti) + np.take(self.col_of, tj)
        source = si * self.w + sj
        ratio = self.distances.ratio(np.take(self.depth_flat, si * self.source_stride + sj).astype(np.float64),
                                     np.take(self.depth_flat, target).astype(np.float64),
                                     np.take(self.sides_flat, target), dr, dc)
        ratios, rows, cols = best
        np.minimum.at(ratios, source, ratio)
        hit = ratio <= np.take(ratios, source)  # (the minimum: a tie may keep either offset)
        rows[source[hit]] = dr[hit]
        cols[source[hit]] = dc[hit]

    def run(self, bound, active):
        """Smallest ratio per ``active`` texel over the pairs that can beat ``bound`` ((H, W): inf
        where none can), with the offsets (rows, columns) of the texels that gave it."""
        stats = self._source_stats(bound, active)
        best = (np.full(self.h * self.w, np.inf), np.zeros(self.h * self.w, np.int32),
                np.zeros(self.h * self.w, np.int32))
        top = self.levels
        tr, tc = np.divmod(np.arange(self.target_c[top].size // 3, dtype=np.int32), self.target_cols[top])
        occupied = np.zeros((self.sh, self.sw), dtype=bool)
        occupied[:self.h, :self.w] = active
        occupied = occupied.reshape(self.sh // _SOURCE_TILE, _SOURCE_TILE, self.sw // _SOURCE_TILE, -1).any(axis=(1, 3))
        tiles = np.stack(np.nonzero(occupied), axis=1).astype(np.int32)
        stack = []
        per = max(1, _CHUNK // max(1, tr.size))
        for start in range(0, len(tiles), per):
            chunk = tiles[start:start + per]
            stack.append((top, top, np.stack([np.repeat(chunk[:, 0], tr.size), np.repeat(chunk[:, 1], tr.size),
                                              np.tile(tr, len(chunk)), np.tile(tc, len(chunk))])))
        q = np.arange(4, dtype=np.int32)
        while stack:
            ls, lt, pairs = stack.pop()
            pairs = self._prune(pairs, ls, lt, stats)
            if pairs.shape[1] == 0:
                continue
            if ls == 0 and lt == 0:
                self._evaluate(pairs, best)
                continue
            split_source = ls >= lt and ls > 0
            for start in range(0, pairs.shape[1], _CHUNK):
                part = pairs[:, start:start + _CHUNK]
                n = part.shape[1]
                child = np.repeat(part, 4, axis=1)
                a = 0 if split_source else 2
                child[a:a + 2] *= 2
                child[a] += np.tile(q >> 1, n)
                child[a + 1] += np.tile(q & 1, n)
                stack.append((ls - 1, lt, child) if split_source else (ls, lt - 1, child))
        return tuple(a.reshape(self.h, self.w) for a in best)


def _half_resolution(depth, tile):
    """2 x 2 mean (odd sides padded by wrap or edge): the guess's depth map."""
    h, w = depth.shape
    mode = "wrap" if tile else "edge"
    if h % 2 or w % 2:
        depth = np.pad(depth, ((0, h % 2), (0, w % 2)), mode=mode)
    h2, w2 = depth.shape
    return depth.reshape(h2 // 2, 2, w2 // 2, 2).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def _shifted(a, sr, sc, tile, fill):
    """``a`` (H, W) seen from each texel at its neighbour (r + sr, c + sc) (wrapped, or ``fill``)."""
    if tile:
        return np.roll(a, (-sr, -sc), axis=(0, 1))
    h, w = a.shape
    out = np.full_like(a, fill)
    r0, r1 = max(0, -sr), min(h, h - sr)  # rows whose neighbour lies on the map
    c0, c1 = max(0, -sc), min(w, w - sc)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = a[r0 + sr:r1 + sr, c0 + sc:c1 + sc]
    return out


def _propagate(bounds, steps):
    """Tighten true upper bounds: offer each texel the texels that constrain its neighbours
    ``steps`` texels away (along the axes, or also diagonally: ``_PROPAGATION_DIRECTIONS``;
    neighbouring cones touch the height field at neighbouring places, and long steps first carry a
    good answer across a region in few rounds, as jump flooding does), then the 8 neighbours of its
    own constraining texel."""
    h, w = bounds.h, bounds.w
    for k in steps:
        dr0, dc0 = bounds.dr.reshape(h, w).copy(), bounds.dc.reshape(h, w).copy()
        found = bounds.found.reshape(h, w)
        directions = ((k, 0), (-k, 0), (0, k), (0, -k), (k, k), (k, -k), (-k, k), (-k, -k))
        for sr, sc in directions[:_PROPAGATION_DIRECTIONS]:
            there = _shifted(found, sr, sc, bounds.tile, False)
            dr = np.where(there, _shifted(dr0, sr, sc, bounds.tile, 0) + sr, 0)
            dc = np.where(there, _shifted(dc0, sr, sc, bounds.tile, 0) + sc, 0)
            bounds.offer_offsets(dr.ravel(), dc.ravel())
    dr0, dc0, found = bounds.dr.copy(), bounds.dc.copy(), bounds.found
    for sr, sc in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
        bounds.offer_offsets(np.where(found, dr0 + sr, 0), np.where(found, dc0 + sc, 0))


def _cone(depth, tile, max_ratio):
    """The exact relaxed cone map and its constraining texels, as a :class:`_Bounds`."""
    h, w = depth.shape
    sides = descending_sides(depth, tile)
    bounds = _Bounds(depth, sides, tile, max_ratio)
    # first true upper bounds: the nearby texels; then the texels around where the cone of the
    # half-resolution map touches, spread between neighbours (so the search below, which prunes
    # against these bounds, visits only the walls near each cone's surface)
    for dr in range(-_LOCAL_RADIUS, _LOCAL_RADIUS + 1):
        for dc in range(-_LOCAL_RADIUS, _LOCAL_RADIUS + 1):
            bounds.offer_offsets(dr, dc)
    guess = None
    if min(h, w) >= _COARSE_MIN_SIZE:
        coarse = _cone(_half_resolution(depth, tile), tile, max_ratio)
        ch, cw = coarse.h, coarse.w

        def up(a):
            return np.repeat(np.repeat(a.reshape(ch, cw), 2, 0), 2, 1)[:h, :w]

        guess = up(coarse.ratio).ravel() * _GUESS_FACTOR
        rows, cols = np.arange(h)[:, None], np.arange(w)[None, :]
        base_r = (2 * (rows // 2 + up(coarse.dr)) - rows).ravel()
        base_c = (2 * (cols // 2 + up(coarse.dc)) - cols).ravel()
        found = up(coarse.found).ravel()
        for kr in _TRANSFER_WINDOW:
            for kc in _TRANSFER_WINDOW:
                bounds.offer_offsets(np.where(found, base_r + kr, 0), np.where(found, base_c + kc, 0))
        _propagate(bounds, _PROPAGATION_STEPS)
    # the search needs a bound near the answer to prune well: where the half-resolution ratio
    # (x _GUESS_FACTOR) is below the true bound, try it first and verify: a texel whose best
    # surviving pair is <= the bound tried is exact (every pair dropped was >= it); search the
    # others again with a larger bound (never past the true upper bound, which ends it)
    search = _Search(depth, sides, tile, float((bounds.ratio * bounds.depth).max()))
    trial = bounds.ratio.copy() if guess is None else np.minimum(bounds.ratio, guess)
    active = np.ones(h * w, dtype=bool)
    while True:
        best, dr, dc = search.run(trial.reshape(h, w), active.reshape(h, w))
        bounds.offer(np.where(active, best.ravel(), np.inf), dr.ravel(), dc.ravel())
        active &= (best.ravel() > trial) & (trial < bounds.ratio)
        if not active.any():
            return bounds
        trial = np.where(active, np.minimum(bounds.ratio, _RETRY_FACTOR * trial), trial)


def relaxed_cone_map(depth, *, tile=True, max_ratio=CONE_RATIO_MAX):
    """Bake the relaxed cone map of a depth map.

    Parameters
    ----------
    depth : (H, W) float
        Normalised depth in [0, 1], white (1) = deepest (``depth.png``); row 0 is v = 1. Converted to
        float32 first.
    tile : bool
        True: the map repeats (rays leaving one side re-enter the other, walls wrap). False: the
        map is alone (clamp): only walls between texels of the map count; what lies outside
        [0, 1]^2 is not part of the height field.
    max_ratio : float
        Cap on the ratio, in (0, 1] (the sqrt encoding stores at most 1).

    Returns
    -------
    cone : (H, W) float32
        Relaxed cone ratio per texel, UV units of horizontal distance per unit of normalised depth,
        in [min(max_ratio, 0.5 / min(H, W)), max_ratio]; exact for the texel-column height field of
        the module docstring. Same row order as ``depth``.
    """
    depth = _check_depth(depth)
    if not (0.0 < float(max_ratio) <= CONE_RATIO_MAX):
        raise ValueError(f"max_ratio must be in (0, {CONE_RATIO_MAX}], not {max_ratio}")
    return _cone(depth, bool(tile), float(max_ratio)).ratio.reshape(depth.shape).astype(np.float32)


def encode_cone(cone):
    """Cone ratios -> the stored texture value ``e = sqrt(ratio)``, on the 16-bit grid.

    Parameters
    ----------
    cone : (H, W) float
        Ratios in [0, 1] (UV units per unit depth), e.g. from :func:`relaxed_cone_map`.

    Returns
    -------
    encoded : (H, W) float64
        ``floor(sqrt(ratio) * 65535) / 65535`` in [0, 1]: exactly representable in a 16-bit PNG,
        and ``decode_cone(encoded) <= ratio`` (rounded down, so a decoded cone is never wider than
        the baked one).
    """
    cone = np.asarray(cone, dtype=np.float64)
    if not np.all(np.isfinite(cone)) or cone.min(initial=0.0) < 0.0 or cone.max(initial=0.0) > CONE_RATIO_MAX:
        raise ValueError(f"cone ratios must be finite and in [0, {CONE_RATIO_MAX}]")
    k = np.floor(np.sqrt(cone) * 65535.0)
    k -= (k / 65535.0) ** 2 > cone  # (rounding in the product could have gone up)
    return k / 65535.0


def decode_cone(encoded):
    """Stored texture value (normalised [0, 1]) -> cone ratio: ``ratio = e * e`` (float64)."""
    e = np.asarray(encoded, dtype=np.float64)
    return e * e


def write_cone_png(path, cone):
    """Write ``cone`` as ``cone.png``: 16-bit grey, value ``encode_cone(cone)``, row 0 = v = 1."""
    return write_png(path, encode_cone(cone), bits=16)


def read_cone_png(path):
    """Read a ``cone.png`` back to ratios ``(H, W)`` float64 (first channel)."""
    e = read_image(path, channel=0)[:, :, 0].astype(np.float64)
    return decode_cone(np.rint(e * 65535.0) / 65535.0)
