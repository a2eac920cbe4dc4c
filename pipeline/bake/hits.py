"""Hits that belong to the surface: the post-pass of the bake over the full texel grid.

After sampling (where hits on faces turned away from the low surface are already dropped, see
``pipeline.bake.sampling``), and before padding:

1. stray hits are rejected (``pipeline.geometry.outliers.stray_hits``) and become misses;
2. with ``miss_fallback='closest'``, every miss (rays that found nothing, and rejected strays)
   takes the closest high-poly point within reach (``pipeline.bake.closest``), as xNormal does;
3. the rejection runs again, over the fallback's answers too.

Texels still missing are filled from their nearest accepted neighbour by the padding. Every
step reads the full grid and decides each texel from it alone, so tile sizes and thread counts
never show in the output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.geometry import maps
from pipeline.geometry.outliers import stray_hits

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly
    from pipeline.bake.sampling import TexelGrid

FALLBACK_REACH = 2.0  # the closest point counts within this x the longest ray distance


@dataclass(frozen=True)
class HitStats:
    """Counts of the post-pass (texels), for the manifest's ``stats``."""

    rejected_strays: int
    fallback_closest: int
    fallback_refused: int
    stray_info: dict

    def to_dict(self) -> dict:
        return {
            "rejected_strays": self.rejected_strays,
            "fallback_closest": self.fallback_closest,
            "fallback_refused": self.fallback_refused,
            "stray_test": self.stray_info,
        }


def accept_hits(
    grid: TexelGrid,
    low: LowPoly,
    high_positions: np.ndarray | None,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    reach: float,
    reject: bool,
    fallback: str,
    normal_y: str,
    cage: np.ndarray | None = None,
) -> HitStats:
    """Reject stray hits and answer misses with the closest point, in place on ``grid``.

    Parameters
    ----------
    grid : pipeline.bake.sampling.TexelGrid
        Full-size, unpadded; ``height``, ``normal``, ``hit`` are updated.
    low : pipeline.bake.prepare.LowPoly
    high_positions : (n, 3) float or None
        None: no fallback (not available).
    high_faces : (m, 3) int
    high_normals : (n, 3) float
    reach : float
        Longest ray distance of the bake (object units); the fallback reaches ``FALLBACK_REACH``
        x as far.
    reject : bool
        Run the stray-hit rejection.
    fallback : {'closest', 'none'}
    normal_y : {'gl', 'dx'}
    cage : (n_low, 3) float, optional
        Cage positions per low-poly vertex: the reach grows to the largest cage offset.
    """
    from pipeline.asset.images import quantize

    rejected = np.zeros(grid.hit.shape, dtype=bool)
    info = {}
    if reject:
        first, info = stray_hits(grid.height, grid.hit)
        grid.hit &= ~first
        rejected |= first
    n_fallback = n_far = 0
    miss = grid.covered & ~grid.hit
    if fallback == "closest" and high_positions is not None and miss.any():
        from pipeline.bake.closest import closest_fallback, texel_surface

        if cage is not None:
            reach = max(reach, float(np.linalg.norm(cage - low.positions, axis=1).max()))
        rows, cols = np.nonzero(miss)
        p, n, t, w = texel_surface(low, grid.face[rows, cols], rows, cols, grid.height.shape)
        h, hn, ok = closest_fallback(p, n, high_positions, high_faces, high_normals, FALLBACK_REACH * reach)
        tn = maps.world_to_tangent_planar(hn.T, t.T, n.T, w.astype(np.float64))
        tn = maps.fold_to_hemisphere(tn)[0]
        rows, cols = rows[ok], cols[ok]
        grid.height[rows, cols] = h[ok].astype(np.float32)
        grid.normal[rows, cols] = quantize(maps.encode_normals(tn[:, ok].T.astype(np.float32), normal_y), 16)
        grid.hit[rows, cols] = True
        rejected[rows, cols] = False
        n_fallback, n_far = int(np.count_nonzero(ok)), int(np.count_nonzero(~ok))
        if reject:
            second, info = stray_hits(grid.height, grid.hit)
            grid.hit &= ~second
            rejected |= second
            n_fallback -= int(np.count_nonzero(second[rows, cols]))
    return HitStats(int(np.count_nonzero(rejected)), n_fallback, n_far, info)
