"""The GLB's structure against the glTF 2.0 specification, read by our own tolerant reader: it must
survive any corruption and report everything it found (docs/CHECKS.md, ``glb_structure``).

The container (header, chunks, accessors) is :mod:`pipeline.asset.glb` in tolerant mode; this
module adds the JSON-level rules: buffer / bufferView / accessor bounds, mesh primitives
(attribute types, equal counts, indices in range, triangle count), nodes, scenes, materials,
textures and images.
"""

import numpy as np

from pipeline.asset.glb import COMPONENT_DTYPES, TYPE_SIZES, GlbContainer, parse_container
from pipeline.check.asset import CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, make_result

ATTRIBUTE_TYPES = {"POSITION": "VEC3", "NORMAL": "VEC3", "TANGENT": "VEC4", "TEXCOORD_0": "VEC2"}


def parse_glb(data: bytes) -> GlbContainer:
    """Split a GLB and check its structure against the glTF 2.0 specification.

    Checks the 12-byte header (magic, version 2, length), chunk layout and alignment, the JSON
    (``asset.version``), buffer / bufferView / accessor bounds, mesh primitives (attribute types,
    equal counts, indices in range, triangle count), nodes, scenes, materials, textures and images.

    Parameters
    ----------
    data : bytes
        The whole file.

    Returns
    -------
    GlbContainer
        Tolerant: ``problems`` lists every violation found (empty: valid as far as we check).
    """
    glb = parse_container(data, strict=False)
    if glb.gltf is not None:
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
        problems.append(
            f"asset.version is {None if not isinstance(asset, dict) else asset.get('version')!r}, not '2.0'"
        )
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
            elif not (n <= len(glb.binary or b"") <= n + 3):
                problems.append(f"buffers[0].byteLength is {n} but the BIN chunk has {len(glb.binary or b'')} bytes")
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
                _ref(
                    mat[key].get("index") if isinstance(mat[key], dict) else None,
                    textures,
                    "texture",
                    f"materials[{i}].{key}",
                    problems,
                )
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
                problems.append(
                    f"{where}.attributes.{name} is {acc.get('type')}/{acc.get('componentType')}, "
                    f"expected {want}/5126 (float)"
                )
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


def glb_primitives(glb: GlbContainer) -> list:
    """The triangle primitives of a parsed GLB, read straight from the file (no UV conversion).

    Parameters
    ----------
    glb : GlbContainer
        From :func:`parse_glb`.

    Returns
    -------
    list of dict
        ``{'where': str, 'attributes': {name: (n, k) float64 array}, 'indices': (m,) int64 or None}``
        for every mode-4 (triangles) primitive; unreadable attributes are left out.
    """
    out: list[dict] = []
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
            out.append(
                {
                    "where": f"meshes[{m}].primitives[{p}]",
                    "attributes": attrs,
                    "indices": None if idx is None else idx[:, 0].astype(np.int64),
                }
            )
    return out


def check_glb_structure(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The GLB is structurally valid glTF 2.0 (our own reader: header, chunks, JSON, bounds, indices)."""
    rel = asset.file_name("mesh")
    glb = asset.glb()
    ok = not glb.problems
    if not ok and glb.gltf is None:
        asset.broken["mesh"] = glb.problems[0]
    shown = "; ".join(glb.problems[:5]) + (f"; and {len(glb.problems) - 5} more" if len(glb.problems) > 5 else "")
    msg = f"{rel}: " + (shown if not ok else f"valid glTF 2.0 container ({glb.size} bytes)")
    return make_result(
        "glb_structure",
        ok,
        msg,
        f"{len(glb.problems)} problem(s)",
        "0",
        "the GLB is corrupt or was rewritten by a tool that broke it: re-bake, or load it in a "
        "glTF viewer to see what the other tool changed",
        rel,
        len(glb.problems),
        {"problems": glb.problems},
    )
