"""Warnings about a bake's inputs and results, with the numbers that raised them.

Each warning is a dict ``{"code": str, "message": str, "values": {...}}``: printed on stdout
(``warning: <message>``) and listed in the manifest under ``warnings``. None stops a bake; each
says what it measured and what to try.

Codes
-----
``flat_shaded_low``
    The low-poly's file normals are its face normals at (nearly) every corner of a curved
    surface (a triangle soup with every vertex split, its smooth normals ``SMOOTH_DEGREES`` or
    more away), which bakes faceted maps. Suggests ``--low-normals smooth`` (which
    welds vertices by position before smoothing).
``bounds_mismatch``
    The high-poly's and low-poly's bounding boxes barely overlap, or differ in size: the meshes
    are in different frames (offset and scale given).
``high_miss_rate``
    More than ``MISS_RATE`` of the covered texels' rays found no high-poly surface.
``mixed_winding``
    The high-poly's faces are wound both ways (flipped patches): the facing test of hits is off.
``stray_hits``
    Hits that were not this part's surface were dropped (faces turned away) or rejected (heights
    off their neighbourhood) on more than ``STRAY_FRACTION`` of the covered texels; the counts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.geometry.normals import face_cross

if TYPE_CHECKING:
    from pipeline.bake.prepare import LowPoly

FLAT_FRACTION = 0.9  # share of faces whose corner normals are their face normal: flat shading
FLAT_DEGREES = 1.0  # a corner normal this close to the face normal counts as the face's
SMOOTH_DEGREES = 2.0  # ... and the surface is curved: the smooth normals differ by this (median)
OVERLAP_MIN = 0.5  # bounding boxes: intersection over union below this is a mismatch
SCALE_RANGE = (0.8, 1.25)  # ... or a diagonal ratio outside this
MISS_RATE = 0.05
STRAY_FRACTION = 0.001  # stray hits are reported when they touch more than this share of the texels


def flat_shading(positions: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> dict:
    """How flat-shaded a mesh's vertex normals are.

    Parameters
    ----------
    positions, normals : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    dict
        ``flat_faces``: fraction of non-degenerate faces whose three corner normals lie within
        ``FLAT_DEGREES`` of the face normal; ``split_vertices``: fraction of vertices sharing
        their position with another vertex; ``smooth_deviation_deg``: median angle between the
        normals and the welded smooth normals (0 on a plane).
    """
    from pipeline.geometry.normals import smooth_normals, weld_positions

    fn = face_cross(positions, faces)
    length = np.linalg.norm(fn, axis=1)
    good = length > 1e-20
    if not good.any():
        return {"flat_faces": 0.0, "split_vertices": 0.0}
    fn = fn[good] / length[good, None]
    vn = np.asarray(normals, np.float64)[np.asarray(faces)[good]]
    vn = vn / np.maximum(np.linalg.norm(vn, axis=2, keepdims=True), 1e-20)
    cos = np.einsum("mkj,mj->mk", vn, fn)
    flat = (cos >= np.cos(np.radians(FLAT_DEGREES))).all(axis=1)
    group = weld_positions(positions)
    counts = np.bincount(group)
    # a flat-shaded curved surface: its welded smooth normals differ from the file's (a plane's
    # face normals are its smooth normals, and it bakes the same either way)
    smooth = smooth_normals(positions, faces, weld=True)
    unit = np.asarray(normals, np.float64)
    unit = unit / np.maximum(np.linalg.norm(unit, axis=1, keepdims=True), 1e-20)
    off = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", smooth, unit), -1.0, 1.0)))
    used = np.unique(np.asarray(faces))
    return {
        "flat_faces": float(flat.mean()),
        "split_vertices": float((counts[group] > 1).mean()),
        "smooth_deviation_deg": float(np.median(off[used])) if len(used) else 0.0,
    }


def bounds_overlap(high_positions: np.ndarray, low_positions: np.ndarray) -> dict:
    """How the two meshes' axis-aligned bounding boxes relate.

    Returns
    -------
    dict
        ``iou``: intersection over union of the boxes' volumes (boxes inflated by 1 % of the
        larger diagonal, so flat meshes have volume); ``offset``: centre of the low box minus
        centre of the high box, object units (list of 3); ``offset_diagonals``: its length over
        the high box's diagonal; ``scale``: the low box's diagonal over the high box's.
    """
    hl, hh = high_positions.min(axis=0), high_positions.max(axis=0)
    ll, lh = low_positions.min(axis=0), low_positions.max(axis=0)
    d_high = float(np.linalg.norm(hh - hl))
    d_low = float(np.linalg.norm(lh - ll))
    pad = 0.01 * max(d_high, d_low, 1e-30)
    hl, hh, ll, lh = hl - pad, hh + pad, ll - pad, lh + pad
    inter = np.clip(np.minimum(hh, lh) - np.maximum(hl, ll), 0.0, None).prod()
    union = (hh - hl).prod() + (lh - ll).prod() - inter
    offset = 0.5 * (ll + lh) - 0.5 * (hl + hh)
    return {
        "iou": float(inter / union) if union > 0 else 0.0,
        "offset": [float(x) for x in offset],
        "offset_diagonals": float(np.linalg.norm(offset) / max(d_high, 1e-30)),
        "scale": float(d_low / max(d_high, 1e-30)),
    }


def input_warnings(high_positions: np.ndarray, low: LowPoly, low_source: str) -> list[dict]:
    """Warnings about the meshes, before baking.

    Parameters
    ----------
    high_positions : (n, 3) float
    low : pipeline.bake.prepare.LowPoly
    low_source : {'file', 'decimated'}
    """
    out = []
    if low.info.get("normals_source") == "file":
        flat = flat_shading(low.positions, low.normals, low.faces)
        if (
            flat["flat_faces"] >= FLAT_FRACTION
            and flat["split_vertices"] >= 0.5
            and flat["smooth_deviation_deg"] >= SMOOTH_DEGREES
        ):
            out.append(
                _warning(
                    "flat_shaded_low",
                    f"the low-poly's normals are flat: {flat['flat_faces']:.0%} of its faces carry their face "
                    f"normal at every corner ({flat['split_vertices']:.0%} of the vertices split), so the maps bake "
                    "faceted; use --low-normals smooth (welds by position, then smooths)",
                    **flat,
                )
            )
    if low_source == "file":
        box = bounds_overlap(high_positions, low.positions)
        lo, hi = SCALE_RANGE
        if box["iou"] < OVERLAP_MIN or not (lo <= box["scale"] <= hi):
            off = ", ".join(f"{x:.4g}" for x in box["offset"])
            out.append(
                _warning(
                    "bounds_mismatch",
                    f"the high-poly's and low-poly's bounding boxes barely match: overlap {box['iou']:.0%} "
                    f"(intersection over union), low centre offset by ({off}) = {box['offset_diagonals']:.2f} "
                    f"high-poly diagonals, size ratio {box['scale']:.3g}; are they in the same frame and units?",
                    **box,
                )
            )
    return out


def result_warnings(stats: dict) -> list[dict]:
    """Warnings from a bake's ``stats`` (miss rates, rejected hits)."""
    out = []
    ray_rate = stats.get("ray_miss_rate", stats.get("miss_rate", 0.0))
    if ray_rate > MISS_RATE or stats.get("miss_rate", 0.0) > MISS_RATE:
        out.append(
            _warning(
                "high_miss_rate",
                f"{ray_rate:.1%} of the covered texels' rays found no high-poly surface "
                f"({stats.get('misses', 0)} texels, {stats.get('miss_rate', 0.0):.1%}, still missing after the "
                f"closest-point fallback); check the meshes' placement or raise --front/--back "
                f"(now {stats.get('front', 0):.4g} / {stats.get('back', 0):.4g})",
                ray_miss_rate=ray_rate,
                miss_rate=stats.get("miss_rate", 0.0),
                misses=stats.get("misses", 0),
                front=stats.get("front"),
                back=stats.get("back"),
            )
        )
    if stats.get("high_winding") == "mixed":
        out.append(
            _warning(
                "mixed_winding",
                "the high-poly's faces are wound both ways (more than 5 % of the probe hits face each way): "
                "hits on faces turned away could not be told from the surface, so that test was off",
                high_winding="mixed",
            )
        )
    rejected, back = stats.get("rejected_strays", 0), stats.get("backfacing_samples", 0)
    affected = rejected + back / max(1, stats.get("samples_per_texel", 1))
    if affected > STRAY_FRACTION * stats.get("covered", 0):
        out.append(
            _warning(
                "stray_hits",
                f"hits that were not this part's surface: {back} samples met faces turned away (dropped), "
                f"{rejected} texels had heights off their neighbourhood (rejected, filled from neighbours)",
                backfacing_samples=back,
                rejected_strays=rejected,
                fallback_closest=stats.get("fallback_closest", 0),
            )
        )
    return out


def _warning(code: str, message: str, **values) -> dict:
    return {"code": code, "message": message, "values": values}
