r"""Mesh files checked before they are read: what a header promises against what the file holds.

A hostile or damaged file must fail fast, with a message naming the line or element, and never
make a reader allocate what the file cannot hold (an ASCII PLY of 3 KB declaring 3e7 vertices
would otherwise take gigabytes before failing). Each format's minimal size per element:

- PLY: binary, the sum of an element's scalar property sizes (a list: its count field); ASCII,
  two bytes per property (one digit and a separator).
- STL: binary, exactly 84 + 50 x triangles bytes; ASCII, ``facet`` / ``vertex`` lines in 1:3
  ratio and a closing ``endsolid``.
- OFF: a vertex line holds at least 6 bytes ("0 0 0\n"), a face line at least 8 ("3 0 1 2\n").
- OBJ (when our fast reader declines it): every face line is scanned for index 0, references past
  the file's vertices (or texture coordinates, normals) and faces cut short.
"""

import os
import re
import struct

from pipeline.errors import UserError

MAX_COORDINATE = 1e30  # object units: beyond this, products in areas and normals overflow float64

_PLY_SIZES = {
    "char": 1,
    "uchar": 1,
    "int8": 1,
    "uint8": 1,
    "short": 2,
    "ushort": 2,
    "int16": 2,
    "uint16": 2,
    "int": 4,
    "uint": 4,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "float32": 4,
    "double": 8,
    "float64": 8,
}


def check_mesh_file(path: str, ext: str, role: str) -> None:
    """Raise :class:`UserError` when the header of ``path`` promises more than the file holds.

    Parameters
    ----------
    path : str
    ext : str
        Lower-case extension with the dot ('.ply', '.stl', '.off', '.obj', ...).
    role : str
        'high-poly', 'low-poly', 'cage': named in messages.
    """
    size = os.path.getsize(path)
    if ext == ".ply":
        _check_ply(path, size, role)
    elif ext == ".stl":
        _check_stl(path, size, role)
    elif ext == ".off":
        _check_off(path, size, role)


def _too_big(role, what, count, needed, have):
    return (
        f"{role} header declares {count} {what}, which need at least {needed} bytes, but the file has "
        f"{have}: it is truncated or its header is wrong (re-export it)"
    )


def _check_ply(path, size, role):
    with open(path, "rb") as f:
        head = f.read(1 << 20)
    if not head.startswith(b"ply"):
        raise UserError(f"{role} is not a PLY file: it does not start with 'ply'", path)
    end = head.find(b"end_header")
    if end < 0:
        raise UserError(
            f"{role} PLY header has no 'end_header' line in its first MB: the file is truncated or not a PLY", path
        )
    body = size - (head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head))
    try:
        lines = head[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise UserError(f"{role} PLY header is not ASCII text", path) from None
    fmt, elements = None, []
    for number, line in enumerate(lines, 1):
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info", "ply"):
            continue
        if parts[0] == "format":
            fmt = parts[1] if len(parts) > 1 else ""
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise UserError(
                    f"{role} PLY header line {number}: unknown format {fmt!r} (ascii, "
                    "binary_little_endian or binary_big_endian)",
                    path,
                )
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise UserError(
                    f"{role} PLY header line {number}: 'element NAME COUNT' expected, got {line.strip()[:60]!r}", path
                )
            elements.append([parts[1], int(parts[2]), 0, 0])  # name, count, min bytes, properties
        elif parts[0] == "property" and elements:
            if len(parts) >= 5 and parts[1] == "list":
                width = _PLY_SIZES.get(parts[2])
            elif len(parts) == 3:
                width = _PLY_SIZES.get(parts[1])
            else:
                width = None
            if width is None:
                raise UserError(f"{role} PLY header line {number}: bad property {line.strip()[:60]!r}", path)
            elements[-1][2] += width
            elements[-1][3] += 1
    if fmt is None:
        raise UserError(f"{role} PLY header has no 'format' line", path)
    needed = 0
    for name, count, width, props in elements:
        per = 2 * props if fmt == "ascii" else width
        needed += count * per
        if needed > body:
            raise UserError(_too_big(role, f"'{name}' elements", count, needed, body), path)


def _check_stl(path, size, role):
    with open(path, "rb") as f:
        head = f.read(84)
    if len(head) == 84:
        (count,) = struct.unpack("<I", head[80:84])
        binary_size = 84 + 50 * count
        if size == binary_size:
            return
    if head.lstrip().lower().startswith(b"solid"):
        _check_ascii_stl(path, size, role)
        return
    if len(head) < 84:
        raise UserError(
            f"{role} is not an STL file: {size} bytes is shorter than a binary STL header (84) "
            "and it does not start with 'solid'",
            path,
        )
    if size < binary_size:
        raise UserError(_too_big(role, "triangles", count, binary_size, size), path)
    if size - binary_size < 50:  # a few bytes of padding after the last triangle: harmless
        return
    raise UserError(
        f"{role} binary STL header declares {count} triangles ({binary_size} bytes) but the file "
        f"has {size} bytes: extra data after the triangles; re-export it",
        path,
    )


def _check_ascii_stl(path, size, role):
    if size > 1 << 31:
        return  # left to the reader: counting lines here would cost as much as reading
    with open(path, "rb") as f:
        text = f.read()
    if b"\0" in text:
        raise UserError(
            f"{role} starts with 'solid' but holds binary data, and its size does not match a "
            "binary STL's triangle count: it is truncated or damaged",
            path,
        )
    facets = len(re.findall(rb"^\s*facet\b", text, re.MULTILINE))
    vertices = len(re.findall(rb"^\s*vertex\b", text, re.MULTILINE))
    if not text.rstrip().split(b"\n")[-1].strip().lower().startswith(b"endsolid"):
        raise UserError(f"{role} ASCII STL does not end with 'endsolid': it is truncated ({facets} facets read)", path)
    if vertices != 3 * facets:
        raise UserError(
            f"{role} ASCII STL has {facets} facets but {vertices} 'vertex' lines (3 per facet expected): it is damaged",
            path,
        )


def _check_off(path, size, role):
    with open(path, "rb") as f:
        head = f.read(4096)
    lines = [ln.split(b"#")[0].strip() for ln in head.split(b"\n")]
    lines = [ln for ln in lines if ln]
    if not lines or not lines[0].split()[0].upper().endswith(b"OFF"):
        raise UserError(f"{role} is not an OFF file: the first line is not 'OFF'", path)
    if b"BINARY" in lines[0].upper():
        return  # binary OFF: left to the reader
    first = lines[0].split()[1:]
    counts = first if first else (lines[1].split() if len(lines) > 1 else [])
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise UserError(f"{role} OFF header has no 'VERTICES FACES EDGES' counts line", path) from None
    if nv < 0 or nf < 0:
        raise UserError(f"{role} OFF header declares negative counts ({nv} vertices, {nf} faces)", path)
    needed = 6 * nv + 8 * nf
    if needed > size:
        raise UserError(_too_big(role, f"vertices and {nf} faces", nv, needed, size), path)


def diagnose_obj(path: str, role: str) -> None:
    """Raise :class:`UserError` for the first definite error in an OBJ file, naming its line.

    Called when the fast reader declines a file, before the general reader (which would read
    what it can and drop the rest silently, or fail with an index error).
    """
    with open(path, "rb") as f:
        data = f.read()
    if b"\0" in data[: 1 << 16]:
        raise UserError(
            f"{role} is not a text OBJ file (it holds binary data): give an OBJ, or name the "
            "file by its real format (.ply, .stl, .glb)",
            path,
        )
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")  # continuations
    lines = text.splitlines()
    totals = {"v": 0, "vt": 0, "vn": 0}
    for line in lines:
        # a blank or whitespace-only line has no key (split gives nothing)
        parts = line.split(None, 1) if line[:1] == "v" or line[:1].isspace() else ()
        key = parts[0] if parts else ""
        if key in totals:
            totals[key] += 1
    seen = {"v": 0, "vt": 0, "vn": 0}
    faces = 0
    truncated = not data.endswith((b"\n", b"\r"))
    kinds = (
        ("v", "vertex", "vertices"),
        ("vt", "texture coordinate", "texture coordinates"),
        ("vn", "normal", "normals"),
    )
    for number, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        last = number == len(lines)
        cut = " (the file ends here: it is truncated)" if last and truncated else ""
        if key in seen:
            seen[key] += 1
            need = {"v": 3, "vt": 1, "vn": 3}[key]
            try:
                values = [float(x) for x in parts[1 : need + 1]]
            except ValueError:
                raise UserError(
                    f"line {number}: {key} values are not numbers: {line.strip()[:60]!r}{cut}", path
                ) from None
            if len(values) < need:
                raise UserError(f"line {number}: '{key}' has {len(values)} values, needs {need}{cut}", path)
            if key == "v" and max(abs(x) for x in values) > MAX_COORDINATE:
                raise UserError(
                    f"line {number}: vertex {seen['v']} has a coordinate beyond "
                    f"+-{MAX_COORDINATE:g}: scale the mesh to sensible units",
                    path,
                )
        elif key == "f":
            faces += 1
            refs = parts[1:]
            if len(refs) < 3:
                raise UserError(f"face {faces} (line {number}) has {len(refs)} vertices, needs at least 3{cut}", path)
            layout = None
            for ref in refs:
                fields = ref.split("/")
                if len(fields) > 3 or (layout is not None and len(fields) != layout):
                    raise UserError(
                        f"face {faces} (line {number}): vertex reference {ref!r} does not match the "
                        f"others' v/vt/vn layout{cut}",
                        path,
                    )
                layout = len(fields)
                for field, (kind, word, plural) in zip(fields, kinds):
                    if field == "" and kind != "v":
                        continue
                    try:
                        index = int(field)
                    except ValueError:
                        raise UserError(
                            f"face {faces} (line {number}): bad {word} reference {ref!r}{cut}", path
                        ) from None
                    if index == 0:
                        raise UserError(
                            f"face {faces} (line {number}) uses {word} index 0: OBJ indices start "
                            "at 1 (or count back from -1)",
                            path,
                        )
                    if index > totals[kind] or -index > seen[kind]:
                        have = totals[kind] if index > 0 else seen[kind]
                        where = "" if index > 0 else " before this line"
                        raise UserError(
                            f"face {faces} (line {number}) references {word} {index} but the file "
                            f"has {have} {plural}{where}",
                            path,
                        )
