"""Per-vertex tangent frames with MikkTSpace's conventions, vectorised numpy.

After Morten S. Mikkelsen, "Simulation of Wrinkled Surfaces Revisited" (MSc thesis, 2008) and
his reference implementation ``mikktspace.c`` (the default used by Blender, glTF, Unity, Unreal).

What is reproduced (with ``genTangSpaceDefault``'s 180-degree angular threshold):

* per triangle, the UV derivative dP/du gives the tangent direction and the sign of the UV
  triangle's signed area gives the handedness w (w = -1 where the UVs are mirrored);
* at each vertex, the corners of the triangles around it are grouped: two corners are in one group
  when their triangles share an edge through the vertex and have the same sign; each group becomes
  one output vertex (so a vertex shared by a mirrored and an unmirrored half is split in two);
* a group's tangent is the sum of its triangles' dP/du directions, each projected onto the plane of
  the vertex normal (Gram-Schmidt) and normalised, weighted by the triangle's corner angle measured
  between the two edges projected onto that plane; the sum is normalised.

Conventions (``docs/CONVENTIONS.md``): UVs with v up (OpenGL); unit T orthogonal to unit N;
w = +-1; bitangent B = w * cross(N, T) points along +v.

Deviations from ``mikktspace.c``, all on inputs it treats as special cases:

* input vertices are taken as already welded: distinct indices are distinct vertices even where
  position, normal and uv coincide (mikktspace welds those first);
* corners across a non-manifold or inconsistently wound edge are grouped too;
* triangles with (near) zero UV area contribute no direction and take, at each corner, the sign
  present at that vertex (see ``_corner_signs``); a vertex left with no direction gets a fallback
  tangent: the coordinate axis least aligned with N, Gram-Schmidt against N (never NaN).
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pipeline.geometry.components import connected_components

# relative threshold on |2 * signed UV area| against the squared UV edge lengths
UV_DEGENERATE_RTOL = 1e-12


@dataclass(frozen=True)
class TangentMesh:
    """A triangle mesh with per-vertex tangent frames.

    Attributes
    ----------
    positions : (n', 3) float
        Object-space positions (dtype of the input).
    normals : (n', 3) float
        The input normals (not renormalised), dtype of the input.
    uvs : (n', 2) float
        Texture coordinates, OpenGL convention (v up), dtype of the input.
    tangents : (n', 4) float32
        xyz unit tangent orthogonal to the unit normal, w = +1 or -1; B = w * cross(N, T).
    faces : (m, 3) int64
        Triangles indexing the output vertices, same order and winding as the input.
    source_index : (n',) int64
        Input vertex each output vertex came from. The first n output vertices are the input
        vertices in order (``source_index[:n] == arange(n)``); split-off copies follow.
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    source_index: np.ndarray


class FaceTangents(NamedTuple):
    """Per-triangle UV derivatives (unpacks as ``dpdu, dpdv, sign``).

    Attributes
    ----------
    dpdu, dpdv : (m, 3) float64
        dP/du and dP/dv of the affine map from UV to object space over each triangle, object units
        per UV unit (unnormalised; their lengths are the texel-to-object scale per UV unit).
        Zero where the UV triangle is degenerate.
    sign : (m,) float64
        +1 where the UV triangle is counter-clockwise (seen with v up), -1 where it is mirrored,
        0 where its area is (near) zero.
    """

    dpdu: np.ndarray
    dpdv: np.ndarray
    sign: np.ndarray


def face_tangents(positions: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> FaceTangents:
    """UV derivatives dP/du, dP/dv and UV orientation of every triangle.

    Parameters
    ----------
    positions : (n, 3) float
        Object-space vertex positions.
    uvs : (n, 2) float
        Texture coordinates, v up.
    faces : (m, 3) int
        Triangle vertex indices.

    Returns
    -------
    FaceTangents
        ``dpdu, dpdv : (m, 3) float64``, ``sign : (m,) float64`` in {-1, 0, +1}.
    """
    positions, uvs, faces = _check_arrays(positions, uvs, faces)
    return _face_tangents(positions.astype(np.float64), uvs.astype(np.float64), faces)


def bitangents(normals: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Bitangents B = w * cross(N, T), the convention of ``docs/CONVENTIONS.md``.

    Parameters
    ----------
    normals : (n, 3) float
        Normals N, used as given (not renormalised).
    tangents : (n, 4) float
        Tangents: xyz = T, column 3 = w (+-1).

    Returns
    -------
    (n, 3) float
        B; unit when N and T are unit and orthogonal. Points along +v.
    """
    normals = np.asarray(normals)
    tangents = np.asarray(tangents)
    if normals.ndim != 2 or normals.shape[1] != 3 or tangents.shape != (len(normals), 4):
        raise ValueError(f"normals must be (n, 3) and tangents (n, 4), not {normals.shape} and {tangents.shape}")
    return tangents[:, 3:4] * np.cross(normals, tangents[:, :3])


def generate_tangents(positions: np.ndarray, normals: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> TangentMesh:
    """MikkTSpace per-vertex tangent frames, splitting vertices where the tangent sign conflicts.

    Parameters
    ----------
    positions : (n, 3) float
        Object-space vertex positions.
    normals : (n, 3) float
        Vertex normals (need not be unit; zero or non-finite ones are replaced, for the frame only,
        by the area-weighted face normal).
    uvs : (n, 2) float
        Texture coordinates, OpenGL convention (v up). Vertices are assumed unique per
        (position, normal, uv): UV seams are already split.
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside.

    Returns
    -------
    TangentMesh
        Tangent frames on the input vertices plus one copy for each extra group of corners at a
        vertex (see the module docstring); ``source_index`` maps back to the input.
    """
    positions, uvs, faces = _check_arrays(positions, uvs, faces)
    normals = np.asarray(normals)
    if normals.shape != positions.shape:
        raise ValueError(f"normals must be {positions.shape} like positions, not {normals.shape}")
    if not np.issubdtype(normals.dtype, np.floating):
        normals = normals.astype(np.float64)
    n_verts, n_faces = len(positions), len(faces)
    p64 = positions.astype(np.float64)
    unit_n = _frame_normals(p64, normals.astype(np.float64), faces)
    ft = _face_tangents(p64, uvs.astype(np.float64), faces)

    # --- corners: corner c = 3 * face + k sits at vertex faces.flat[c] -------------------------
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(n_faces), 3)
    corner_next = faces[:, [1, 2, 0]].reshape(-1)
    corner_prev = faces[:, [2, 0, 1]].reshape(-1)
    corner_sign = _corner_signs(ft.sign[corner_face], corner_vertex, n_verts)

    # --- groups: corners at one vertex, of one sign, connected through shared edges --------------
    # Each corner is linked to a node per (vertex, other end, sign) of its two edges through the
    # vertex; corners meeting at a node share an edge, so components of this graph are the groups.
    positive = corner_sign > 0
    edge_keys = np.concatenate(
        [
            (corner_vertex * n_verts + corner_next) * 2 + positive,
            (corner_vertex * n_verts + corner_prev) * 2 + positive,
        ]
    )
    _, edge_node = np.unique(edge_keys, return_inverse=True)
    n_corners = 3 * n_faces
    n_nodes = n_corners + int(edge_node.max(initial=-1)) + 1
    rows = np.tile(np.arange(n_corners), 2)
    component = connected_components(n_nodes, rows, n_corners + edge_node)
    _, group_first, group = np.unique(component[:n_corners], return_index=True, return_inverse=True)
    n_groups = len(group_first)

    # --- output vertices: a vertex's group holding its lowest corner keeps the vertex index ------
    group_vertex = corner_vertex[group_first]
    order = np.lexsort((group_first, group_vertex))
    primary = np.ones(n_groups, bool)
    primary[order[1:]] = group_vertex[order[1:]] != group_vertex[order[:-1]]
    group_out = np.empty(n_groups, np.int64)
    group_out[primary] = group_vertex[primary]
    extra = order[~primary[order]]
    group_out[extra] = n_verts + np.arange(len(extra))
    source_index = np.concatenate([np.arange(n_verts), group_vertex[extra]])

    # --- angle-weighted sum of projected face tangent directions per group ----------------------
    n_c = unit_n[corner_vertex]
    face_dir = _normalized(ft.dpdu)[corner_face]
    t_c = _normalized(_reject(face_dir, n_c))
    e_next = _normalized(_reject(p64[corner_next] - p64[corner_vertex], n_c))
    e_prev = _normalized(_reject(p64[corner_prev] - p64[corner_vertex], n_c))
    cos_angle = np.clip(np.einsum("ij,ij->i", e_next, e_prev), -1.0, 1.0)
    weight = np.arccos(cos_angle)
    # a zero-length projected edge has no angle: arccos(0) would wrongly give it 90 degrees
    has_edges = (np.einsum("ij,ij->i", e_next, e_next) > 0) & (np.einsum("ij,ij->i", e_prev, e_prev) > 0)
    weight = np.where(has_edges & (ft.sign[corner_face] != 0), weight, 0.0)
    out_of_corner = group_out[group]
    n_out = len(source_index)
    tangent_sum = np.stack([np.bincount(out_of_corner, weight * t_c[:, i], minlength=n_out) for i in range(3)], axis=1)

    # --- Gram-Schmidt against the vertex normal, unit length, fallback where nothing is left ----
    n_out_normals = unit_n[source_index]
    tangent = _reject(tangent_sum, n_out_normals)
    length = np.linalg.norm(tangent, axis=1)
    bad = ~(length > 1e-12)
    tangent[bad] = _fallback_tangents(n_out_normals[bad])
    tangent[~bad] /= length[~bad, None]
    w = np.ones(n_out)
    w[out_of_corner] = np.where(corner_sign > 0, 1.0, -1.0)

    tangents = np.concatenate([tangent, w[:, None]], axis=1).astype(np.float32)
    out_faces = out_of_corner.reshape(n_faces, 3)
    return TangentMesh(
        positions=positions[source_index],
        normals=normals[source_index],
        uvs=uvs[source_index],
        tangents=tangents,
        faces=out_faces,
        source_index=source_index,
    )


# --- helpers --------------------------------------------------------------------------------------


def _check_arrays(positions, uvs, faces):
    positions = np.asarray(positions)
    uvs = np.asarray(uvs)
    faces = np.asarray(faces)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must be (n, 3), not {positions.shape}")
    if uvs.shape != (len(positions), 2):
        raise ValueError(f"uvs must be ({len(positions)}, 2) like positions, not {uvs.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (m, 3), not {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be integers, not {faces.dtype}")
    if not np.issubdtype(positions.dtype, np.floating):
        positions = positions.astype(np.float64)
    if not np.issubdtype(uvs.dtype, np.floating):
        uvs = uvs.astype(np.float64)
    faces = faces.astype(np.int64)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(positions)):
        raise ValueError(f"face indices must be in 0 .. {len(positions) - 1}, found {faces.min()} .. {faces.max()}")
    return positions, uvs, faces


def _face_tangents(positions, uvs, faces):
    p0, p1, p2 = (positions[faces[:, k]] for k in range(3))
    t0, t1, t2 = (uvs[faces[:, k]] for k in range(3))
    d1, d2 = p1 - p0, p2 - p0
    t21, t31 = t1 - t0, t2 - t0
    area2 = t21[:, 0] * t31[:, 1] - t21[:, 1] * t31[:, 0]
    scale2 = np.einsum("ij,ij->i", t21, t21) + np.einsum("ij,ij->i", t31, t31)
    ok = np.abs(area2) > UV_DEGENERATE_RTOL * scale2
    ok &= np.isfinite(area2) & np.isfinite(d1).all(axis=1) & np.isfinite(d2).all(axis=1)
    inv = np.where(ok, 1.0 / np.where(ok, area2, 1.0), 0.0)[:, None]
    # solve [d1 d2] = [dpdu dpdv] @ [[t21], [t31]] for the two derivative vectors
    dpdu = (t31[:, 1:2] * d1 - t21[:, 1:2] * d2) * inv
    dpdv = (t21[:, 0:1] * d2 - t31[:, 0:1] * d1) * inv
    sign = np.where(ok, np.sign(area2), 0.0)
    return FaceTangents(dpdu, dpdv, sign)


def _corner_signs(face_sign, corner_vertex, n_verts):
    """Corner signs; the corners of UV-degenerate triangles (sign 0) take a sign from around them.

    A degenerate corner takes the one sign its vertex has from other triangles (+1 when it has
    both); at a vertex touched only by degenerate triangles, the sign its triangles' other vertices
    favour (+1 on a tie), as mikktspace lets a degenerate triangle join its neighbours' group.
    """
    has_pos = np.bincount(corner_vertex, face_sign > 0, minlength=n_verts) > 0
    has_neg = np.bincount(corner_vertex, face_sign < 0, minlength=n_verts) > 0
    preference = has_pos.astype(np.float64) - has_neg  # +1, -1, or 0 (both / none)
    face_vote = preference[corner_vertex].reshape(-1, 3).sum(axis=1)
    degenerate = face_sign.reshape(-1, 3)[:, 0] == 0
    vote = np.bincount(corner_vertex, np.repeat(np.where(degenerate, face_vote, 0.0), 3), minlength=n_verts)
    vertex_default = np.where(has_neg & ~has_pos, -1.0, 1.0)
    unsigned = ~has_pos & ~has_neg
    vertex_default[unsigned & (vote < 0)] = -1.0
    return np.where(face_sign != 0, face_sign, vertex_default[corner_vertex])


def _frame_normals(positions, normals, faces):
    """Unit normals for the frame; zero or non-finite ones replaced by area-weighted face normals."""
    length = np.linalg.norm(normals, axis=1)
    good = np.isfinite(length) & (length > 1e-20)
    unit = np.zeros_like(positions)
    unit[good] = normals[good] / length[good, None]
    if not good.all():
        face_n = np.cross(
            positions[faces[:, 1]] - positions[faces[:, 0]], positions[faces[:, 2]] - positions[faces[:, 0]]
        )
        face_n[~np.isfinite(face_n).all(axis=1)] = 0.0
        summed = np.stack(
            [np.bincount(faces.reshape(-1), np.repeat(face_n[:, i], 3), minlength=len(positions)) for i in range(3)],
            axis=1,
        )
        fill = _normalized(summed[~good])
        fill[~(np.linalg.norm(fill, axis=1) > 0)] = (0.0, 0.0, 1.0)
        unit[~good] = fill
    return unit


def _fallback_tangents(unit_normals):
    """A unit vector orthogonal to each normal: the least aligned coordinate axis, Gram-Schmidt."""
    axis = np.eye(3)[np.argmin(np.abs(unit_normals), axis=1)]
    return _normalized(_reject(axis, unit_normals))


def _reject(vectors, unit_normals):
    """Component of each vector orthogonal to the unit normal (one Gram-Schmidt step)."""
    return vectors - np.einsum("ij,ij->i", vectors, unit_normals)[:, None] * unit_normals


def _normalized(vectors):
    """Rows scaled to unit length; zero (or non-finite) rows become zero."""
    length = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))[:, None]
    ok = np.isfinite(length) & (length > 0)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=ok)
