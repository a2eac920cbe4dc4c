"""Low-poly generation backend: pymeshlab's quadric edge-collapse decimation."""

import numpy as np

from pipeline.errors import UserError


def decimate(positions, faces, target_faces):
    """Decimate a triangle mesh to about ``target_faces`` faces.

    Quadric edge collapse with boundary and normal preservation (no face flips), optimal
    vertex placement, then unreferenced vertices removed.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    target_faces : int

    Returns
    -------
    positions : (n', 3) float64
    faces : (m', 3) int64
    """
    try:
        import pymeshlab
    except ImportError as exc:  # pragma: no cover - required dependency
        raise UserError("pymeshlab is not installed: pip install pymeshlab") from exc
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(positions, dtype=np.float64),
                               face_matrix=np.asarray(faces, dtype=np.int32)))
    ms.meshing_remove_duplicate_vertices()
    if len(faces) > target_faces:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(target_faces), preserveboundary=True, boundaryweight=1.0,
            preservenormal=True, preservetopology=True, optimalplacement=True,
            planarquadric=True, qualitythr=0.3, autoclean=True)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    out_p = m.vertex_matrix().astype(np.float64)
    out_f = m.face_matrix().astype(np.int64)
    if len(out_f) == 0:
        raise UserError(f"decimation to {target_faces} faces left an empty mesh")
    return out_p, out_f
