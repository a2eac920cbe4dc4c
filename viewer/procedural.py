"""Analytic texture sets: depth, the exactly matching normal map, and a colour pattern.

For tests and for trying the viewer without data. A set is made for one height scale ``s`` (UV
units), because on the unit plane the surface is z = -depth * s and its normal map depends on s:
n ~ (s * d(depth)/du, s * d(depth)/dv, 1) (tangent space, 'gl' green).
"""

from __future__ import annotations

import os

import numpy as np

from pipeline.asset.images import write_png
from viewer.maps import MaterialMaps, srgb_to_linear


def texel_uv(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre UVs of a W x H map, rows top first (docs/CONVENTIONS.md).

    Returns
    -------
    u, v : (h, w) float64
    """
    u = (np.arange(width) + 0.5) / width
    v = 1.0 - (np.arange(height) + 0.5) / height
    return np.meshgrid(u, v)


def normals_from_depth_gradient(
    ddepth_du: np.ndarray, ddepth_dv: np.ndarray, height_scale: float, normal_y: str = "gl"
) -> np.ndarray:
    """Encoded tangent-space normal map of z = -depth * s from the depth gradient (per UV unit).

    Returns
    -------
    (h, w, 3) float32
        rgb = n * 0.5 + 0.5; green flipped for 'dx'.
    """
    n = np.stack([height_scale * ddepth_du, height_scale * ddepth_dv, np.ones_like(ddepth_du)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    if normal_y == "dx":
        n[..., 1] = -n[..., 1]
    return (n * 0.5 + 0.5).astype(np.float32)


def checker_albedo(u: np.ndarray, v: np.ndarray, cells: int) -> np.ndarray:
    """Linear RGB: a two-tone checkerboard tinted by a red-to-blue ramp along u and green along v."""
    check = ((np.floor(u * cells) + np.floor(v * cells)) % 2)[..., None]
    ramp = np.stack([0.3 + 0.6 * u, 0.25 + 0.5 * v, 0.9 - 0.6 * u], axis=-1)
    srgb = ramp * (0.55 + 0.45 * check)
    return srgb_to_linear(srgb)


def bumps_texture_set(
    size: int = 128, cells: int = 4, height_scale: float = 0.05, normal_y: str = "gl"
) -> MaterialMaps:
    """Round bumps: height = sin^2(pi k u) sin^2(pi k v) (k = ``cells``), depth = 1 - height.

    Parameters
    ----------
    size : int
        Map width = height, texels.
    cells : int
        Bumps per side (also the checkerboard's cells).
    height_scale : float
        UV units; the normal map is made for it.
    normal_y : {'gl', 'dx'}

    Returns
    -------
    MaterialMaps
    """
    u, v = texel_uv(size, size)
    a, b = np.pi * cells * u, np.pi * cells * v
    height = np.sin(a) ** 2 * np.sin(b) ** 2
    dh_du = 2.0 * np.pi * cells * np.sin(a) * np.cos(a) * np.sin(b) ** 2
    dh_dv = 2.0 * np.pi * cells * np.sin(b) * np.cos(b) * np.sin(a) ** 2
    normal = normals_from_depth_gradient(-dh_du, -dh_dv, height_scale, normal_y)
    return MaterialMaps(
        checker_albedo(u, v, cells),
        normal,
        (1.0 - height).astype(np.float32),
        normal_y,
        {"albedo": "procedural", "normal": "procedural", "depth": "procedural"},
    )


def write_texture_set(folder: str | os.PathLike, maps: MaterialMaps, stem: str = "bumps") -> dict[str, str]:
    """Write a set as files: ``<stem>_albedo.png`` (8-bit sRGB), ``_normal.png`` (16-bit RGB),
    ``_depth.png`` (16-bit grey), ``_height.png`` (16-bit grey, 1 - depth), ``_pack.png`` (16-bit RGBA:
    normal RGB + height A).

    Returns
    -------
    dict
        'albedo', 'normal', 'depth', 'height', 'pack' -> path.
    """
    os.makedirs(folder, exist_ok=True)
    albedo = np.clip(maps.albedo, 0.0, 1.0)
    srgb = np.where(albedo <= 0.0031308, albedo * 12.92, 1.055 * albedo ** (1 / 2.4) - 0.055)
    paths = {k: os.path.join(folder, f"{stem}_{k}.png") for k in ("albedo", "normal", "depth", "height", "pack")}
    write_png(paths["albedo"], srgb, bits=8)
    write_png(paths["normal"], maps.normal, bits=16)
    write_png(paths["depth"], maps.depth, bits=16)
    write_png(paths["height"], 1.0 - maps.depth, bits=16)
    write_png(paths["pack"], np.concatenate([maps.normal, (1.0 - maps.depth)[..., None]], axis=2), bits=16)
    return paths


def dome_height(
    u: np.ndarray, v: np.ndarray, cells: int = 3, radius: float = 0.35
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Height of :func:`domes_texture_set` at ``u, v`` (any shape), and its gradient per UV unit.

    One dome per cell, centred, on a flat floor: height = cos^2(pi rho / 2) for rho < 1, else 0,
    with rho = distance from the cell centre / (radius / cells).

    Returns
    -------
    height, dh_du, dh_dv : float64 arrays like ``u``
    """
    r_uv = radius / cells
    du = (np.asarray(u, dtype=np.float64) * cells % 1.0 - 0.5) / cells
    dv = (np.asarray(v, dtype=np.float64) * cells % 1.0 - 0.5) / cells
    rho = np.hypot(du, dv) / r_uv
    inside = rho < 1.0
    height = np.where(inside, np.cos(0.5 * np.pi * rho) ** 2, 0.0)
    # d/drho cos^2(pi rho / 2) = -(pi / 2) sin(pi rho); drho/du = du / (rho r_uv^2)
    slope = np.where(inside, -0.5 * np.pi * np.sin(np.pi * rho), 0.0)
    safe = np.maximum(rho, 1e-12) * r_uv * r_uv
    return height, slope * du / safe, slope * dv / safe


def domes_texture_set(
    size: int = 128, cells: int = 3, radius: float = 0.35, height_scale: float = 0.08, normal_y: str = "gl"
) -> MaterialMaps:
    """Isolated round domes on a flat floor (the floor is the deepest level, depth 1): what the soft
    self-shadow test needs, shadows cast on a floor that faces the light.

    Parameters
    ----------
    size : int
        Map width = height, texels.
    cells : int
        Domes per side.
    radius : float
        Dome radius as a fraction of the cell side (< 0.5 keeps the domes apart).
    height_scale : float
        UV units; the normal map is made for it.
    normal_y : {'gl', 'dx'}

    Returns
    -------
    MaterialMaps
        Depth = 1 - height (see :func:`dome_height`); albedo a checkerboard of ``cells``.
    """
    u, v = texel_uv(size, size)
    height, dh_du, dh_dv = dome_height(u, v, cells, radius)
    normal = normals_from_depth_gradient(-dh_du, -dh_dv, height_scale, normal_y)
    return MaterialMaps(
        checker_albedo(u, v, cells),
        normal,
        (1.0 - height).astype(np.float32),
        normal_y,
        {"albedo": "procedural", "normal": "procedural", "depth": "procedural"},
    )
