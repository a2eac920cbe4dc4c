"""Our float EXR encoder (pipeline/asset/exr_write.py): bit-exact through OpenImageIO's reader and an
independent decoder written here from the OpenEXR file-layout document, the channel names the
OpenImageIO writer gave, byte determinism, size against OpenEXR's own zip, atomic failure."""

import os
import struct
import sys
import zlib

import numpy as np
import pytest

from pipeline.asset import exr_write, images
from pipeline.asset.exr_write import LINES_PER_CHUNK, exr_deflate, write_exr_zip, zip_transform
from pipeline.asset.images import read_image
from pipeline.errors import UserError

SPECIALS = np.array(
    [
        0x80000000,  # -0.0
        0x00000001,  # smallest subnormal
        0x807FFFFF,  # largest negative subnormal
        0x7F800000,  # +inf
        0xFF800000,  # -inf
        0x7FC00001,  # quiet NaN with a payload
        0x7F800001,  # signalling NaN
        0xFFC12345,  # negative NaN, payload
        0x7F7FFFFF,  # largest finite
        0x3F800000,  # 1.0
    ],
    dtype=np.uint32,
)


def smooth_field(n: int) -> np.ndarray:
    """A height-like field: sin/cos in float64, rounded to float32 (as a bake computes it)."""
    v, u = (np.mgrid[0:n, 0:n].astype(np.float64) + 0.5) / n
    return (
        0.05 * np.sin(2 * np.pi * 3 * u) * np.cos(2 * np.pi * 2 * v) + 0.01 * np.sin(2 * np.pi * 17 * u + 1.3)
    ).astype(np.float32)


def chart_field(n: int) -> np.ndarray:
    """``smooth_field`` inside a disc and a rectangle, 0 elsewhere (a bake's uncovered texels)."""
    v, u = (np.mgrid[0:n, 0:n].astype(np.float64) + 0.5) / n
    charts = (np.hypot(u - 0.3, v - 0.35) < 0.28) | ((abs(u - 0.75) < 0.2) & (abs(v - 0.6) < 0.35))
    return np.where(charts, smooth_field(n), np.float32(0))


def with_specials(shape, seed=0) -> np.ndarray:
    """A smooth ramp with every special bit pattern scattered through it."""
    rng = np.random.default_rng(seed)
    pixels = np.linspace(-2, 3, int(np.prod(shape)), dtype=np.float32).reshape(shape)
    flat = pixels.reshape(-1).view(np.uint32)
    where = rng.choice(flat.size, size=min(flat.size, 3 * SPECIALS.size), replace=False)
    flat[where] = np.resize(SPECIALS, where.size)
    return pixels


def oiio_write(path, pixels):
    """The writer ``write_exr`` used before our encoder: OpenImageIO, OpenEXR's zip."""
    import OpenImageIO as oiio

    pixels = np.ascontiguousarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(os.fspath(path))
    assert out is not None and out.open(os.fspath(path), spec) and out.write_image(pixels)
    out.close()


def oiio_spec(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    try:
        return inp.spec()
    finally:
        inp.close()


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32)
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


# --- an independent decoder, straight from the file-layout document ---------------------------


def parse_exr(data: bytes) -> dict:
    """Header attributes, offset table and chunks of a single-part scanline file."""
    magic, version = struct.unpack_from("<ii", data, 0)
    pos, attrs = 8, {}
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        type_end = data.index(b"\0", name_end + 1)
        (size,) = struct.unpack_from("<i", data, type_end + 1)
        value_at = type_end + 5
        attrs[data[pos:name_end].decode()] = (data[name_end + 1 : type_end].decode(), data[value_at : value_at + size])
        pos = value_at + size
    pos += 1
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
    h, w = y1 - y0 + 1, x1 - x0 + 1
    n_chunks = -(-h // LINES_PER_CHUNK)
    offsets = struct.unpack_from(f"<{n_chunks}Q", data, pos)
    chunks = []
    for offset in offsets:
        y, count = struct.unpack_from("<ii", data, offset)
        chunks.append((y, data[offset + 8 : offset + 8 + count]))
    chlist, names, at = attrs["channels"][1], [], 0
    while chlist[at] != 0:
        end = chlist.index(b"\0", at)
        names.append(chlist[at:end].decode())
        ptype, linear, xs, ys = struct.unpack_from("<iB3xii", chlist, end + 1)
        assert (ptype, linear, xs, ys) == (2, 0, 1, 1)
        at = end + 17
    table_end = pos + 8 * n_chunks
    return {
        "magic": magic,
        "version": version,
        "attrs": attrs,
        "height": h,
        "width": w,
        "names": names,
        "offsets": offsets,
        "table_end": table_end,
        "chunks": chunks,
    }


def decode_exr(data: bytes) -> tuple[list[str], np.ndarray]:
    """Channel names in file order and the pixels ``(H, W, C)`` float32 in that order."""
    exr = parse_exr(data)
    h, w, c = exr["height"], exr["width"], len(exr["names"])
    rows = []
    for y, payload in exr["chunks"]:
        lines = min(LINES_PER_CHUNK, h - y)
        size = lines * c * w * 4
        if len(payload) < size:
            t = np.frombuffer(zlib.decompress(payload), dtype=np.uint8)
            t = np.cumsum(t.astype(np.int64) - 128, dtype=np.int64)  # undo the predictor...
            t = ((t + 128) % 256).astype(np.uint8)  # ...whose first byte was kept as it was
            raw = np.empty(size, dtype=np.uint8)
            raw[0::2], raw[1::2] = t[: size // 2], t[size // 2 :]
        else:
            raw = np.frombuffer(payload, dtype=np.uint8)
        rows.append(raw.view("<f4").reshape(lines, c, w).transpose(0, 2, 1))
    return exr["names"], np.concatenate(rows).astype(np.float32)


def reference_transform(raw: bytes) -> bytes:
    """OpenEXR's ZIP pre-transforms as its C code writes them, one byte at a time."""
    half = (len(raw) + 1) // 2
    t = bytearray(len(raw))
    t[:half], t[half:] = raw[0::2], raw[1::2]
    out = bytearray(t)
    for i in range(1, len(t)):
        out[i] = (t[i] - t[i - 1] + 128 + 256) % 256
    return bytes(out)


# --- tests ---------------------------------------------------------------------------------------


def test_zip_transform_matches_the_byte_loop():
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 256, (3, 64), dtype=np.uint8)
    raw[1] = np.arange(64, dtype=np.uint8) * 7  # wraps around 255
    got = zip_transform(raw)
    for row, out in zip(raw, got, strict=True):
        assert out.tobytes() == reference_transform(row.tobytes())


@pytest.mark.parametrize(
    "shape",
    [(1, 1), (17, 33), (2048, 16), (16, 5), (47, 9, 1), (33, 17, 3), (40, 9, 4), (5, 7, 2), (1, 3, 4)],
)
def test_round_trip_bit_exact(tmp_path, shape):
    pixels = with_specials(shape, seed=len(shape) + shape[0])
    path = tmp_path / "a.exr"
    size = write_exr_zip(path, pixels)
    assert size == path.stat().st_size
    back = read_image(path)
    assert same_bits(back, pixels.reshape(back.shape))
    names, ours = decode_exr(path.read_bytes())  # in file order: the names alphabetically
    order = [exr_write.CHANNEL_NAMES[back.shape[2]].index(name) for name in names]
    assert same_bits(ours, pixels.reshape(back.shape)[:, :, order])


def test_file_structure(tmp_path):
    h, w = 37, 21  # three chunks, the last 5 lines
    pixels = np.dstack([smooth_field(64)[:h, :w] * k for k in (1, 2, 3, 4)])
    path = tmp_path / "s.exr"
    write_exr_zip(path, pixels)
    data = path.read_bytes()
    exr = parse_exr(data)
    assert (exr["magic"], exr["version"]) == (20000630, 2)
    assert data[:4] == bytes([0x76, 0x2F, 0x31, 0x01])
    assert exr["names"] == ["A", "B", "G", "R"]  # alphabetical, as the format requires
    attrs = exr["attrs"]
    assert list(attrs) == sorted(attrs) and "DateTime" not in attrs and "capDate" not in attrs
    assert attrs["compression"] == ("compression", b"\x03")
    assert attrs["dataWindow"] == attrs["displayWindow"] == ("box2i", struct.pack("<iiii", 0, 0, w - 1, h - 1))
    assert attrs["lineOrder"] == ("lineOrder", b"\0")
    assert [y for y, _ in exr["chunks"]] == [0, 16, 32]
    # chunks follow the table back to back, and the file ends with the last one
    expected, at = [], exr["table_end"]
    for _, payload in exr["chunks"]:
        expected.append(at)
        at += 8 + len(payload)
    assert list(exr["offsets"]) == expected and at == len(data)
    spec = oiio_spec(path)
    assert (spec.width, spec.height, spec.nchannels) == (w, h, 4)
    assert spec.get_string_attribute("compression") == "zip"
    assert spec.get_string_attribute("openexr:lineOrder") == "increasingY"


def test_stored_chunks_for_noise(tmp_path):
    # random bit patterns (NaNs with payloads included) do not deflate: every chunk is stored raw
    rng = np.random.default_rng(7)
    pixels = rng.integers(0, 2**32, (40, 64), dtype=np.uint32).view(np.float32)
    path = tmp_path / "noise.exr"
    write_exr_zip(path, pixels)
    exr = parse_exr(path.read_bytes())
    assert [len(p) for _, p in exr["chunks"]] == [16 * 64 * 4, 16 * 64 * 4, 8 * 64 * 4]
    assert same_bits(read_image(path)[:, :, 0], pixels)


def test_constant_image_compresses(tmp_path):
    pixels = np.full((100, 64, 3), 0.25, dtype=np.float32)
    path = tmp_path / "flat.exr"
    size = write_exr_zip(path, pixels)
    exr = parse_exr(path.read_bytes())
    raw = 100 * 64 * 3 * 4
    assert all(len(p) < 200 for _, p in exr["chunks"])  # 12 KiB of one value each
    assert size < raw / 20
    assert same_bits(read_image(path), pixels)


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_channels_as_the_old_writer_named_them(tmp_path, channels):
    # each channel its own values, so a swapped order cannot read back equal
    pixels = np.dstack([smooth_field(32)[:19, :23] + np.float32(10 * k) for k in range(channels)])
    ours, old = tmp_path / "ours.exr", tmp_path / "old.exr"
    write_exr_zip(ours, pixels)
    oiio_write(old, pixels)
    a, b = oiio_spec(ours), oiio_spec(old)
    assert a.channelnames == b.channelnames
    assert (a.nchannels, a.alpha_channel) == (b.nchannels, b.alpha_channel)
    assert a.nchannels == channels
    assert a.channelnames == tuple(exr_write.CHANNEL_NAMES[channels])
    assert same_bits(read_image(ours), pixels)
    assert same_bits(read_image(ours), read_image(old))


def test_deterministic_bytes(tmp_path):
    pixels = chart_field(128)
    write_exr_zip(tmp_path / "a.exr", pixels)
    write_exr_zip(tmp_path / "b.exr", pixels.astype(np.float64))  # converted to the same float32
    write_exr_zip(tmp_path / "c.exr", pixels.copy())
    first = (tmp_path / "a.exr").read_bytes()
    assert (tmp_path / "b.exr").read_bytes() == first == (tmp_path / "c.exr").read_bytes()
    changed = pixels.copy()
    changed[64, 64] = np.nextafter(changed[64, 64], np.float32(1))  # one ulp, one texel
    write_exr_zip(tmp_path / "d.exr", changed)
    assert (tmp_path / "d.exr").read_bytes() != first


@pytest.mark.parametrize(("field", "bound"), [(smooth_field, 1.01), (chart_field, 1.01)])
def test_size_against_openexr_zip(tmp_path, field, bound):
    # measured at 512²: smooth 1.0022 x OpenEXR's zip (1.23 x with ISA-L level 2 alone), charts 1.0022
    pixels = field(512)
    ours, old = tmp_path / "ours.exr", tmp_path / "old.exr"
    write_exr_zip(ours, pixels)
    oiio_write(old, pixels)
    ratio = ours.stat().st_size / old.stat().st_size
    assert ratio <= bound, ratio
    assert ours.stat().st_size < 0.8 * pixels.nbytes  # it does compress


def test_batches_groups_and_threads(tmp_path, monkeypatch):
    pixels = with_specials((16 * 11 + 3, 37, 3), seed=5)  # 12 chunks, the last 3 lines
    chunk_bytes = 16 * 37 * 3 * 4
    # batches of 5 chunks (the last batch 2 chunks), groups of 2 chunks, on 1 and 3 threads
    monkeypatch.setattr(exr_write, "BATCH_BYTES", 5 * chunk_bytes)
    monkeypatch.setattr(exr_write, "GROUP_BYTES", 2 * chunk_bytes)
    monkeypatch.setattr(exr_write, "MIN_GROUP_CHUNKS", 1)
    assert [len(g) for g in exr_write._chunk_groups(np.zeros(5 * chunk_bytes, np.uint8), chunk_bytes)] == [2, 2, 1]
    write_exr_zip(tmp_path / "one.exr", pixels, threads=1)
    reference = (tmp_path / "one.exr").read_bytes()
    for threads in (3, None):
        path = tmp_path / f"t{threads}.exr"
        write_exr_zip(path, pixels, threads=threads)
        assert path.read_bytes() == reference
    assert [y for y, _ in parse_exr(reference)["chunks"]] == list(range(0, 16 * 12, 16))
    assert same_bits(read_image(tmp_path / "t3.exr"), pixels)


def test_level_picked_per_group(tmp_path):
    # four channels that are shifted copies of one smooth field, 1024 wide: ISA-L level 2 misses
    # the long matches between them (3.12 x OpenEXR's zip, measured), level 3 finds them (1.003 x)
    field = smooth_field(1024)[:64]
    pixels = np.stack([np.roll(field, k * 256, axis=1) for k in range(4)], axis=2)
    ours, old = tmp_path / "ours.exr", tmp_path / "old.exr"
    write_exr_zip(ours, pixels)
    oiio_write(old, pixels)
    ratio = ours.stat().st_size / old.stat().st_size
    assert ratio < 1.02, ratio


def test_poor_chunks_retried_at_the_other_level(tmp_path):
    # a blank first chunk makes its group pick level 2 (a tie); the smooth chunks after it are
    # retried at level 3: 1.002 x OpenEXR's zip, measured (1.227 x without the retry)
    pixels = smooth_field(512)
    pixels[:16] = 0
    ours, old = tmp_path / "ours.exr", tmp_path / "old.exr"
    write_exr_zip(ours, pixels)
    oiio_write(old, pixels)
    ratio = ours.stat().st_size / old.stat().st_size
    assert ratio < 1.02, ratio


def test_zlib_fallback(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "isal", None)  # import isal -> ImportError
    monkeypatch.setitem(sys.modules, "isal.isal_zlib", None)
    assert exr_deflate() == "zlib"
    pixels = with_specials((35, 40, 3))
    path = tmp_path / "z.exr"
    write_exr_zip(path, pixels)
    assert same_bits(read_image(path), pixels)


def test_failure_leaves_no_file(tmp_path, monkeypatch):
    target = tmp_path / "height.exr"
    target.write_bytes(b"the previous file")
    calls = []

    def failing():
        def compress(data):
            calls.append(len(data))
            if len(calls) == 3:
                raise OSError(28, "No space left on device")
            return zlib.compress(data, 1)

        return compress

    monkeypatch.setattr(exr_write, "_deflaters", lambda: [failing()])
    with pytest.raises(UserError, match="No space left on device") as err:
        write_exr_zip(target, smooth_field(64))
    assert err.value.path == str(target)
    assert len(calls) == 3
    assert target.read_bytes() == b"the previous file"
    assert sorted(os.listdir(tmp_path)) == ["height.exr"]  # no temporary file left behind
    new = tmp_path / "new.exr"
    with pytest.raises(UserError):
        calls.clear()
        write_exr_zip(new, smooth_field(64))
    assert not new.exists() and sorted(os.listdir(tmp_path)) == ["height.exr"]


def test_bad_paths_raise_user_errors(tmp_path):
    folder = tmp_path / "maps.exr"
    folder.mkdir()
    with pytest.raises(UserError, match="is a folder"):
        write_exr_zip(folder, np.zeros((4, 4), np.float32))
    with pytest.raises(UserError, match="is a folder"):
        images.write_exr(folder, np.zeros((4, 4), np.float32))
    with pytest.raises(UserError, match="cannot write image"):
        write_exr_zip(tmp_path / "missing" / "h.exr", np.zeros((4, 4), np.float32))
    assert os.listdir(folder) == []


@pytest.mark.parametrize("shape", [(0, 4), (4, 0, 1), (3, 3, 5), (7,), (2, 2, 2, 2)])
def test_bad_shapes(tmp_path, shape):
    with pytest.raises(ValueError, match="pixels must be"):
        write_exr_zip(tmp_path / "x.exr", np.zeros(shape, np.float32))
    assert not (tmp_path / "x.exr").exists()


def test_write_exr_uses_this_encoder(tmp_path):
    pixels = chart_field(48)
    path = images.write_exr(tmp_path / "h.exr", pixels)
    assert path == str(tmp_path / "h.exr")
    write_exr_zip(tmp_path / "ours.exr", pixels)
    assert (tmp_path / "h.exr").read_bytes() == (tmp_path / "ours.exr").read_bytes()
    assert same_bits(read_image(path)[:, :, 0], pixels)
