"""glTF primitives -> the viewer's :class:`~viewer.geometry.SurfaceMesh`, and the images a GLB embeds
-> arrays (decoded in memory: :mod:`pipeline.asset.png_decode` for PNG, Pillow for JPEG).

Fallbacks (each a :class:`~viewer.maps.ViewerWarning`): a primitive without TANGENT gets MikkTSpace
tangents (:mod:`pipeline.geometry.tangents`); without NORMAL, area-weighted smooth normals.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import UserError
from viewer.geometry import SurfaceMesh
from viewer.maps import DEFAULT_ALBEDO, ViewerWarning, albedo_from_pixels, srgb_to_linear

if TYPE_CHECKING:
    from pipeline.asset.gltf import Primitive


def smooth_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, not welded: (n, 3) float32 unit (a zero sum gives +Z)."""
    from pipeline.geometry.normals import smooth_normals as smooth

    return smooth(positions, faces, weld=False).astype(np.float32)


def mesh_from_primitives(primitives: Sequence[Primitive], path: str) -> SurfaceMesh:
    """Merge glTF primitives into one :class:`SurfaceMesh`, filling missing normals / tangents.

    Parameters
    ----------
    primitives : list of pipeline.asset.gltf.Primitive
    path : str
        For messages.
    """
    if not primitives:
        raise UserError("the glTF file has no triangle primitives", path)
    parts, offset = [], 0
    for prim in primitives:
        if prim.uvs is None:
            raise UserError(f"primitive {prim.name!r} has no TEXCOORD_0: the maps cannot be applied", path)
        faces = np.asarray(prim.faces, dtype=np.int64)
        normals = prim.normals
        if normals is None:
            warnings.warn(
                f"{path}: primitive {prim.name!r} has no NORMAL; using area-weighted smooth "
                "normals (the bake used its own: shading may differ)",
                ViewerWarning,
                stacklevel=3,
            )
            normals = smooth_normals(prim.positions, faces)
        positions, uvs, tangents = prim.positions, prim.uvs, prim.tangents
        if tangents is None:
            from pipeline.geometry.tangents import generate_tangents

            warnings.warn(
                f"{path}: primitive {prim.name!r} has no TANGENT; generating MikkTSpace tangents (pipeline.tangents)",
                ViewerWarning,
                stacklevel=3,
            )
            tm = generate_tangents(positions, normals, uvs, faces)
            positions, normals, uvs, tangents, faces = tm.positions, tm.normals, tm.uvs, tm.tangents, tm.faces
        unit_n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        parts.append((positions, unit_n, uvs, tangents, faces + offset))
        offset += len(positions)
    stack = [np.concatenate([p[i] for p in parts]) for i in range(5)]
    return SurfaceMesh(
        stack[0].astype(np.float32),
        stack[1].astype(np.float32),
        stack[2].astype(np.float32),
        stack[3].astype(np.float32),
        stack[4].astype(np.uint32),
    )


def decode_embedded(data: bytes, where: str) -> np.ndarray:
    """Embedded image bytes -> ``(h, w, c)`` float32 in [0, 1], as
    :func:`pipeline.asset.images.read_image` reads the same bytes from a file (unassociated alpha).

    PNG (every bit depth, exact) by :func:`pipeline.asset.png_decode.decode_png`; other formats
    (JPEG: 8-bit) through Pillow.

    Parameters
    ----------
    data : bytes
    where : str
        Names the image in messages (the GLB and the texture's role).
    """
    from pipeline.asset.png_decode import decode_png, is_png

    if is_png(data):
        return decode_png(data, where)
    try:
        from PIL import Image
    except ImportError as exc:
        raise UserError("reading a non-PNG embedded texture needs Pillow: pip install pillow", where) from exc
    from pipeline.asset.images import max_texels

    try:
        image: Image.Image = Image.open(io.BytesIO(bytes(data)))
        w, h = image.size
        channels = len(image.getbands())
        if w * h * channels > max_texels():
            raise UserError(
                f"image is {w} x {h} x {channels} channels = {w * h * channels} values, more than "
                f"the limit {max_texels()} (set PARALLAX_MAX_TEXELS to raise it, or give a smaller "
                "map)",
                where,
            )
        if image.mode not in ("L", "LA", "RGB", "RGBA"):
            image = image.convert("RGBA" if "A" in image.getbands() else "RGB")
        pixels = np.asarray(image, dtype=np.uint8)
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        raise UserError(f"cannot decode image ({' '.join(str(exc).split())})", where) from None
    pixels = pixels.reshape(pixels.shape[0], pixels.shape[1], -1)
    return pixels.astype(np.float32) * (np.float32(1.0) / np.float32(255.0))


def embedded_albedo(data: bytes | None, where: str) -> np.ndarray:
    """An embedded sRGB colour texture as linear RGB ``(h, w, 3)`` float32; the default grey
    ``(1, 1, 3)`` without one."""
    if data is None:
        return np.full((1, 1, 3), srgb_to_linear(DEFAULT_ALBEDO), np.float32)
    return albedo_from_pixels(decode_embedded(data, where))
