"""PNG decoded from bytes in memory: a GLB's embedded textures, read without a temporary file.

OpenImageIO reads only named files from Python, so the images a GLB embeds are decoded here. The
result is what :func:`pipeline.asset.images.read_image` gives for the same file: every colour type
(grey, grey + alpha, RGB, RGBA, palette), bit depths 1 .. 16, Adam7 interlacing, ``tRNS``
transparency as an alpha channel, values scaled to [0, 1] exactly as OpenImageIO scales them
(8-bit ``v * (1 / 255)``, 16-bit ``v * (1 / 65535)`` in float32; tests/test_png_decode.py compares the two bit for bit).
Colour chunks (gAMA, sRGB, iCCP) are ignored, as OpenImageIO's reader ignores them.

Row filters NONE, SUB and UP are undone with numpy over runs of rows; AVERAGE and PAETH, whose
pixels depend on the reconstructed pixel to their left, by a compiled kernel
(:mod:`pipeline.asset.png_unfilter`, numba, imported only when a file uses them).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from pipeline.errors import UserError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel as stored
_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
# Adam7 passes: (first row, first column, row step, column step)
_ADAM7 = ((0, 0, 8, 8), (0, 4, 8, 8), (4, 0, 8, 4), (0, 2, 4, 4), (2, 0, 4, 2), (0, 1, 2, 2), (1, 0, 2, 1))


def is_png(data: bytes) -> bool:
    """Whether ``data`` starts with the PNG signature."""
    return bytes(data[:8]) == PNG_SIGNATURE


def _chunks(data: bytes, where: str) -> dict[bytes, list[bytes]]:
    """Chunk type -> the payloads of that type, in order, up to IEND (CRCs checked)."""
    chunks: dict[bytes, list[bytes]] = {}
    pos = len(PNG_SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise UserError("cannot decode image (PNG ends before its IEND chunk): the file may be truncated", where)
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        body = data[pos + 8 : pos + 8 + length]
        crc = data[pos + 8 + length : pos + 12 + length]
        if len(body) != length or len(crc) != 4:
            raise UserError("cannot decode image (PNG chunk cut short): the file may be truncated", where)
        if struct.unpack(">I", crc)[0] != zlib.crc32(body, zlib.crc32(kind)) & 0xFFFFFFFF:
            raise UserError(
                f"cannot decode image (PNG chunk {kind.decode('latin-1')!r} fails its CRC): the file is damaged", where
            )
        chunks.setdefault(kind, []).append(body)
        pos += 12 + length
        if kind == b"IEND":
            return chunks


def _unfilter(lines: np.ndarray, bpp: int, where: str) -> np.ndarray:
    """Undo the row filters of one (pass of an) image.

    Parameters
    ----------
    lines : (h, 1 + rowbytes) uint8
        Each row's filter type byte, then its filtered bytes.
    bpp : int
        Bytes per complete pixel (at least 1): the filters' left-neighbour distance.

    Returns
    -------
    (h, rowbytes) uint8
    """
    kinds, data = lines[:, 0], lines[:, 1:]
    if kinds.size and int(kinds.max()) > 4:
        raise UserError(
            f"cannot decode image (PNG row filter type {int(kinds.max())} is not 0 .. 4): the file is damaged", where
        )
    h, rowbytes = data.shape
    out = np.empty_like(data)
    above = np.zeros(rowbytes, np.uint8)  # the row above row 0 is zeros
    starts = np.r_[0, np.flatnonzero(np.diff(kinds)) + 1] if h else np.zeros(0, np.int64)
    for start, end in zip(starts, np.r_[starts[1:], h]):
        kind, block = int(kinds[start]), data[start:end]
        if kind == 0:
            out[start:end] = block
        elif kind == 1:  # SUB: a running sum along the row per byte lane, modulo 256
            lanes = block.reshape(end - start, rowbytes // bpp, bpp)
            out[start:end] = np.cumsum(lanes, axis=1, dtype=np.uint8).reshape(end - start, rowbytes)
        elif kind == 2:  # UP: a running sum down the rows, modulo 256
            out[start:end] = np.cumsum(block, axis=0, dtype=np.uint8) + above
        else:
            from pipeline.asset.png_unfilter import unfilter_average_paeth

            unfilter_average_paeth(block, above, out[start:end], kind, bpp)
        above = out[end - 1]
    return out


def _samples(rows: np.ndarray, width: int, channels: int, bits: int) -> np.ndarray:
    """Reconstructed rows -> (h, width, channels) integer samples (uint8, or uint16 for 16-bit)."""
    h = rows.shape[0]
    if bits == 16:
        return rows.view(">u2").astype(np.uint16).reshape(h, width, channels)
    if bits == 8:
        return rows.reshape(h, width, channels)
    per_byte = 8 // bits
    shifts = (8 - bits * (np.arange(per_byte) + 1)).astype(np.uint8)
    unpacked = (rows[:, :, None] >> shifts) & np.uint8((1 << bits) - 1)
    return unpacked.reshape(h, -1)[:, : width * channels].reshape(h, width, channels)


def _to_float(samples: np.ndarray, scale: int) -> np.ndarray:
    """Integer samples -> float32 in [0, 1] as OpenImageIO converts them: times the float32
    reciprocal of the full scale (a division would differ in the last bit for some values)."""
    return samples.astype(np.float32) * (np.float32(1.0) / np.float32(scale))


def decode_png(data: bytes, where: str, max_values: int | None = None) -> np.ndarray:
    """Decode PNG bytes to float32, as :func:`pipeline.asset.images.read_image` reads the same file.

    Parameters
    ----------
    data : bytes
        A whole PNG file.
    where : str
        Names the image in messages (e.g. ``'mesh.glb: normalTexture'``).
    max_values : int, optional
        Refuse images of more channel values (default :func:`pipeline.asset.images.max_texels`).

    Returns
    -------
    pixels : (H, W, C) float32
        Row 0 = top. C = 1 grey, 2 grey + alpha, 3 RGB, 4 RGBA (palette images expand to RGB, and
        ``tRNS`` adds alpha). Values in [0, 1].
    """
    from pipeline.asset.images import max_texels

    data = bytes(data)
    if not is_png(data):
        raise UserError("cannot decode image (not a PNG file)", where)
    chunks = _chunks(data, where)
    if b"IHDR" not in chunks or len(chunks[b"IHDR"][0]) != 13:
        raise UserError("cannot decode image (PNG has no valid IHDR chunk): the file is damaged", where)
    width, height, bits, color, compression, filtering, interlace = struct.unpack(">IIBBBBB", chunks[b"IHDR"][0])
    if color not in _CHANNELS or bits not in _DEPTHS[color] or compression or filtering or interlace > 1:
        raise UserError(
            f"cannot decode image (PNG header: colour type {color}, {bits} bits, compression "
            f"{compression}, filter {filtering}, interlace {interlace} is not valid)",
            where,
        )
    stored = _CHANNELS[color]
    palette = np.frombuffer(chunks[b"PLTE"][0], np.uint8).reshape(-1, 3) if b"PLTE" in chunks else None
    if color == 3 and palette is None:
        raise UserError("cannot decode image (palette PNG without a PLTE chunk): the file is damaged", where)
    trns = chunks.get(b"tRNS", [None])[0] if color in (0, 2, 3) else None
    channels = (3 if color == 3 else stored) + (trns is not None)
    if width < 1 or height < 1:
        raise UserError(
            f"image header gives an empty size ({width} x {height}, {channels} channels): the file is damaged", where
        )
    limit = max_texels() if max_values is None else int(max_values)
    if width * height * channels > limit:
        raise UserError(
            f"image is {width} x {height} x {channels} channels = {width * height * channels} values, "
            f"more than the limit {limit} (set PARALLAX_MAX_TEXELS to raise it, or give a smaller map)",
            where,
        )

    passes = _ADAM7 if interlace else ((0, 0, 1, 1),)
    shapes = [(-(-(height - r0) // dr), -(-(width - c0) // dc)) for r0, c0, dr, dc in passes]
    rowbytes = [-(-(w * stored * bits) // 8) for _, w in shapes]
    expected = sum(h * (1 + rb) for (h, w), rb in zip(shapes, rowbytes) if h and w)
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(b"".join(chunks.get(b"IDAT", [])), expected)
    except zlib.error as exc:
        raise UserError(f"cannot decode image (PNG data: {exc}): the file is damaged", where) from None
    if len(raw) < expected:
        raise UserError("cannot decode image (PNG data ends early): the file may be truncated", where)

    bpp = max(1, stored * bits // 8)
    samples = np.empty((height, width, stored), np.uint16 if bits == 16 else np.uint8)
    buffer, pos = np.frombuffer(raw, np.uint8), 0
    for (r0, c0, dr, dc), (h, w), rb in zip(passes, shapes, rowbytes):
        if not (h and w):
            continue  # an empty pass of a small interlaced image stores no rows
        lines = buffer[pos : pos + h * (1 + rb)].reshape(h, 1 + rb)
        pos += h * (1 + rb)
        samples[r0::dr, c0::dc] = _samples(_unfilter(lines, bpp, where), w, stored, bits)

    if color == 3:
        assert palette is not None  # a palette image without PLTE was refused above
        index = samples[:, :, 0]
        if int(index.max()) >= len(palette):
            raise UserError("cannot decode image (palette index beyond the PLTE chunk): the file is damaged", where)
        pixels = palette[index]
        if trns is not None:
            alpha = np.full(256, 255, np.uint8)
            alpha[: len(trns)] = np.frombuffer(trns[:256], np.uint8)
            pixels = np.concatenate([pixels, alpha[index][:, :, None]], axis=2)
        return _to_float(pixels, 255)
    scale = (1 << bits) - 1
    if trns is not None:
        key = np.array(struct.unpack(f">{stored}H", trns[: 2 * stored]), np.uint16) & scale
        alpha = np.where(np.all(samples == key, axis=2), 0, scale).astype(samples.dtype)
        samples = np.concatenate([samples, alpha[:, :, None]], axis=2)
    if bits < 8:  # OpenImageIO expands low-depth grey to 8 bits first (libpng: v * 255 / (2^bits - 1))
        samples = (samples.astype(np.uint16) * (255 // scale)).astype(np.uint8)
        scale = 255
    return _to_float(samples, scale)
