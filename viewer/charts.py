"""Chart maps for the parallax march: which texels belong to which UV chart, and how far each
texel lies from its chart's border.

An atlas packs charts side by side: texels across a chart's border belong to another part of the
surface (or to the padding gutter). A parallax ray that walks across the border reads depths that
have nothing to do with the surface around it. The viewer keeps each ray on the disc about its
entry uv that lies inside the entry's chart (``chart_clamp`` in shaders/parallax.glsl); the
radius of that disc is the map made here, from the mesh's own UVs (no bake needed).

A chart is a set of faces connected through shared UV positions (vertices welded by uv, so a
vertex split only for its normal does not split a chart). Charts that overlap in UV space
(mirrored or stacked islands) get one id per texel (the rasteriser's winner): their border
distances are those of the union.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.geometry.components import face_groups
from pipeline.geometry.raster import rasterize

if TYPE_CHECKING:
    from viewer.scene import Scene

#: side of the chart map, texels, at most (the depth map's size when smaller)
CHART_MAP_SIZE = 1024
UV_WELD_STEPS = 1 << 20  # uv quantisation of the chart weld: 2^-20 UV units


def chart_ids(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Chart label of every face: faces connected through shared UV positions.

    Parameters
    ----------
    uvs : (n, 2) float
        OpenGL UVs.
    faces : (m, 3) int

    Returns
    -------
    (m,) int64
        Labels 0 .. k-1, in order of each chart's first face.
    """
    keys = np.round(np.asarray(uvs, dtype=np.float64) * UV_WELD_STEPS).astype(np.int64)
    uv_group = np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)
    labels = face_groups(np.asarray(faces, dtype=np.int64), uv_group)
    _, first, dense = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))  # number charts by their first face
    return rank[dense.reshape(-1)].astype(np.int64)


def chart_id_map(uvs: np.ndarray, faces: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Rasterise chart labels at texel centres.

    Parameters
    ----------
    uvs : (n, 2) float
    faces : (m, 3) int
    size : (int, int)
        (height, width) of the map.

    Returns
    -------
    (h, w) int64
        Chart label of the face covering each texel centre (row 0 = v 1), -1 where none does.
    """
    h, w = size
    faces = np.asarray(faces, dtype=np.int64)
    labels = chart_ids(uvs, faces)
    index, face, _ = rasterize(np.asarray(uvs, dtype=np.float64)[faces], w, h)
    out = np.full(h * w, -1, np.int64)
    out[index] = labels[face]
    return out.reshape(h, w)


def border_distance(ids: np.ndarray) -> np.ndarray:
    """Distance from each texel centre to the nearest texel centre of another label, texels.

    Parameters
    ----------
    ids : (h, w) int
        Chart labels, -1 = no chart.

    Returns
    -------
    (h, w) float32
        0 where ``ids`` is -1; for a chart texel, the Euclidean distance to the nearest texel that
        differs from one of its 8 neighbours (a border texel of either side), which is never more
        than the distance to the other chart; a chart touching the map's edge ends there.
    """
    from scipy import ndimage

    ids = np.asarray(ids)
    padded = np.pad(ids, 1, constant_values=-1)
    h, w = ids.shape
    border = np.zeros((h, w), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                border |= padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] != ids
    distance = ndimage.distance_transform_edt(~border)
    return np.where(ids >= 0, distance, 0.0).astype(np.float32)


def chart_radius_map(uvs: np.ndarray, faces: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The shader's ``u_chart_map``: per texel, the radius in UV units of the disc that stays in
    the texel's chart.

    Parameters
    ----------
    uvs : (n, 2) float
    faces : (m, 3) int
    size : (int, int)
        (height, width), texels.

    Returns
    -------
    (h, w) float32
        UV units (the distance in texels over the larger side: texels are taken as square), 0 off
        every chart.
    """
    ids = chart_id_map(uvs, faces, size)
    return (border_distance(ids) / float(max(size))).astype(np.float32)


def chart_map_size(depth_shape: tuple[int, ...], limit: int = CHART_MAP_SIZE) -> tuple[int, int]:
    """(height, width) of the chart map for a depth map of ``depth_shape``: the same aspect, at
    most ``limit`` on the longer side."""
    h, w = int(depth_shape[0]), int(depth_shape[1])
    scale = min(1.0, limit / max(h, w))
    return max(int(round(h * scale)), 1), max(int(round(w * scale)), 1)


def scene_chart_map(scene: Scene) -> np.ndarray:
    """:func:`chart_radius_map` of a scene's mesh at :func:`chart_map_size` of its depth map."""
    mesh = scene.mesh
    return chart_radius_map(mesh.uvs, mesh.faces, chart_map_size(scene.maps.depth.shape))
