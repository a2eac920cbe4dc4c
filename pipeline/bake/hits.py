"""Hits that belong to the surface: the post-pass of the bake over the full texel grid.

After sampling (where hits on faces turned away from the low surface are already dropped, see
``pipeline.bake.sampling``), and before padding:

1. hits that skim the low surface are rejected (:func:`skimming_hits`, on the texels that set
   the depth range), then stray hits by the pattern of the heights
   (``pipeline.geometry.outliers.stray_hits``); both become misses;
2. with ``miss_fallback='closest'``, every miss (rays that found nothing, and rejected hits)
   takes the closest high-poly point within reach (``pipeline.bake.closest``), as xNormal does;
3. the pattern test runs again, over the fallback's answers too.

Texels still missing are filled from their nearest accepted neighbour by the padding. Every
step reads the full grid and decides each texel from it alone, so tile sizes and thread counts
never show in the output. Heights closer than :func:`height_noise` are one height (float32
rounding of the samples' positions): the tests' robust range is at least that.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.geometry import maps
from pipeline.geometry.outliers import robust_range, stray_hits

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly
    from pipeline.bake.sampling import TexelGrid

FALLBACK_REACH = 2.0  # the closest point counts within this x the longest ray distance
CLEARANCE = 0.25  # a hit lies at least this x its ray's length from the low surface (cos 75.5°)
TAIL_ROUNDS = 8  # at most this many rounds of the clearance test on the depth range's tails
NOISE_ULPS = 16  # heights below this many float32 ulps of the largest coordinate are rounding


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


def height_noise(*positions: np.ndarray) -> float:
    """The bake's height resolution: ``NOISE_ULPS`` float32 ulps of the largest coordinate.

    Samples' positions, ray directions and distances are float32, so a height this small is
    rounding, not relief: a low-poly equal to its high-poly bakes heights of 1-6 ulps (suzanne,
    p99.9 of ``|h|`` 3.2e-6 with coordinates up to 5, an ulp there 4.8e-7).

    Parameters
    ----------
    positions : (n, 3) float
        The meshes' vertices, object units.

    Returns
    -------
    float
        Object units.
    """
    largest = max((float(np.abs(p).max()) for p in positions if len(p)), default=0.0)
    return NOISE_ULPS * float(np.finfo(np.float32).eps) * largest


def skimming_hits(
    height: np.ndarray,
    valid: np.ndarray,
    face: np.ndarray,
    low: LowPoly,
    noise: float = 0.0,
    cage: np.ndarray | None = None,
    clearance: float = CLEARANCE,
) -> tuple[np.ndarray, dict, tuple[float, float] | None]:
    """Hits that lie closer to the low surface than ``clearance`` x their ray's length.

    A texel's hit ``X`` (its low-surface point ``P`` plus the ray to its height, length ``t``)
    should lie above or below its own texel: about ``t`` from the low surface, exactly ``t`` for a
    flat low face and a ray along its normal (a spike on a plane). A hit is rejected when it lies
    nearer than ``clearance t`` to the low surface, or to its own face's plane on the side the ray
    set out to (or behind that plane):

    * a ray leaving within 14.5° of its face's plane (``cos a < 0.25``): the interpolated normals
      of a folded low face (a decimated spout's rim, up to 137° from its face) send it along the
      surface, and ``X`` lies above the face further along. Smooth normals at sharp edges stay
      below 75.5° (45-70° on fandisk, 54.7° at a cube's corner);
    * a ray that met another part of the low surface or ran along it: ``X`` lies on or next to a
      part whose own texels bake that high-poly (on a low-poly equal to its high-poly, a ray that
      misses its own face meets the model elsewhere: ``|X - low| = 0``).

    The test costs a distance query on the low-poly per texel (``closest.SurfaceNear``), so it runs
    where the depth range is set: on the hit texels beyond the robust range (p0.1 .. p99.9), in rounds, each over the
    texels newly beyond the range of those still accepted, until a round rejects nothing (at most
    ``TAIL_ROUNDS``). Heights within ``noise`` of zero are not tested (their ray is rounding).

    Parameters
    ----------
    height : (H, W) float32
        Object units along the low-poly normal (projected onto it for a cage).
    valid : (H, W) bool
        Texels that hit.
    face : (H, W) int
        Low-poly face under each texel (-1 where none).
    low : pipeline.bake.prepare.LowPoly
    noise : float
        Object units (:func:`height_noise`).
    cage : (n_low, 3) float, optional
        Cage positions per low-poly vertex: rays run from the low surface towards the cage.
    clearance : float
        The fraction of a ray's length its hit keeps from the low surface.

    Returns
    -------
    rejected : (H, W) bool
        A subset of ``valid``.
    info : dict
        ``tested`` (texels), ``rounds``, ``rejected``.
    settled : (lo, hi) or None
        :func:`~pipeline.geometry.outliers.robust_range` of the hits left, when the last round
        changed nothing (None after ``TAIL_ROUNDS`` rounds that all rejected some).
    """
    from pipeline.bake.closest import SurfaceNear, texel_barycentrics, texel_surface

    H, W = height.shape
    alive = np.array(valid, dtype=bool)  # full-size masks: no per-texel index arrays (16384²)
    tested = np.zeros((H, W), dtype=bool)
    surface = None
    rounds = 0
    settled = None  # the robust range of the accepted hits, once no round changes them
    while rounds < TAIL_ROUNDS:
        lo, hi = robust_range(height, alive)
        tail = (height < lo) | (height > hi)
        tail &= alive
        tail &= ~tested
        rows, cols = np.nonzero(tail)
        h = height[rows, cols].astype(np.float64)
        loud = np.abs(h) > noise
        rows, cols, h = rows[loud], cols[loud], h[loud]
        if len(rows) == 0:
            settled = (lo, hi)
            break
        rounds += 1
        tested[rows, cols] = True
        f = face[rows, cols]
        p, n, _, _ = texel_surface(low, f, rows, cols, (H, W))
        d = n
        if cage is not None:
            towards = np.einsum("kc,kcj->kj", texel_barycentrics(low, f, rows, cols, (H, W)), cage[low.faces[f]]) - p
            span = np.linalg.norm(towards, axis=1, keepdims=True)
            d = np.where(span > 1e-12, towards / np.maximum(span, 1e-30), n)
        cos_a = np.einsum("kj,kj->k", d, n)
        ray = np.where(np.abs(cos_a) > 1e-6, h / np.where(np.abs(cos_a) > 1e-6, cos_a, 1.0), h)
        length = np.abs(ray)
        x = p + ray[:, None] * d
        if surface is None:
            surface = SurfaceNear(low.positions, low.faces)
        keep = clearance * length
        tri = low.positions[low.faces[f]]
        plane = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        plane /= np.maximum(np.linalg.norm(plane, axis=1, keepdims=True), 1e-30)
        # the side of its own face the ray set out to, and how far from the face's plane
        off_plane = np.sign(h) * np.einsum("kj,kj->k", x - p, plane)
        bad = off_plane < keep
        bad[~bad] = surface.within(x[~bad], keep[~bad])
        if not bad.any():
            settled = (lo, hi)
            break
        alive[rows[bad], cols[bad]] = False
    rejected = valid & ~alive
    info = {"tested": int(np.count_nonzero(tested)), "rounds": rounds, "rejected": int(np.count_nonzero(rejected))}
    return rejected, info, settled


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

    noise = height_noise(low.positions, *([] if high_positions is None else [high_positions]))
    rejected = np.zeros(grid.hit.shape, dtype=bool)
    info = {}
    skim = {"tested": 0, "rounds": 0, "rejected": 0}
    if reject:
        skimming, skim, settled = skimming_hits(grid.height, grid.hit, grid.face, low, noise, cage)
        grid.hit &= ~skimming
        first, info = stray_hits(grid.height, grid.hit, noise=noise, robust=settled)
        grid.hit &= ~first
        rejected |= skimming | first
    n_fallback = n_far = 0
    miss = grid.covered & ~grid.hit
    if fallback == "closest" and high_positions is not None and miss.any():
        from pipeline.bake.closest import closest_fallback, texel_surface

        if cage is not None:
            reach = max(reach, float(np.linalg.norm(cage - low.positions, axis=1).max()))
        rows, cols = np.nonzero(miss)
        p, n, t, w = texel_surface(low, grid.face[rows, cols], rows, cols, grid.height.shape)
        h, hn, ok = closest_fallback(
            p, n, high_positions, high_faces, high_normals, FALLBACK_REACH * reach, on_surface=noise
        )
        tn = maps.world_to_tangent_planar(hn.T, t.T, n.T, w.astype(np.float64))
        tn = maps.fold_to_hemisphere(tn)[0]
        rows, cols = rows[ok], cols[ok]
        grid.height[rows, cols] = h[ok].astype(np.float32)
        grid.normal[rows, cols] = quantize(maps.encode_normals(tn[:, ok].T.astype(np.float32), normal_y), 16)
        grid.hit[rows, cols] = True
        rejected[rows, cols] = False
        n_fallback, n_far = int(np.count_nonzero(ok)), int(np.count_nonzero(~ok))
        if reject:
            second, info = stray_hits(grid.height, grid.hit, noise=noise)
            grid.hit &= ~second
            rejected |= second
            n_fallback -= int(np.count_nonzero(second[rows, cols]))
    if reject:
        info = {**info, "skimming": skim, "noise": noise}
    return HitStats(int(np.count_nonzero(rejected)), n_fallback, n_far, info)
