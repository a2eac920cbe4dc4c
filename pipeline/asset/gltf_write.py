"""Binary glTF 2.0 (GLB) writer, own code on numpy + json: one mesh, byte-deterministic.

Why our own: trimesh drops the TANGENT attribute, and the bake's output must carry the exact
MikkTSpace frame the normal map was baked in. The reader is :mod:`pipeline.asset.gltf`.

Conventions (``docs/CONVENTIONS.md``): in memory UVs have v up (OpenGL); glTF stores
v' = 1 - v (origin top-left): converted here on write (and in the reader on read). TANGENT is
(T.x, T.y, T.z, w) with bitangent B = w * cross(N, T).

Spec: https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html (GLB layout section 4.4,
accessors 3.6, mesh attributes 3.7.2).
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.asset.files import atomic_open
from pipeline.asset.glb import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, GLB_VERSION

GENERATOR = "parallax-bake pipeline/gltf.py"

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
FLOAT, UNSIGNED_INT = 5126, 5125
LINEAR, LINEAR_MIPMAP_LINEAR, REPEAT = 9729, 9987, 10497
TRIANGLES = 4  # primitive mode
UNIT_TOLERANCE = 1e-5  # |length - 1| left as is on write (gltf-validator allows ~5e-4)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"


def write_glb(
    path: str | os.PathLike,
    positions: np.ndarray,
    normals: np.ndarray | None,
    uvs: np.ndarray | None,
    tangents: np.ndarray | None,
    faces: np.ndarray,
    *,
    images: dict[str, bytes] | None = None,
    material: dict[str, Any] | None = None,
    extras: dict[str, Any] | None = None,
    name: str = "mesh",
    digest: Any = None,
) -> str:
    """Write one mesh as a binary glTF 2.0 file (GLB), atomically and byte-deterministically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.glb``); written to a temporary file beside it, then renamed.
    positions : (n, 3) float
        Vertex positions, object units.
    normals : (n, 3) float or None
        Unit vertex normals (rows off unit length by more than 1e-5 are normalised; zero rows raise).
    uvs : (n, 2) float or None
        TEXCOORD_0 in the in-memory convention (v up); stored as v' = 1 - v.
    tangents : (n, 4) float or None
        (T.x, T.y, T.z, w): T unit (normalised like normals), w +-1. Needs normals.
    faces : (m, 3) int
        Triangles, counter-clockwise; stored as uint32.
    images : dict[str, bytes-like], optional
        Image name -> PNG (or JPEG) bytes, embedded in the binary chunk with one texture each,
        sorted by name, all using one linear / repeat sampler.
    material : dict, optional
        A glTF material object in which texture slots may name an image instead of a texture
        index: ``{"normalTexture": "normal"}`` or ``{"normalTexture": {"index": "normal",
        "scale": 1.0}}``, also inside ``pbrMetallicRoughness`` and extensions. Other keys are
        copied as they are (``extras`` included).
    extras : dict, optional
        JSON-serialisable metadata stored as ``asset.extras``.
    name : str
        Name of the mesh, its node and (by default) its material.
    digest : hashlib hash object, optional
        Updated with the file's bytes as they are written (the manifest's sha256 without reading
        the file back).

    Returns
    -------
    str
        ``path``.
    """
    path = Path(path)
    arrays = _checked_mesh_arrays(positions, normals, uvs, tangents, faces)
    images = dict(images or {})
    image_names = sorted(images)
    for image_name in image_names:
        _image_mime(images[image_name], image_name)

    blob = _Chunks()
    buffer_views, accessors, attributes = [], [], {}

    def add_view(data, target=None):
        blob.extend(b"\0" * (-len(blob) % 4))
        view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        blob.extend(data)
        buffer_views.append(view)
        return len(buffer_views) - 1

    def add_accessor(array, accessor_type, component_type, target, with_bounds=False):
        view = add_view(np.ascontiguousarray(array).tobytes(), target)
        accessor = {
            "bufferView": view,
            "byteOffset": 0,
            "componentType": component_type,
            "count": int(len(array)),
            "type": accessor_type,
        }
        if with_bounds:
            accessor["min"] = [float(x) for x in array.min(axis=0)]
            accessor["max"] = [float(x) for x in array.max(axis=0)]
        accessors.append(accessor)
        return len(accessors) - 1

    attributes["POSITION"] = add_accessor(arrays["positions"], "VEC3", FLOAT, ARRAY_BUFFER, with_bounds=True)
    if arrays["normals"] is not None:
        attributes["NORMAL"] = add_accessor(arrays["normals"], "VEC3", FLOAT, ARRAY_BUFFER)
    if arrays["tangents"] is not None:
        attributes["TANGENT"] = add_accessor(arrays["tangents"], "VEC4", FLOAT, ARRAY_BUFFER)
    if arrays["uvs"] is not None:
        attributes["TEXCOORD_0"] = add_accessor(arrays["uvs"], "VEC2", FLOAT, ARRAY_BUFFER)
    indices = add_accessor(arrays["faces"].reshape(-1), "SCALAR", UNSIGNED_INT, ELEMENT_ARRAY_BUFFER)

    primitive = {"attributes": attributes, "indices": indices, "mode": TRIANGLES}
    doc: dict[str, Any] = {
        "asset": {"generator": GENERATOR, "version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [primitive]}],
    }
    if extras is not None:
        doc["asset"]["extras"] = extras
    if image_names:
        doc["images"] = [
            {"bufferView": add_view(images[n]), "mimeType": _image_mime(images[n], n), "name": n} for n in image_names
        ]
        doc["samplers"] = [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR, "wrapS": REPEAT, "wrapT": REPEAT}]
        doc["textures"] = [{"name": n, "sampler": 0, "source": i} for i, n in enumerate(image_names)]
    if material is not None:
        resolved = _resolve_texture_names(material, {n: i for i, n in enumerate(image_names)})
        resolved.setdefault("name", name)
        doc["materials"] = [resolved]
        primitive["material"] = 0
    blob.extend(b"\0" * (-len(blob) % 4))
    doc["buffers"] = [{"byteLength": len(blob)}]
    doc["bufferViews"] = buffer_views
    doc["accessors"] = accessors

    try:
        text = json.dumps(
            doc, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=False, default=_json_default
        )
    except (TypeError, ValueError) as error:
        raise ValueError(f"material / extras must be JSON-serialisable without NaN: {error}") from error
    json_bytes = text.encode("utf-8")
    json_bytes += b" " * (-len(json_bytes) % 4)
    total = 12 + 8 + len(json_bytes) + 8 + len(blob)
    parts = [
        struct.pack("<III", GLB_MAGIC, GLB_VERSION, total),
        struct.pack("<II", len(json_bytes), CHUNK_JSON),
        json_bytes,
        struct.pack("<II", len(blob), CHUNK_BIN),
        *blob.parts(),
    ]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path) as f:
        for part in parts:
            f.write(part)
            if digest is not None:
                digest.update(part)
    return str(path)


class _Chunks:
    """The binary chunk as a list of byte strings: embedded images (megabytes at 2048²) are written
    from the caller's buffer, never copied into one bytearray."""

    def __init__(self) -> None:
        self._parts: list = []
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def extend(self, data) -> None:
        data = memoryview(data).cast("B")
        if len(data):
            self._parts.append(data)
            self._size += len(data)

    def parts(self) -> list:
        return self._parts


def _json_default(value):
    """numpy scalars and arrays in material / extras as plain JSON numbers and lists."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _checked_mesh_arrays(positions, normals, uvs, tangents, faces):
    positions = np.asarray(positions, np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
        raise ValueError(f"positions must be (n, 3) with n > 0, not {positions.shape}")
    if not np.isfinite(positions).all():
        raise ValueError("positions contain NaN or infinity")
    n = len(positions)
    out = {"positions": positions.astype("<f4")}
    if not np.isfinite(out["positions"]).all():
        raise ValueError("positions overflow float32")
    out["normals"] = None if normals is None else _unit_rows(normals, (n, 3), "normals").astype("<f4")
    out["uvs"] = None
    if uvs is not None:
        uvs = np.asarray(uvs, np.float64)
        if uvs.shape != (n, 2) or not np.isfinite(uvs).all():
            raise ValueError(f"uvs must be finite ({n}, 2), not {uvs.shape}")
        flipped = uvs.astype("<f4")
        flipped[:, 1] = 1.0 - uvs[:, 1]
        out["uvs"] = flipped
    out["tangents"] = None
    if tangents is not None:
        if normals is None:
            raise ValueError("tangents need normals (glTF ignores TANGENT without NORMAL)")
        tangents = np.asarray(tangents, np.float64)
        if tangents.shape != (n, 4):
            raise ValueError(f"tangents must be ({n}, 4), not {tangents.shape}")
        w = tangents[:, 3]
        if not (np.abs(np.abs(w) - 1.0) <= 1e-3).all():
            raise ValueError("tangent w must be +1 or -1")
        xyz = _unit_rows(tangents[:, :3], (n, 3), "tangents")
        out["tangents"] = np.column_stack([xyz, np.where(w < 0, -1.0, 1.0).astype("<f4")])
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be (m, 3) integers with m > 0, not {faces.shape} {faces.dtype}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise ValueError(f"face indices must be in 0 .. {n - 1}")
    out["faces"] = faces.astype("<u4")
    return out


def _unit_rows(vectors, shape, what):
    """Rows as float32 bits: kept where already unit (within 1e-5), normalised otherwise."""
    vectors = np.asarray(vectors, np.float64)
    if vectors.shape != shape or not np.isfinite(vectors).all():
        raise ValueError(f"{what} must be finite {shape}, not {vectors.shape}")
    as32 = vectors.astype("<f4")
    length = np.linalg.norm(as32.astype(np.float64), axis=1)
    if not (length > 1e-12).all():
        raise ValueError(f"{what} contain zero-length rows")
    fix = np.abs(length - 1.0) > UNIT_TOLERANCE
    as32[fix] = (vectors[fix] / np.linalg.norm(vectors[fix], axis=1)[:, None]).astype("<f4")
    return as32


def _image_mime(data, image_name):
    data = bytes(data[:8])
    if data.startswith(PNG_SIGNATURE):
        return "image/png"
    if data.startswith(JPEG_SIGNATURE):
        return "image/jpeg"
    raise ValueError(f"image {image_name!r} is neither PNG nor JPEG")


def _resolve_texture_names(value, texture_index, key=""):
    """Copy of a material with texture references by image name replaced by texture indices."""
    if isinstance(value, dict):
        if key == "extras":
            return value
        out = {}
        for k, v in value.items():
            if k.endswith("Texture") and isinstance(v, str):
                v = {"index": v}
            if k.endswith("Texture") and isinstance(v, dict) and isinstance(v.get("index"), str):
                if v["index"] not in texture_index:
                    raise ValueError(
                        f"material {k} names image {v['index']!r}, which is not in images "
                        f"({', '.join(sorted(texture_index)) or 'none'})"
                    )
                v = dict(v, index=texture_index[v["index"]])
            out[k] = _resolve_texture_names(v, texture_index, k)
        return out
    if isinstance(value, list):
        return [_resolve_texture_names(v, texture_index, key) for v in value]
    return value
