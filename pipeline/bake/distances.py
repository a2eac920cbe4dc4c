"""Default ray distances of a bake and the high-poly's winding, measured from the meshes."""

from typing import TYPE_CHECKING

import numpy as np

from pipeline.bake.rays import RayScene
from pipeline.geometry import maps
from pipeline.geometry.normals import face_cross
from pipeline.geometry.raster import rasterize

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly

GAP_RATIO = 2.0  # a jump by this factor between sorted probe distances ends the surface's own
FRONT_MARGIN = 1.5  # front = this x the largest outward distance below the first jump
BACK_MARGIN = 1.5  # back = this x the 95th percentile of inward distances
MIXED_WINDING = 0.05  # more than this share of nearest probe hits facing each way: mixed winding


def default_distances(
    scene: RayScene, high_positions: np.ndarray, low: "LowPoly", probe: int = 128, high_faces: np.ndarray | None = None
) -> tuple[float, float]:
    """Default ray distances (front, back) in object units, measured from the meshes.

    See :func:`probe_distances` (this is its first two results).
    """
    front, back, _ = probe_distances(scene, high_positions, low, probe, high_faces)
    return front, back


def probe_distances(
    scene: RayScene,
    high_positions: np.ndarray,
    low: "LowPoly",
    probe: int = 128,
    high_faces: np.ndarray | None = None,
    face_normals: np.ndarray | None = None,
) -> tuple[float, float, float]:
    """Default ray distances (front, back) and the high-poly's orientation, from probe rays.

    Probe points: the low-poly's vertices and its surface rasterised at ``probe``² texels. From
    each, the nearest high-poly hit along +N and -N, searched up to the high-poly's bounding-box
    diagonal. A hit counts only if its face turns the way the low surface does (an outward ray
    leaving the solid, an inward one entering it; with ``high_faces`` given): a face turned away
    is another part of the model seen through a gap.

    ``front``: the outward distances sorted, from the 95th percentile up, are cut at the first
    jump by ``GAP_RATIO`` (what lies beyond is a few probes seeing something else, not the
    surface's own relief: those maxima set the range 7-30 x too large on real scans); front is
    ``FRONT_MARGIN`` x the largest distance below the cut (relief rising above a low-poly is rare
    in area but must be reached: bump peaks). ``back``: ``BACK_MARGIN`` x the 95th percentile
    of the inward distances (the percentile ignores probes that see through a thin part). Each is
    at least 0.5 % of the diagonal.

    Parameters
    ----------
    scene : RayScene
        The high-poly.
    high_positions : (n, 3) float
        The high-poly's vertices, object units.
    low : pipeline.bake.prepare.LowPoly
        The prepared low-poly (positions, normals, uvs, faces).
    probe : int
        Side of the probe raster, texels.
    high_faces : (m, 3) int, optional
        The high-poly's triangles (for the facing test and the orientation).
    face_normals : (m, 3) float, optional
        Their normals (any length), when the caller has them already.

    Returns
    -------
    front, back : float
        Object units along the low-poly normal, outwards / inwards.
    orientation : float
        +1 when most nearest hits face the way the low surface does (counter-clockwise outward
        high-poly), -1 when most face against it (a high-poly wound inside out), 0 when more than
        ``MIXED_WINDING`` of them face each way (faces wound both ways: the facing test is off).
    """
    diag = float(np.linalg.norm(high_positions.max(axis=0) - high_positions.min(axis=0)))
    _, face, bary = rasterize(low.uvs[low.faces], probe, probe)
    pts = np.concatenate([low.positions, maps.interpolate(low.positions, low.faces, face, bary)])
    nrm = maps.normalize(np.concatenate([low.normals, maps.interpolate(low.normals, low.faces, face, bary)]))
    ta, fa, _ = scene.intersect(pts, nrm, diag)
    tb, fb, _ = scene.intersect(pts, -nrm, diag)
    orientation = 1.0
    if high_faces is not None or face_normals is not None:
        fn = face_normals if face_normals is not None else face_cross(high_positions, high_faces)
        near_a = np.isfinite(ta) & (ta <= tb)
        near_b = np.isfinite(tb) & ~near_a
        facing = np.concatenate(
            [np.einsum("ij,ij->i", fn[fa[near_a]], nrm[near_a]), np.einsum("ij,ij->i", fn[fb[near_b]], nrm[near_b])]
        )
        against = np.count_nonzero(facing < 0) / max(1, len(facing))
        if against > 0.5:
            orientation = -1.0
        if min(against, 1.0 - against) > MIXED_WINDING:
            orientation = 0.0  # faces wound both ways (a scan's flipped patches): no facing test
        for t, f in ((ta, fa), (tb, fb)):
            got = np.flatnonzero(np.isfinite(t))
            if orientation:
                away = orientation * np.einsum("ij,ij->i", fn[f[got]], nrm[got]) <= 0
                t[got[away]] = np.inf
    out = ta <= tb
    near = np.minimum(ta, tb)
    hit = np.isfinite(near)
    floor = 0.005 * diag
    sel_out, sel_in = near[hit & out], near[hit & ~out]
    front = max(floor, FRONT_MARGIN * surface_extent(sel_out)) if len(sel_out) else floor
    back = max(floor, BACK_MARGIN * float(np.percentile(sel_in, 95))) if len(sel_in) else floor
    if not hit.any():
        front = back = 0.05 * diag
    return front, back, orientation


def surface_extent(distances: np.ndarray, start: float = 95.0, gap: float = GAP_RATIO) -> float:
    """The largest of ``distances`` below the first jump by ``gap`` above the ``start`` percentile.

    A jump is a sorted distance more than ``gap`` x its predecessor, or x the ``start``
    percentile where that is larger (steps between values near zero are noise, not jumps).

    Parameters
    ----------
    distances : (k,) float
        Probe distances, object units, >= 0, k >= 1.

    Returns
    -------
    float
        A distance of the sample: the maximum when the sorted tail rises without a jump.
    """
    d = np.sort(np.asarray(distances, dtype=np.float64))
    i0 = min(len(d) - 1, int(np.floor(len(d) * start / 100.0)))
    tail = d[i0:]
    base = max(float(tail[0]), 1e-9 * max(float(d[-1]), 1e-30))
    jump = np.flatnonzero(tail[1:] > gap * np.maximum(tail[:-1], base))
    return float(tail[jump[0]] if len(jump) else tail[-1])
