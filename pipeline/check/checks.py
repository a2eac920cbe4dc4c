"""The checks of ``parallax check``: library functions over a baked asset folder.

A baked asset (docs/ASSET_FORMAT.md) is checked by :func:`check_asset`, which runs every function
in :data:`CHECKS` (plus the optional golden-render regression) and returns an :class:`AssetReport`
of :class:`CheckResult` rows. Every check can fail, and every failure message starts with the file
concerned. docs/CHECKS.md describes each check, its default threshold and what to do when it fails.

A check that cannot run because something it needs is broken (a file failed an earlier check)
reports ``skip`` naming the cause; a bug inside a check reports ``error``. Exit codes: 0 every
check passed (warnings allowed), 1 a check failed, 2 a check could not run at all (``error``).

Image arrays follow docs/CONVENTIONS.md: ``(H, W, C)``, row 0 = top = v 1, so
``dv = -drow / H`` and ``du = dcol / W``.
"""

import dataclasses
import json
import math
import os
import shutil
import struct
import subprocess
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.check.config import QUANTUM_16, CheckConfig
from pipeline.bake.meshio import file_sha256
from pipeline.conventions import MAP_FILES, NORMAL_Y, SCHEMA, SCHEMA_VERSION
from pipeline.errors import UserError

KNOWN_VERSIONS = (SCHEMA_VERSION,)
MANIFEST = "asset.json"
OPTIONAL_FILE_KEYS = ("cone",)  # written only on request (bake --cone); checked when listed
FILE_KEYS = tuple(k for k in ("mesh",) + tuple(MAP_FILES) if k not in OPTIONAL_FILE_KEYS)

# key -> (channels, bits, format) every bake writes (docs/ASSET_FORMAT.md)
EXPECTED_FORMAT = {
    "normal": (3, 16, "png"),
    "normal_derived": (3, 16, "png"),
    "depth": (1, 16, "png"),
    "height": (1, 32, "exr"),
    "normal_depth": (4, 16, "png"),
    "mask": (1, 8, "png"),
    "misses": (1, 8, "png"),
    "cone": (1, 16, "png"),
}
NORMAL_MAPS = ("normal", "normal_derived")
PADDED_MAPS = ("normal", "normal_derived", "depth", "height", "normal_depth")

STATUSES = ("pass", "warn", "skip", "fail", "error")

# Version of the Khronos validator we install and test against.
GLTF_VALIDATOR_PACKAGE = "gltf-validator@2.0.0-dev.3.10"
GLTF_VALIDATOR_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "parallax" / "node"


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CheckResult:
    """One row of the report.

    Attributes
    ----------
    name : str
        Check name (``files``, ``normal_green``, ...; docs/CHECKS.md).
    status : {'pass', 'warn', 'skip', 'fail', 'error'}
    message : str
        What was found; for failures it starts with the file concerned and says the problem.
    measured : str
        The measured value, human-readable ('' when not applicable).
    threshold : str
        The threshold it was compared with ('' when not applicable).
    advice : str
        What to do when it does not pass.
    file : str or None
        The asset file the row is about (relative to the asset folder).
    value : float or None
        The measured value as a number, for machines.
    details : dict
        Extra JSON-serialisable facts (counts, worst texel, ...).
    seconds : float
        Wall time of the check, shared equally by the rows it returned.
    """

    name: str
    status: str
    message: str = ""
    measured: str = ""
    threshold: str = ""
    advice: str = ""
    file: str = None
    value: float = None
    details: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def label(self):
        """``name`` or ``name[file]`` when the check runs once per file."""
        return f"{self.name}[{self.file}]" if self.file else self.name

    def to_dict(self):
        return {"name": self.name, "label": self.label, "status": self.status, "file": self.file,
                "message": self.message, "measured": self.measured, "value": _jsonable(self.value),
                "threshold": self.threshold, "advice": self.advice, "details": _jsonable(self.details),
                "seconds": round(self.seconds, 4)}


@dataclass(frozen=True)
class AssetReport:
    """Every check's result for one asset folder.

    Attributes
    ----------
    path : str
    results : tuple of CheckResult
    seconds : float
        Wall time of all checks.
    """

    path: str
    results: tuple
    seconds: float = 0.0

    def count(self, status):
        return sum(r.status == status for r in self.results)

    @property
    def failed(self):
        return [r for r in self.results if r.status == "fail"]

    @property
    def exit_code(self):
        """0 all passed (warnings and skips of optional checks allowed), 1 failed, 2 could not run."""
        if self.count("fail"):
            return 1
        if self.count("error"):
            return 2
        return 0

    def to_dict(self):
        return {"path": self.path, "exit_code": self.exit_code, "seconds": round(self.seconds, 3),
                "summary": {s: self.count(s) for s in STATUSES},
                "results": [r.to_dict() for r in self.results]}


class NotRun(Exception):
    """Raised inside a check when something it needs is missing: the check reports ``skip``."""


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    return value


def _fmt(x, digits=4):
    if x is None:
        return ""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return str(x)
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return f"{x:.{max(digits - 1, 1)}e}"
    return f"{x:.{digits}g}"


def _one_line(text):
    return " ".join(str(text).split())


# --------------------------------------------------------------------------------------------
# the asset: manifest + lazily decoded maps
# --------------------------------------------------------------------------------------------

class Asset:
    """A baked asset folder with its manifest parsed and maps decoded on first use.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder ``parallax bake --out`` wrote.

    Attributes
    ----------
    folder : pathlib.Path
    manifest : dict or None
        The parsed ``asset.json`` (None until :func:`check_manifest` accepted it).
    broken : dict
        file key -> reason, for files an earlier check found unusable.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.manifest = None
        self.broken = {}
        self._maps = {}
        self._glb = None

    # manifest helpers -------------------------------------------------------------------------
    def need_manifest(self):
        if self.manifest is None:
            raise NotRun(f"{MANIFEST} could not be used (see 'manifest')")
        return self.manifest

    @property
    def resolution(self):
        w, h = self.need_manifest()["resolution"]
        return int(w), int(h)

    def map_keys(self):
        """The maps to check: every required one, and the optional ones the manifest lists."""
        listed = self.need_manifest().get("files", {})
        return tuple(k for k in EXPECTED_FORMAT if k not in OPTIONAL_FILE_KEYS or k in listed)

    def file_name(self, key):
        entry = self.need_manifest().get("files", {}).get(key)
        if isinstance(entry, dict) and isinstance(entry.get("path"), str):
            return entry["path"]
        if key == "mesh":
            return self.manifest.get("mesh")
        return MAP_FILES[key]

    def file_path(self, key):
        return self.folder / self.file_name(key)

    @property
    def normal_y(self):
        return self.need_manifest()["conventions"]["normal_y"]

    # maps ---------------------------------------------------------------------------------------
    def map(self, key):
        """Decoded map ``key`` as ``(H, W, C)`` float32 (PNG scaled to [0, 1]); raises NotRun."""
        if key in self.broken:
            raise NotRun(f"{self.file_name(key)} is unusable: {self.broken[key]}")
        if key not in self._maps:
            from pipeline.asset.images import read_image
            name = self.file_name(key)
            try:
                pixels = read_image(self.file_path(key))
            except UserError as exc:
                self.broken[key] = _one_line(exc.message)
                raise NotRun(f"{name} is unusable: {self.broken[key]}") from None
            w, h = self.resolution
            channels = EXPECTED_FORMAT[key][0]
            if pixels.shape != (h, w, channels):
                self.broken[key] = (f"{pixels.shape[1]}x{pixels.shape[0]}x{pixels.shape[2]}, expected "
                                    f"{w}x{h}x{channels}")
                raise NotRun(f"{name} is unusable: {self.broken[key]}")
            self._maps[key] = pixels
        return self._maps[key]

    def covered(self):
        """(H, W) bool: texels covered by a low-poly triangle (``mask.png`` > 0.5)."""
        return self.map("mask")[:, :, 0] > 0.5

    def missed(self):
        """(H, W) bool: covered texels whose ray missed (``misses.png`` > 0.5)."""
        return self.map("misses")[:, :, 0] > 0.5

    def hit(self):
        """(H, W) bool: covered texels whose ray hit the high-poly."""
        return self.covered() & ~self.missed()

    def normals(self, key):
        """Decoded tangent-space normals ``(H, W, 3)`` float64 with +y = +bitangent (+v).

        ``dx`` maps have their green flipped back, so callers see one frame.
        """
        n = self.map(key).astype(np.float64) * 2.0 - 1.0
        if self.normal_y == "dx":
            n[:, :, 1] *= -1.0
        return n

    def glb(self):
        """The parsed GLB (:class:`GlbFile`); raises NotRun when it is unusable."""
        if "mesh" in self.broken:
            raise NotRun(f"{self.file_name('mesh')} is unusable: {self.broken['mesh']}")
        if self._glb is None:
            path = self.file_path("mesh")
            try:
                data = path.read_bytes()
            except OSError as exc:
                self.broken["mesh"] = exc.strerror or "cannot read"
                raise NotRun(f"{self.file_name('mesh')} is unusable: {self.broken['mesh']}") from None
            self._glb = parse_glb(data)
        return self._glb


# --------------------------------------------------------------------------------------------
# GLB structure (our own reader: it must survive any corruption and report what it found)
# --------------------------------------------------------------------------------------------

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
                    5125: np.uint32, 5126: np.float32}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
ATTRIBUTE_TYPES = {"POSITION": "VEC3", "NORMAL": "VEC3", "TANGENT": "VEC4", "TEXCOORD_0": "VEC2"}


@dataclass
class GlbFile:
    """A GLB split into its JSON and binary chunk, with every structural problem found.

    Attributes
    ----------
    gltf : dict or None
        The JSON chunk (None when it does not parse).
    binary : bytes
        The BIN chunk ('' when absent).
    problems : list of str
        Structural violations of glTF 2.0 (empty: valid as far as we check).
    size : int
        File size in bytes.
    """

    gltf: dict
    binary: bytes
    problems: list
    size: int
    _accessors: dict = field(default_factory=dict)

    def accessor(self, index):
        """Accessor ``index`` as ``(count, components)`` array (normalised ints scaled); None if unreadable."""
        if index not in self._accessors:
            self._accessors[index] = _read_accessor(self.gltf, self.binary, index)
        return self._accessors[index]


def parse_glb(data):
    """Split a GLB and check its structure against the glTF 2.0 specification.

    Checks the 12-byte header (magic, version 2, length), chunk layout and alignment, the JSON
    (``asset.version``), buffer / bufferView / accessor bounds, mesh primitives (attribute types,
    equal counts, indices in range, triangle count), nodes, scenes, materials, textures and images.

    Parameters
    ----------
    data : bytes

    Returns
    -------
    GlbFile
    """
    problems = []
    glb = GlbFile(None, b"", problems, len(data))
    if len(data) < 12:
        problems.append(f"file is {len(data)} bytes, shorter than the 12-byte GLB header")
        return glb
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        problems.append(f"header magic is {magic!r}, not b'glTF'")
        return glb
    if version != 2:
        problems.append(f"GLB container version is {version}, not 2")
    if length != len(data):
        problems.append(f"header length is {length} bytes but the file has {len(data)}")
    offset, chunks = 12, []
    end = min(length, len(data))
    while offset < end:
        if offset + 8 > end:
            problems.append(f"truncated chunk header at byte {offset}")
            break
        clen, ctype = struct.unpack_from("<II", data, offset)
        if clen % 4:
            problems.append(f"chunk at byte {offset} has length {clen}, not a multiple of 4")
        if offset + 8 + clen > end:
            problems.append(f"chunk at byte {offset} ({clen} bytes) runs past the end of the file")
            break
        chunks.append((ctype, data[offset + 8: offset + 8 + clen]))
        offset += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        problems.append("first chunk is not the JSON chunk")
        return glb
    bins = [c for t, c in chunks[1:] if t == CHUNK_BIN]
    if len(bins) > 1 or (bins and chunks[1][0] != CHUNK_BIN):
        problems.append("the BIN chunk must be the second chunk and appear at most once")
    glb.binary = bins[0] if bins else b""
    try:
        gltf = json.loads(chunks[0][1].decode("utf-8").rstrip(" \x00"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        problems.append(f"JSON chunk does not parse ({_one_line(exc)})")
        return glb
    if not isinstance(gltf, dict):
        problems.append("JSON chunk is not an object")
        return glb
    glb.gltf = gltf
    _check_gltf_json(glb)
    return glb


def _list(gltf, key, problems):
    value = gltf.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        problems.append(f"'{key}' must be an array of objects")
        return []
    return value


def _ref(index, items, what, where, problems):
    if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(items):
        problems.append(f"{where} refers to {what} {index!r}, but there are {len(items)}")
        return False
    return True


def _check_gltf_json(glb):
    gltf, problems = glb.gltf, glb.problems
    asset = gltf.get("asset")
    if not isinstance(asset, dict) or asset.get("version") != "2.0":
        problems.append(f"asset.version is {None if not isinstance(asset, dict) else asset.get('version')!r}, "
                        "not '2.0'")
    buffers = _list(gltf, "buffers", problems)
    views = _list(gltf, "bufferViews", problems)
    accessors = _list(gltf, "accessors", problems)
    meshes = _list(gltf, "meshes", problems)
    nodes = _list(gltf, "nodes", problems)
    scenes = _list(gltf, "scenes", problems)
    materials = _list(gltf, "materials", problems)
    textures = _list(gltf, "textures", problems)
    images = _list(gltf, "images", problems)
    samplers = _list(gltf, "samplers", problems)

    for i, buf in enumerate(buffers):
        n = buf.get("byteLength")
        if not isinstance(n, int) or n < 1:
            problems.append(f"buffers[{i}].byteLength is {n!r}")
            continue
        if "uri" not in buf:
            if i != 0:
                problems.append(f"buffers[{i}] has no uri; only buffer 0 may use the BIN chunk")
            elif not (n <= len(glb.binary) <= n + 3):
                problems.append(f"buffers[0].byteLength is {n} but the BIN chunk has {len(glb.binary)} bytes")
    for i, view in enumerate(views):
        where = f"bufferViews[{i}]"
        if not _ref(view.get("buffer"), buffers, "buffer", where, problems):
            continue
        off, n = view.get("byteOffset", 0), view.get("byteLength")
        size = buffers[view["buffer"]].get("byteLength", 0)
        if not isinstance(n, int) or n < 1 or not isinstance(off, int) or off < 0:
            problems.append(f"{where} has byteOffset {off!r}, byteLength {n!r}")
        elif isinstance(size, int) and off + n > size:
            problems.append(f"{where} (bytes {off}..{off + n}) runs past its buffer's {size} bytes")
        stride = view.get("byteStride")
        if stride is not None and (not isinstance(stride, int) or not 4 <= stride <= 252 or stride % 4):
            problems.append(f"{where}.byteStride is {stride!r}; must be 4..252 and a multiple of 4")
    for i, acc in enumerate(accessors):
        where = f"accessors[{i}]"
        ctype, atype, count = acc.get("componentType"), acc.get("type"), acc.get("count")
        if ctype not in COMPONENT_DTYPES or atype not in TYPE_SIZES or not isinstance(count, int) or count < 1:
            problems.append(f"{where} has componentType {ctype!r}, type {atype!r}, count {count!r}")
            continue
        if "bufferView" not in acc:
            continue  # all zeros (or sparse): valid, nothing to bound
        if not _ref(acc["bufferView"], views, "bufferView", where, problems):
            continue
        view = views[acc["bufferView"]]
        csize = np.dtype(COMPONENT_DTYPES[ctype]).itemsize
        esize = csize * TYPE_SIZES[atype]
        stride = view.get("byteStride") or esize
        off = acc.get("byteOffset", 0)
        vlen = view.get("byteLength", 0)
        if not isinstance(off, int) or off < 0 or off % csize:
            problems.append(f"{where}.byteOffset {off!r} is not a multiple of its component size {csize}")
            continue
        if isinstance(vlen, int) and off + stride * (count - 1) + esize > vlen:
            problems.append(f"{where} ({count} x {atype}) runs past its bufferView's {vlen} bytes")
        for key in ("min", "max"):
            if key in acc and (not isinstance(acc[key], list) or len(acc[key]) != TYPE_SIZES[atype]):
                problems.append(f"{where}.{key} must have {TYPE_SIZES[atype]} entries")
    if not meshes:
        problems.append("the file has no meshes")
    for m, mesh in enumerate(meshes):
        prims = mesh.get("primitives")
        if not isinstance(prims, list) or not prims:
            problems.append(f"meshes[{m}] has no primitives")
            continue
        for p, prim in enumerate(prims):
            _check_primitive(glb, f"meshes[{m}].primitives[{p}]", prim, accessors, materials)
    for i, node in enumerate(nodes):
        if "mesh" in node:
            _ref(node["mesh"], meshes, "mesh", f"nodes[{i}]", problems)
        for child in node.get("children", []):
            _ref(child, nodes, "node", f"nodes[{i}].children", problems)
    for i, scene in enumerate(scenes):
        for n in scene.get("nodes", []):
            _ref(n, nodes, "node", f"scenes[{i}].nodes", problems)
    if "scene" in gltf:
        _ref(gltf["scene"], scenes, "scene", "scene", problems)
    for i, mat in enumerate(materials):
        for key in ("normalTexture", "occlusionTexture", "emissiveTexture"):
            if key in mat:
                _ref(mat[key].get("index") if isinstance(mat[key], dict) else None, textures, "texture",
                     f"materials[{i}].{key}", problems)
    for i, tex in enumerate(textures):
        if "source" in tex:
            _ref(tex["source"], images, "image", f"textures[{i}]", problems)
        if "sampler" in tex:
            _ref(tex["sampler"], samplers, "sampler", f"textures[{i}]", problems)
    for i, img in enumerate(images):
        if "bufferView" in img:
            if _ref(img["bufferView"], views, "bufferView", f"images[{i}]", problems) and "mimeType" not in img:
                problems.append(f"images[{i}] is in a bufferView but has no mimeType")
        elif "uri" not in img:
            problems.append(f"images[{i}] has neither a bufferView nor a uri")


def _check_primitive(glb, where, prim, accessors, materials):
    problems = glb.problems
    attrs = prim.get("attributes")
    if not isinstance(attrs, dict) or "POSITION" not in attrs:
        problems.append(f"{where} has no POSITION attribute")
        return
    counts = {}
    for name, index in attrs.items():
        if not _ref(index, accessors, "accessor", f"{where}.attributes.{name}", problems):
            continue
        acc = accessors[index]
        want = ATTRIBUTE_TYPES.get(name)
        if want and (acc.get("type") != want or acc.get("componentType") != 5126):
            if not (name == "TEXCOORD_0" and acc.get("type") == "VEC2" and acc.get("normalized")):
                problems.append(f"{where}.attributes.{name} is {acc.get('type')}/{acc.get('componentType')}, "
                                f"expected {want}/5126 (float)")
        counts[name] = acc.get("count")
    if len(set(counts.values())) > 1:
        problems.append(f"{where} attributes have different counts: {counts}")
    if "material" in prim:
        _ref(prim["material"], materials, "material", where, problems)
    mode = prim.get("mode", 4)
    if mode not in range(7):
        problems.append(f"{where}.mode is {mode!r}")
    if "indices" in prim and _ref(prim["indices"], accessors, "accessor", f"{where}.indices", problems):
        acc = accessors[prim["indices"]]
        if acc.get("type") != "SCALAR" or acc.get("componentType") not in (5121, 5123, 5125):
            problems.append(f"{where}.indices must be unsigned integer SCALARs")
            return
        if mode == 4 and acc.get("count", 0) % 3:
            problems.append(f"{where}: {acc.get('count')} indices is not a multiple of 3 (triangles)")
        idx = glb.accessor(prim["indices"])
        n = counts.get("POSITION")
        if idx is not None and isinstance(n, int) and idx.size and int(idx.max()) >= n:
            problems.append(f"{where}.indices reach {int(idx.max())} but there are {n} vertices")


def _read_accessor(gltf, binary, index):
    try:
        acc = gltf["accessors"][index]
        dtype = np.dtype(COMPONENT_DTYPES[acc["componentType"]]).newbyteorder("<")
        ncomp, count = TYPE_SIZES[acc["type"]], acc["count"]
        if "bufferView" not in acc:
            return np.zeros((count, ncomp), np.float32)
        view = gltf["bufferViews"][acc["bufferView"]]
        if gltf["buffers"][view["buffer"]].get("uri") is not None:
            return None  # external buffers are not ours to read
        base = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        esize = dtype.itemsize * ncomp
        stride = view.get("byteStride") or esize
        if base + stride * (count - 1) + esize > len(binary):
            return None
        raw = np.ndarray((count, ncomp), dtype=dtype, buffer=binary, offset=base,
                         strides=(stride, dtype.itemsize))
        out = np.array(raw)
        if acc.get("normalized") and dtype.kind in "iu":
            top = float(np.iinfo(dtype).max)
            out = np.maximum(out.astype(np.float64) / top, -1.0).astype(np.float32)
        return out
    except (KeyError, IndexError, TypeError, ValueError):
        return None


def glb_primitives(glb):
    """The triangle primitives of a parsed GLB, read straight from the file (no UV conversion).

    Returns
    -------
    list of dict
        ``{'where': str, 'attributes': {name: (n, k) array}, 'indices': (m,) uint32 or None}``.
    """
    out = []
    if glb.gltf is None:
        return out
    for m, mesh in enumerate(glb.gltf.get("meshes", []) if isinstance(glb.gltf.get("meshes"), list) else []):
        for p, prim in enumerate(mesh.get("primitives", []) if isinstance(mesh, dict) else []):
            if not isinstance(prim, dict) or prim.get("mode", 4) != 4:
                continue
            attrs = {}
            for name, index in (prim.get("attributes") or {}).items():
                arr = glb.accessor(index) if isinstance(index, int) else None
                if arr is not None:
                    attrs[name] = arr
            idx = glb.accessor(prim["indices"]) if isinstance(prim.get("indices"), int) else None
            out.append({"where": f"meshes[{m}].primitives[{p}]", "attributes": attrs,
                        "indices": None if idx is None else idx[:, 0].astype(np.int64)})
    return out


# --------------------------------------------------------------------------------------------
# the checks
# --------------------------------------------------------------------------------------------

def _result(name, ok, message, measured="", threshold="", advice="", file=None, value=None, details=None,
            warn=False):
    status = "pass" if ok else ("warn" if warn else "fail")
    return CheckResult(name, status, message, measured, threshold, advice, file, value, details or {})


def check_manifest(asset, config):
    """``asset.json`` exists, parses, has schema ``parallax-asset`` at a known version and the keys
    every other check reads (resolution, padding, conventions.normal_y, height, parallax, stats, files)."""
    name, advice = "manifest", "re-bake with `parallax bake`, or restore asset.json from the bake"
    path = asset.folder / MANIFEST
    if not path.is_file():
        return _result(name, False, f"{MANIFEST}: not found in {asset.folder}", advice=advice, file=MANIFEST)
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return _result(name, False, f"{MANIFEST}: does not parse as JSON ({_one_line(exc)})", advice=advice,
                       file=MANIFEST)
    if not isinstance(manifest, dict):
        return _result(name, False, f"{MANIFEST}: is not a JSON object", advice=advice, file=MANIFEST)
    schema, version = manifest.get("schema"), manifest.get("version")
    measured = f"{schema} v{version}"
    threshold = f"{SCHEMA} v{'/'.join(map(str, KNOWN_VERSIONS))}"
    if schema != SCHEMA:
        return _result(name, False, f"{MANIFEST}: schema is {schema!r}, not {SCHEMA!r}", measured, threshold,
                       "this is not a parallax asset folder, or it was written by another tool", MANIFEST)
    if version not in KNOWN_VERSIONS:
        return _result(name, False, f"{MANIFEST}: schema version {version!r} is not known to this parallax "
                       f"(knows {', '.join(map(str, KNOWN_VERSIONS))})", measured, threshold,
                       "upgrade parallax, or re-bake the asset with this version", MANIFEST)
    problems = []

    def need(obj, key, kind, where):
        value = obj.get(key) if isinstance(obj, dict) else None
        if not isinstance(value, kind) or isinstance(value, bool):
            problems.append(f"{where}{key}")
            return None
        return value

    res = need(manifest, "resolution", list, "")
    if res is not None and not (len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
        problems.append("resolution (must be [width, height])")
    pad = need(manifest, "padding", int, "")
    if pad is not None and pad < 0:
        problems.append("padding (must be >= 0)")
    need(manifest, "mesh", str, "")
    conv = need(manifest, "conventions", dict, "")
    if conv is not None and conv.get("normal_y") not in NORMAL_Y:
        problems.append(f"conventions.normal_y (is {conv.get('normal_y')!r}, must be one of {', '.join(NORMAL_Y)})")
    height = need(manifest, "height", dict, "")
    if height is not None:
        for key in ("min", "max"):
            need(height, key, (int, float), "height.")
    par = need(manifest, "parallax", dict, "")
    if par is not None:
        for key in ("height_scale_uv", "uv_per_object_unit", "depth_of_zero_height"):
            need(par, key, (int, float), "parallax.")
    stats = need(manifest, "stats", dict, "")
    if stats is not None:
        for key in ("texels", "covered", "misses"):
            need(stats, key, int, "stats.")
        for key in ("coverage", "miss_rate"):
            need(stats, key, (int, float), "stats.")
    files = need(manifest, "files", dict, "")
    if files is not None:
        for key in FILE_KEYS:
            if not isinstance(files.get(key), dict) or not isinstance(files[key].get("path"), str):
                problems.append(f"files.{key}")
    if problems:
        return _result(name, False, f"{MANIFEST}: missing or invalid key(s): {', '.join(problems)}",
                       measured, threshold, advice, MANIFEST)
    asset.manifest = manifest
    return _result(name, True, f"{MANIFEST}: {SCHEMA} version {version}, asset {manifest.get('name')!r}",
                   measured, threshold, advice, MANIFEST)


def check_files(asset, config):
    """Every file the manifest lists exists, inside the folder, with the recorded size and SHA-256."""
    manifest = asset.need_manifest()
    results = []
    advice = ("a file was edited, truncated or replaced after the bake: re-bake, or restore the folder "
              "as one unit (never edit single maps)")
    for key in FILE_KEYS + tuple(k for k in OPTIONAL_FILE_KEYS if k in manifest["files"]):
        entry = manifest["files"][key]
        rel = entry["path"]
        path = asset.folder / rel
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            asset.broken[key] = "path leaves the asset folder"
            results.append(_result("files", False, f"{rel}: listed path leaves the asset folder", file=rel,
                                   advice="file paths in asset.json must be relative names inside the folder"))
            continue
        if not path.is_file():
            asset.broken[key] = "missing"
            results.append(_result("files", False, f"{rel}: listed in {MANIFEST} but missing", file=rel,
                                   advice=advice))
            continue
        size, digest = path.stat().st_size, file_sha256(path)
        problems = []
        if entry.get("bytes") != size:
            problems.append(f"size is {size} bytes, {MANIFEST} says {entry.get('bytes')}")
        if entry.get("sha256") != digest:
            problems.append(f"SHA-256 {digest[:12]}... does not match {MANIFEST} ({str(entry.get('sha256'))[:12]}...)")
        results.append(_result("files", not problems,
                               f"{rel}: " + ("; ".join(problems) if problems else f"{size} bytes, SHA-256 matches"),
                               measured=f"{digest[:12]}", threshold=f"{str(entry.get('sha256'))[:12]}",
                               advice=advice, file=rel, value=size, details={"sha256": digest, "bytes": size}))
    if manifest.get("mesh") != manifest["files"]["mesh"]["path"]:
        results.append(_result("files", False, f"{MANIFEST}: mesh is {manifest.get('mesh')!r} but files.mesh.path "
                               f"is {manifest['files']['mesh']['path']!r}", advice=advice, file=MANIFEST))
    return results


def check_formats(asset, config):
    """Every map's header: width x height = the manifest's resolution; channels, bit depth and format
    as ASSET_FORMAT.md prescribes and as its ``files`` entry records."""
    from pipeline.asset.images import image_info
    manifest = asset.need_manifest()
    w, h = asset.resolution
    results = []
    for key in asset.map_keys():
        channels, bits, fmt = EXPECTED_FORMAT[key]
        rel = asset.file_name(key)
        if key in asset.broken:
            results.append(CheckResult("formats", "skip", f"{rel}: not checked ({asset.broken[key]})", file=rel))
            continue
        try:
            info = image_info(asset.file_path(key))
        except UserError as exc:
            asset.broken[key] = _one_line(exc.message)
            results.append(_result("formats", False, f"{rel}: cannot read the image header ({asset.broken[key]})",
                                   advice="the file is not a readable image: re-bake", file=rel))
            continue
        entry = manifest["files"][key]
        got_fmt = "exr" if info.format == "openexr" else info.format
        measured = f"{info.width}x{info.height} {info.channels}ch {info.bits}-bit {got_fmt}"
        threshold = f"{w}x{h} {channels}ch {bits}-bit {fmt}"
        problems = []
        if (info.width, info.height) != (w, h):
            problems.append(f"is {info.width}x{info.height}, the manifest's resolution is {w}x{h}")
        if info.channels != channels:
            problems.append(f"has {info.channels} channels, expected {channels}")
        if info.bits != bits:
            problems.append(f"is {info.bits}-bit, expected {bits}-bit")
        if got_fmt != fmt:
            problems.append(f"is {got_fmt}, expected {fmt}")
        if info.palette:
            problems.append("is palettised")
        recorded = {k: entry.get(k) for k in ("width", "height", "channels", "bits")}
        actual = {"width": info.width, "height": info.height, "channels": info.channels, "bits": info.bits}
        wrong = [f"{k} {recorded[k]} (file: {actual[k]})" for k in recorded if recorded[k] != actual[k]]
        if wrong:
            problems.append(f"{MANIFEST} records {', '.join(wrong)}")
        if problems:
            asset.broken.setdefault(key, "; ".join(problems))
        results.append(_result("formats", not problems, f"{rel}: " + ("; ".join(problems) or measured),
                               measured, threshold, "re-bake: maps must all have the manifest's resolution and "
                               "the bit depth of ASSET_FORMAT.md (16-bit normal/depth, float EXR height)", rel))
    return results


def check_decode(asset, config):
    """Every map decodes completely (a truncated or corrupt PNG/EXR fails here)."""
    results = []
    for key in asset.map_keys():
        rel = asset.file_name(key)
        if key in asset.broken:
            results.append(CheckResult("decode", "skip", f"{rel}: not decoded ({asset.broken[key]})", file=rel))
            continue
        try:
            pixels = asset.map(key)
        except NotRun as exc:
            results.append(_result("decode", False, f"{rel}: cannot be decoded: {asset.broken.get(key, exc)}",
                                   advice="the file is truncated or corrupt: re-bake", file=rel))
            continue
        results.append(_result("decode", True, f"{rel}: {pixels.shape[1]}x{pixels.shape[0]}x{pixels.shape[2]} decoded",
                               file=rel))
    return results


def check_finite(asset, config):
    """No NaN or Inf in any map."""
    results = []
    for key in asset.map_keys():
        rel = asset.file_name(key)
        try:
            pixels = asset.map(key)
        except NotRun as exc:
            results.append(CheckResult("finite", "skip", str(exc), file=rel))
            continue
        bad = ~np.isfinite(pixels)
        n = int(bad.any(axis=2).sum())
        msg = f"{rel}: no NaN or Inf"
        details = {}
        if n:
            r, c = np.argwhere(bad.any(axis=2))[0]
            msg = (f"{rel}: {n} texel(s) hold NaN or Inf ({int(np.isnan(pixels).sum())} NaN, "
                   f"{int(np.isinf(pixels).sum())} Inf values), first at row {r}, column {c}")
            details = {"texels": n, "first": [int(r), int(c)]}
        results.append(_result("finite", n == 0, msg, str(n), "0", "a ray or division produced NaN/Inf: re-bake; "
                               "if it persists, report the inputs (degenerate low-poly triangles are the usual cause)",
                               rel, n, details))
    return results


def check_height_range(asset, config):
    """The manifest's ``height.min/max`` equal the measured range of ``height.exr`` over covered texels
    that hit, and ``parallax.depth_of_zero_height`` / ``height_scale_uv`` follow from it."""
    manifest = asset.need_manifest()
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit()
    rel = asset.file_name("height")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    advice = "asset.json and height.exr disagree: re-bake (do not edit maps or the manifest by hand)"
    values = height[hit & np.isfinite(height)]
    if values.size == 0:
        return _result("height_range", False, f"{rel}: no covered texel hit the high-poly, no height range",
                       advice="check the high/low pairing and --front/--back distances", file=rel)
    mmin, mmax = float(values.min()), float(values.max())
    scale = max(hmax - hmin, 1.0 if hmax == hmin else 0.0)
    tol = config.height_range_tolerance * scale
    err = max(abs(mmin - hmin), abs(mmax - hmax))
    problems = []
    if err > tol:
        problems.append(f"covered texels range over [{_fmt(mmin)}, {_fmt(mmax)}] but {MANIFEST} records "
                        f"[{_fmt(hmin)}, {_fmt(hmax)}]")
    par = manifest["parallax"]
    if hmax > hmin:
        d0 = min(max(hmax / (hmax - hmin), 0.0), 1.0)
        if abs(float(par["depth_of_zero_height"]) - d0) > 1e-6 + config.height_range_tolerance:
            problems.append(f"parallax.depth_of_zero_height is {_fmt(par['depth_of_zero_height'])}, "
                            f"the range gives {_fmt(d0)}")
    hs = (hmax - hmin) * float(par["uv_per_object_unit"])
    if abs(float(par["height_scale_uv"]) - hs) > 1e-6 * max(1.0, abs(hs)) + config.height_range_tolerance * abs(hs):
        problems.append(f"parallax.height_scale_uv is {_fmt(par['height_scale_uv'])}, (max - min) * "
                        f"uv_per_object_unit gives {_fmt(hs)}")
    return _result("height_range", not problems, f"{rel}: " + ("; ".join(problems) or
                   f"range [{_fmt(mmin)}, {_fmt(mmax)}] matches {MANIFEST}"),
                   _fmt(err), f"<= {_fmt(tol)}", advice, rel, err,
                   {"measured": [mmin, mmax], "recorded": [hmin, hmax]})


def check_depth(asset, config):
    """``depth.png`` lies in [0, 1] and equals (h_max - h) / (h_max - h_min) of ``height.exr`` on covered
    texels that hit, within ``depth_tolerance`` (16-bit quantisation)."""
    manifest = asset.need_manifest()
    depth = asset.map("depth")[:, :, 0].astype(np.float64)
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit() & np.isfinite(height) & np.isfinite(depth)
    rel = asset.file_name("depth")
    hmin, hmax = float(manifest["height"]["min"]), float(manifest["height"]["max"])
    out_of_range = int(((depth < 0) | (depth > 1)).sum())
    if hmax > hmin:
        expected = np.clip((hmax - height) / (hmax - hmin), 0.0, 1.0)
    else:
        expected = np.zeros_like(height)
    err = np.abs(depth - expected)
    err[~hit] = 0.0
    worst = float(err.max()) if hit.any() else 0.0
    n_bad = int((err > config.depth_tolerance).sum())
    problems = []
    if out_of_range:
        problems.append(f"{out_of_range} texel(s) outside [0, 1]")
    if n_bad:
        r, c = np.unravel_index(int(np.argmax(err)), err.shape)
        problems.append(f"{n_bad} covered texel(s) differ from (h_max - h) / (h_max - h_min) of "
                        f"{asset.file_name('height')} by more than {_fmt(config.depth_tolerance)} "
                        f"(worst {_fmt(worst)} at row {r}, column {c}: depth {_fmt(depth[r, c])}, "
                        f"expected {_fmt(expected[r, c])})")
        if hit.sum() and n_bad > 0.5 * hit.sum():
            inverted = np.abs(depth - (1.0 - expected))[hit].max()
            if inverted <= config.depth_tolerance * 2:
                problems.append("depth looks inverted (white = highest): depth must be white = deep")
    msg = f"{rel}: " + ("; ".join(problems) or f"matches height within {_fmt(worst)} on {int(hit.sum())} texels")
    return _result("depth", not problems, msg, _fmt(worst), f"<= {_fmt(config.depth_tolerance)}",
                   "depth.png does not follow height.exr and the recorded range: re-bake; a tool that rewrote "
                   "depth.png may have rescaled, inverted or 8-bit quantised it", rel, worst,
                   {"texels_over": n_bad, "out_of_range": out_of_range})


def check_pack(asset, config):
    """``normal_depth.png`` is exactly ``normal.png`` (RGB) and ``depth.png`` (A)."""
    pack = asset.map("normal_depth")
    normal = asset.map("normal")
    depth = asset.map("depth")
    rel = asset.file_name("normal_depth")
    d_rgb = float(np.abs(pack[:, :, :3] - normal).max()) * 65535.0
    d_a = float(np.abs(pack[:, :, 3:] - depth).max()) * 65535.0
    worst = max(d_rgb, d_a)
    ok = worst <= 0.5
    msg = (f"{rel}: RGB equals {asset.file_name('normal')} and A equals {asset.file_name('depth')}" if ok else
           f"{rel}: differs from its sources by up to {d_rgb:.0f} (RGB vs {asset.file_name('normal')}) and "
           f"{d_a:.0f} (A vs {asset.file_name('depth')}) 16-bit steps")
    return _result("pack", ok, msg, f"{worst:.0f} steps", "0 steps",
                   "the packed texture is stale or was rebuilt separately: re-bake", rel, worst)


def check_normal_unit(asset, config):
    """Every texel of each normal map decodes (n = 2 rgb - 1) to unit length within
    ``normal_length_tolerance`` and has tangent-space z > ``normal_min_z``."""
    results = []
    for key in NORMAL_MAPS:
        rel = asset.file_name(key)
        try:
            n = asset.normals(key)
        except NotRun as exc:
            results.append(CheckResult("normal_unit", "skip", str(exc), file=rel))
            results.append(CheckResult("normal_z", "skip", str(exc), file=rel))
            continue
        length_err = np.abs(np.sqrt((n * n).sum(axis=2)) - 1.0)
        worst = float(np.nanmax(length_err))
        bad = int((length_err > config.normal_length_tolerance).sum())
        msg = f"{rel}: all texels unit length within {_fmt(worst)}"
        if bad:
            r, c = np.unravel_index(int(np.nanargmax(length_err)), length_err.shape)
            msg = (f"{rel}: {bad} texel(s) are not unit length (worst | |n| - 1 | = {_fmt(worst)} at row {r}, "
                   f"column {c}, rgb {np.round(asset.map(key)[r, c], 4).tolist()})")
        results.append(_result("normal_unit", bad == 0, msg, _fmt(worst), f"<= {_fmt(config.normal_length_tolerance)}",
                               "the map was not normalised before encoding, was 8-bit quantised, resized or "
                               "blurred: re-bake; never resample a normal map without renormalising", rel, worst,
                               {"texels_over": bad}))
        z = n[:, :, 2]
        zmin = float(np.nanmin(z))
        bad = int((z <= config.normal_min_z).sum())
        fraction = bad / z.size
        ok = fraction <= config.normal_z_max_fraction
        msg = f"{rel}: every texel has z > {_fmt(config.normal_min_z)} (min {_fmt(zmin)})"
        if bad:
            r, c = np.unravel_index(int(np.nanargmin(z)), z.shape)
            msg = (f"{rel}: {bad} texel(s) ({fraction:.2%}) point into the surface (z <= {_fmt(config.normal_min_z)}; "
                   f"min z = {_fmt(zmin)} at row {r}, column {c})")
        threshold = f"z > {_fmt(config.normal_min_z)}" + (
            f" on {1 - config.normal_z_max_fraction:.2%}" if config.normal_z_max_fraction else "")
        results.append(_result("normal_z", ok, msg, _fmt(zmin), threshold,
                               "the blue channel is inverted or it is not a tangent-space map (object-space maps "
                               "have z < 0): re-bake; a few such texels are rays that hit the high-poly's far "
                               "side: shorten --front/--back or use a cage, or allow them with "
                               "normal_z_max_fraction", rel, zmin, {"texels_over": bad, "fraction": fraction}))
    return results


def height_gradient(height, valid):
    """Central-difference gradient of a height map in UV space.

    Parameters
    ----------
    height : (H, W) float64
        Row 0 = v 1 (docs/CONVENTIONS.md).
    valid : (H, W) bool
        Texels whose height is meaningful.

    Returns
    -------
    dh_du, dh_dv : (H, W) float64
        Object units per UV unit; ``dh_dv`` > 0 where the surface rises towards the TOP of the image.
    interior : (H, W) bool
        Texels where both are defined (the texel and its 4 neighbours valid).
    """
    h_, w_ = height.shape
    interior = np.zeros_like(valid)
    interior[1:-1, 1:-1] = (valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1]
                            & valid[1:-1, :-2] & valid[1:-1, 2:])
    dh_du = np.zeros_like(height)
    dh_dv = np.zeros_like(height)
    dh_du[:, 1:-1] = (height[:, 2:] - height[:, :-2]) * 0.5 * w_    # dc = 1 texel = 1 / W in u
    dh_dv[1:-1, :] = -(height[2:, :] - height[:-2, :]) * 0.5 * h_   # dr = 1 texel = -1 / H in v
    return dh_du, dh_dv, interior


def _pearson(a, b):
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else float("nan")


def surface_normals(asset, height, valid):
    """Tangent-space normals of the displaced low-poly ``P + h N`` predicted from the height map.

    The low-poly is rasterised again from the GLB (positions, normals, tangents per covered texel);
    each texel's surface point is S = P + h * normalize(N) with h from ``height``; S_u and S_v are
    central differences along columns (+u) and rows (dv = -1 / H per row); the object-space normal
    w * (S_u x S_v) (w flips it back on mirrored charts, where T x B = -N) is expressed in the
    pixel tangent frame exactly as the bake does (``pipeline.maps.world_to_tangent``). Unlike the
    UV-gradient model this keeps the h * dN/du term, which dominates on coarse, curved low-polys.

    Parameters
    ----------
    asset : Asset
    height : (H, W) float64
        Object units, + outward; row 0 = v 1.
    valid : (H, W) bool
        Texels whose height is meaningful.

    Returns
    -------
    normals : (H, W, 3) float64
        Unit predicted tangent-space normals (+y = +B), zero outside ``interior``.
    interior : (H, W) bool
        Texels covered by the rasterised mesh with all 4 neighbours valid and covered too.
    """
    from pipeline.geometry import maps
    from pipeline.asset.gltf import read_glb
    from pipeline.geometry.raster import rasterize

    prims = read_glb(asset.file_path("mesh"))
    w_, h_ = asset.resolution
    flat = h_ * w_
    p = np.zeros((flat, 3))
    nrm = np.zeros((flat, 3))
    tan = np.zeros((flat, 3))
    sign = np.zeros(flat)
    covered = np.zeros(flat, bool)
    for prim in prims:
        if prim.uvs is None or prim.normals is None or prim.tangents is None:
            raise NotRun(f"{asset.file_name('mesh')} lacks TEXCOORD_0, NORMAL or TANGENT")
        f = np.asarray(prim.faces, np.int64)
        idx, face, bary = rasterize(prim.uvs[f].astype(np.float64), w_, h_)
        p[idx] = maps.interpolate(prim.positions.astype(np.float64), f, face, bary)
        nrm[idx] = maps.interpolate(prim.normals.astype(np.float64), f, face, bary)
        tan[idx] = maps.interpolate(prim.tangents[:, :3].astype(np.float64), f, face, bary)
        sign[idx] = np.where(prim.tangents[f[face, 0], 3] < 0, -1.0, 1.0)
        covered[idx] = True
    ok = valid & covered.reshape(h_, w_)
    interior = np.zeros_like(ok)
    interior[1:-1, 1:-1] = ok[1:-1, 1:-1] & ok[:-2, 1:-1] & ok[2:, 1:-1] & ok[1:-1, :-2] & ok[1:-1, 2:]
    surface = (p + np.where(ok.reshape(-1), height.reshape(-1), 0.0)[:, None] * maps.normalize(nrm)).reshape(h_, w_, 3)
    s_u = np.zeros_like(surface)
    s_v = np.zeros_like(surface)
    s_u[:, 1:-1] = (surface[:, 2:] - surface[:, :-2]) * 0.5
    s_v[1:-1, :] = -(surface[2:, :] - surface[:-2, :]) * 0.5
    n_obj = np.cross(s_u, s_v).reshape(-1, 3) * sign[:, None]
    sel = interior.reshape(-1)
    out = np.zeros((flat, 3))
    if sel.any():
        out[sel] = maps.world_to_tangent(maps.normalize(n_obj[sel]), tan[sel], nrm[sel], sign[sel])
    return out.reshape(h_, w_, 3), interior


def green_correlation(normals, height, valid, surface=None):
    """How well a normal map's x and y follow the slope of a height map.

    Two models of the normal a height map implies: ``uv`` (a flat tangent plane: n proportional
    to (-dh/du, -dh/dv, 1), how ``normal_derived.png`` is made) and, when ``surface`` is given,
    ``surface`` (the displaced low-poly, :func:`surface_normals`: what a bake from the high-poly
    should match).

    Parameters
    ----------
    normals : (H, W, 3) float64
        Decoded tangent-space normals with +y = +bitangent (+v).
    height : (H, W) float64
        Object units, + outward; row 0 = v 1.
    valid : (H, W) bool
        Texels where both are meaningful (covered and hit).
    surface : ((H, W, 3) float64, (H, W) bool), optional
        Predicted normals and their interior mask from :func:`surface_normals`.

    Returns
    -------
    dict
        Per model ``m``: ``corr_y_m`` (Pearson correlation of n.y with the model's y over its
        interior texels), ``corr_x_m`` and ``texels_m``; ``best`` (model with the largest
        ``corr_y``), ``corr_y``, ``corr_x`` and ``texels`` of that model, ``flipped`` (the largest
        correlation of -n.y), and ``rms_slope_uv`` (object units per UV unit) of the height map.
    """
    dh_du, dh_dv, interior = height_gradient(np.where(valid, height, 0.0), valid)
    models = {"uv": (np.stack([-dh_du, -dh_dv], axis=2), interior)}
    if surface is not None:
        models["surface"] = (surface[0][:, :, :2], surface[1])
    out = {}
    finite = np.isfinite(normals).all(axis=2)
    for name, (pred, mask) in models.items():
        sel = mask & finite
        out[f"texels_{name}"] = int(sel.sum())
        if sel.sum() < 2:
            out[f"corr_y_{name}"] = out[f"corr_x_{name}"] = float("nan")
            continue
        out[f"corr_y_{name}"] = _pearson(normals[:, :, 1][sel], pred[:, :, 1][sel])
        out[f"corr_x_{name}"] = _pearson(normals[:, :, 0][sel], pred[:, :, 0][sel])
    scores = {m: out[f"corr_y_{m}"] for m in models if math.isfinite(out[f"corr_y_{m}"])}
    best = max(scores, key=scores.get) if scores else "uv"
    out.update(best=best, corr_y=out[f"corr_y_{best}"], corr_x=out[f"corr_x_{best}"],
               texels=out[f"texels_{best}"],
               flipped=max((-v for v in scores.values()), default=float("nan")))
    sel = interior
    out["rms_slope_uv"] = math.sqrt(float((dh_du[sel] ** 2 + dh_dv[sel] ** 2).mean())) if sel.any() else 0.0
    return out


def check_normal_green(asset, config):
    """The green channel's direction agrees with ``conventions.normal_y``.

    A surface h(u, v) over the tangent plane has tangent-space normal proportional to
    (-dh/du, -dh/dv, 1) (per object unit): B points along +v, so where the surface rises towards
    +v (the top of the image) the normal tilts towards -B, and n.y and dh/dv have opposite signs.
    The check correlates the decoded n.y (in the +B frame, i.e. after undoing ``dx``) with the y
    of the normal the height map implies, under two models (:func:`green_correlation`): the flat
    UV gradient and the displaced low-poly surface (:func:`surface_normals`); the better one must
    reach ``green_min_correlation``. A flipped green negates every correlation.
    """
    results = []
    height = asset.map("height")[:, :, 0].astype(np.float64)
    hit = asset.hit() & np.isfinite(height)
    k = float(asset.need_manifest()["parallax"].get("uv_per_object_unit") or 1.0)
    convention = asset.normal_y
    surface, surface_note = None, ""
    try:
        if not asset.glb().problems:
            surface = surface_normals(asset, height, hit)
        else:
            surface_note = f"; surface model not used: {asset.file_name('mesh')} is not valid"
    except (NotRun, UserError) as exc:
        surface_note = f"; surface model not used: {_one_line(exc)}"
    for key in NORMAL_MAPS:
        rel = asset.file_name(key)
        try:
            n = asset.normals(key)
        except NotRun as exc:
            results.append(CheckResult("normal_green", "skip", str(exc), file=rel))
            continue
        g = green_correlation(n, height, hit, surface)
        slope = g["rms_slope_uv"] * k
        count = g["texels"]
        threshold = f">= {_fmt(config.green_min_correlation)}"
        details = {key_: value for key_, value in g.items()}
        details["rms_slope"] = slope
        if count < 16 or slope < config.green_min_gradient:
            results.append(_result("normal_green", False, f"{rel}: the height map is too flat here ({count} interior "
                                   f"texels, RMS slope {_fmt(slope)}) to test the green direction",
                                   f"slope {_fmt(slope)}", threshold, "nothing to do for a flat asset", rel,
                                   None, details, warn=True))
            continue
        corr = g["corr_y"]
        ok = corr >= config.green_min_correlation
        other = "dx" if convention == "gl" else "gl"
        figures = ", ".join(f"{m} model: corr(n.y) {g[f'corr_y_{m}']:.3f}, corr(n.x) {g[f'corr_x_{m}']:.3f}"
                            for m in ("surface", "uv") if f"corr_y_{m}" in g) + surface_note
        if ok:
            msg = f"{rel}: green follows normal_y '{convention}' ({figures})"
        elif g["flipped"] >= config.green_min_correlation:
            msg = (f"{rel}: green channel is flipped ({figures}): the map follows '{other}' but {MANIFEST} "
                   f"says normal_y '{convention}'")
        else:
            msg = f"{rel}: the normal map's y does not follow the height map ({figures})"
        results.append(_result("normal_green", ok, msg, f"{corr:.3f} ({g['best']})", threshold,
                               f"the green channel does not match conventions.normal_y: re-bake with "
                               f"--normal-y {convention}, or flip the map's green and record normal_y "
                               f"'{other}'; if x correlates weakly too, the normal map does not belong to "
                               f"this height map", rel, corr, details))
    return results


def check_coverage(asset, config):
    """The fraction of texels covered by the low-poly's charts is at least ``min_coverage`` and equals
    the manifest's ``stats.covered`` / ``stats.coverage``."""
    stats = asset.need_manifest()["stats"]
    covered = asset.covered()
    rel = asset.file_name("mask")
    n, total = int(covered.sum()), covered.size
    coverage = n / total
    problems = []
    if coverage < config.min_coverage:
        problems.append(f"covers {coverage:.1%} of the texels, below the minimum {config.min_coverage:.1%}")
    if stats["covered"] != n or stats["texels"] != total or abs(stats["coverage"] - coverage) > 0.5 / total:
        problems.append(f"{MANIFEST} stats say {stats['covered']} of {stats['texels']} texels covered "
                        f"({stats['coverage']}), the mask has {n} of {total}")
    return _result("coverage", not problems, f"{rel}: " + ("; ".join(problems) or f"covers {coverage:.1%}"),
                   f"{coverage:.4f}", f">= {config.min_coverage}",
                   "the UV charts use little of the texture: repack the low-poly's UVs (or let parallax "
                   "unwrap with --unwrap force) or lower min_coverage for this asset", rel, coverage,
                   {"covered": n, "texels": total})


def check_misses(asset, config):
    """Covered texels whose ray missed the high-poly are at most ``max_miss_rate``; every miss is a
    covered texel and the count matches the manifest's ``stats``."""
    stats = asset.need_manifest()["stats"]
    covered, missed = asset.covered(), asset.missed()
    rel = asset.file_name("misses")
    n_cov, n_miss = int(covered.sum()), int(missed.sum())
    rate = n_miss / n_cov if n_cov else 0.0
    problems = []
    if rate > config.max_miss_rate:
        problems.append(f"{n_miss} of {n_cov} covered texels missed the high-poly ({rate:.2%} > "
                        f"{config.max_miss_rate:.2%})")
    outside = int((missed & ~covered).sum())
    if outside:
        problems.append(f"{outside} miss texel(s) lie outside {asset.file_name('mask')}")
    if stats["misses"] != n_miss or abs(stats["miss_rate"] - rate) > 0.5 / max(n_cov, 1):
        problems.append(f"{MANIFEST} stats say {stats['misses']} misses ({stats['miss_rate']}), the map has {n_miss}")
    return _result("misses", not problems, f"{rel}: " + ("; ".join(problems) or f"miss rate {rate:.2%}"),
                   f"{rate:.4f}", f"<= {config.max_miss_rate}",
                   "rays did not reach the high-poly: raise --front/--back (ray distances), use a cage, "
                   "or check that the high and low meshes are aligned and at the same scale", rel, rate,
                   {"misses": n_miss, "covered": n_cov})


def map_background(asset, key):
    """The value a map keeps beyond the padding (docs/CONVENTIONS.md): height 0, depth of height 0,
    normal (0, 0, 1); as decoded ``(C,)`` float64 values and the tolerance for "equal"."""
    d0 = float(asset.need_manifest()["parallax"]["depth_of_zero_height"])
    d0 = float(np.rint(np.clip(d0, 0.0, 1.0) * 65535.0)) / 65535.0
    flat = np.array([0.5, 0.5, 1.0])
    value = {"height": np.array([0.0]), "depth": np.array([d0]), "normal": flat, "normal_derived": flat,
             "normal_depth": np.array([0.5, 0.5, 1.0, d0])}[key]
    tol = 0.0 if key == "height" else 1.01 * QUANTUM_16  # 0.5 rounds to either neighbouring code
    return value, tol


def check_padding(asset, config):
    """Every texel within ``padding`` texels (Euclidean) of a covered texel is filled, i.e. differs from
    the background, unless its nearest covered texel itself has the background value (or, for
    ``normal_derived``, the padded height is flat there: the map is derived after padding); texels
    further than padding + 1 keep the background."""
    from scipy.ndimage import distance_transform_edt
    manifest = asset.need_manifest()
    pad = int(manifest["padding"])
    covered = asset.covered()
    results = []
    if not covered.any():
        return [_result("padding", False, f"{asset.file_name('mask')}: no covered texels to pad from",
                        file=asset.file_name("mask"))]
    dist, (ir, ic) = distance_transform_edt(~covered, return_indices=True)
    band = ~covered & (dist <= pad)
    beyond = ~covered & (dist > pad + 1)
    n_band, n_beyond = int(band.sum()), int(beyond.sum())

    def flat_height():
        h = asset.map("height")[:, :, 0]
        return (np.gradient(h, axis=0) == 0) & (np.gradient(h, axis=1) == 0)

    for key in PADDED_MAPS:
        rel = asset.file_name(key)
        try:
            pixels = asset.map(key).astype(np.float64)
        except NotRun as exc:
            results.append(CheckResult("padding", "skip", str(exc), file=rel))
            continue
        bg, tol = map_background(asset, key)
        is_bg = np.all(np.abs(pixels - bg) <= tol, axis=2)
        allowed_bg = is_bg[ir, ic]
        if key == "normal_derived":
            # derived from the padded height: flat where the copied heights are constant
            allowed_bg = allowed_bg | flat_height()
        unfilled = band & is_bg & ~allowed_bg
        polluted = beyond & ~is_bg
        f_unfilled = int(unfilled.sum()) / n_band if n_band else 0.0
        f_polluted = int(polluted.sum()) / n_beyond if n_beyond else 0.0
        problems = []
        if f_unfilled > config.padding_max_unfilled:
            r, c = np.argwhere(unfilled)[0]
            problems.append(f"{int(unfilled.sum())} of {n_band} texels within {pad} texels of a chart are not "
                            f"padded ({f_unfilled:.1%}; first at row {r}, column {c})")
        if f_polluted > config.padding_max_unfilled:
            r, c = np.argwhere(polluted)[0]
            problems.append(f"{int(polluted.sum())} of {n_beyond} texels beyond the padding are not the "
                            f"background ({f_polluted:.1%}; first at row {r}, column {c})")
        worst = max(f_unfilled, f_polluted)
        msg = f"{rel}: " + ("; ".join(problems) or (f"{n_band} texels padded to {pad} texels" if pad else
                                                    "no padding requested; background kept"))
        results.append(_result("padding", not problems, msg, f"{worst:.4f}", f"<= {config.padding_max_unfilled}",
                               "the map was not dilated (or was re-saved by a tool that cleared the "
                               "background): re-bake; mip-maps will bleed the background into chart edges",
                               rel, worst, {"unfilled": int(unfilled.sum()), "band": n_band,
                                            "beyond_not_background": int(polluted.sum()), "beyond": n_beyond}))
    return results


def check_glb_structure(asset, config):
    """The GLB is structurally valid glTF 2.0 (our own reader: header, chunks, JSON, bounds, indices)."""
    rel = asset.file_name("mesh")
    glb = asset.glb()
    ok = not glb.problems
    if not ok and glb.gltf is None:
        asset.broken["mesh"] = glb.problems[0]
    shown = "; ".join(glb.problems[:5]) + (f"; and {len(glb.problems) - 5} more" if len(glb.problems) > 5 else "")
    msg = f"{rel}: " + (shown if not ok else f"valid glTF 2.0 container ({glb.size} bytes)")
    return _result("glb_structure", ok, msg, f"{len(glb.problems)} problem(s)", "0",
                   "the GLB is corrupt or was rewritten by a tool that broke it: re-bake, or load it in a "
                   "glTF viewer to see what the other tool changed", rel, len(glb.problems),
                   {"problems": glb.problems})


def find_gltf_validator():
    """Locate node and the ``gltf-validator`` npm package.

    Looks in ``$PARALLAX_GLTF_VALIDATOR`` (the package folder), ``~/.cache/parallax/node``,
    ``tools/node_modules`` of this checkout (``tools/setup.sh`` installs it there) and of the current
    directory, then node's own resolution.

    Returns
    -------
    (node, package) : (str or None, str or None)
        Paths; None where not found.
    """
    node = shutil.which("node")
    candidates = []
    if os.environ.get("PARALLAX_GLTF_VALIDATOR"):
        candidates.append(Path(os.environ["PARALLAX_GLTF_VALIDATOR"]))
    candidates += [GLTF_VALIDATOR_CACHE / "node_modules" / "gltf-validator",
                   Path(__file__).resolve().parents[1] / "tools" / "node_modules" / "gltf-validator",
                   Path.cwd() / "tools" / "node_modules" / "gltf-validator"]
    for path in candidates:
        if (path / "package.json").is_file():
            return node, str(path)
    if node:
        try:
            out = subprocess.run([node, "-e", "console.log(require.resolve('gltf-validator'))"],
                                 capture_output=True, text=True, timeout=30)
            if out.returncode == 0 and out.stdout.strip():
                return node, str(Path(out.stdout.strip()).parent)
        except (OSError, subprocess.SubprocessError):
            pass
    return node, None


def install_gltf_validator(timeout=180):
    """``npm install gltf-validator`` into ``~/.cache/parallax/node``; returns the package folder or raises
    RuntimeError with npm's message."""
    npm = shutil.which("npm")
    if not npm:
        raise RuntimeError("npm not found")
    GLTF_VALIDATOR_CACHE.mkdir(parents=True, exist_ok=True)
    pkg = GLTF_VALIDATOR_CACHE / "package.json"
    if not pkg.exists():
        pkg.write_text('{"name": "parallax-node-tools", "private": true}\n')
    try:
        out = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--prefix", str(GLTF_VALIDATOR_CACHE),
                              GLTF_VALIDATOR_PACKAGE], capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.SubprocessError) as exc:
        raise RuntimeError(f"npm install failed ({_one_line(exc)})") from None
    path = GLTF_VALIDATOR_CACHE / "node_modules" / "gltf-validator"
    if out.returncode != 0 or not (path / "package.json").is_file():
        raise RuntimeError(f"npm install failed ({_one_line(out.stderr)[-300:]})")
    return str(path)


_VALIDATE_JS = r"""
const fs = require('fs');
const [pkg, file] = process.argv.slice(-2);
const validator = require(pkg);
validator.validateBytes(new Uint8Array(fs.readFileSync(file)),
    {uri: file, maxIssues: 0, writeTimestamp: false})
  .then((r) => { console.log(JSON.stringify({version: validator.version(), issues: r.issues})); },
        (e) => { console.log(JSON.stringify({exception: String(e)})); process.exit(3); });
"""


def run_gltf_validator(path, node, package, timeout=120):
    """Run the Khronos glTF-Validator on ``path``.

    Returns
    -------
    dict
        ``{'version': str, 'issues': {'numErrors': int, 'numWarnings': int, 'messages': [...]}}``
        or ``{'exception': str}`` when the validator refused the input.
    """
    out = subprocess.run([node, "-e", _VALIDATE_JS, package, str(path)], capture_output=True, text=True,
                         timeout=timeout)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        raise RuntimeError(f"glTF-Validator did not report (exit {out.returncode}: "
                           f"{_one_line(out.stderr)[-300:]})") from None


def check_gltf_validator(asset, config):
    """The Khronos glTF-Validator reports no errors (warnings count with
    ``gltf_validator_fail_on_warnings``). Missing node: a warning ('require': a failure)."""
    rel = asset.file_name("mesh")
    name = "gltf_validator"
    if config.gltf_validator == "off":
        return CheckResult(name, "skip", f"{rel}: disabled (gltf_validator = 'off')", file=rel)
    if not asset.file_path("mesh").is_file():
        raise NotRun(f"{rel} is missing")
    required = config.gltf_validator == "require"
    node, package = find_gltf_validator()
    advice = ("install Node.js (the check runs `npm install gltf-validator` into ~/.cache/parallax/node), "
              "or set gltf_validator = 'off'")
    if not node:
        return _result(name, False, f"{rel}: skipped: node not found", "not run", "0 errors", advice, rel,
                       warn=not required)
    if not package and config.gltf_validator_install:
        try:
            package = install_gltf_validator()
        except RuntimeError as exc:
            return _result(name, False, f"{rel}: skipped: gltf-validator is not installed and {exc}", "not run",
                           "0 errors", advice, rel, warn=not required)
    if not package:
        return _result(name, False, f"{rel}: skipped: gltf-validator is not installed", "not run", "0 errors",
                       advice, rel, warn=not required)
    report = run_gltf_validator(asset.file_path("mesh"), node, package)
    if "exception" in report:
        return _result(name, False, f"{rel}: glTF-Validator cannot read it ({_one_line(report['exception'])})",
                       "unreadable", "0 errors", "the file is not glTF at all: re-bake", rel)
    issues = report["issues"]
    msgs = issues.get("messages", [])
    errors = [m for m in msgs if m.get("severity") == 0]
    warnings = [m for m in msgs if m.get("severity") == 1]
    failing = errors + (warnings if config.gltf_validator_fail_on_warnings else [])
    shown = "; ".join(f"{m.get('code')} at {m.get('pointer', '?')}: {m.get('message')}" for m in failing[:4])
    if len(failing) > 4:
        shown += f"; and {len(failing) - 4} more"
    ver = report.get("version", "?")
    msg = (f"{rel}: glTF-Validator {ver}: {len(errors)} error(s), {len(warnings)} warning(s)"
           + (f": {shown}" if failing else ""))
    return _result(name, not failing, msg, f"{len(errors)} errors, {len(warnings)} warnings",
                   "0 errors" + (", 0 warnings" if config.gltf_validator_fail_on_warnings else ""),
                   "fix what the validator names (https://github.khronos.org/glTF-Validator/ explains each "
                   "code); a GLB edited by another tool may have broken accessors", rel, len(failing),
                   {"version": ver, "errors": len(errors), "warnings": len(warnings),
                    "messages": msgs[:50]})


def _mesh_arrays(asset):
    prims = glb_primitives(asset.glb())
    if not prims:
        raise NotRun(f"{asset.file_name('mesh')} has no readable triangle primitives (see 'glb_structure')")
    return prims


def check_glb_tangents(asset, config):
    """Every primitive has a TANGENT attribute with unit xyz, xyz orthogonal to NORMAL, and |w| = 1."""
    rel = asset.file_name("mesh")
    advice = ("the GLB's tangents are missing or broken: re-bake (parallax writes MikkTSpace tangents); "
              "a tool that re-exported the GLB may have dropped or zeroed them")
    problems, worst = [], {"unit": 0.0, "ortho": 0.0, "w": 0.0}
    for prim in _mesh_arrays(asset):
        attrs, where = prim["attributes"], prim["where"]
        if "TANGENT" not in attrs or "NORMAL" not in attrs:
            problems.append(f"{where} has no {'TANGENT' if 'TANGENT' not in attrs else 'NORMAL'} attribute")
            continue
        t = attrs["TANGENT"].astype(np.float64)
        nrm = attrs["NORMAL"].astype(np.float64)
        if t.shape[1] != 4 or len(t) != len(nrm):
            problems.append(f"{where} TANGENT has shape {t.shape}, expected ({len(nrm)}, 4)")
            continue
        tl = np.linalg.norm(t[:, :3], axis=1)
        nl = np.linalg.norm(nrm, axis=1)
        unit = np.abs(tl - 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ortho = np.abs((t[:, :3] * nrm).sum(axis=1)) / (tl * nl)
        ortho = np.where(np.isfinite(ortho), ortho, np.inf)
        werr = np.abs(np.abs(t[:, 3]) - 1.0)
        for key, err, tol, what in (("unit", unit, config.tangent_unit_tolerance, "are not unit length"),
                                    ("ortho", ortho, config.tangent_orthogonality_tolerance,
                                     "are not orthogonal to NORMAL"),
                                    ("w", werr, config.tangent_w_tolerance, "have |w| != 1")):
            err = np.where(np.isfinite(err), err, np.inf)
            worst[key] = max(worst[key], float(err.max()))
            bad = int((err > tol).sum())
            if bad:
                i = int(np.argmax(err))
                problems.append(f"{where}: {bad} of {len(t)} tangents {what} (worst {_fmt(float(err[i]))} at vertex "
                                f"{i}: {np.round(t[i], 4).tolist()})")
    msg = f"{rel}: " + ("; ".join(problems[:4]) or
                         f"TANGENT unit (err {_fmt(worst['unit'])}), orthogonal to NORMAL "
                         f"(|cos| {_fmt(worst['ortho'])}), |w| = 1")
    measured = f"|T|-1 {_fmt(worst['unit'])}, T.N {_fmt(worst['ortho'])}, |w|-1 {_fmt(worst['w'])}"
    threshold = (f"{_fmt(config.tangent_unit_tolerance)}, {_fmt(config.tangent_orthogonality_tolerance)}, "
                 f"{_fmt(config.tangent_w_tolerance)}")
    return _result("glb_tangents", not problems, msg, measured, threshold, advice, rel,
                   max(worst.values()), {"worst": worst, "problems": problems})


def check_glb_uvs(asset, config):
    """TEXCOORD_0 is present, finite and within [0, 1] (the baked maps cover exactly that square)."""
    rel = asset.file_name("mesh")
    tol = config.uv_tolerance
    problems, lo, hi = [], math.inf, -math.inf
    for prim in _mesh_arrays(asset):
        uv = prim["attributes"].get("TEXCOORD_0")
        if uv is None:
            problems.append(f"{prim['where']} has no TEXCOORD_0")
            continue
        uv = uv.astype(np.float64)
        if not np.isfinite(uv).all():
            problems.append(f"{prim['where']}: {int((~np.isfinite(uv)).any(axis=1).sum())} UVs are NaN or Inf")
            continue
        lo, hi = min(lo, float(uv.min())), max(hi, float(uv.max()))
        bad = int(((uv < -tol) | (uv > 1 + tol)).any(axis=1).sum())
        if bad:
            problems.append(f"{prim['where']}: {bad} of {len(uv)} UVs outside [0, 1] (range "
                            f"[{_fmt(float(uv.min()))}, {_fmt(float(uv.max()))}])")
    msg = f"{rel}: " + ("; ".join(problems) or f"UVs within [{_fmt(lo)}, {_fmt(hi)}]")
    return _result("glb_uvs", not problems, msg, f"[{_fmt(lo)}, {_fmt(hi)}]", f"[0, 1] +- {_fmt(tol)}",
                   "UVs outside [0, 1] sample wrapped texels the bake never wrote: re-unwrap the low-poly "
                   "(--unwrap force) or fix its UVs", rel, None, {"min": lo, "max": hi})


def check_glb_tangents_regenerated(asset, config):
    """The stored tangents agree with ``pipeline.tangents.generate_tangents`` run on the GLB's own
    positions, normals, UVs and faces: same handedness w, angle <= ``tangent_max_angle_deg``."""
    rel = asset.file_name("mesh")
    try:
        from pipeline.asset.gltf import read_glb
        from pipeline.geometry.tangents import generate_tangents
    except ImportError as exc:
        raise NotRun(f"pipeline.gltf / pipeline.tangents are not available ({exc})") from None
    if asset.glb().problems:
        raise NotRun(f"{rel} is not structurally valid (see 'glb_structure')")
    try:
        prims = read_glb(asset.file_path("mesh"))
    except UserError as exc:
        return _result("glb_tangents_regenerated", False, f"{rel}: cannot be read ({_one_line(exc.message)})",
                       file=rel, advice="re-bake")
    worst_angle, w_bad, total, problems = 0.0, 0, 0, []
    for i, prim in enumerate(prims):
        attrs = _prim_attributes(prim)
        needed = ("POSITION", "NORMAL", "TEXCOORD_0", "TANGENT")
        if any(attrs.get(k) is None for k in needed) or _prim_faces(prim) is None:
            problems.append(f"primitive {i} lacks {', '.join(k for k in needed if attrs.get(k) is None) or 'indices'}")
            continue
        stored = np.asarray(attrs["TANGENT"], np.float64)
        mesh = generate_tangents(np.asarray(attrs["POSITION"], np.float64), np.asarray(attrs["NORMAL"], np.float64),
                                 np.asarray(attrs["TEXCOORD_0"], np.float64), _prim_faces(prim))
        regen = np.asarray(mesh.tangents, np.float64)
        src = getattr(mesh, "source_index", None)
        ref = stored[np.asarray(src, np.int64)] if src is not None else stored
        if len(ref) != len(regen):
            problems.append(f"primitive {i}: {len(regen)} regenerated tangents for {len(ref)} vertices")
            continue
        cos = (ref[:, :3] * regen[:, :3]).sum(axis=1) / np.maximum(
            np.linalg.norm(ref[:, :3], axis=1) * np.linalg.norm(regen[:, :3], axis=1), 1e-30)
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        angle = np.where(np.isfinite(angle), angle, 180.0)
        wrong_w = np.sign(ref[:, 3]) != np.sign(regen[:, 3])
        total += len(ref)
        w_bad += int(wrong_w.sum())
        worst_angle = max(worst_angle, float(angle.max()) if len(angle) else 0.0)
        n_bad = int((angle > config.tangent_max_angle_deg).sum())
        if n_bad:
            j = int(np.argmax(angle))
            problems.append(f"primitive {i}: {n_bad} of {len(ref)} tangents differ from the regenerated ones by "
                            f"more than {_fmt(config.tangent_max_angle_deg)} deg (worst {angle[j]:.2f} deg at "
                            f"vertex {j})")
        if wrong_w.any():
            problems.append(f"primitive {i}: {int(wrong_w.sum())} of {len(ref)} tangents have the opposite "
                            f"handedness w")
    msg = f"{rel}: " + ("; ".join(problems[:4]) or
                         f"{total} tangents agree with pipeline.tangents within {worst_angle:.3f} deg")
    return _result("glb_tangents_regenerated", not problems, msg, f"{worst_angle:.3f} deg",
                   f"<= {_fmt(config.tangent_max_angle_deg)} deg",
                   "the stored tangent frame is not the MikkTSpace frame the normal map was baked in, so "
                   "lighting will be wrong: re-bake, and do not let other tools recompute tangents", rel,
                   worst_angle, {"vertices": total, "w_mismatch": w_bad})


def _prim_attributes(prim):
    """POSITION, NORMAL, TEXCOORD_0 (v up) and TANGENT of a ``pipeline.gltf.Primitive``."""
    return {"POSITION": prim.positions, "NORMAL": prim.normals, "TEXCOORD_0": prim.uvs,
            "TANGENT": prim.tangents}


def _prim_faces(prim):
    return None if prim.faces is None else np.asarray(prim.faces, np.int64).reshape(-1, 3)


def check_glb_material(asset, config):
    """The GLB's material carries the baked maps and parallax settings: ``normalTexture`` decodes to
    ``normal.png``'s pixels, ``extras.parallax`` names a depth texture that decodes to ``depth.png``'s
    pixels and records the manifest's ``height_scale_uv``, ``height_min`` and ``height_max``."""
    rel = asset.file_name("mesh")
    glb = asset.glb()
    if glb.gltf is None:
        raise NotRun(f"{rel} is not readable glTF (see 'glb_structure')")
    manifest = asset.manifest
    gltf, problems = glb.gltf, []
    materials = gltf.get("materials") or []
    if not materials:
        problems.append("has no material")
    else:
        mat = materials[0]
        extras = (mat.get("extras") or {}).get("parallax")
        if not isinstance(extras, dict):
            problems.append("materials[0].extras.parallax is missing")
            extras = {}
        for key, want in (("height_scale_uv", manifest["parallax"]["height_scale_uv"]),
                          ("height_min", manifest["height"]["min"]), ("height_max", manifest["height"]["max"])):
            got = extras.get(key)
            if not isinstance(got, (int, float)) or abs(got - want) > 1e-6 * max(1.0, abs(want)):
                problems.append(f"extras.parallax.{key} is {got!r}, {MANIFEST} says {want!r}")
        for label, tex_index, key in (("normalTexture", (mat.get("normalTexture") or {}).get("index"), "normal"),
                                      ("extras.parallax depth texture", _depth_texture_index(extras, gltf), "depth")):
            problem = _compare_embedded(asset, glb, tex_index, key)
            if problem:
                problems.append(f"{label} {problem}")
    msg = f"{rel}: " + ("; ".join(problems) or "normal and depth textures and parallax extras match the asset")
    return _result("glb_material", not problems, msg, f"{len(problems)} problem(s)", "0",
                   "the GLB is stale (from another bake) or was re-exported without parallax's material: "
                   "re-bake", rel, len(problems))


def _depth_texture_index(extras, gltf):
    """The depth texture named by ``extras.parallax``: an index, ``{"index": i}``, or a texture /
    image name (``pipeline.gltf.write_glb`` names each texture after its image)."""
    textures = gltf.get("textures") or []
    images = gltf.get("images") or []
    for key in ("depthTexture", "depth_texture", "depth_texture_index"):
        value = extras.get(key)
        if isinstance(value, dict):
            value = value.get("index")
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            for i, tex in enumerate(textures):
                src = tex.get("source")
                image_name = images[src].get("name") if isinstance(src, int) and 0 <= src < len(images) else None
                if value in (tex.get("name"), image_name):
                    return i
            return f"named {value!r} (no such texture)"
    return None


def _compare_embedded(asset, glb, tex_index, key):
    from pipeline.asset.images import read_image
    gltf = glb.gltf
    textures, images, views = gltf.get("textures") or [], gltf.get("images") or [], gltf.get("bufferViews") or []
    if isinstance(tex_index, str):
        return f"is {tex_index}"
    if not isinstance(tex_index, int) or not 0 <= tex_index < len(textures):
        return f"is missing (texture index {tex_index!r})"
    src = textures[tex_index].get("source")
    if not isinstance(src, int) or not 0 <= src < len(images) or "bufferView" not in images[src]:
        return f"has no embedded image (source {src!r})"
    try:
        view = views[images[src]["bufferView"]]
        start = view.get("byteOffset", 0)
        data = glb.binary[start:start + view["byteLength"]]
    except (IndexError, KeyError, TypeError):
        return "points at a missing bufferView"
    try:
        reference = asset.map(key)
    except NotRun as exc:
        return f"not compared ({exc})"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "embedded.png"
        path.write_bytes(data)
        try:
            pixels = read_image(path)
        except UserError as exc:
            return f"does not decode ({_one_line(exc.message)})"
    if pixels.shape != reference.shape:
        return f"is {pixels.shape[1]}x{pixels.shape[0]}x{pixels.shape[2]}, {asset.file_name(key)} is " \
               f"{reference.shape[1]}x{reference.shape[0]}x{reference.shape[2]}"
    diff = float(np.abs(pixels - reference).max())
    if diff > 0.5 * QUANTUM_16:
        return f"differs from {asset.file_name(key)} by up to {diff * 65535:.0f} 16-bit steps"
    return None


CHECKS = (
    check_manifest,
    check_files,
    check_formats,
    check_decode,
    check_finite,
    check_height_range,
    check_depth,
    check_pack,
    check_normal_unit,
    check_normal_green,
    check_coverage,
    check_misses,
    check_padding,
    check_glb_structure,
    check_gltf_validator,
    check_glb_tangents,
    check_glb_uvs,
    check_glb_tangents_regenerated,
    check_glb_material,
)
"""Every check in the order they run; each is ``f(asset: Asset, config) -> CheckResult or list``."""


def _check_name(fn):
    return fn.__name__.removeprefix("check_")


def run_check(fn, asset, config, **kwargs):
    """Run one check, turning NotRun into ``skip`` and an unexpected exception into ``error``.

    Returns
    -------
    list of CheckResult
    """
    start = time.perf_counter()
    try:
        out = fn(asset, config, **kwargs)
        out = list(out) if isinstance(out, (list, tuple)) else [out]
    except NotRun as exc:
        out = [CheckResult(_check_name(fn), "skip", f"not run: {exc}")]
    except Exception as exc:  # a bug in a check must not hide the other checks' results
        out = [CheckResult(_check_name(fn), "error", f"{type(exc).__name__}: {exc}",
                           advice="this is a bug in parallax check: please report it with the asset",
                           details={"traceback": traceback.format_exc(limit=6)})]
    share = (time.perf_counter() - start) / max(len(out), 1)
    return [dataclasses.replace(row, seconds=share) for row in out]


def check_asset(folder, config=None, golden=None, update_golden=False):
    """Run every check on a baked asset folder.

    Parameters
    ----------
    folder : str or os.PathLike
        Asset folder (``parallax bake --out``).
    config : CheckConfig, optional
        Thresholds (default: ``CheckConfig()``).
    golden : str or os.PathLike, optional
        Folder of golden renders: adds the ``golden`` render-regression check.
    update_golden : bool
        Write the renders into ``golden`` instead of comparing.

    Returns
    -------
    AssetReport

    Raises
    ------
    UserError
        ``folder`` does not exist or is not a folder (exit 2: could not run).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError("asset folder not found" if not folder.exists() else "is not a folder", folder)
    config = config or CheckConfig()
    asset = Asset(folder)
    start = time.perf_counter()
    results = run_check(check_manifest, asset, config)
    if asset.manifest is None:
        results += [CheckResult(_check_name(fn), "skip", f"not run: {MANIFEST} could not be used")
                    for fn in CHECKS[1:]]
    else:
        for fn in CHECKS[1:]:
            results += run_check(fn, asset, config)
    if golden is not None and asset.manifest is not None:
        results += run_check(check_golden, asset, config, golden=golden, update=update_golden)
    return AssetReport(str(folder), tuple(results), time.perf_counter() - start)


# --------------------------------------------------------------------------------------------
# render regression
# --------------------------------------------------------------------------------------------

# (name, technique, polar_deg, azimuth_deg): fixed cameras around the asset's centre
GOLDEN_VIEWS = (
    ("normal-front", "normal", 35.0, 25.0),
    ("pom-front", "pom", 35.0, 25.0),
    ("pom-side", "pom", 70.0, 150.0),
    ("pom-below", "pom", 120.0, 260.0),
)
GOLDEN_DIFF_FOLDER = "_diff"


_GL_CONTEXT = []


def golden_context():
    """The OpenGL context golden renders use: one per process, made on first use, never released.

    moderngl / glcontext cannot switch between standalone EGL contexts of one process, and releasing
    one can invalidate the others, so every render of ``parallax check`` shares this one (tests
    substitute their session context for it).

    Returns
    -------
    moderngl.Context
    """
    if not _GL_CONTEXT:
        from viewer.context import standalone_context
        _GL_CONTEXT.append(standalone_context())
    return _GL_CONTEXT[0]


def render_golden_views(folder, size, ctx=None):
    """Render an asset headless at :data:`GOLDEN_VIEWS` with the viewer.

    Parameters
    ----------
    folder : str or os.PathLike
        Asset folder.
    size : int
        Width = height, pixels.
    ctx : moderngl.Context, optional
        Default :func:`golden_context`.

    Returns
    -------
    dict
        view name -> ``(size, size, 4)`` float32 RGBA in [0, 1], row 0 = top: display (sRGB)
        colour and alpha = 1 where the surface covers the pixel.
    """
    from viewer.renderer import Renderer, render_offscreen
    from viewer.scene import asset_scene

    ctx = ctx or golden_context()
    scene = asset_scene(folder)
    renderer = Renderer(ctx, scene)
    out = {}
    try:
        for name, technique, polar, azimuth in GOLDEN_VIEWS:
            result = render_offscreen(renderer, technique, scene.camera(polar, azimuth), (size, size))
            out[name] = np.dstack([result.color, result.coverage.astype(np.float32)])
    finally:
        renderer.release()
    return out


def golden_ssim(image, golden):
    """Mean SSIM of two RGBA renders over the pixels either covers.

    Parameters
    ----------
    image, golden : (h, w, 4) float
        RGB in [0, 1]; alpha > 0.5 = covered.

    Returns
    -------
    float
        1 = identical; 0 when neither covers a pixel differently from the other's background.
    """
    from skimage.metrics import structural_similarity

    mask = (image[:, :, 3] > 0.5) | (golden[:, :, 3] > 0.5)
    if not mask.any():
        return 1.0 if np.array_equal(image, golden) else 0.0
    _, full = structural_similarity(image[:, :, :3], golden[:, :, :3], channel_axis=2, data_range=1.0, full=True)
    return float(full.mean(axis=2)[mask].mean())


def check_golden(asset, config, golden, update=False):
    """Render regression: headless renders at fixed cameras against golden images.

    Golden images live in ``GOLDEN/<asset name>/<view>.png`` (8-bit RGBA, alpha = coverage). Each
    view must reach ``golden_min_ssim``; on failure ``GOLDEN/<asset name>/_diff/<view>.png`` shows
    golden | render | 4 x |difference| side by side. ``update`` writes the renders as new goldens.
    """
    from pipeline.asset.images import write_png, read_image

    name = asset.need_manifest().get("name") or asset.folder.name
    folder = Path(golden) / name
    size = config.golden_size
    try:
        renders = render_golden_views(asset.folder, size)
    except UserError as exc:
        return [CheckResult("golden", "error", f"cannot render: {exc}",
                            advice="install an OpenGL 3.3 driver (Mesa llvmpipe works), or drop --golden")]
    results = []
    if update:
        folder.mkdir(parents=True, exist_ok=True)
        for view, image in renders.items():
            write_png(folder / f"{view}.png", image, 8)
        return [CheckResult("golden", "pass", f"{folder}: wrote {len(renders)} golden images ({size}x{size})",
                            file=f"{name}/", details={"views": list(renders)})]
    advice = ("the asset renders differently from its golden images: look at the _diff images; when the "
              "change is intended, run again with --update-golden and commit the new images")
    for view, image in renders.items():
        rel = f"{name}/{view}.png"
        path = folder / f"{view}.png"
        if not path.is_file():
            results.append(_result("golden", False, f"{rel}: no golden image in {folder}", file=rel,
                                   advice="create the golden images with --update-golden"))
            continue
        try:
            reference = read_image(path)
        except UserError as exc:
            results.append(_result("golden", False, f"{rel}: cannot read the golden image ({_one_line(exc.message)})",
                                   file=rel, advice="re-create it with --update-golden"))
            continue
        if reference.shape != image.shape:
            results.append(_result("golden", False, f"{rel}: golden is {reference.shape[1]}x{reference.shape[0]}x"
                                   f"{reference.shape[2]}, the render {size}x{size}x4", file=rel,
                                   advice="use the golden_size the goldens were made with, or update them"))
            continue
        ssim = golden_ssim(image, reference)
        ok = ssim >= config.golden_min_ssim
        msg = f"{rel}: SSIM {ssim:.4f}"
        if not ok:
            diff_dir = folder / GOLDEN_DIFF_FOLDER
            diff_dir.mkdir(parents=True, exist_ok=True)
            delta = np.clip(np.abs(image - reference) * 4.0, 0.0, 1.0)
            delta[:, :, 3] = 1.0
            strip = np.concatenate([reference, image, delta], axis=1)
            strip[:, :, 3] = 1.0
            write_png(diff_dir / f"{view}.png", strip, 8)
            msg += f" below {config.golden_min_ssim}; diff image {diff_dir / (view + '.png')}"
        results.append(_result("golden", ok, msg, f"{ssim:.4f}", f">= {config.golden_min_ssim}", advice, rel, ssim))
    return results
