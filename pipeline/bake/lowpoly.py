"""Low-poly generation backends: quadric edge-collapse decimation by pymeshlab (the default) or by
fast-simplification (Fast-Quadric-Mesh-Simplification: 1.9 s instead of 25 s for 1.3M faces to
3000; its mean Hausdorff distance to the high-poly as small as pymeshlab's or smaller, its largest
up to 1.6x larger on sharp bumps: bench/bench_decimate.py, docs/PERFORMANCE.md).
"""

import numpy as np

from pipeline.errors import UserError

DECIMATORS = ("pymeshlab", "fast")


def decimate(
    positions: np.ndarray, faces: np.ndarray, target_faces: int, decimator: str = "pymeshlab"
) -> tuple[np.ndarray, np.ndarray]:
    """Decimate a triangle mesh to about ``target_faces`` faces.

    Both backends weld exactly coincident vertices first (so seams of split vertices are not
    kept as borders), keep open borders, and drop vertices no face uses.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    target_faces : int
    decimator : {'pymeshlab', 'fast'}
        'pymeshlab': quadric edge collapse with boundary and normal preservation (no face flips)
        and optimal vertex placement (about 20 us per input face). 'fast':
        ``fast_simplification.simplify`` with the border preserved (about 1.5 us per input face).

    Returns
    -------
    positions : (n', 3) float64
    faces : (m', 3) int64
    """
    if decimator == "fast":
        out_p, out_f = _fast(positions, faces, target_faces)
    elif decimator == "pymeshlab":
        out_p, out_f = _pymeshlab(positions, faces, target_faces)
    else:
        raise UserError(f"decimator must be one of {', '.join(DECIMATORS)}, not {decimator!r}")
    if len(out_f) == 0:
        raise UserError(f"decimation to {target_faces} faces left an empty mesh")
    return out_p, out_f


def _pymeshlab(positions, faces, target_faces):
    try:
        import pymeshlab
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("pymeshlab is not installed: pip install pymeshlab") from exc
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.asarray(positions, dtype=np.float64), face_matrix=np.asarray(faces, dtype=np.int32)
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
            qualitythr=0.3,
            autoclean=True,
        )
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _fast(positions, faces, target_faces):
    try:
        import fast_simplification
    except ImportError as exc:
        raise UserError("--decimator fast needs fast-simplification: pip install fast-simplification") from exc
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    positions, faces = _weld_exact(positions, faces)
    if len(faces) > target_faces:
        positions, faces = fast_simplification.simplify(
            positions, faces.astype(np.int32), target_count=int(target_faces), preserve_border=True
        )
    faces = np.asarray(faces, dtype=np.int64)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    used = np.zeros(len(positions), dtype=bool)
    used[faces] = True
    renumber = np.cumsum(used) - 1
    return np.asarray(positions, dtype=np.float64)[used], renumber[faces]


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
