"""The benchmark's meshes in memory and on disk: the low-poly with OBJ's separate index streams,
its OBJ reader and writer, binary PLY, any high-poly, angle-weighted smooth normals.

Shared by ``bench.cases`` (which writes the cases) and ``bench.ground_truth`` (which reads them);
it imports neither.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.geometry import normals as normals_kernel


@dataclass(frozen=True)
class LowMesh:
    """A low-poly with separate index streams, as in OBJ.

    Attributes
    ----------
    positions : (nv, 3) float64
    faces : (nf, 3) int64 — indices into ``positions``, counter-clockwise seen from outside
    uvs : (nt, 2) float64 — OpenGL origin (v up)
    uv_faces : (nf, 3) int64 — indices into ``uvs``
    normals : (nn, 3) float64 — unit smooth normals
    normal_faces : (nf, 3) int64 — indices into ``normals``
    """

    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    uv_faces: np.ndarray
    normals: np.ndarray
    normal_faces: np.ndarray

    @property
    def corner_uvs(self):
        """(nf, 3, 2) float64"""
        return self.uvs[self.uv_faces]

    @property
    def corner_positions(self):
        """(nf, 3, 3) float64"""
        return self.positions[self.faces]

    @property
    def corner_normals(self):
        """(nf, 3, 3) float64"""
        return self.normals[self.normal_faces]


def _f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def write_obj_low(path, low):
    """Write ``low`` as an OBJ with ``v``, ``vt``, ``vn`` and ``f p/t/n`` lines (1-based)."""
    lines = ["# parallax bench low-poly: v, vt (OpenGL origin), vn (smooth, unit)"]
    lines += ["v {:.9g} {:.9g} {:.9g}".format(*p) for p in np.asarray(low.positions, np.float32)]
    lines += ["vt {:.9g} {:.9g}".format(*t) for t in np.asarray(low.uvs, np.float32)]
    lines += ["vn {:.9g} {:.9g} {:.9g}".format(*n) for n in np.asarray(low.normals, np.float32)]
    corners = np.stack([low.faces, low.uv_faces, low.normal_faces], axis=-1) + 1
    lines += ["f " + " ".join("{}/{}/{}".format(*c) for c in face) for face in corners]
    Path(path).write_text("\n".join(lines) + "\n")


def read_obj_low(path):
    """Read a triangle OBJ with ``v``, ``vt`` and (optionally) ``vn`` into a :class:`LowMesh`.

    Faces without normals get angle-weighted smooth normals per position.
    """
    positions, uvs, normals, corners = [], [], [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            positions.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            uvs.append([float(x) for x in parts[1:3]])
        elif parts[0] == "vn":
            normals.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            if len(parts) != 4:
                raise ValueError(f"{path}: only triangles are supported, got {line!r}")
            face = []
            for token in parts[1:]:
                fields = (token.split("/") + ["", ""])[:3]
                face.append([int(x) - 1 if x else -1 for x in fields])
            corners.append(face)
    corners = np.asarray(corners, dtype=np.int64)
    if (corners[:, :, 1] < 0).any():
        raise ValueError(f"{path}: every face corner needs a vt index")
    positions = np.asarray(positions, dtype=np.float64)
    faces = corners[:, :, 0]
    if (corners[:, :, 2] < 0).any():
        normals = smooth_normals(positions, faces)
        normal_faces = faces
    else:
        normals = np.asarray(normals, dtype=np.float64)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        normal_faces = corners[:, :, 2]
    return LowMesh(positions, faces, np.asarray(uvs, dtype=np.float64), corners[:, :, 1], normals, normal_faces)


def write_ply(path, vertices, faces):
    """Binary little-endian PLY: float32 x, y, z; faces as uchar count + int32 indices."""
    vertices = np.ascontiguousarray(vertices, dtype="<f4")
    rows = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rows["n"] = 3
    rows["i"] = faces
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vertices.tobytes())
        fh.write(rows.tobytes())


def read_high(path):
    """Any high-poly the cases use, without merging or reordering.

    Returns
    -------
    vertices : (n, 3) float64 — the file's (float32) values
    faces : (m, 3) int64
    """
    import trimesh

    mesh = trimesh.load(str(path), process=False, force="mesh")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def smooth_normals(positions, faces):
    """Angle-weighted vertex normals, not welded (the ground truth's definition of a mesh normal).

    Parameters
    ----------
    positions : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    (n, 3) float64 — unit length (pipeline.geometry.normals.smooth_normals)
    """
    return normals_kernel.smooth_normals(positions, faces, weld=False, weighting="angle")
