"""glTF 2.0 reader (GLB and .gltf), own code on numpy + json; the writer is
:mod:`pipeline.asset.gltf_write` (:func:`write_glb`, importable from here too).

Why our own: trimesh drops the TANGENT attribute, and the bake's output must carry the exact
MikkTSpace frame the normal map was baked in.

Conventions (``docs/CONVENTIONS.md``): in memory UVs have v up (OpenGL); glTF stores
v' = 1 - v (origin top-left). This module converts on read, the writer on write; nothing else does.
TANGENT is (T.x, T.y, T.z, w) with bitangent B = w * cross(N, T).

Spec: https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html (GLB layout section 4.4,
accessors 3.6, mesh attributes 3.7.2, node transforms 3.5).
"""

from __future__ import annotations

import base64
import json
import os
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from pipeline.asset.glb import GLB_MAGIC, parse_container, read_accessor
from pipeline.asset.gltf_write import write_glb
from pipeline.errors import UserError

__all__ = ["Primitive", "read_glb", "write_glb"]

TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6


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


def read_glb(path: str | os.PathLike) -> list[Primitive]:
    """Read every triangle primitive of a glTF 2.0 file in world space.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.glb``, or a ``.gltf`` whose buffers are data URIs or files beside it (a buffer or
        image URI that leads out of the file's folder is refused).

    Returns
    -------
    list of Primitive
        One per (node, primitive) instance of the default scene (all root nodes when the file has
        no scene; every mesh untransformed when it has no nodes). Points and lines are skipped.

    Raises
    ------
    UserError
        Naming the file, when it is malformed: bad magic, truncated chunk, bad JSON, missing or
        out-of-range accessor / bufferView / buffer, unsupported required extension, a URI
        leaving the file's folder.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise UserError(f"cannot read glTF file: {error.strerror or error}", path) from error
    if raw[:4] == struct.pack("<I", GLB_MAGIC):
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
    """JSON document and BIN chunk (memoryview or None) of GLB bytes; strict: raises UserError."""
    container = parse_container(raw, path, strict=True)
    return container.gltf, container.binary


class _Document:
    """Index-checked access to one parsed glTF document and its buffers."""

    def __init__(self, doc, bin_chunk, path):
        self.doc, self.bin_chunk, self.path = doc, bin_chunk, path
        self._buffers = {}
        version = str(doc.get("asset", {}).get("version", ""))
        if not version.startswith("2."):
            raise UserError(f"glTF asset.version {version!r} is not 2.x", path)
        # geometry is all we read: shading-only extensions are harmless, anything else is not
        unsupported = {
            e
            for e in doc.get("extensionsRequired", [])
            if e != "KHR_mesh_quantization" and not e.startswith("KHR_materials_")
        }
        if unsupported:
            raise UserError(f"required glTF extensions not supported: {', '.join(sorted(unsupported))}", path)

    def fail(self, message):
        raise UserError(message, self.path)

    def local_file(self, uri, what):
        """A relative URI as a file beside the glTF file; refused when it leads out of that folder."""
        from pipeline.asset.folder import confined_path

        return confined_path(self.path.parent, urllib.parse.unquote(uri), what, self.path)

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
            header, comma, payload = uri.partition(",")
            if not comma:
                self.fail(
                    f"buffers[{index}] data URI has no ',' before its data: write it as "
                    "data:application/octet-stream;base64,<data>"
                )
            if not header.endswith(";base64"):
                self.fail(f"buffers[{index}] data URI is not base64")
            try:
                data = memoryview(base64.b64decode(payload, validate=True))
            except ValueError as error:
                self.fail(f"buffers[{index}] data URI is not valid base64: {error}")
        elif "://" in uri:
            self.fail(f"buffers[{index}] uri {uri!r} is not a local file")
        else:
            file = self.local_file(uri, f"buffers[{index}].uri")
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
            self.fail(
                f"bufferViews[{index}] (bytes {start} .. {start + length}) runs past the end of "
                f"buffers[{view.get('buffer')}] ({len(data)} bytes)"
            )
        return view, data[start : start + length]

    def accessor(self, index, referrer):
        """Accessor data (count, components), :func:`pipeline.asset.glb.read_accessor`.

        float64 for floats and normalized ints (mapped to [0, 1] / [-1, 1] per spec 3.11), int64
        for other ints.
        """
        return read_accessor(self.doc, index, self.view_bytes, self.fail, referrer)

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
            file = self.local_file(uri, f"images[{source}].uri")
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
            return m.reshape(4, 4).T  # glTF matrices are column-major
        t = np.asarray(node.get("translation", [0, 0, 0]), np.float64)
        x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), np.float64)
        s = np.asarray(node.get("scale", [1, 1, 1]), np.float64)
        if t.shape != (3,) or s.shape != (3,):
            self.fail(f"nodes[{index}] has a malformed translation / scale")
        rotation = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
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
                normals = _normalized(normals @ np.linalg.inv(m3))  # (M^-T n) as rows
            if tangents is not None:
                tangents = np.column_stack(
                    [_normalized(tangents[:, :3] @ m3.T), -tangents[:, 3] if mirrored else tangents[:, 3]]
                )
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
        as32 = lambda a: None if a is None else a.astype(np.float32)
        return Primitive(
            positions=as32(positions),
            normals=as32(normals),
            uvs=as32(uvs),
            tangents=as32(tangents),
            faces=faces,
            material=material,
            textures=textures,
            name=name,
            matrix=world,
            gltf=self.doc,
        )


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
