"""Low-poly generation backends: quadric edge-collapse decimation by pymeshlab, by
fast-simplification (Fast-Quadric-Mesh-Simplification), or by both in turn (``hybrid``).

``hybrid`` runs fast-simplification down to an intermediate count (``INTERMEDIATE_RATIO`` times the
target) and pymeshlab's collapse, with its boundary, normal and topology preservation, from there to
the target: 1.3M faces to 3000 in about 2 s instead of 25 s, with Hausdorff distances to the
high-poly as small as pymeshlab's alone or smaller on every benchmark case. ``auto`` (the bake's
default) picks ``hybrid`` above ``HYBRID_MIN_FACES`` input faces and pymeshlab below, where it is
fast already. Measurements: bench/bench_decimate.py, docs/PERFORMANCE.md (section Decimation).
"""

from typing import Optional

import numpy as np

from pipeline.errors import UserError

DECIMATORS = ("auto", "hybrid", "pymeshlab", "fast")
# pymeshlab costs about 18 us per input face: 1.8 s here; above it the hybrid pays.
HYBRID_MIN_FACES = 100_000
# The hybrid's intermediate face count per target face. Hausdorff distances match or beat
# pymeshlab's from 3 up on the million-face sphere and igea (2 lets fast-simplification's error
# show); the slivers fast-simplification leaves fall with it (1.8 % of the faces at 2, 0.03 % at 8
# on the sphere), and pymeshlab's time grows with it (about 10 us per intermediate face).
INTERMEDIATE_RATIO = 8
# pymeshlab's own default, passed explicitly: its filter parameters persist between calls in one
# process, so every call names each value it relies on.
PLANAR_WEIGHT = 0.001


def resolve_decimator(decimator: str, n_faces: int, target_faces: int) -> tuple[str, Optional[int]]:
    """The backend a decimator name stands for on a mesh, and the hybrid's intermediate face count.

    Parameters
    ----------
    decimator : {'auto', 'hybrid', 'pymeshlab', 'fast'}
        'auto' resolves to 'hybrid' when ``n_faces`` exceeds both ``HYBRID_MIN_FACES`` and the
        intermediate count, else to 'pymeshlab'; the others resolve to themselves.
    n_faces : int
        Input face count.
    target_faces : int

    Returns
    -------
    decimator : {'hybrid', 'pymeshlab', 'fast'}
    intermediate_faces : int or None
        ``INTERMEDIATE_RATIO * target_faces`` for 'hybrid', else None.
    """
    if decimator not in DECIMATORS:
        raise UserError(f"decimator must be one of {', '.join(DECIMATORS)}, not {decimator!r}")
    intermediate = INTERMEDIATE_RATIO * int(target_faces)
    if decimator == "auto":
        decimator = "hybrid" if n_faces > max(HYBRID_MIN_FACES, intermediate) else "pymeshlab"
    return decimator, (intermediate if decimator == "hybrid" else None)


def decimate(
    positions: np.ndarray,
    faces: np.ndarray,
    target_faces: int,
    decimator: str = "pymeshlab",
    intermediate_faces: Optional[int] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Decimate a triangle mesh to about ``target_faces`` faces.

    Every backend welds exactly coincident vertices first (so seams of split vertices are not
    kept as borders), keeps open borders, and drops vertices no face uses.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    target_faces : int
    decimator : {'auto', 'hybrid', 'pymeshlab', 'fast'}
        'pymeshlab': quadric edge collapse with boundary and normal preservation (no face flips),
        topology kept, and optimal vertex placement (about 18 us per input face). 'fast':
        ``fast_simplification.simplify`` with the border preserved (about 1.5 us per input face),
        faces it folds onto each other removed. 'hybrid': 'fast' to ``intermediate_faces``, then
        'pymeshlab' to the target. 'auto': see ``resolve_decimator``.
    intermediate_faces : int or None
        The hybrid's intermediate count; None = ``INTERMEDIATE_RATIO * target_faces``. At or above
        the welded input's count the hybrid is pymeshlab alone.

    Returns
    -------
    positions : (n', 3) float64
    faces : (m', 3) int64
    """
    decimator, default_intermediate = resolve_decimator(decimator, len(faces), target_faces)
    if decimator == "fast":
        out_p, out_f = _fast(positions, faces, target_faces)
    elif decimator == "pymeshlab":
        out_p, out_f = _pymeshlab(positions, faces, target_faces)
    else:
        intermediate = default_intermediate if intermediate_faces is None else int(intermediate_faces)
        if intermediate < target_faces:
            raise UserError(f"intermediate face count {intermediate} is below the target {target_faces}")
        mid_p, mid_f = _fast(positions, faces, intermediate)
        out_p, out_f = _pymeshlab(mid_p, mid_f, target_faces)
    if len(out_f) == 0:
        raise UserError(f"decimation to {target_faces} faces left an empty mesh")
    return out_p, out_f


def _pymeshlab(positions, faces, target_faces, planar_weight=PLANAR_WEIGHT, vertex_weights=None):
    """pymeshlab's quadric edge collapse with the bake's options.

    ``planar_weight``: the weight of the planar quadrics that keep triangles well shaped in flat
    regions (larger: rounder triangles, a looser fit). ``vertex_weights`` : (n,) float >= 1,
    optional: per input vertex, a factor on the cost of collapsing edges at it (pymeshlab's
    quality weighting); None collapses by the quadric error alone. Only bench/bench_range.py
    changes either.
    """
    try:
        import pymeshlab
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("pymeshlab is not installed: pip install pymeshlab") from exc
    ms = pymeshlab.MeshSet()
    extra = {} if vertex_weights is None else {"v_scalar_array": np.asarray(vertex_weights, dtype=np.float64)}
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.asarray(positions, dtype=np.float64),
            face_matrix=np.asarray(faces, dtype=np.int32),
            **extra,
        )
    )
    ms.meshing_remove_duplicate_vertices()
    if len(faces) > target_faces:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(target_faces),
            preserveboundary=True,
            boundaryweight=1.0,
            preservenormal=True,
            preservetopology=True,
            optimalplacement=True,
            planarquadric=True,
            planarweight=float(planar_weight),
            qualitythr=0.3,
            qualityweight=vertex_weights is not None,
            autoclean=True,
        )
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _fast(positions, faces, target_faces):
    try:
        import fast_simplification
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("fast-simplification is not installed: pip install fast-simplification") from exc
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    positions, faces = _weld_exact(positions, faces)
    if len(faces) > target_faces:
        positions, faces = fast_simplification.simplify(
            positions, faces.astype(np.int32), target_count=int(target_faces), preserve_border=True
        )
        faces = _drop_fins(np.asarray(faces, dtype=np.int64))
    faces = np.asarray(faces, dtype=np.int64)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    used = np.zeros(len(positions), dtype=bool)
    used[faces] = True
    renumber = np.cumsum(used) - 1
    return np.asarray(positions, dtype=np.float64)[used], renumber[faces]


def _drop_fins(faces):
    """Faces on the same three vertices reduced to their net winding: one face or none.

    fast-simplification now and then collapses a pocket into two faces on one vertex triple wound
    opposite ways (a fin: its edges then have three or four faces, a non-manifold mesh); both go,
    which leaves the surface around them closed. Exact repeats keep one copy.
    """
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    if (counts == 1).all():
        return faces
    # +1 for a cyclic rotation of the ascending triple (one winding), -1 for the other.
    a, b, c = faces.T
    parity = -np.sign(b - a) * np.sign(c - b) * np.sign(a - c)
    net = np.bincount(inverse, weights=parity)
    kept = np.flatnonzero(parity == np.sign(net[inverse]))
    _, first = np.unique(inverse[kept], return_index=True)
    return faces[np.sort(kept[first])]


def _weld_exact(positions, faces):
    """Merge vertices with identical coordinates (what pymeshlab's remove_duplicate_vertices does)."""
    order = np.lexsort(positions.T[::-1])
    sorted_p = positions[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (sorted_p[1:] != sorted_p[:-1]).any(axis=1)
    if new.all():
        return positions, faces
    group = np.empty(len(order), dtype=np.int64)
    group[order] = np.cumsum(new) - 1
    return sorted_p[new], group[faces]
