"""Mesh preparation for a bake: the low-poly (loaded or decimated, normals, UVs, tangents), the
cage matched to it, the high-poly's normals, and chart statistics of the atlas.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.bake.config import BakeConfig
from pipeline.bake.meshio import Mesh, load_mesh
from pipeline.bake.timing import Stages
from pipeline.errors import UserError
from pipeline.geometry.components import face_groups
from pipeline.geometry.normals import smooth_normals, weld_positions


@dataclass(frozen=True)
class LowPoly:
    """The prepared low-poly: unique vertices per (position, normal, uv), tangents, UVs.

    Attributes
    ----------
    positions : (n, 3) float64
        Object units.
    normals : (n, 3) float64
        Unit vertex normals.
    uvs : (n, 2) float64
        OpenGL origin (v up).
    tangents : (n, 4) float32
        MikkTSpace: xyz unit tangent, w = +-1 (B = w * cross(N, T)).
    faces : (m, 3) int64
        Counter-clockwise triangles.
    info : dict
        Manifest entries (keys starting with ``_`` are internal: vertex mapping for the cage).
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    info: dict


def prepare_low(cfg: BakeConfig, high: Mesh, stage: Stages, log: Callable[[str], None]) -> LowPoly:
    """Load or decimate the low-poly, give it normals, UVs and MikkTSpace tangents.

    Parameters
    ----------
    cfg : BakeConfig
    high : Mesh
        The loaded high-poly (decimated when ``cfg.low`` is None).
    stage : Stages
        Times the load, lowpoly, unwrap and tangents stages.
    log : callable(str)
        Progress lines.
    """
    from pipeline.bake.unwrap import unwrap, uv_valid

    info = {}
    with stage("load"):
        if cfg.low:
            low = load_mesh(cfg.low, role="low-poly")
            positions, faces, normals, uvs = low.positions, low.faces, low.normals, low.uvs
            info.update(
                path=low.path,
                sha256=low.sha256,
                source="file",
                vertices_in=int(len(positions)),
                faces_in=int(len(faces)),
            )
            log(f"low-poly  {low.path}: {len(positions)} vertices, {len(faces)} faces")
    if not cfg.low:
        with stage("lowpoly"):
            from pipeline.bake.lowpoly import decimate, resolve_decimator

            decimator, intermediate = resolve_decimator(cfg.decimator, len(high.faces), cfg.target_faces)
            positions, faces = decimate(high.positions, high.faces, cfg.target_faces, decimator, intermediate)
            normals = uvs = None
            info.update(
                path=None,
                sha256=None,
                source="decimated",
                target_faces=cfg.target_faces,
                decimator=decimator,
                intermediate_faces=intermediate,
            )
            via = f" via {intermediate}" if intermediate else ""
            log(f"low-poly  decimated to {len(faces)} faces ({decimator}{via})")

    if cfg.low_normals == "file" and normals is None:
        raise UserError("--low-normals file: the low-poly file has no vertex normals", cfg.low)
    if normals is None or cfg.low_normals in ("smooth", "minimax"):
        rule = "minimax" if cfg.low_normals == "minimax" else "area"
        normals = smooth_normals(positions, faces, weighting=rule)
        info["normals_source"] = "minimax" if rule == "minimax" else "smooth"
    else:
        info["normals_source"] = "file"

    source = np.arange(len(positions))  # input vertex of each prepared vertex (cage lookup)
    n_input = len(positions)
    with stage("unwrap"):
        ok, why = uv_valid(uvs, faces)
        if cfg.unwrap == "keep" and not ok:
            raise UserError(f"--unwrap keep: {why}", cfg.low)
        if cfg.unwrap == "force" or not ok:
            vmap, faces, uvs, ustats = unwrap(
                positions, faces, normals, cfg.resolution, max_chart_area=cfg.max_chart_area, quality=cfg.uv_quality
            )
            positions, normals, source = positions[vmap], normals[vmap], source[vmap]
            info.update(uv_source="xatlas", uv_note=why if cfg.unwrap != "force" else "forced", **ustats)
            log(
                f"unwrap    xatlas: {ustats['charts']} charts, utilisation {ustats['atlas_utilization']:.1%}, "
                f"covered texels {ustats['covered_fraction']:.1%} ({ustats['unwrap_s']:.2f} s)"
            )
        else:
            info.update(uv_source="file", charts=None, atlas_utilization=None)
    # charts and utilisation are measured on the atlas itself for every UV source
    with stage("tangents"):
        from pipeline.geometry.tangents import generate_tangents

        tm = generate_tangents(positions, normals, uvs, faces)
    info.update(
        vertices=int(len(tm.positions)),
        faces=int(len(tm.faces)),
        _source_index=source[np.asarray(tm.source_index)],
        _input_vertices=n_input,
    )
    return LowPoly(
        np.asarray(tm.positions, np.float64),
        np.asarray(tm.normals, np.float64),
        np.asarray(tm.uvs, np.float64),
        np.asarray(tm.tangents, np.float32),
        np.asarray(tm.faces, np.int64),
        info,
    )


def load_cage(cfg: BakeConfig, low: LowPoly, stage: Stages) -> np.ndarray | None:
    """The cage positions for each prepared low-poly vertex, (n, 3) float64, or None without a cage.

    The cage is the low-poly's own mesh with its vertices moved outwards (as xNormal and
    Substance expect): same vertex count and order as the loaded low-poly file.
    """
    if not cfg.cage:
        return None
    with stage("load"):
        cage_mesh = load_mesh(cfg.cage, role="cage")
    n_in = low.info["_input_vertices"]
    if len(cage_mesh.positions) != n_in:
        raise UserError(
            f"the cage has {len(cage_mesh.positions)} vertices but the low-poly has {n_in}: "
            "a cage must be the low-poly with its vertices moved (same vertices, same order)",
            cfg.cage,
        )
    cage = cage_mesh.positions[low.info["_source_index"]].astype(np.float64)
    if np.allclose(cage, low.positions):
        raise UserError("the cage coincides with the low-poly: push its vertices outwards", cfg.cage)
    return cage


def high_normals(high: Mesh) -> np.ndarray:
    """The high-poly's vertex normals, (n, 3) float32 unit: the file's, else area-weighted smooth."""
    normals = (
        high.normals if high.normals is not None else smooth_normals(high.positions, high.faces, cross=high.face_cross)
    )
    return np.ascontiguousarray(normals, dtype=np.float32)


def chart_stats(uvs: np.ndarray, faces: np.ndarray, mask: np.ndarray) -> tuple[int, float]:
    """Chart count and atlas utilisation.

    Parameters
    ----------
    uvs : (n, 2) float
    faces : (m, 3) int
    mask : (H, W) bool
        Texels covered by the low-poly.

    Returns
    -------
    charts : int
        UV-connected face groups: faces sharing a UV position are in one chart (vertices may be
        split for other reasons, so UV positions are welded first).
    utilization : float
        Covered texel fraction.
    """
    uv_id = weld_positions(np.column_stack([uvs, np.zeros(len(uvs))]), decimals=7)
    charts = len(np.unique(face_groups(faces, uv_id)))
    return int(charts), float(mask.mean())
