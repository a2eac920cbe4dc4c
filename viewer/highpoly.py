"""The high-poly mesh as the reference: what a bake approximates, drawn as it is.

``parallax render ASSET --technique high --high HIGH`` and ``parallax compare ASSET --high HIGH``
draw the mesh the asset was baked from, with the low-poly's camera and light (the same
:class:`~viewer.scene.Scene`), area-weighted smooth normals and a flat albedo. The bake does not
move the high-poly (both meshes share object space), so nothing is transformed here.

Which file: only the path the user gives (``--high``), checked against the sha256 the manifest
recorded (``inputs.high.sha256``): a different file is refused. Paths written inside a manifest
are never opened as the high-poly; the one exception is a decimated copy that the bake stored in
the asset folder itself, listed in the manifest's ``files`` as ``reference`` (checked against its
listed sha256).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import UserError
from viewer.geometry import SurfaceMesh

if TYPE_CHECKING:
    from pipeline.bake.meshio import Mesh
    from viewer.scene import Scene

REFERENCE_FILE_KEY = "reference"  # files[...] of a stored (decimated) high-poly, e.g. reference.glb


@dataclass(frozen=True)
class HighReference:
    """A loaded high-poly and what it is.

    Attributes
    ----------
    mesh : SurfaceMesh
    path : str
    sha256 : str
    description : str
        One line for reports: which file, and how it was checked.
    """

    mesh: SurfaceMesh
    path: str
    sha256: str
    description: str


def orthogonal_tangents(normals: np.ndarray) -> np.ndarray:
    """Any unit tangent per unit normal, w = +1: the high-poly has no UVs, and the flat shading
    (normal map off) needs only an orthonormal frame.

    Parameters
    ----------
    normals : (n, 3) float
        Unit.

    Returns
    -------
    (n, 4) float32
    """
    n = np.asarray(normals, dtype=np.float64)
    # cross with the axis least aligned with n: never parallel
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    t = np.cross(n, axis)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.c_[t, np.ones(len(t))].astype(np.float32)


def high_surface_mesh(mesh: Mesh) -> SurfaceMesh:
    """A :class:`pipeline.bake.meshio.Mesh` as a drawable :class:`SurfaceMesh` (smooth normals,
    welded by position, so a file's UV or normal splits leave no shading seams)."""
    from pipeline.geometry.normals import smooth_normals

    positions = np.asarray(mesh.positions, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    normals = smooth_normals(positions, faces, weld=True)
    return SurfaceMesh(
        positions.astype(np.float32),
        normals.astype(np.float32),
        np.zeros((len(positions), 2), np.float32),
        orthogonal_tangents(normals),
        faces.astype(np.uint32),
    )


def load_high(path: str | os.PathLike, manifest: dict | None = None) -> HighReference:
    """Load the high-poly the user names and check it is the one the asset was baked from.

    Parameters
    ----------
    path : str or os.PathLike
        The user's ``--high`` file.
    manifest : dict, optional
        The asset's manifest; its ``inputs.high.sha256`` (when recorded) must match the file.

    Raises
    ------
    UserError
        A missing or unreadable file (:func:`pipeline.bake.meshio.load_mesh`), or a sha256 other than
        the recorded one (naming both files and both hashes).
    """
    from pipeline.bake.meshio import load_mesh

    mesh = load_mesh(path, role="high-poly")
    recorded = ((manifest or {}).get("inputs") or {}).get("high") or {}
    expected = recorded.get("sha256")
    if expected and expected != mesh.sha256:
        raise UserError(
            f"this is not the high-poly the asset was baked from: its sha256 is {mesh.sha256}, "
            f"the manifest records {recorded.get('path') or 'the high-poly'} with sha256 {expected}",
            str(path),
        )
    checked = "sha256 matches the manifest" if expected else "the manifest records no sha256 to check"
    return HighReference(
        high_surface_mesh(mesh), str(path), mesh.sha256, f"high-poly {path} ({len(mesh.faces)} faces; {checked})"
    )


def stored_reference(manifest: dict | None) -> HighReference | None:
    """The decimated high-poly stored in the asset folder (``files.reference``), or None.

    Raises
    ------
    UserError
        The file is listed but missing, or its sha256 differs from the listed one.
    """
    import os

    from pipeline.asset.manifest import asset_file
    from pipeline.bake.meshio import load_mesh

    if not manifest or REFERENCE_FILE_KEY not in (manifest.get("files") or {}):
        return None
    path = asset_file(manifest, REFERENCE_FILE_KEY)
    if not os.path.isfile(path):
        raise UserError("the reference mesh listed in asset.json is missing", path)
    mesh = load_mesh(path, role="reference mesh")
    expected = manifest["files"][REFERENCE_FILE_KEY].get("sha256")
    if expected and expected != mesh.sha256:
        raise UserError(f"the reference mesh's sha256 {mesh.sha256} differs from the {expected} asset.json lists", path)
    return HighReference(
        high_surface_mesh(mesh), path, mesh.sha256, f"stored high-poly reference {path} ({len(mesh.faces)} faces)"
    )


def resolve_reference(scene: Scene, high: str | os.PathLike | None = None) -> HighReference | None:
    """The compare reference for a scene: the ``--high`` file, else the asset's stored reference,
    else None (compare then measures against ``displaced``).

    Returns
    -------
    HighReference or None
    """
    if high is not None:
        return load_high(high, scene.manifest)
    return stored_reference(scene.manifest)
