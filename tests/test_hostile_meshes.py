"""Hostile mesh files: every reader fails fast with one message naming the element, never a
traceback, never a huge allocation, never a bake of part of a file; plus a property-based fuzz
of the mesh and GLB readers (they return a mesh or raise UserError, nothing else)."""

import base64
import json
import os
import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from helpers.hostile import TINY, assert_one_error, make_inputs, plane, run, snapshot, write_obj
from pipeline.bake.meshio import load_mesh
from pipeline.errors import UserError

TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
SECRET = b"root:x:0:0:SECRET-OUTSIDE-BYTES"


def _ply_binary(nv, nf, faces=None, positions=None):
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = b""
    if positions is not None:
        body += np.asarray(positions, "<f4").tobytes()
        for f in faces:
            body += struct.pack("<B3i", 3, *f)
    return head.encode() + body


def _stl_binary(count, triangles):
    return (
        b"\0" * 80
        + struct.pack("<I", count)
        + b"".join(struct.pack("<12fH", *([0.0] * 3 + list(np.ravel(t))), 0) for t in triangles)
    )


def _gltf(buffers, accessors=None, version="2.0", views=None):
    acc = accessors or [{"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": 3}]
    doc = {
        "asset": {"version": version},
        "buffers": buffers,
        "bufferViews": views or [{"buffer": 0, "byteLength": 36}],
        "accessors": acc,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
    }
    return json.dumps(doc).encode()


def _glb(json_bytes, declared_json=None, total=None):
    pad = json_bytes + b" " * (-len(json_bytes) % 4)
    n = declared_json if declared_json is not None else len(pad)
    body = struct.pack("<I", n) + b"JSON" + pad
    return b"glTF" + struct.pack("<II", 2, total if total is not None else 12 + len(body)) + body


TRI_B64 = base64.b64encode(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()).decode()

# name, file name, contents (bytes or str), words the one error line must hold
CASES = [
    ("obj index past the vertices", "m.obj", TRI + "f 1 2 99\n", ["face 1 (line 4)", "vertex 99", "3 vertices"]),
    ("obj index zero", "m.obj", TRI + "f 0 1 2\n", ["index 0", "start at 1"]),
    ("obj relative index before the start", "m.obj", TRI + "f -1 -2 -9\n", ["vertex -9", "before this line"]),
    ("obj uv index past the uvs", "m.obj", TRI + "vt 0 0\nf 1/1 2/2 3/1\n", ["texture coordinate 2", "1 texture"]),
    ("obj normal index past the normals", "m.obj", TRI + "vn 0 0 1\nf 1//1 2//1 3//4\n", ["normal 4"]),
    ("obj truncated mid-face", "m.obj", TRI + "f 1 2 3\nf 1 2", ["face 2", "truncated"]),
    ("obj two-vertex face mid-file", "m.obj", TRI + "f 1 2\nf 1 2 3\n", ["face 1 (line 4)", "at least 3"]),
    ("obj binary garbage", "m.obj", bytes(range(256)) * 8, ["binary data"]),
    ("obj vertex not numbers", "m.obj", "v 0 0 0\nv one two three\nv 0 1 0\nf 1 2 3\n", ["line 2", "not numbers"]),
    ("obj vertex with two coordinates", "m.obj", "v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["line 1", "needs 3"]),
    ("obj vertex 1e308", "m.obj", "v 0 0 0\nv 1e308 0 0\nv 0 1e308 0\nf 1 2 3\n", ["vertex 2", "beyond"]),
    ("obj nan vertex", "m.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", ["NaN", "vertex 2"]),
    ("obj only points", "m.obj", TRI, ["0 faces", "only points"]),
    ("obj only degenerate faces", "m.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", ["degenerate"]),
    ("obj mixed reference layouts", "m.obj", TRI + "vt 0 0\nf 1/1 2 3\n", ["layout"]),
    (
        "ply ascii lying about 3e7 vertices",
        "m.ply",
        "ply\nformat ascii 1.0\nelement vertex 30000000\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n",
        ["30000000", "truncated"],
    ),
    ("ply binary claiming 1e9 vertices", "m.ply", _ply_binary(10**9, 1), ["1000000000", "bytes"]),
    ("ply unknown format", "m.ply", "ply\nformat foo 1.0\nelement vertex 0\nend_header\n", ["unknown format"]),
    ("ply without end_header", "m.ply", "ply\nformat ascii 1.0\nelement vertex 3\n", ["end_header"]),
    ("ply wrong magic", "m.ply", "plx\nformat ascii 1.0\nend_header\n", ["does not start with 'ply'"]),
    ("ply non-numeric count", "m.ply", "ply\nformat ascii 1.0\nelement vertex many\nend_header\n", ["COUNT"]),
    (
        "ply bad property type",
        "m.ply",
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n",
        ["bad property"],
    ),
    (
        "ply face past the vertices",
        "m.ply",
        _ply_binary(3, 1, [[0, 1, 7]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]]),
        ["face 1", "vertex 8", "3 vertices"],
    ),
    ("stl binary truncated", "m.stl", _stl_binary(100, [np.eye(3)] * 3), ["100 triangles", "truncated"]),
    ("stl binary with data past its count", "m.stl", _stl_binary(1, [np.eye(3)] * 3), ["extra data"]),
    (
        "stl ascii without endsolid",
        "m.stl",
        "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n",
        ["endsolid", "truncated"],
    ),
    (
        "stl ascii facet short of vertices",
        "m.stl",
        "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\nendsolid x\n",
        ["3 per facet"],
    ),
    ("stl too short", "m.stl", "abc", ["not an STL"]),
    ("off lying counts", "m.off", "OFF\n100000 100000 0\n0 0 0\n", ["100000", "truncated"]),
    ("off without header", "m.off", "3 1 0\n0 0 0\n", ["not an OFF"]),
    ("glb bad magic", "m.glb", b"GLTF" + b"\0" * 40, ["magic"]),
    (
        "glb json runs past the file",
        "m.glb",
        _glb(b'{"asset":{"version":"2.0"}}', declared_json=500),
        ["runs past the end"],
    ),
    (
        "gltf uri up and out",
        "m.gltf",
        _gltf([{"uri": "../../secret.bin", "byteLength": 36}]),
        ["leaves the asset folder"],
    ),
    ("gltf absolute uri", "m.gltf", _gltf([{"uri": "/etc/passwd", "byteLength": 36}]), ["absolute"]),
    (
        "gltf data uri without comma",
        "m.gltf",
        _gltf([{"uri": "data:application/octet-stream;base64", "byteLength": 36}]),
        ["no ','"],
    ),
    (
        "gltf data uri not base64",
        "m.gltf",
        _gltf([{"uri": "data:application/octet-stream," + TRI_B64, "byteLength": 36}]),
        ["not base64"],
    ),
    (
        "gltf accessor past its buffer",
        "m.gltf",
        _gltf(
            [{"uri": "data:application/octet-stream;base64," + TRI_B64, "byteLength": 36}],
            [{"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": 3000}],
        ),
        ["accessors[0]", "needs"],
    ),
    (
        "gltf huge accessor without a buffer",
        "m.gltf",
        _gltf(
            [{"uri": "data:application/octet-stream;base64," + TRI_B64, "byteLength": 36}],
            [{"componentType": 5126, "type": "VEC3", "count": 10**12}],
        ),
        ["no bufferView"],
    ),
    ("gltf version 1", "m.gltf", _gltf([], version="1.0"), ["2.x"]),
    ("gltf json garbage", "m.gltf", b'{"asset": ', ["bad glTF JSON"]),
    ("unsupported extension", "m.fbx", "whatever", ["unsupported"]),
    ("empty file", "m.obj", "", ["empty"]),
]


@pytest.mark.parametrize("name, fname, content, words", CASES, ids=[c[0] for c in CASES])
def test_hostile_high_poly(tmp_path, capsys, name, fname, content, words):
    _, low = make_inputs(tmp_path / "in")
    (tmp_path / "secret.bin").write_bytes(SECRET)  # what a traversing URI would reach
    case = tmp_path / "in" / "case"
    case.mkdir()
    path = case / fname
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    before = snapshot(tmp_path)
    start = time.perf_counter()
    code, out, err = run(["bake", path, "--low", low, "--out", tmp_path / "out", *TINY], capsys)
    seconds = time.perf_counter() - start
    line = assert_one_error(code, err, *words)
    assert str(path) in line  # names the file
    assert b"SECRET" not in (out + err).encode()
    assert snapshot(tmp_path) == before  # nothing written, nothing deleted
    assert seconds < 10, f"{name}: {seconds:.1f} s"


QUAD = "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
ASCII_STL = (
    "solid part\n"
    + "".join(
        f"facet normal 0 0 1\nouter loop\n{''.join(f'vertex {x} {y} 0 ' + chr(10) for x, y in tri)}endloop\nendfacet\n"
        for tri in (((-1, -1), (1, -1), (1, 1)), ((-1, -1), (1, 1), (-1, 1)))
    )
    + "endsolid part\n"
)
VALID = [
    (
        "obj quads, groups, materials, continuation, relative indices",
        "m.obj",
        "mtllib m.mtl\no a\ng b\nusemtl x\n" + QUAD + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "f -4/-4 -3/-3 \\\n -2/-2 -1/-1\ng c\n",
        2,
    ),
    ("obj crlf line ends", "m.obj", (QUAD + "f 1 2 3\nf 1 3 4\n").replace("\n", "\r\n"), 2),
    (
        "binary stl whose header says solid",
        "m.stl",
        b"solid exported by a CAD tool".ljust(80, b" ")
        + struct.pack("<I", 2)
        + b"".join(
            struct.pack("<12fH", 0, 0, 1, *t, 0)
            for t in ((-1, -1, 0, 1, -1, 0, 1, 1, 0), (-1, -1, 0, 1, 1, 0, -1, 1, 0))
        ),
        2,
    ),
    ("ascii stl", "m.stl", ASCII_STL, 2),
    (
        "ascii ply",
        "m.ply",
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 4\nproperty float x\n"
        "property float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
        "-1 -1 0\n1 -1 0\n1 1 0\n-1 1 0\n3 0 1 2\n3 0 2 3\n",
        2,
    ),
    ("off with counts on its first line", "m.off", "OFF 4 2 0\n-1 -1 0\n1 -1 0\n1 1 0\n-1 1 0\n3 0 1 2\n3 0 2 3\n", 2),
]


@pytest.mark.parametrize("name, fname, content, faces", VALID, ids=[c[0] for c in VALID])
def test_careless_but_valid_files_still_load(tmp_path, name, fname, content, faces):
    path = tmp_path / fname
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    mesh = load_mesh(path)
    assert len(mesh.faces) == faces
    assert np.allclose(np.abs(mesh.positions).max(axis=0), [1, 1, 0])


def test_lying_ascii_ply_fails_before_allocating(tmp_path):
    path = tmp_path / "m.ply"
    path.write_text(CASES[15][2])
    start = time.perf_counter()
    with pytest.raises(UserError, match="30000000"):
        load_mesh(path)
    assert time.perf_counter() - start < 0.5


@pytest.mark.parametrize("kind", ["missing", "folder", "fifo"])
def test_not_a_mesh_file(tmp_path, capsys, kind):
    _, low = make_inputs(tmp_path / "in")
    path = tmp_path / "in" / "m.obj"
    if kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)  # opening it would block forever: must be refused unopened
    code, _, err = run(["bake", path, "--low", low, "--out", tmp_path / "out", *TINY], capsys)
    assert_one_error(code, err, "not found" if kind == "missing" else "not a readable file")


def test_hostile_low_poly_is_named_as_such(tmp_path, capsys):
    high, _ = make_inputs(tmp_path / "in")
    low = tmp_path / "in" / "bad.obj"
    low.write_text(TRI + "f 1 2 3\nf 2 3 44\n")
    code, _, err = run(["bake", high, "--low", low, "--out", tmp_path / "out", *TINY], capsys)
    assert_one_error(code, err, "face 2 (line 5)", "vertex 44")


def test_latin1_obj_still_bakes(tmp_path, capsys):
    """A valid OBJ whose comment is not UTF-8 goes through the general reader (charset detection)."""
    high, low = make_inputs(tmp_path / "in")
    p, f, uv = plane()
    write_obj(tmp_path / "in" / "low1.obj", p, f, uv)
    data = (tmp_path / "in" / "low1.obj").read_bytes()
    (tmp_path / "in" / "low1.obj").write_bytes("# caf\xe9 cr\xe8me\n".encode("latin-1") + data)
    code, _, err = run(["bake", high, "--low", tmp_path / "in" / "low1.obj", "--out", tmp_path / "out", *TINY], capsys)
    assert code == 0, err


def test_valid_gltf_bakes_through_our_reader(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "in")
    from pipeline.asset.gltf import write_glb

    p, f, uv = plane()
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    t = np.tile([1.0, 0.0, 0.0, 1.0], (4, 1)).astype(np.float32)
    write_glb(tmp_path / "in" / "low.glb", p, n, uv, t, f)
    mesh = load_mesh(tmp_path / "in" / "low.glb")
    assert np.allclose(mesh.positions, p) and np.allclose(mesh.uvs, uv) and np.allclose(mesh.normals, n)
    code, _, err = run(["bake", high, "--low", tmp_path / "in" / "low.glb", "--out", tmp_path / "out", *TINY], capsys)
    assert code == 0, err


# --- property-based fuzz --------------------------------------------------------------------------


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _seed_files(folder):
    """Valid small files of each format, to be mutated."""
    from pipeline.asset.gltf import write_glb

    p, f, uv = plane()
    seeds = {}
    write_obj(folder / "s.obj", p, f, uv)
    seeds[".obj"] = (folder / "s.obj").read_bytes()
    seeds[".ply"] = _ply_binary(4, 2, f, p)
    seeds[".stl"] = _stl_binary(2, p[f])
    seeds[".off"] = b"OFF\n4 2 0\n" + b"".join(b"%g %g %g\n" % tuple(v) for v in p) + b"3 0 1 2\n3 0 2 3\n"
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    t = np.tile([1.0, 0.0, 0.0, 1.0], (4, 1)).astype(np.float32)
    write_glb(folder / "s.glb", p, n, uv, t, f)
    seeds[".glb"] = (folder / "s.glb").read_bytes()
    return seeds


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    return _seed_files(tmp_path_factory.mktemp("seeds"))


def _mutate(data, edits, cut):
    buf = bytearray(data)
    for pos, value in edits:
        if buf:
            buf[pos % len(buf)] = value
    return bytes(buf[: max(1, int(len(buf) * cut))]) if cut < 1 else bytes(buf)


@FUZZ
@given(
    ext=st.sampled_from([".obj", ".ply", ".stl", ".off", ".glb"]),
    edits=st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 255)), max_size=6),
    cut=st.one_of(st.just(1.0), st.floats(0.05, 1.0)),
)
def test_fuzz_mesh_readers_return_a_mesh_or_a_user_error(tmp_path_factory, seeds, ext, edits, cut):
    path = tmp_path_factory.mktemp("fuzz") / f"m{ext}"
    path.write_bytes(_mutate(seeds[ext], edits, cut))
    try:
        mesh = load_mesh(path)
    except UserError as exc:
        assert str(exc).startswith(str(path))
        return
    assert np.isfinite(mesh.positions).all() and mesh.faces.max() < len(mesh.positions)


@FUZZ
@given(data=st.binary(max_size=400), ext=st.sampled_from([".obj", ".ply", ".stl", ".off", ".glb", ".gltf"]))
@example(data=b"\t", ext=".obj")  # found by this fuzz: a whitespace-only line once raised IndexError
@example(data=b"v 0 0 0\n \t\n", ext=".obj")
def test_fuzz_random_bytes_are_refused_cleanly(tmp_path_factory, data, ext):
    path = tmp_path_factory.mktemp("rand") / f"m{ext}"
    path.write_bytes(data)
    try:
        load_mesh(path)
    except UserError:
        pass


@FUZZ
@given(
    edits=st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(0, 255)), min_size=1, max_size=8),
    cut=st.floats(0.1, 1.0),
)
def test_fuzz_glb_reader(tmp_path_factory, seeds, edits, cut):
    from pipeline.asset.gltf import read_glb

    path = tmp_path_factory.mktemp("glb") / "m.glb"
    path.write_bytes(_mutate(seeds[".glb"], edits, cut))
    try:
        prims = read_glb(path)
    except UserError:
        return
    for prim in prims:
        assert prim.faces.size == 0 or prim.faces.max() < len(prim.positions)
