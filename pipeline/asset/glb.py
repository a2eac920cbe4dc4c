"""The binary glTF container (GLB): header, chunks and accessor data, read one way for everyone.

Two modes over one parser. ``strict`` (the mesh readers, :func:`pipeline.asset.gltf.read_glb`):
the first problem that stops a reader raises :class:`~pipeline.errors.UserError` naming the file;
spec deviations a reader can live with (trailing bytes, unaligned chunk lengths) pass. Tolerant
(``parallax check``): every problem is collected in :attr:`GlbContainer.problems` and parsing goes
as far as it can, so the checker can report all of them.

Spec: https://registry.khronos.org/glTF/specs/2.0/glTF-2.0.html, GLB layout section 4.4 (12-byte
header ``magic, version, length``; chunks ``length, type, data``; JSON first, optional BIN
second), accessors section 3.6 and 3.11 (normalised integers).
"""

import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn, Optional

import numpy as np

from pipeline.errors import UserError

GLB_MAGIC = 0x46546C67  # b"glTF" read as a little-endian uint32
GLB_VERSION = 2
CHUNK_JSON = 0x4E4F534A  # b"JSON"
CHUNK_BIN = 0x004E4942  # b"BIN\0"
HEADER_BYTES = 12

COMPONENT_DTYPES: dict[int, np.dtype] = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class _Unreadable(Exception):
    """An accessor the tolerant reader cannot read (its problem is reported elsewhere)."""


@dataclass
class GlbContainer:
    """A GLB split into its JSON document and binary chunk.

    Attributes
    ----------
    gltf : dict or None
        The JSON chunk (None when it does not parse; strict mode never returns None).
    binary : memoryview or None
        The BIN chunk when it is the second chunk, else None.
    problems : list of str
        Every container problem found (tolerant mode; in strict mode only the ones a reader
        tolerates, since the others raise).
    size : int
        File size in bytes.
    """

    gltf: Optional[dict]
    binary: Optional[memoryview]
    problems: list
    size: int
    _accessors: dict = field(default_factory=dict, repr=False)

    def accessor(self, index: int) -> Optional[np.ndarray]:
        """Accessor ``index`` read from the BIN chunk, or None when it cannot be read.

        Returns
        -------
        (count, components) float64 or int64, or None
            As :func:`read_accessor`; None for an accessor that is out of range, runs past its
            data or lives in an external buffer (the tolerant reader opens no other file).
        """
        if index not in self._accessors:
            self._accessors[index] = self._read(index)
        return self._accessors[index]

    def _read(self, index):
        def fail(message):
            raise _Unreadable(message)

        def view_bytes(view_index, referrer):
            view = _item(self.gltf, "bufferViews", view_index, referrer, fail)
            buffer_index = view.get("buffer")
            buf = _item(self.gltf, "buffers", buffer_index, referrer, fail)
            if buf.get("uri") is not None or buffer_index != 0 or self.binary is None:
                fail("not in the BIN chunk")
            start, length = view.get("byteOffset", 0), view.get("byteLength", 0)
            if not isinstance(start, int) or not isinstance(length, int) or start + length > len(self.binary):
                fail("runs past the BIN chunk")
            return view, self.binary[start : start + length]

        try:
            return read_accessor(self.gltf or {}, index, view_bytes, fail)
        except (_Unreadable, TypeError, ValueError):
            return None


def parse_container(data: bytes, path: Optional[Path] = None, strict: bool = True) -> GlbContainer:
    """Split GLB bytes into header, JSON chunk and BIN chunk.

    Parameters
    ----------
    data : bytes
        The whole file.
    path : pathlib.Path, optional
        The file, for error messages.
    strict : bool
        True: raise on the first problem a reader cannot get past. False: collect every
        problem in ``problems`` and return what could be read.

    Returns
    -------
    GlbContainer

    Raises
    ------
    UserError
        ``strict`` only, naming ``path``: truncated header or chunk, bad magic, version other
        than 2, JSON chunk missing, not first, not UTF-8 JSON or not an object.
    """
    problems: list[str] = []
    container = GlbContainer(None, None, problems, len(data))

    def problem(message, fatal):
        if strict and fatal:
            raise UserError(message, path)
        problems.append(message)
        return fatal

    if len(data) < HEADER_BYTES:
        problem(f"truncated GLB: the file is {len(data)} bytes, shorter than the {HEADER_BYTES}-byte header", True)
        return container
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        problem(f"bad GLB magic {bytes(data[:4])!r} (not b'glTF')", True)
        return container
    if version != GLB_VERSION:
        problem(f"GLB version {version} is not supported (only {GLB_VERSION})", True)
    if length > len(data):
        problem(f"truncated GLB: header length is {length} bytes but the file has {len(data)}", True)
    elif length < len(data):
        problem(f"header length is {length} bytes but the file has {len(data)}", False)
    end = min(length, len(data))
    chunks, offset = [], HEADER_BYTES
    view = memoryview(data)
    while offset < end:
        if offset + 8 > end:
            problem(f"truncated GLB chunk header at byte {offset}", True)
            break
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if chunk_length % 4:
            problem(f"chunk at byte {offset} has length {chunk_length}, not a multiple of 4", False)
        if start + chunk_length > end:
            problem(
                f"truncated GLB chunk at byte {offset}: needs {chunk_length} bytes, {end - start} left "
                "(it runs past the end of the file)",
                True,
            )
            break
        chunks.append((chunk_type, view[start : start + chunk_length]))
        offset = start + chunk_length + (-chunk_length % 4)
    if not chunks or chunks[0][0] != CHUNK_JSON:
        problem("the first GLB chunk is not the JSON chunk", True)
        return container
    bins = [i for i, (chunk_type, _) in enumerate(chunks) if chunk_type == CHUNK_BIN]
    if len(bins) > 1 or (bins and bins[0] != 1):
        problem("the BIN chunk must be the second chunk and appear at most once", False)
    container.binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    try:
        # (some exporters pad with NUL instead of the spec's spaces)
        gltf = json.loads(bytes(chunks[0][1]).rstrip(b"\0 ").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        problem(f"JSON chunk does not parse (bad JSON: {' '.join(str(error).split())})", True)
        return container
    if not isinstance(gltf, dict):
        problem("glTF JSON chunk is not an object", True)
        return container
    container.gltf = gltf
    return container


def _item(doc, kind, index, referrer, fail):
    items = doc.get(kind, [])
    if (
        not isinstance(items, list)
        or not isinstance(index, int)
        or isinstance(index, bool)
        or not 0 <= index < len(items)
        or not isinstance(items[index], dict)
    ):
        fail(
            f"{referrer} refers to missing {kind}[{index}] (the file has "
            f"{len(items) if isinstance(items, list) else 0})"
        )
    return items[index]


def read_accessor(
    doc: dict, index: int, view_bytes: Callable, fail: Callable[[str], NoReturn], referrer: str = "accessor"
) -> np.ndarray:
    """The data of one accessor, sparse substitution applied.

    Parameters
    ----------
    doc : dict
        The glTF JSON document.
    index : int
        Accessor index.
    view_bytes : callable
        ``view_bytes(view_index, referrer) -> (bufferView dict, bytes-like)``: the bytes of one
        bufferView (the caller decides which buffers may be read).
    fail : callable
        ``fail(message)``: raises; called on any problem.
    referrer : str
        What refers to the accessor, for messages.

    Returns
    -------
    (count, components) ndarray
        float64 for float components and for normalised integers (mapped to [0, 1] unsigned /
        [-1, 1] signed, spec 3.11); int64 for other integers.
    """
    acc = _item(doc, "accessors", index, referrer, fail)
    where = f"accessors[{index}]"
    dtype = COMPONENT_DTYPES.get(acc.get("componentType"))
    width = TYPE_SIZES.get(acc.get("type"))
    count = acc.get("count")
    if dtype is None or width is None or not isinstance(count, int) or count < 0:
        fail(f"{where} has a bad componentType / type / count")
    if "bufferView" in acc:
        view, data = view_bytes(acc["bufferView"], where)
        stride = view.get("byteStride") or dtype.itemsize * width
        if stride < dtype.itemsize * width:
            fail(
                f"bufferViews[{acc['bufferView']}].byteStride {stride} is shorter than an element "
                f"of {where} ({dtype.itemsize * width} bytes)"
            )
        offset = acc.get("byteOffset", 0)
        needed = offset + (count - 1) * stride + dtype.itemsize * width if count else 0
        if needed > len(data):
            fail(f"{where} needs {needed} bytes of bufferViews[{acc['bufferView']}], which has {len(data)}")
        if count:
            values = np.ndarray(
                (count, width), dtype, buffer=data, offset=offset, strides=(stride, dtype.itemsize)
            ).copy()
        else:
            values = np.zeros((0, width), dtype)
    else:  # all zeros (or sparse): no buffer bounds the count, so a sane cap does
        if count > 1 << 26:
            fail(
                f"{where} declares {count} elements but has no bufferView to hold them (at most "
                f"{1 << 26}): the file is damaged"
            )
        values = np.zeros((count, width), dtype)
    sparse = acc.get("sparse")
    if sparse:
        values = _apply_sparse(values, sparse, where, view_bytes, fail)
    if dtype.kind == "f":
        return values.astype(np.float64)
    if acc.get("normalized"):
        scale = float(np.iinfo(dtype).max)
        return np.maximum(values.astype(np.float64) / scale, -1.0)
    return values.astype(np.int64)


def _apply_sparse(values, sparse, where, view_bytes, fail):
    n = sparse.get("count", 0)
    idx_info, val_info = sparse.get("indices", {}), sparse.get("values", {})
    idx_dtype = COMPONENT_DTYPES.get(idx_info.get("componentType"))
    if idx_dtype is None or "bufferView" not in idx_info or "bufferView" not in val_info:
        fail(f"{where} has a malformed sparse block")
    _, idx_data = view_bytes(idx_info["bufferView"], where + ".sparse.indices")
    _, val_data = view_bytes(val_info["bufferView"], where + ".sparse.values")
    width = values.shape[1]
    try:
        idx = np.frombuffer(idx_data, idx_dtype, n, idx_info.get("byteOffset", 0)).astype(np.int64)
        new = np.frombuffer(val_data, values.dtype, n * width, val_info.get("byteOffset", 0))
    except ValueError:
        fail(f"{where} sparse data runs past its bufferView")
    if n and (idx.min() < 0 or idx.max() >= len(values)):
        fail(f"{where} sparse index out of range")
    values = values.copy()
    values[idx] = new.reshape(n, width)
    return values
