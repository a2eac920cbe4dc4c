"""Per-vertex curvature of a triangle mesh: the shape operator in each vertex's tangent frame.

Rusinkiewicz 2004, "Estimating curvatures and their derivatives on triangle meshes": on each face
the 2 x 2 symmetric shape operator S is the least-squares solution of ``dN = S dP`` over the
face's three edges (dP an edge, dN the difference of the vertex normals along it), written in a
frame of the face's plane; each face's operator is rotated from the face's plane into the plane
of each corner's normal and averaged there, weighted by face area, over every vertex at the same
position (so the two sides of a UV seam, split only for their uvs, get one operator), and finally
expressed in each vertex's own tangent frame (T, B).

Sign: with outward normals a convex surface has positive curvature (``dN`` turns the way ``dP``
goes): a sphere of radius R has ``S = I / R``, its inward-facing copy ``-I / R``. The normal
curvature along a unit tangent direction ``d`` (components in T, B) is ``k(d) = d^T S d``; the
surface lies ``0.5 * k(d) * s^2`` below its tangent plane at a distance ``s`` along ``d``.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.normals import face_cross, weld_positions


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(length, 1e-30)


def face_shape_operators(positions: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each face's shape operator as a symmetric 3 x 3 tensor in object space.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    normals : (n, 3) float
        Vertex normals (normalised here), outward.
    faces : (m, 3) int
        Counter-clockwise triangles.

    Returns
    -------
    (m, 3, 3) float64
        1 / object units; ``S3 = F S F^T`` with F = (u, v) an orthonormal frame of the face's
        plane, so ``S3 @ n_face = 0``. Zero for a degenerate face (no area, or edges too nearly
        parallel to fit three unknowns).
    """
    p = np.asarray(positions, dtype=np.float64)
    n = _unit(np.asarray(normals, dtype=np.float64))
    f = np.asarray(faces, dtype=np.int64)
    cross = face_cross(p, f)
    face_normal = _unit(cross)
    u = _unit(p[f[:, 1]] - p[f[:, 0]])
    v = np.cross(face_normal, u)
    # edge k runs from corner k + 1 to corner k + 2 (opposite corner k)
    edges = p[f[:, [2, 0, 1]]] - p[f[:, [1, 2, 0]]]  # (m, 3, 3): face, edge, xyz
    dn = n[f[:, [2, 0, 1]]] - n[f[:, [1, 2, 0]]]
    eu, ev = np.einsum("mkx,mx->mk", edges, u), np.einsum("mkx,mx->mk", edges, v)
    nu, nv = np.einsum("mkx,mx->mk", dn, u), np.einsum("mkx,mx->mk", dn, v)
    # unknowns (a, b, c) of S = [[a, b], [b, c]]; per edge two rows: [eu, ev, 0] -> nu, [0, eu, ev] -> nv
    ata = np.zeros((len(f), 3, 3))
    ata[:, 0, 0] = (eu * eu).sum(1)
    ata[:, 0, 1] = ata[:, 1, 0] = (eu * ev).sum(1)
    ata[:, 1, 1] = (eu * eu + ev * ev).sum(1)
    ata[:, 1, 2] = ata[:, 2, 1] = (eu * ev).sum(1)
    ata[:, 2, 2] = (ev * ev).sum(1)
    atb = np.stack([(eu * nu).sum(1), (ev * nu + eu * nv).sum(1), (ev * nv).sum(1)], axis=1)
    # the normal equations' determinant scales as edge length^6: compare it with that scale, so a
    # needle or a zero-area face is skipped at any mesh size
    scale = ata[:, 1, 1] ** 3
    det = np.linalg.det(ata)
    ok = (det > 1e-9 * scale) & (scale > 0)
    abc = np.zeros((len(f), 3))
    if ok.any():
        abc[ok] = np.linalg.solve(ata[ok], atb[ok][:, :, None])[:, :, 0]
    frame = np.stack([u, v], axis=2)  # (m, 3, 2)
    s2 = np.stack([abc[:, [0, 1]], abc[:, [1, 2]]], axis=1)  # (m, 2, 2)
    return np.einsum("mxi,mij,myj->mxy", frame, s2, frame)


def _rotations(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations taking unit vectors a to b about a x b (Rodrigues), and whether each is defined
    (a and b not opposite)."""
    axis = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    ok = c > -1.0 + 1e-6
    k = np.zeros((len(a), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    factor = np.where(ok, 1.0 / np.maximum(1.0 + c, 1e-6), 0.0)
    return np.eye(3) + k + (k @ k) * factor[:, None, None], ok


def vertex_shape_operators(
    positions: np.ndarray,
    normals: np.ndarray,
    tangents: np.ndarray,
    faces: np.ndarray,
    weld: bool = True,
) -> np.ndarray:
    """The shape operator at every vertex, in that vertex's tangent frame.

    Parameters
    ----------
    positions : (n, 3) float
        Object units.
    normals : (n, 3) float
        Unit outward vertex normals (the shading normals the mesh is drawn with).
    tangents : (n, 4) float
        xyz tangent along +u, w = +-1 with ``B = w * cross(N, T)`` (MikkTSpace, docs/CONVENTIONS.md);
        T is made orthogonal to N here.
    faces : (m, 3) int
        Counter-clockwise triangles.
    weld : bool
        Average over all vertices at the same position (UV-seam copies agree; default).

    Returns
    -------
    (n, 3) float32
        ``(S_TT, S_TB, S_BB)``, 1 / object units: ``k(d) = S_TT d_T^2 + 2 S_TB d_T d_B + S_BB d_B^2``
        for a unit tangent direction d = d_T T + d_B B; positive = convex (see the module
        docstring). Zero on a plane, and on vertices no valid face touches.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = _unit(np.asarray(normals, dtype=np.float64))
    t4 = np.asarray(tangents, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_s = face_shape_operators(p, n, f)
    cross = face_cross(p, f)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face_normal = _unit(cross)
    group = weld_positions(p) if weld else np.arange(len(p))
    groups = int(group.max()) + 1 if len(group) else 0

    total = np.zeros((groups, 3, 3))
    weight = np.zeros(groups)
    for corner in range(3):
        vertex = f[:, corner]
        # into the plane of the corner's normal: exact on a sphere (the operator there is I / R
        # in every plane); a plain projection would shrink it by cos^2 of the angle between them
        rotation, ok = _rotations(face_normal, n[vertex])
        rotated = rotation @ face_s @ np.transpose(rotation, (0, 2, 1))
        w = np.where(ok, area, 0.0)
        np.add.at(total, group[vertex], rotated * w[:, None, None])
        np.add.at(weight, group[vertex], w)
    mean = total / np.maximum(weight, 1e-300)[:, None, None]
    s3 = mean[group]

    tangent = _unit(t4[:, :3] - np.einsum("ij,ij->i", t4[:, :3], n)[:, None] * n)
    sign = np.where(t4[:, 3] < 0.0, -1.0, 1.0)
    bitangent = sign[:, None] * np.cross(n, tangent)
    s_tt = np.einsum("ix,ixy,iy->i", tangent, s3, tangent)
    s_tb = np.einsum("ix,ixy,iy->i", tangent, s3, bitangent)
    s_bb = np.einsum("ix,ixy,iy->i", bitangent, s3, bitangent)
    return np.stack([s_tt, s_tb, s_bb], axis=1).astype(np.float32)


def normal_curvature(shape: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """``k(d) = d^T S d`` for per-vertex operators and tangent-frame directions.

    Parameters
    ----------
    shape : (n, 3) float
        ``(S_TT, S_TB, S_BB)`` from :func:`vertex_shape_operators`, 1 / object units.
    direction : (n, 2) float
        (d_T, d_B), normalised here.

    Returns
    -------
    (n,) float64
        1 / object units, positive = convex.
    """
    s = np.asarray(shape, dtype=np.float64)
    d = _unit(np.asarray(direction, dtype=np.float64))
    return s[:, 0] * d[:, 0] ** 2 + 2.0 * s[:, 1] * d[:, 0] * d[:, 1] + s[:, 2] * d[:, 1] ** 2
