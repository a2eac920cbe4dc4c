"""glTF 2.0 reader (GLB and .gltf) and binary GLB writer, own code on numpy + json.

Why our own: trimesh drops the TANGENT attribute, and the bake's output must carry the exact
MikkTSpace frame the normal map was baked in.

Conventions (``docs/CONVENTIONS.md``): in memory UVs have v up (OpenGL); glTF stores
v' = 1 - v (origin top-left). This module converts on write and on read; nothing else does.
TANGENT is (T.x, T.y, T.z, w) with bitangent B = w * cross(N, T).

Spec: https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html (GLB layout section 4.4,
accessors 3.6, mesh attributes 3.7.2, node transforms 3.5).
"""

import base64
import json
import os
import struct
import tempfile
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from pipeline.errors import UserError

GLB_MAGIC = 0x46546C67          # b"glTF"
GLB_VERSION = 2
CHUNK_JSON = 0x4E4F534A         # b"JSON"
CHUNK_BIN = 0x004E4942          # b"BIN\0"
GENERATOR = "parallax-bake pipeline/gltf.py"

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
FLOAT, UNSIGNED_INT = 5126, 5125
LINEAR, LINEAR_MIPMAP_LINEAR, REPEAT = 9729, 9987, 10497

COMPONENT_DTYPES = {
    5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
    5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6
UNIT_TOLERANCE = 1e-5           # |length - 1| left as is on write (gltf-validator allows ~5e-4)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"


@dataclass(frozen=True)
class Primitive:
    """One triangle primitive of a glTF scene, in world space.

    Attributes
    ----------
    positions : (n, 3) float32
        POSITION transformed by the node's world matrix.
    normals : (n, 3) float32 or None
        NORMAL by the inverse-transpose of the world matrix, renormalised.
    uvs : (n, 2) float32 or None
        TEXCOORD_0 converted to v up (v = 1 - v').
    tangents : (n, 4) float32 or None
        TANGENT xyz by the world matrix, renormalised; w negated where the matrix mirrors.
    faces : (m, 3) int64
        Triangles (strips and fans expanded; 0 .. n-1 when the primitive has no indices). Winding
        is reversed where the world matrix mirrors, so faces stay counter-clockwise.
    material : dict
        The primitive's material object as in the JSON ({} when none).
    textures : dict
        Material slot name (``"normalTexture"``, ``"baseColorTexture"``, ...; nested slots such as
        ``pbrMetallicRoughness.baseColorTexture`` by their last name) -> encoded image bytes.
    name : str
        Mesh name ("" when none).
    matrix : (4, 4) float64
        The world matrix applied.
    gltf : dict
        The whole parsed JSON document.
    """

    positions: np.ndarray
    normals: Optional[np.ndarray]
    uvs: Optional[np.ndarray]
    tangents: Optional[np.ndarray]
    faces: np.ndarray
    material: dict = field(default_factory=dict)
    textures: dict = field(default_factory=dict)
    name: str = ""
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))
    gltf: dict = field(default_factory=dict)


# --- writer ---------------------------------------------------------------------------------------

def write_glb(path, positions, normals, uvs, tangents, faces, *, images=None, material=None, extras=None,
              name="mesh"):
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
    images : dict[str, bytes], optional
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

    blob = bytearray()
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
        accessor = {"bufferView": view, "byteOffset": 0, "componentType": component_type,
                    "count": int(len(array)), "type": accessor_type}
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
    doc = {
        "asset": {"generator": GENERATOR, "version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [primitive]}],
    }
    if extras is not None:
        doc["asset"]["extras"] = extras
    if image_names:
        doc["images"] = [{"bufferView": add_view(bytes(images[n])), "mimeType": _image_mime(images[n], n), "name": n}
                         for n in image_names]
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
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=False,
                          default=_json_default)
    except (TypeError, ValueError) as error:
        raise ValueError(f"material / extras must be JSON-serialisable without NaN: {error}") from error
    json_bytes = text.encode("utf-8")
    json_bytes += b" " * (-len(json_bytes) % 4)
    total = 12 + 8 + len(json_bytes) + 8 + len(blob)
    data = b"".join([
        struct.pack("<III", GLB_MAGIC, GLB_VERSION, total),
        struct.pack("<II", len(json_bytes), CHUNK_JSON), json_bytes,
        struct.pack("<II", len(blob), CHUNK_BIN), bytes(blob),
    ])
    _atomic_write(path, data)
    return str(path)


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
                    raise ValueError(f"material {k} names image {v['index']!r}, which is not in images "
                                     f"({', '.join(sorted(texture_index)) or 'none'})")
                v = dict(v, index=texture_index[v["index"]])
            out[k] = _resolve_texture_names(v, texture_index, k)
        return out
    if isinstance(value, list):
        return [_resolve_texture_names(v, texture_index, key) for v in value]
    return value


def _atomic_write(path, data):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# --- reader ---------------------------------------------------------------------------------------

def read_glb(path):
    """Read every triangle primitive of a glTF 2.0 file in world space.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.glb``, or a ``.gltf`` whose buffers are data URIs or files beside it.

    Returns
    -------
    list of Primitive
        One per (node, primitive) instance of the default scene (all root nodes when the file has
        no scene; every mesh untransformed when it has no nodes). Points and lines are skipped.

    Raises
    ------
    UserError
        Naming the file, when it is malformed: bad magic, truncated chunk, bad JSON, missing or
        out-of-range accessor / bufferView / buffer, unsupported required extension.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise UserError(f"cannot read glTF file: {error.strerror or error}", path) from error
    if raw[:4] == b"glTF":
        doc, bin_chunk = _parse_glb(raw, path)
    elif path.suffix.lower() == ".glb" or not raw.lstrip()[:1] == b"{":
        raise UserError(f"bad GLB magic {raw[:4]!r} (expected b'glTF'), and not glTF JSON either", path)
    else:
        try:
            doc = json.loads(raw.decode("utf-8-sig"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise UserError(f"bad glTF JSON: {error}", path) from error
        bin_chunk = None
    if not isinstance(doc, dict):
        raise UserError("glTF JSON is not an object", path)
    return _Document(doc, bin_chunk, path).primitives()


def _parse_glb(raw, path):
    if len(raw) < 12:
        raise UserError(f"truncated GLB: {len(raw)} bytes, header needs 12", path)
    magic, version, length = struct.unpack_from("<III", raw, 0)
    if magic != GLB_MAGIC:
        raise UserError("bad GLB magic (not 'glTF')", path)
    if version != GLB_VERSION:
        raise UserError(f"GLB version {version} is not supported (only 2)", path)
    if length > len(raw):
        raise UserError(f"truncated GLB: header says {length} bytes, file has {len(raw)}", path)
    chunks, offset = [], 12
    while offset < length:
        if offset + 8 > length:
            raise UserError(f"truncated GLB chunk header at byte {offset}", path)
        chunk_length, chunk_type = struct.unpack_from("<II", raw, offset)
        start = offset + 8
        if start + chunk_length > length:
            raise UserError(f"truncated GLB chunk at byte {offset}: needs {chunk_length} bytes, "
                            f"{length - start} left", path)
        chunks.append((chunk_type, memoryview(raw)[start:start + chunk_length]))
        offset = start + chunk_length + (-chunk_length % 4)
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise UserError("GLB has no JSON chunk first", path)
    try:
        # (some exporters pad with NUL instead of the spec's spaces)
        doc = json.loads(bytes(chunks[0][1]).rstrip(b"\0 ").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise UserError(f"bad JSON chunk: {error}", path) from error
    bin_chunk = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    return doc, bin_chunk


class _Document:
    """Index-checked access to one parsed glTF document and its buffers."""


    def __init__(self, doc, bin_chunk, path):
        self.doc, self.bin_chunk, self.path = doc, bin_chunk, path
        self._buffers = {}
        version = str(doc.get("asset", {}).get("version", ""))
        if not version.startswith("2."):
            raise UserError(f"glTF asset.version {version!r} is not 2.x", path)
        # geometry is all we read: shading-only extensions are harmless, anything else is not
        unsupported = {e for e in doc.get("extensionsRequired", [])
                       if e != "KHR_mesh_quantization" and not e.startswith("KHR_materials_")}
        if unsupported:
            raise UserError(f"required glTF extensions not supported: {', '.join(sorted(unsupported))}", path)

    def fail(self, message):
        raise UserError(message, self.path)

    def item(self, kind, index, referrer):
        items = self.doc.get(kind, [])
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(items):
            self.fail(f"{referrer} refers to missing {kind}[{index}] (the file has {len(items)})")
        return items[index]

    def buffer(self, index):
        if index in self._buffers:
            return self._buffers[index]
        buf = self.item("buffers", index, "bufferView")
        uri = buf.get("uri")
        if uri is None:
            if self.bin_chunk is None or index != 0:
                self.fail(f"buffers[{index}] has no uri and there is no GLB binary chunk for it")
            data = self.bin_chunk
        elif uri.startswith("data:"):
            header, _, payload = uri.partition(",")
            if not header.endswith(";base64"):
                self.fail(f"buffers[{index}] data URI is not base64")
            try:
                data = memoryview(base64.b64decode(payload, validate=True))
            except ValueError as error:
                self.fail(f"buffers[{index}] data URI is not valid base64: {error}")
        elif "://" in uri:
            self.fail(f"buffers[{index}] uri {uri!r} is not a local file")
        else:
            file = self.path.parent / urllib.parse.unquote(uri)
            try:
                data = memoryview(file.read_bytes())
            except OSError as error:
                self.fail(f"buffers[{index}] file {file} cannot be read: {error.strerror or error}")
        length = buf.get("byteLength", len(data))
        if len(data) < length:
            self.fail(f"buffers[{index}] is truncated: byteLength {length}, {len(data)} bytes present")
        self._buffers[index] = data
        return data

    def view_bytes(self, index, referrer):
        view = self.item("bufferViews", index, referrer)
        data = self.buffer(view.get("buffer"))
        start, length = view.get("byteOffset", 0), view.get("byteLength", 0)
        if start + length > len(data):
            self.fail(f"bufferViews[{index}] (bytes {start} .. {start + length}) runs past the end of "
                      f"buffers[{view.get('buffer')}] ({len(data)} bytes)")
        return view, data[start:start + length]

    def accessor(self, index, referrer):
        """Accessor data (count, components): float64 for floats and normalized ints (mapped to
        [0, 1] / [-1, 1] per spec 3.11), int64 for other ints."""
        acc = self.item("accessors", index, referrer)
        where = f"accessors[{index}]"
        dtype = COMPONENT_DTYPES.get(acc.get("componentType"))
        width = TYPE_SIZES.get(acc.get("type"))
        count = acc.get("count")
        if dtype is None or width is None or not isinstance(count, int) or count < 0:
            self.fail(f"{where} has a bad componentType / type / count")
        if "bufferView" in acc:
            view, data = self.view_bytes(acc["bufferView"], where)
            stride = view.get("byteStride") or dtype.itemsize * width
            if stride < dtype.itemsize * width:
                self.fail(f"bufferViews[{acc['bufferView']}].byteStride {stride} is shorter than an element "
                          f"of {where} ({dtype.itemsize * width} bytes)")
            offset = acc.get("byteOffset", 0)
            needed = offset + (count - 1) * stride + dtype.itemsize * width if count else 0
            if needed > len(data):
                self.fail(f"{where} needs {needed} bytes of bufferViews[{acc['bufferView']}], "
                          f"which has {len(data)}")
            if count:
                values = np.ndarray((count, width), dtype, buffer=data, offset=offset,
                                    strides=(stride, dtype.itemsize)).copy()
            else:
                values = np.zeros((0, width), dtype)
        else:
            values = np.zeros((count, width), dtype)
        sparse = acc.get("sparse")
        if sparse:
            values = self._apply_sparse(values, sparse, where)
        if dtype.kind == "f":
            return values.astype(np.float64)
        if acc.get("normalized"):
            scale = float(np.iinfo(dtype).max)
            return np.maximum(values.astype(np.float64) / scale, -1.0)
        return values.astype(np.int64)

    def _apply_sparse(self, values, sparse, where):
        n = sparse.get("count", 0)
        idx_info, val_info = sparse.get("indices", {}), sparse.get("values", {})
        idx_dtype = COMPONENT_DTYPES.get(idx_info.get("componentType"))
        if idx_dtype is None or "bufferView" not in idx_info or "bufferView" not in val_info:
            self.fail(f"{where} has a malformed sparse block")
        _, idx_data = self.view_bytes(idx_info["bufferView"], where + ".sparse.indices")
        _, val_data = self.view_bytes(val_info["bufferView"], where + ".sparse.values")
        width = values.shape[1]
        try:
            idx = np.frombuffer(idx_data, idx_dtype, n, idx_info.get("byteOffset", 0)).astype(np.int64)
            new = np.frombuffer(val_data, values.dtype, n * width, val_info.get("byteOffset", 0))
        except ValueError:
            self.fail(f"{where} sparse data runs past its bufferView")
        if n and (idx.min() < 0 or idx.max() >= len(values)):
            self.fail(f"{where} sparse index out of range")
        values = values.copy()
        values[idx] = new.reshape(n, width)
        return values

    def texture_bytes(self, texture_info, referrer):
        if not isinstance(texture_info, dict) or "index" not in texture_info:
            return None
        texture = self.item("textures", texture_info["index"], referrer)
        source = texture.get("source")
        if source is None:
            return None
        image = self.item("images", source, f"textures[{texture_info['index']}]")
        if "bufferView" in image:
            return bytes(self.view_bytes(image["bufferView"], f"images[{source}]")[1])
        uri = image.get("uri", "")
        if uri.startswith("data:"):
            try:
                return base64.b64decode(uri.partition(",")[2])
            except ValueError:
                self.fail(f"images[{source}] data URI is not valid base64")
        if uri and "://" not in uri:
            file = self.path.parent / urllib.parse.unquote(uri)
            try:
                return file.read_bytes()
            except OSError as error:
                self.fail(f"images[{source}] file {file} cannot be read: {error.strerror or error}")
        return None

    def material_textures(self, material, referrer):
        found = {}

        def walk(value):
            if isinstance(value, dict):
                for k, v in value.items():
                    if k == "extras":
                        continue
                    if k.endswith("Texture"):
                        data = self.texture_bytes(v, referrer)
                        if data is not None:
                            found.setdefault(k, data)
                    else:
                        walk(v)

        walk(material)
        return found

    def instances(self):
        """(mesh index, world matrix) for every node with a mesh in the default scene."""
        nodes = self.doc.get("nodes", [])
        scenes = self.doc.get("scenes", [])
        if scenes:
            scene = self.item("scenes", self.doc.get("scene", 0), "scene")
            roots = scene.get("nodes", [])
        elif nodes:
            children = {c for node in nodes for c in node.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        else:
            return [(i, np.eye(4)) for i in range(len(self.doc.get("meshes", [])))]
        out, stack = [], [(r, np.eye(4), ()) for r in reversed(roots)]
        while stack:
            index, parent, ancestors = stack.pop()
            if index in ancestors:
                self.fail(f"nodes[{index}] is its own ancestor (cycle in the node hierarchy)")
            node = self.item("nodes", index, "scene")
            world = parent @ self.local_matrix(node, index)
            if "mesh" in node:
                out.append((node["mesh"], world))
            for child in reversed(node.get("children", [])):
                stack.append((child, world, ancestors + (index,)))
        return out

    def local_matrix(self, node, index):
        if "matrix" in node:
            m = np.asarray(node["matrix"], np.float64)
            if m.shape != (16,):
                self.fail(f"nodes[{index}].matrix must have 16 numbers")
            return m.reshape(4, 4).T            # glTF matrices are column-major
        t = np.asarray(node.get("translation", [0, 0, 0]), np.float64)
        x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), np.float64)
        s = np.asarray(node.get("scale", [1, 1, 1]), np.float64)
        if t.shape != (3,) or s.shape != (3,):
            self.fail(f"nodes[{index}] has a malformed translation / scale")
        rotation = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        m = np.eye(4)
        m[:3, :3] = rotation * s[None, :]
        m[:3, 3] = t
        return m

    def primitives(self):
        out = []
        for mesh_index, world in self.instances():
            mesh = self.item("meshes", mesh_index, "node")
            for p_index, prim in enumerate(mesh.get("primitives", [])):
                where = f"meshes[{mesh_index}].primitives[{p_index}]"
                mode = prim.get("mode", TRIANGLES)
                if mode not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN):
                    continue
                out.append(self.primitive(prim, mesh.get("name", ""), world, mode, where))
        return out

    def primitive(self, prim, name, world, mode, where):
        attrs = prim.get("attributes", {})
        if "POSITION" not in attrs:
            self.fail(f"{where} has no POSITION attribute")

        def attribute(key, width):
            if key not in attrs:
                return None
            values = self.accessor(attrs[key], f"{where}.attributes.{key}")
            if values.shape[1] != width:
                self.fail(f"{where}.attributes.{key} must have {width} components, not {values.shape[1]}")
            return values

        positions = attribute("POSITION", 3)
        n = len(positions)
        normals, tangents, uvs = attribute("NORMAL", 3), attribute("TANGENT", 4), attribute("TEXCOORD_0", 2)
        for key, values in (("NORMAL", normals), ("TANGENT", tangents), ("TEXCOORD_0", uvs)):
            if values is not None and len(values) != n:
                self.fail(f"{where}.attributes.{key} has {len(values)} entries, POSITION has {n}")
        if "indices" in prim:
            indices = self.accessor(prim["indices"], f"{where}.indices").reshape(-1).astype(np.int64)
            if len(indices) and (indices.min() < 0 or indices.max() >= n):
                self.fail(f"{where} has an index out of range 0 .. {n - 1}")
        else:
            indices = np.arange(n, dtype=np.int64)
        faces = _triangles(indices, mode)

        m3 = world[:3, :3]
        mirrored = np.linalg.det(m3) < 0
        if not np.array_equal(world, np.eye(4)):
            positions = positions @ m3.T + world[:3, 3]
            if normals is not None:
                normals = _normalized(normals @ np.linalg.inv(m3))      # (M^-T n) as rows
            if tangents is not None:
                tangents = np.column_stack([_normalized(tangents[:, :3] @ m3.T),
                                            -tangents[:, 3] if mirrored else tangents[:, 3]])
            if mirrored:
                faces = faces[:, [0, 2, 1]]
        if uvs is not None:
            uvs = uvs.copy()
            uvs[:, 1] = 1.0 - uvs[:, 1]
        material = {}
        textures = {}
        if "material" in prim:
            material = self.item("materials", prim["material"], where)
            textures = self.material_textures(material, f"{where}.material")
        as32 = (lambda a: None if a is None else a.astype(np.float32))
        return Primitive(positions=as32(positions), normals=as32(normals), uvs=as32(uvs),
                         tangents=as32(tangents), faces=faces, material=material, textures=textures,
                         name=name, matrix=world, gltf=self.doc)


def _triangles(indices, mode):
    """(m, 3) triangles from an index list of the given primitive mode (4, 5 or 6)."""
    if mode == TRIANGLES:
        usable = len(indices) - len(indices) % 3
        return indices[:usable].reshape(-1, 3)
    if len(indices) < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(len(indices) - 2)
    if mode == TRIANGLE_STRIP:
        # spec 3.7.2.1: triangle k is (k, k+1, k+2) for even k, (k+1, k, k+2) for odd k
        first = np.where(k % 2 == 0, k, k + 1)
        second = np.where(k % 2 == 0, k + 1, k)
        return np.column_stack([indices[first], indices[second], indices[k + 2]])
    return np.column_stack([np.full(len(k), indices[0]), indices[k + 1], indices[k + 2]])


def _normalized(vectors):
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0)
