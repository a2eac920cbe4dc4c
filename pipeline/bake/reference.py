"""The high-poly stored inside the asset (``bake --reference``): ``reference.glb``.

``parallax compare`` draws the high-poly as the reference the baked maps approximate; with the
reference inside the asset it needs no ``--high``. Meshes above the face budget are decimated
(quadric edge collapse, pymeshlab): at the default 200k faces the GLB is 4.8 MB (positions and
normals, 24 bytes a vertex, 100k vertices; 12 bytes a face), measured on igea (269k faces,
decimated in 1.6 s; docs/BAKING.md).
"""

import os

import numpy as np

from pipeline.asset.files import file_sha256

REFERENCE_FILE = "reference.glb"


def write_reference(folder: str, positions: np.ndarray, faces: np.ndarray, max_faces: int) -> dict:
    """Write the high-poly (decimated to ``max_faces`` when above) as ``folder/reference.glb``.

    Parameters
    ----------
    folder : str
        The staged asset folder.
    positions : (n, 3) float
        High-poly vertices, object units.
    faces : (m, 3) int
    max_faces : int
        Face budget.

    Returns
    -------
    dict
        The manifest's ``files.reference`` entry: path, sha256, bytes, format, vertices, faces,
        ``source_faces`` (the high-poly's), ``decimated``.
    """
    from pipeline.asset.gltf import write_glb
    from pipeline.geometry.normals import smooth_normals

    decimated = len(faces) > max_faces
    if decimated:
        from pipeline.bake.lowpoly import decimate

        pos, fac = decimate(positions, faces, max_faces)
    else:
        pos, fac = np.asarray(positions, np.float64), np.asarray(faces, np.int64)
    path = os.path.join(folder, REFERENCE_FILE)
    write_glb(path, pos, smooth_normals(pos, fac), None, None, fac, name="reference")
    return {
        "path": REFERENCE_FILE,
        "sha256": file_sha256(path),
        "bytes": os.path.getsize(path),
        "format": "glb",
        "vertices": int(len(pos)),
        "faces": int(len(fac)),
        "source_faces": int(len(faces)),
        "decimated": bool(decimated),
    }
