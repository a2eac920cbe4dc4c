r"""A small KTX 2.0 writer and reader for uncompressed single-channel 16-bit textures.

Why our own: Bevy samples a ``depth_map`` as a float texture, and its PNG loader turns a 16-bit
grey PNG into ``R16Uint`` (an integer format a float sampler cannot read); a KTX2 file names the
format exactly: ``VK_FORMAT_R16_UNORM``. No well-kept Python KTX2 writer exists on PyPI.

Layout (KTX 2.0 specification, https://registry.khronos.org/KTX/specs/2.0/ktxspec.v2.html,
sections 3.1 - 3.12; Khronos Data Format 1.3 for the DFD):

- identifier, 12 bytes: ``«KTX 20»\r\n\x1a\n``;
- header, 9 x uint32: vkFormat, typeSize, pixelWidth, pixelHeight, pixelDepth (0), layerCount (0),
  faceCount (1), levelCount, supercompressionScheme (0 = none);
- index: dfdByteOffset, dfdByteLength, kvdByteOffset, kvdByteLength (uint32), sgdByteOffset,
  sgdByteLength (uint64, 0: no supercompression global data);
- level index, levelCount x (byteOffset, byteLength, uncompressedByteLength) uint64, level 0
  (the full size) first;
- data format descriptor: dfdTotalSize, then one basic block (colour model RGBSDA, BT.709
  primaries, linear transfer, one sample: 16 bits at offset 0, channel R, range 0 .. 65535);
- key/value data: ``KTXwriter`` and ``KTXorientation`` = ``rd`` (row 0 = top, as our PNGs);
- mip level data, smallest level first (the spec's order), each level at a multiple of 4 bytes
  (lcm of the 2-byte texel block and 4), little-endian.
"""

import struct
from dataclasses import dataclass

import numpy as np

IDENTIFIER = b"\xabKTX 20\xbb\r\n\x1a\n"
VK_FORMAT_R16_UNORM = 70
KHR_DF_MODEL_RGBSDA = 1
KHR_DF_PRIMARIES_BT709 = 1
KHR_DF_TRANSFER_LINEAR = 1
KHR_DF_CHANNEL_R = 0
HEADER_BYTES = 12 + 9 * 4 + 4 * 4 + 2 * 8  # identifier, header, index: 80
WRITER = "parallax-bake pipeline/export/ktx2.py"


def mip_chain(level0: np.ndarray) -> list:
    """Box-filtered mip levels of a (h, w) uint16 map down to 1 x 1.

    Each level halves each side (floor, at least 1); a texel is the rounded mean of the 2 x 2
    (or 2 x 1 / 1 x 2 at an odd edge: the last row / column is dropped) texels above it.

    Returns
    -------
    list of (h_i, w_i) uint16, level 0 first
    """
    levels = [np.ascontiguousarray(level0, np.uint16)]
    while levels[-1].shape != (1, 1):
        a = levels[-1].astype(np.float64)
        h, w = a.shape
        nh, nw = max(h // 2, 1), max(w // 2, 1)
        a = a[: nh * 2 if h > 1 else 1, : nw * 2 if w > 1 else 1]
        a = a.reshape(nh, -1, nw, a.shape[1] // nw).mean(axis=(1, 3))
        levels.append(np.rint(a).astype(np.uint16))
    return levels


def _dfd() -> bytes:
    samples = 1
    block_size = 24 + 16 * samples
    block = struct.pack(
        "<IHHBBBBBBBBBBBBBBBB",
        0,  # vendorId 0 (Khronos) | descriptorType 0 (basic) << 17
        2,
        block_size,  # versionNumber 2 (KDF 1.3), descriptorBlockSize
        KHR_DF_MODEL_RGBSDA,
        KHR_DF_PRIMARIES_BT709,
        KHR_DF_TRANSFER_LINEAR,
        0,  # flags 0: straight alpha
        0,
        0,
        0,
        0,  # texelBlockDimension - 1: a 1 x 1 x 1 x 1 block
        2,
        0,
        0,
        0,
        0,
        0,
        0,
        0,  # bytesPlane0 = 2, the rest 0
    )
    sample = struct.pack("<HBBBBBBII", 0, 16 - 1, KHR_DF_CHANNEL_R, 0, 0, 0, 0, 0, 65535)
    body = block + sample
    return struct.pack("<I", 4 + len(body)) + body


def _kvd(pairs) -> bytes:
    out = bytearray()
    for key, value in pairs:
        entry = key.encode("utf-8") + b"\0" + value.encode("utf-8") + b"\0"
        out += struct.pack("<I", len(entry)) + entry
        out += b"\0" * (-len(out) % 4)
    return bytes(out)


def encode_r16_unorm(level0: np.ndarray, mipmaps: bool = True) -> bytes:
    """KTX2 bytes of a (h, w) uint16 map as VK_FORMAT_R16_UNORM (row 0 = top: orientation ``rd``).

    Parameters
    ----------
    level0 : (h, w) uint16
    mipmaps : bool
        Write the box-filtered chain down to 1 x 1 (:func:`mip_chain`), else level 0 only.
    """
    level0 = np.asarray(level0)
    if level0.ndim != 2 or level0.dtype != np.uint16 or 0 in level0.shape:
        raise ValueError(f"need a non-empty (h, w) uint16 array, not {level0.shape} {level0.dtype}")
    levels = mip_chain(level0) if mipmaps else [np.ascontiguousarray(level0)]
    n = len(levels)
    dfd = _dfd()
    kvd = _kvd([("KTXorientation", "rd"), ("KTXwriter", WRITER)])
    dfd_offset = HEADER_BYTES + 24 * n
    kvd_offset = dfd_offset + len(dfd)
    data_start = kvd_offset + len(kvd)
    data_start += -data_start % 4
    blobs, offsets, cursor = {}, {}, data_start
    for i in reversed(range(n)):  # smallest level first in the file
        raw = levels[i].astype("<u2").tobytes()
        cursor += -cursor % 4
        offsets[i] = cursor
        blobs[i] = raw
        cursor += len(raw)
    height, width = level0.shape
    out = bytearray(IDENTIFIER)
    out += struct.pack("<9I", VK_FORMAT_R16_UNORM, 2, width, height, 0, 0, 1, n, 0)
    out += struct.pack("<4I2Q", dfd_offset, len(dfd), kvd_offset, len(kvd), 0, 0)
    for i in range(n):
        out += struct.pack("<3Q", offsets[i], len(blobs[i]), len(blobs[i]))
    out += dfd + kvd
    for i in reversed(range(n)):
        out += b"\0" * (offsets[i] - len(out))
        out += blobs[i]
    return bytes(out)


@dataclass(frozen=True)
class Ktx2:
    """A parsed KTX2 file (the fields :func:`encode_r16_unorm` writes).

    Attributes
    ----------
    vk_format, type_size, width, height, depth, layers, faces, supercompression : int
    levels : list of bytes
        Level 0 first.
    dfd : dict
        ``model``, ``primaries``, ``transfer``, ``flags``, ``bytes_plane0``, ``samples``: list of
        (bit_offset, bit_length, channel, lower, upper).
    kvd : dict of str -> str
    """

    vk_format: int
    type_size: int
    width: int
    height: int
    depth: int
    layers: int
    faces: int
    supercompression: int
    levels: list
    dfd: dict
    kvd: dict

    def level_u16(self, i: int = 0) -> np.ndarray:
        """Level ``i`` as (h, w) uint16 (row 0 = top)."""
        h, w = max(self.height >> i, 1), max(self.width >> i, 1)
        return np.frombuffer(self.levels[i], "<u2").reshape(h, w).astype(np.uint16)


def parse(data: bytes) -> Ktx2:
    """Parse KTX2 bytes; raises ValueError on anything malformed."""
    if data[:12] != IDENTIFIER:
        raise ValueError("not a KTX2 file (bad identifier)")
    if len(data) < HEADER_BYTES:
        raise ValueError("truncated KTX2 header")
    header = struct.unpack_from("<9I", data, 12)
    dfd_off, dfd_len, kvd_off, kvd_len, sgd_off, sgd_len = struct.unpack_from("<4I2Q", data, 48)
    n = header[7]
    levels = []
    for i in range(max(n, 1)):
        off, length, ulength = struct.unpack_from("<3Q", data, HEADER_BYTES + 24 * i)
        if off % 4 or off + length > len(data) or length != ulength:
            raise ValueError(f"level {i}: bad offset / length")
        levels.append(bytes(data[off : off + length]))
    (total,) = struct.unpack_from("<I", data, dfd_off)
    if total != dfd_len:
        raise ValueError("dfdTotalSize disagrees with dfdByteLength")
    word0, version, block_size = struct.unpack_from("<IHH", data, dfd_off + 4)
    model, primaries, transfer, flags = struct.unpack_from("<4B", data, dfd_off + 12)
    bytes_plane0 = data[dfd_off + 20]
    samples = []
    for s in range((block_size - 24) // 16):
        bit_off, bit_len, channel, _p0, _p1, _p2, _p3, lower, upper = struct.unpack_from(
            "<HBBBBBBII", data, dfd_off + 4 + 24 + 16 * s
        )
        samples.append((bit_off, bit_len + 1, channel & 0x0F, lower, upper))
    kvd, cursor = {}, kvd_off
    while cursor < kvd_off + kvd_len:
        (length,) = struct.unpack_from("<I", data, cursor)
        key, _, value = bytes(data[cursor + 4 : cursor + 4 + length]).partition(b"\0")
        kvd[key.decode("utf-8")] = value.rstrip(b"\0").decode("utf-8")
        cursor += 4 + length
        cursor += -cursor % 4
    return Ktx2(
        vk_format=header[0],
        type_size=header[1],
        width=header[2],
        height=header[3],
        depth=header[4],
        layers=header[5],
        faces=header[6],
        supercompression=header[8],
        levels=levels,
        dfd={
            "descriptor": word0,
            "version": version,
            "block_size": block_size,
            "model": model,
            "primaries": primaries,
            "transfer": transfer,
            "flags": flags,
            "bytes_plane0": bytes_plane0,
            "samples": samples,
        },
        kvd=kvd,
    )
