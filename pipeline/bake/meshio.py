"""Load and validate meshes (IO backends: our own readers for plain triangle OBJ and binary PLY,
trimesh for everything else, pymeshlab for PLY triangle strips).

A loaded mesh is a :class:`Mesh` of plain arrays. UVs are in our in-memory convention (OpenGL,
v up; trimesh converts glTF's top-left origin on load).

The own readers exist for speed (importing trimesh alone takes longer than reading a
million-face PLY) and take only files whose meaning is unambiguous: OBJ with ``v``/``vt``/``vn``
and triangle ``f`` lines of one index layout (comments, ``s`` and at most one ``o``/``g`` line
before the faces allowed), binary little-endian PLY with float ``x y z`` vertices and triangle
faces. Anything else goes to trimesh. They give what trimesh gives (same faces in the same order,
same corner positions, UVs and normals); only the numbering of OBJ vertices split by their
``vt``/``vn`` indices may differ (ours: sorted by ``(v, vt, vn)``).
"""

import hashlib
import os
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from pipeline.errors import UserError

SUPPORTED = (".obj", ".ply", ".stl", ".off", ".gltf", ".glb")


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh of plain arrays.

    Attributes
    ----------
    positions : (n, 3) float64
        Object units.
    faces : (m, 3) int64
        Counter-clockwise triangles (outward normals).
    normals : (n, 3) float64 or None
        Vertex normals from the file (unit length), or None.
    uvs : (n, 2) float64 or None
        TEXCOORD_0, OpenGL origin (v up), or None.
    path : str or None
    sha256 : str or None
        Of the file's bytes.
    info : dict
        Counts and what was repaired (quads triangulated, degenerate faces dropped).
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: Optional[np.ndarray] = None
    uvs: Optional[np.ndarray] = None
    path: Optional[str] = None
    sha256: Optional[str] = None
    info: dict = field(default_factory=dict)

    @property
    def triangles(self):
        """(m, 3, 3) float64 corner positions."""
        return self.positions[self.faces]

    def summary(self):
        return {"path": self.path, "sha256": self.sha256, "vertices": int(len(self.positions)),
                "faces": int(len(self.faces)), "has_normals": self.normals is not None,
                "has_uvs": self.uvs is not None, **self.info}


def file_sha256(path):
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _trimesh():
    import trimesh

    return trimesh


def _load_trimesh(path):
    trimesh = _trimesh()

    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise UserError(f"cannot read mesh ({type(exc).__name__}: {exc})", path) from exc
    if isinstance(loaded, trimesh.Scene):
        if not loaded.geometry:
            raise UserError("the scene holds no geometry (empty mesh)", path)
        meshes = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        if not meshes:
            raise UserError("the scene holds no triangle meshes", path)
        loaded = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    return loaded


def _load_ply_strips(path):
    """PLY files whose faces are a ``tristrips`` element: trimesh reads only the points."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(path)
    except Exception as exc:
        raise UserError(f"cannot read PLY ({exc})", path) from exc
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def _read_obj(path):
    """Plain triangle OBJ -> (positions, faces, normals, uvs), or None when trimesh must read it."""
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    if "\\" in text:  # line continuations
        return None
    lines = text.split("\n")
    v, vt, vn, fl = [], [], [], []
    groups = 0
    for line in lines:
        head = line[:3]
        if head[:2] == "v ":
            v.append(line[2:])
        elif head == "vt ":
            vt.append(line[3:])
        elif head == "vn ":
            vn.append(line[3:])
        elif head[:2] == "f ":
            fl.append(line[2:])
        else:
            key = line.split(None, 1)
            if not key or key[0].startswith("#") or key[0] == "s":
                continue
            if key[0] in ("o", "g") and not fl and groups == 0:
                groups += 1
                continue
            return None
    if not v or not fl:
        return None

    def table(rows, width):
        cols = len(rows[0].split())
        values = np.fromstring(" ".join(rows), sep=" ", dtype=np.float64)
        if cols < width or values.size != len(rows) * cols:
            raise ValueError
        return values.reshape(len(rows), cols)[:, :width]

    try:
        positions = table(v, 3)
        uv_table = table(vt, 2) if vt else None
        normal_table = table(vn, 3) if vn else None
    except ValueError:
        return None
    sample = fl[0].split()
    if len(sample) != 3:
        return None
    per_ref = len(sample[0].replace("//", "/").split("/"))
    slashes = sample[0].count("/")
    layout = {(1, 0): "v", (2, 1): "v/t", (2, 2): "v//n", (3, 2): "v/t/n"}.get((per_ref, slashes))
    joined = " ".join(fl)
    m = len(fl)
    if layout is None or joined.count("/") != 3 * m * slashes or ("//" in joined) != (layout == "v//n"):
        return None
    idx = np.fromstring(joined.replace("/", " "), sep=" ", dtype=np.int64)
    if idx.size != 3 * m * per_ref or idx.min() < 1:
        return None
    idx = (idx - 1).reshape(m, 3, per_ref)
    refs = {"v": idx[:, :, 0]}
    if layout in ("v/t", "v/t/n"):
        refs["t"] = idx[:, :, 1]
    if layout in ("v//n", "v/t/n"):
        refs["n"] = idx[:, :, -1]
    tables = {"v": positions, "t": uv_table, "n": normal_table}
    for key, ref in refs.items():
        if tables[key] is None or ref.max() >= len(tables[key]):
            return None
    if len(refs) == 1:
        used = np.zeros(len(positions), dtype=bool)
        used[refs["v"]] = True
        new_index = np.cumsum(used) - 1
        return positions[used], new_index[refs["v"]], None, None
    # a vertex per distinct (v, vt, vn) corner, numbered in (v, vt, vn) order
    keys = [refs[k].reshape(-1) for k in ("v", "t", "n") if k in refs]
    sizes = [len(tables[k]) for k in ("v", "t", "n") if k in refs]
    if float(np.prod(sizes, dtype=np.float64)) < 2.0 ** 62:
        combined = np.zeros(3 * m, dtype=np.int64)
        for key, size in zip(keys, sizes):
            combined = combined * size + key
        _, first, inverse = np.unique(combined, return_index=True, return_inverse=True)
        corners = np.stack(keys, axis=1)[first]
    else:
        corners, inverse = np.unique(np.stack(keys, axis=1), axis=0, return_inverse=True)
    faces = inverse.reshape(m, 3)
    names = [k for k in ("v", "t", "n") if k in refs]
    pick = dict(zip(names, corners.T))
    return (positions[pick["v"]], faces, normal_table[pick["n"]] if "n" in pick else None,
            uv_table[pick["t"]] if "t" in pick else None)


_PLY_FLOAT = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
_PLY_COUNT = {"uchar": "u1", "uint8": "u1"}
_PLY_INDEX = {"int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4"}


def _read_ply(path):
    """Binary little-endian PLY of x y z vertices and triangles -> (positions, faces), or None."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
            end = head.find(b"end_header\n")
            if not head.startswith(b"ply\n") or end < 0:
                return None
            lines = head[:end].decode("ascii").split("\n")[1:]
            offset = end + len(b"end_header\n")
            elements = []
            for line in lines:
                parts = line.split()
                if not parts or parts[0] in ("comment", "obj_info"):
                    continue
                if parts[0] == "format":
                    if parts[1:] != ["binary_little_endian", "1.0"]:
                        return None
                elif parts[0] == "element":
                    elements.append((parts[1], int(parts[2]), []))
                elif parts[0] == "property" and elements:
                    elements[-1][2].append(parts[1:])
                else:
                    return None
            if [e[0] for e in elements] != ["vertex", "face"]:
                return None
            (_, nv, vprops), (_, nf, fprops) = elements
            if [p[-1] for p in vprops] != ["x", "y", "z"] or len({p[0] for p in vprops}) != 1 \
                    or vprops[0][0] not in _PLY_FLOAT:
                return None
            if len(fprops) != 1 or fprops[0][0] != "list" or fprops[0][-1] not in ("vertex_indices", "vertex_index") \
                    or fprops[0][1] not in _PLY_COUNT or fprops[0][2] not in _PLY_INDEX:
                return None
            vdt = np.dtype(_PLY_FLOAT[vprops[0][0]])
            fdt = np.dtype([("n", _PLY_COUNT[fprops[0][1]]), ("i", _PLY_INDEX[fprops[0][2]], (3,))])
            f.seek(offset)
            data = f.read()
    except (OSError, UnicodeDecodeError, ValueError, IndexError):
        return None
    vbytes = nv * 3 * vdt.itemsize
    if len(data) != vbytes + nf * fdt.itemsize:
        return None
    positions = np.frombuffer(data, dtype=vdt, count=3 * nv).reshape(nv, 3).astype(np.float64)
    rec = np.frombuffer(data, dtype=fdt, count=nf, offset=vbytes)
    if nf and (rec["n"] != 3).any():
        return None
    return positions, rec["i"].astype(np.int64)


def load_mesh(path, *, role="mesh"):
    """Load a mesh file into a validated :class:`Mesh`.

    Scenes (glTF/GLB) are flattened with their node transforms; quads and polygons are
    triangulated; degenerate (zero-area) faces are dropped and counted in ``info``.

    Parameters
    ----------
    path : str or os.PathLike
        OBJ, PLY (ASCII/binary, including ``tristrips``), STL, OFF, glTF or GLB.
    role : str
        Used in messages ('high-poly', 'low-poly', 'cage').

    Raises
    ------
    UserError
        Missing/unreadable file, unsupported format, empty mesh, NaN/Inf vertices,
        only degenerate faces.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise UserError(f"{role} file not found", path)
    if not os.path.isfile(path) or not os.access(path, os.R_OK):
        raise UserError(f"{role} file is not a readable file", path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED:
        raise UserError(f"unsupported {role} format {ext or '(no extension)'!r}: use one of "
                        + ", ".join(SUPPORTED), path)
    if os.path.getsize(path) == 0:
        raise UserError(f"{role} file is empty", path)

    normals = uvs = None
    fast = _read_obj(path) if ext == ".obj" else _read_ply(path) if ext == ".ply" else None
    if fast is not None and ext == ".ply":
        positions, faces = fast
    elif fast is not None:
        positions, faces, normals, uvs = fast
    elif isinstance(loaded := _load_trimesh(path), _trimesh().Trimesh) and len(loaded.faces):
        positions = np.asarray(loaded.vertices, dtype=np.float64)
        faces = np.asarray(loaded.faces, dtype=np.int64)
        if "vertex_normals" in loaded._cache.cache:  # supplied by the file, not computed
            normals = np.asarray(loaded.vertex_normals, dtype=np.float64)
        uv = getattr(loaded.visual, "uv", None)
        if uv is not None and len(uv) == len(positions):
            uvs = np.asarray(uv, dtype=np.float64)
    elif ext == ".ply":
        positions, faces = _load_ply_strips(path)
    else:
        positions = np.zeros((0, 3))
        faces = np.zeros((0, 3), dtype=np.int64)

    if len(positions) == 0 or len(faces) == 0:
        raise UserError(f"{role} is empty: {len(positions)} vertices, {len(faces)} faces", path)
    if not np.isfinite(positions).all():
        bad = int((~np.isfinite(positions)).any(axis=1).sum())
        raise UserError(f"{role} has {bad} vertices with NaN or Inf coordinates", path)
    if faces.min() < 0 or faces.max() >= len(positions):
        raise UserError(f"{role} has faces that index missing vertices", path)
    if uvs is not None and not np.isfinite(uvs).all():
        uvs = None
    if normals is not None:
        length = np.linalg.norm(normals, axis=1)
        if not np.isfinite(normals).all() or (length < 1e-8).any():
            normals = None
        else:
            normals = normals / length[:, None]

    area2 = np.linalg.norm(face_cross(positions, faces), axis=1)
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    good = area2 > (1e-12 * scale * scale)
    if not good.any():
        raise UserError(f"{role} has only degenerate (zero-area) faces ({len(faces)} faces)", path)
    info = {"degenerate_faces_dropped": int((~good).sum())}
    faces = faces[good]
    return Mesh(positions=positions, faces=faces, normals=normals, uvs=uvs, path=path,
                sha256=file_sha256(path), info=info)


def face_cross(positions, faces):
    """``(p1 - p0) x (p2 - p0)`` per face: (m, 3) float64, length twice the area, along the
    counter-clockwise normal. Same values as ``numpy.cross``, several times faster on big meshes."""
    positions = np.asarray(positions, dtype=np.float64)
    p0 = positions[faces[:, 0]]
    e1 = positions[faces[:, 1]] - p0
    e2 = positions[faces[:, 2]] - p0
    out = np.empty_like(e1)
    out[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    out[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    out[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return out


def weld_positions(positions, decimals=6):
    """Group vertices with equal positions (rounded relative to the bounding box).

    Parameters
    ----------
    positions : (n, 3) float

    Returns
    -------
    group : (n,) int64
        Index of each vertex's group, 0 .. k-1, numbered in lexicographic (x, y, z) order of
        the rounded positions.
    """
    positions = np.asarray(positions, dtype=np.float64)
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    unit = (positions - positions.min(axis=0)) / scale  # in [0, 1]
    step = 10.0 ** decimals
    if decimals <= 6:
        # rounding to `decimals` digits = rounding unit * 10**decimals to an integer (numpy.round
        # does exactly that): pack the three integers (< 2**21 each) into one sortable key
        q = np.rint(unit * step).astype(np.int64)
        key = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
        _, group = np.unique(key, return_inverse=True)
    else:
        _, group = np.unique(np.round(unit, decimals), axis=0, return_inverse=True)
    return group.reshape(-1).astype(np.int64)


def smooth_normals(positions, faces, weld=True):
    """Area-weighted smooth vertex normals, shared across UV seams.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    weld : bool
        Average over vertices at the same position (so UV-split copies get one normal and rays
        do not jump across seams).

    Returns
    -------
    normals : (n, 3) float64, unit length
    """
    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces)
    fn = face_cross(positions, faces)  # length = 2 * area
    group = weld_positions(positions) if weld else np.arange(len(positions))
    k = int(group.max()) + 1
    # every face's normal added to its three corners' groups, corner 0 of all faces first
    corner_group = group[faces.T.reshape(-1)]
    acc = np.stack([np.bincount(corner_group, weights=np.tile(fn[:, j], 3), minlength=k) for j in range(3)], axis=1)
    normals = acc[group]
    length = np.linalg.norm(normals, axis=1)
    fallback = length < 1e-20
    normals[fallback] = (0.0, 0.0, 1.0)
    length[fallback] = 1.0
    return normals / length[:, None]
