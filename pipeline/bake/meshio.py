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

import os
from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional

import numpy as np

from pipeline.asset.files import file_sha256
from pipeline.errors import UserError
from pipeline.geometry.normals import face_cross

# file_sha256 lives in pipeline.asset.files; re-exported for callers of the old place
__all__ = ["SUPPORTED", "Mesh", "file_sha256", "load_mesh"]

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

    @cached_property
    def face_cross(self) -> np.ndarray:
        """(m, 3) float64 ``(p1 - p0) x (p2 - p0)`` per face (length twice the area), computed once.

        Callers must not modify it in place (it is shared)."""
        return face_cross(self.positions, self.faces)

    @property
    def triangles(self) -> np.ndarray:
        """(m, 3, 3) float64 corner positions."""
        return self.positions[self.faces]

    def summary(self) -> dict:
        return {
            "path": self.path,
            "sha256": self.sha256,
            "vertices": int(len(self.positions)),
            "faces": int(len(self.faces)),
            "has_normals": self.normals is not None,
            "has_uvs": self.uvs is not None,
            **self.info,
        }


def _trimesh():
    import trimesh

    return trimesh


def _load_trimesh(path, role="mesh"):
    trimesh = _trimesh()

    try:
        loaded = trimesh.load(path, process=False)
    except MemoryError:
        raise UserError(f"{role} is too large to read into memory ({os.path.getsize(path)} bytes)", path) from None
    except IndexError as exc:  # a face naming a vertex the file lacks
        raise UserError(
            f"{role} has a face that references a vertex the file does not have ({exc}); re-export the mesh", path
        ) from exc
    except Exception as exc:  # trimesh raises many types for bad files
        text = str(exc).strip() or "no details"
        if "bad_alloc" in text:
            raise UserError(
                f"{role} declares more data than fits in memory: the file is damaged or its header is wrong", path
            ) from exc
        raise UserError(
            f"cannot read {role}: the file is malformed ({type(exc).__name__}: {text[:200]}); "
            "re-export it or convert it to PLY or GLB",
            path,
        ) from exc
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
        text = str(exc)
        if "bad_alloc" in text:
            raise UserError(
                "the PLY declares more data than fits in memory: the file is damaged or its header is wrong", path
            ) from exc
        raise UserError(f"cannot read PLY ({text[:200]})", path) from exc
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
    try:
        idx = np.fromstring(joined.replace("/", " "), sep=" ", dtype=np.int64)
    except ValueError:  # text that is not an index (numpy 2.4 raises where it used to warn)
        return None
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
    if float(np.prod(sizes, dtype=np.float64)) < 2.0**62:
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
    return (
        positions[pick["v"]],
        faces,
        normal_table[pick["n"]] if "n" in pick else None,
        uv_table[pick["t"]] if "t" in pick else None,
    )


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
            if (
                [p[-1] for p in vprops] != ["x", "y", "z"]
                or len({p[0] for p in vprops}) != 1
                or vprops[0][0] not in _PLY_FLOAT
            ):
                return None
            if (
                len(fprops) != 1
                or fprops[0][0] != "list"
                or fprops[0][-1] not in ("vertex_indices", "vertex_index")
                or fprops[0][1] not in _PLY_COUNT
                or fprops[0][2] not in _PLY_INDEX
            ):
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


def load_mesh(path: str | os.PathLike, *, role: str = "mesh") -> Mesh:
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
        raise UserError(
            f"unsupported {role} format {ext or '(no extension)'!r}: use one of " + ", ".join(SUPPORTED), path
        )
    if os.path.getsize(path) == 0:
        raise UserError(f"{role} file is empty", path)

    try:
        positions, faces, normals, uvs = _read_any(path, ext, role)
    except MemoryError:
        raise UserError(f"{role} is too large to read into memory ({os.path.getsize(path)} bytes)", path) from None
    return _validated(positions, faces, normals, uvs, path, role)


def _read_any(path, ext, role):
    """(positions, faces, normals, uvs) from whichever reader fits the file."""
    from pipeline.bake.meshfiles import check_mesh_file, diagnose_obj

    check_mesh_file(path, ext, role)
    if ext in (".glb", ".gltf"):
        return _read_gltf(path, role)
    normals = uvs = None
    fast = _read_obj(path) if ext == ".obj" else _read_ply(path) if ext == ".ply" else None
    if fast is None and ext == ".obj":
        diagnose_obj(path, role)
    if fast is not None and ext == ".ply":
        positions, faces = fast
    elif fast is not None:
        positions, faces, normals, uvs = fast
    elif isinstance(loaded := _load_trimesh(path, role), _trimesh().Trimesh) and len(loaded.faces):
        positions = np.asarray(loaded.vertices, dtype=np.float64)
        faces = np.asarray(loaded.faces, dtype=np.int64)
        if "vertex_normals" in loaded._cache.cache:  # supplied by the file, not computed
            normals = np.asarray(loaded.vertex_normals, dtype=np.float64)
        uv = getattr(loaded.visual, "uv", None)
        if uv is not None and len(uv) == len(positions):
            uvs = np.asarray(uv, dtype=np.float64)
    elif ext == ".ply":
        positions, faces = _load_ply_strips(path)
    else:  # points or lines only: keep the vertex count for the message
        positions = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        faces = np.zeros((0, 3), dtype=np.int64)
    return positions, faces, normals, uvs


def _read_gltf(path, role):
    """glTF / GLB through our own parser (index- and size-checked, URIs confined to the file's folder)."""
    from pipeline.asset.gltf import read_glb

    prims = read_glb(path)
    if not prims:
        raise UserError(f"{role} glTF holds no triangle primitives (empty mesh)", path)
    offsets = np.cumsum([0] + [len(p.positions) for p in prims])
    positions = np.concatenate([np.asarray(p.positions, np.float64) for p in prims])
    faces = np.concatenate([np.asarray(p.faces, np.int64) + o for p, o in zip(prims, offsets)])
    normals = uvs = None
    if all(p.normals is not None for p in prims):
        normals = np.concatenate([np.asarray(p.normals, np.float64) for p in prims])
    if all(p.uvs is not None for p in prims):
        uvs = np.concatenate([np.asarray(p.uvs, np.float64) for p in prims])
    return positions, faces, normals, uvs


def _validated(positions, faces, normals, uvs, path, role):
    """The loaded arrays checked and cleaned into a :class:`Mesh`."""
    from pipeline.bake.meshfiles import MAX_COORDINATE

    if len(positions) == 0 or len(faces) == 0:
        hint = ": the file may be truncated, or hold only points or lines" if len(positions) else ""
        raise UserError(f"{role} is empty: {len(positions)} vertices, {len(faces)} faces{hint}", path)
    if not np.isfinite(positions).all():
        bad = np.flatnonzero(~np.isfinite(positions).all(axis=1))
        raise UserError(
            f"{role} has {len(bad)} vertices with NaN or Inf coordinates (the first: vertex {bad[0] + 1})", path
        )
    # whole-array tests first, the per-row ones only to name the culprit (reductions along a row
    # of 3 cost several times a flat pass on a million-face mesh)
    if max(-float(positions.min()), float(positions.max())) > MAX_COORDINATE:
        big = np.abs(positions).max(axis=1) > MAX_COORDINATE
        first = int(np.flatnonzero(big)[0])
        raise UserError(
            f"{role} vertex {first + 1} has a coordinate beyond +-{MAX_COORDINATE:g} "
            f"({np.abs(positions[first]).max():g}): scale the mesh to sensible units",
            path,
        )
    if faces.min() < 0 or faces.max() >= len(positions):
        bad = int(np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(positions)).any(axis=1))[0])
        raise UserError(
            f"{role} face {bad + 1} references vertex {int(faces[bad].max()) + 1} but the mesh has "
            f"{len(positions)} vertices",
            path,
        )
    if uvs is not None and not np.isfinite(uvs).all():
        uvs = None
    if normals is not None:
        length = np.linalg.norm(normals, axis=1)
        if not np.isfinite(normals).all() or (length < 1e-8).any():
            normals = None
        else:
            normals = normals / length[:, None]

    cross = face_cross(positions, faces)
    # np.linalg.norm(cross, axis=1), summed in its order ((x² + y²) + z²), without the row reduction
    area2 = np.sqrt(cross[:, 0] * cross[:, 0] + cross[:, 1] * cross[:, 1] + cross[:, 2] * cross[:, 2])
    scale = float(np.ptp(positions, axis=0).max()) or 1.0
    good = area2 > (1e-12 * scale * scale)
    if not good.any():
        raise UserError(f"{role} has only degenerate (zero-area) faces ({len(faces)} faces)", path)
    info = {"degenerate_faces_dropped": int((~good).sum())}
    if not good.all():
        faces, cross = faces[good], cross[good]
    mesh = Mesh(
        positions=positions, faces=faces, normals=normals, uvs=uvs, path=path, sha256=file_sha256(path), info=info
    )
    mesh.__dict__["face_cross"] = cross  # computed here anyway: the cached property's value
    return mesh
