"""The in-memory PNG decoder (a GLB's embedded textures) against OpenImageIO reading the same file.

Equality is bit for bit on the float32 values: the viewer must see the same depth whether a map
comes from an asset folder's file or from inside a GLB.
"""

import struct
import zlib

import numpy as np
import pytest

from pipeline.asset.images import read_image, write_png, write_png_rows
from pipeline.asset.png_decode import decode_png
from pipeline.errors import UserError

Image = pytest.importorskip("PIL.Image")

ADAM7 = ((0, 0, 8, 8), (0, 4, 8, 8), (4, 0, 8, 4), (0, 2, 4, 4), (2, 0, 4, 2), (0, 1, 2, 2), (1, 0, 2, 1))


def chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def interlaced_png(samples, bits):
    """Adam7 PNG of (h, w, c) integer samples, every row filtered NONE (no encoder we have interlaces)."""
    h, w, c = samples.shape
    dtype = ">u2" if bits == 16 else np.uint8
    raw = b""
    for r0, c0, dr, dc in ADAM7:
        sub = samples[r0::dr, c0::dc]
        if sub.size:
            rows = sub.astype(dtype).reshape(sub.shape[0], -1).view(np.uint8)
            raw += np.hstack([np.zeros((len(rows), 1), np.uint8), rows]).tobytes()
    color = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, color, 0, 0, 1))
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def filtered_png(samples, bits, kinds):
    """Non-interlaced PNG of (h, w, c) integer samples, row y filtered with ``kinds[y % len(kinds)]``
    (PNG spec section 9: encoding reads only unfiltered bytes, so it is vectorised per row)."""
    h, w, c = samples.shape
    raw = samples.astype(">u2" if bits == 16 else np.uint8).reshape(h, -1).view(np.uint8).astype(np.int32)
    bpp = c * bits // 8
    left = np.pad(raw, ((0, 0), (bpp, 0)))[:, :-bpp]
    up = np.pad(raw, ((1, 0), (0, 0)))[:-1]
    up_left = np.pad(up, ((0, 0), (bpp, 0)))[:, :-bpp]
    p = left + up - up_left
    pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - up_left)
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, up_left))
    predict = {0: 0, 1: left, 2: up, 3: (left + up) >> 1, 4: paeth}
    kind = np.array([kinds[y % len(kinds)] for y in range(h)])
    lines = np.stack([(raw[y] - np.broadcast_to(predict[k], raw.shape)[y]) & 0xFF for y, k in enumerate(kind)])
    data = np.hstack([kind[:, None], lines]).astype(np.uint8).tobytes()
    color = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, color, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(data))
        + chunk(b"IEND", b"")
    )


def assert_same_as_oiio(path):
    want = read_image(path)
    got = decode_png(path.read_bytes(), str(path))
    assert got.dtype == np.float32 and got.shape == want.shape
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    return got


def test_every_16_bit_value_decodes_exactly_as_openimageio(tmp_path):
    values = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    path = tmp_path / "all.png"
    write_png_rows(path, 256, 256, 1, 16, lambda r0, r1: values[r0:r1])  # UP filter
    got = assert_same_as_oiio(path)
    assert np.array_equal(np.round(got[:, :, 0] * 65535.0).astype(np.uint16), values)


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("bits", [8, 16])
def test_openimageio_written_files_decode_exactly(tmp_path, channels, bits):
    pixels = np.random.default_rng(channels).integers(0, 65536, (37, 53, channels)) / 65535.0
    path = tmp_path / "o.png"
    write_png(path, pixels.astype(np.float32), bits)  # SUB filter
    assert_same_as_oiio(path)


@pytest.mark.parametrize(
    "mode, options",
    [
        ("RGB", {}),
        ("RGBA", {}),
        ("L", {}),
        ("LA", {}),
        ("P", {}),
        ("1", {}),
        ("P", {"transparency": 3}),
        ("L", {"transparency": 17}),
        ("RGB", {"transparency": (1, 2, 3)}),
    ],
)
def test_pillow_files_with_adaptive_filters_palettes_and_transparency_decode_exactly(tmp_path, mode, options):
    rng = np.random.default_rng(7)
    # running sums: smooth rows, so Pillow's adaptive filtering picks AVERAGE and PAETH rows too
    rgb = np.cumsum(rng.integers(0, 40, (64, 80, 3)), axis=1).astype(np.uint8)
    image = (
        Image.fromarray(np.dstack([rgb, rgb[:, :, :1]]), "RGBA")
        if mode == "RGBA"
        else Image.fromarray(rgb).convert(mode)
    )
    path = tmp_path / "p.png"
    image.save(path, **options)
    lines = zlib.decompress(b"".join(_idat(path.read_bytes())))
    got = assert_same_as_oiio(path)
    assert got.shape[2] == {"RGB": 3, "RGBA": 4, "L": 1, "LA": 2, "P": 3, "1": 1}[mode] + ("transparency" in options)
    if mode == "RGB" and not options:
        row = 1 + 80 * 3
        assert 4 in set(np.frombuffer(lines, np.uint8)[::row].tolist())  # PAETH rows: the compiled kernel ran


def _idat(data):
    pos, out = 8, []
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind == b"IDAT":
            out.append(data[pos + 8 : pos + 8 + length])
        pos += 12 + length
    return out


@pytest.mark.parametrize("shape, bits", [((13, 11, 3), 8), ((9, 17, 4), 16), ((3, 2, 1), 8), ((1, 1, 2), 16)])
def test_adam7_interlaced_files_decode_to_their_samples_and_as_openimageio(tmp_path, shape, bits):
    samples = np.random.default_rng(shape[0]).integers(0, 1 << bits, shape)
    path = tmp_path / "i.png"
    path.write_bytes(interlaced_png(samples, bits))
    got = assert_same_as_oiio(path)
    assert np.array_equal(np.round(got * ((1 << bits) - 1)).astype(np.int64), samples)


@pytest.mark.parametrize("kinds", [(3,), (4,), (0, 1, 2, 3, 4), (4, 4, 3, 3, 1, 2, 2)])
@pytest.mark.parametrize("shape, bits", [((12, 9, 3), 8), ((7, 10, 4), 16), ((5, 6, 1), 8)])
def test_every_row_filter_decodes_to_its_samples_and_as_openimageio(tmp_path, kinds, shape, bits):
    samples = np.random.default_rng(len(kinds)).integers(0, 1 << bits, shape)
    path = tmp_path / "f.png"
    path.write_bytes(filtered_png(samples, bits, kinds))
    got = assert_same_as_oiio(path)
    assert np.array_equal(np.round(got * ((1 << bits) - 1)).astype(np.int64), samples)


def test_damaged_and_foreign_bytes_are_user_errors(tmp_path):
    path = tmp_path / "d.png"
    write_png(path, np.full((8, 8, 3), 0.5, np.float32), 8)
    data = path.read_bytes()
    for bad, words in (
        (data[:40], "truncated"),
        (data[:30] + bytes([data[30] ^ 1]) + data[31:], "CRC"),
        (b"\xff\xd8\xff\xe0 jpeg", "not a PNG"),
    ):
        with pytest.raises(UserError, match=words) as err:
            decode_png(bad, "mesh.glb: normalTexture")
        assert err.value.path == "mesh.glb: normalTexture"
    with pytest.raises(UserError, match="more than the limit 191"):
        decode_png(data, "x", max_values=191)
