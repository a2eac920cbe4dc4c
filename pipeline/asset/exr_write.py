"""Our own float EXR encoder: OpenEXR 2 single-part scanline files, ZIP compression, ISA-L deflate.

OpenImageIO writes a bake's 2048² height map in ~0.1 s (0.18 s of CPU on two threads, OpenEXR's
zip); this module writes it in 0.036 s on two threads (0.06 s on one), within 2 % of the size
(bench/bench_exr.py). The layout follows the OpenEXR file-layout document:

- magic ``0x762f3101``, version 2 with no flags (single part, scanlines, short names);
- the header: attributes (name, NUL, type name, NUL, int32 size, value) sorted by name, then NUL.
  Only the required ones: ``channels``, ``compression`` (ZIP), ``dataWindow`` and
  ``displayWindow`` (both ``0, 0, W - 1, H - 1``), ``lineOrder`` (increasing y),
  ``pixelAspectRatio`` 1, ``screenWindowCenter`` (0, 0), ``screenWindowWidth`` 1. No time
  stamp: the bytes depend only on the pixels and the deflate library;
- the line offset table: one uint64 absolute file offset per chunk of 16 scanlines;
- the chunks: int32 y of the first line, int32 byte count, data. A chunk's raw bytes are its
  scanlines one after another, each scanline every channel in the channel-list (alphabetical)
  order, ``W`` little-endian float32 each. ZIP data is a zlib stream of those bytes after
  OpenEXR's two transforms: the bytes at even positions, then those at odd positions; then each
  byte minus the one before it, plus 128, modulo 256. Where deflate does not make a chunk
  smaller the raw bytes are stored instead (byte count = raw size; readers take that as
  uncompressed), as OpenEXR's own writer does.

Channel names are those OpenImageIO gives a plain float buffer (what :func:`write_exr` wrote
before it used this encoder): ``Y``; ``R G``; ``R G B``; ``R G B A``. OpenImageIO reads them back
in that order whatever the file order is (tests/test_exr_write.py).
"""

from __future__ import annotations

import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.asset.files import atomic_open
from pipeline.asset.images import isal_zlib
from pipeline.errors import UserError

MAGIC = 20000630  # the bytes 76 2f 31 01 as a little-endian int32
VERSION = 2
ZIP_COMPRESSION = 3  # ``compression`` value of ZIP: zlib over blocks of 16 scanlines
LINES_PER_CHUNK = 16
FLOAT = 2  # ``pixel_type`` in a channel list: 32-bit IEEE float

CHANNEL_NAMES = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}

# ISA-L has two levels worth choosing between on float maps, and neither wins everywhere
# (bench/bench_exr.py, sizes against OpenEXR's zip): level 2 is the faster and the smaller on a
# real bake's 2048² height map (+1.9 % against +3.2 %); level 3 finds the long matches level 2
# misses on smooth fields (a 2048² sin/cos height: +1.7 % against +27 %; 1024², four shifted
# copies of it as channels: +0.3 % against +212 %). Level 1 is as fast as 2 and 1-1.5 % larger.
# So each group of chunks deflates its first chunk at both levels and goes on at the smaller's;
# at level 2, a chunk left above RETRY_RATIO of its raw size is tried at level 3 too. Sizes come
# within 0.2 % of deflating every chunk at both levels, for 15-75 % more time than level 2 alone.
ISAL_LEVELS = (2, 3)
RETRY_RATIO = 0.8

# Bytes of raw pixels laid out in file order at a time, so the extra memory is bounded whatever
# the image's size (a 16384² RGBA map is 4 GiB); a batch is cut into groups of chunks of about
# GROUP_BYTES (at least MIN_GROUP_CHUNKS), each transformed (two copies) and deflated as one task.
BATCH_BYTES = 32 << 20
GROUP_BYTES = 1 << 20
MIN_GROUP_CHUNKS = 4
MAX_THREADS = 4  # deflate of 16-line chunks scales to a few cores; the bake runs other writers beside


def _deflaters() -> list:
    """Candidate zlib encoders ``compress(data) -> bytes``, the preferred first: ISA-L at each of
    :data:`ISAL_LEVELS` when installed (5-10x faster than zlib), else zlib level 1 alone."""
    module = isal_zlib()
    if module is None:
        return [lambda data: zlib.compress(data, 1)]
    return [lambda data, level=level: module.compress(data, level) for level in ISAL_LEVELS]


def exr_deflate() -> str:
    """Name of the deflate library :func:`write_exr_zip` uses: 'isal' or 'zlib'."""
    return "zlib" if isal_zlib() is None else "isal"


def _attribute(name: str, kind: str, value: bytes) -> bytes:
    return name.encode("ascii") + b"\0" + kind.encode("ascii") + b"\0" + struct.pack("<i", len(value)) + value


def exr_header(height: int, width: int, names: tuple[str, ...]) -> bytes:
    """Magic, version and header of a float scanline ZIP EXR, up to and including the header's
    terminating zero byte (the line offset table follows).

    Parameters
    ----------
    height, width : int
        Image size in pixels (>= 1).
    names : tuple of str
        Channel names, any order; the file lists them alphabetically, as OpenEXR requires.

    Returns
    -------
    bytes
    """
    chlist = b"".join(name.encode("ascii") + b"\0" + struct.pack("<iB3xii", FLOAT, 0, 1, 1) for name in sorted(names))
    window = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    attributes = [  # sorted by name (the format allows any order; sorted is easy to check by eye)
        _attribute("channels", "chlist", chlist + b"\0"),
        _attribute("compression", "compression", bytes([ZIP_COMPRESSION])),
        _attribute("dataWindow", "box2i", window),
        _attribute("displayWindow", "box2i", window),
        _attribute("lineOrder", "lineOrder", bytes([0])),  # INCREASING_Y
        _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
        _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
    ]
    return struct.pack("<ii", MAGIC, VERSION) + b"".join(attributes) + b"\0"


def zip_transform(raw: np.ndarray) -> np.ndarray:
    """OpenEXR's ZIP pre-transforms, applied to every row (one chunk each) at once.

    Parameters
    ----------
    raw : (n, L) uint8
        ``n`` chunks of ``L`` raw bytes each, ``L`` even (whole float32 values).

    Returns
    -------
    (n, L) uint8
        Per row: the bytes at even positions followed by those at odd positions, then each byte
        minus its predecessor plus 128 (modulo 256; the first byte kept). Deflate sees the slowly
        varying high bytes of neighbouring floats side by side, as small differences.
    """
    n, length = raw.shape
    half = length // 2
    # even and odd bytes as the low and high halves of little-endian uint16s: 2.5x faster than
    # copying two stride-2 byte views
    pairs = np.ascontiguousarray(raw).view("<u2")
    split = np.empty((n, length), dtype=np.uint8)
    np.copyto(split[:, :half], pairs, casting="unsafe")  # uint16 -> uint8 keeps the low byte
    np.copyto(split[:, half:], pairs >> 8, casting="unsafe")
    out = np.empty_like(split)
    out[:, 0] = split[:, 0]
    np.subtract(split[:, 1:], split[:, :-1], out=out[:, 1:])
    out[:, 1:] += np.uint8(128)
    return out


def _planar_rows(pixels: np.ndarray, r0: int, r1: int, order: list[int]) -> np.ndarray:
    """Rows ``r0 <= r < r1`` as the file lays them out: (r1 - r0, C, W) little-endian float32."""
    band = pixels[r0:r1]
    if order != list(range(band.shape[2])):
        band = band[:, :, order]
    return np.ascontiguousarray(band.transpose(0, 2, 1), dtype="<f4")


def _chunk_groups(raw: np.ndarray, chunk_bytes: int) -> list[np.ndarray]:
    """A batch's raw bytes cut into (n, chunk_bytes) groups of about :data:`GROUP_BYTES` (the
    last group may be one shorter chunk: the image's last)."""
    full = raw.size // chunk_bytes
    per_group = max(MIN_GROUP_CHUNKS, GROUP_BYTES // chunk_bytes)
    groups = [
        raw[i * chunk_bytes : min(full, i + per_group) * chunk_bytes].reshape(-1, chunk_bytes)
        for i in range(0, full, per_group)
    ]
    if full * chunk_bytes < raw.size:
        groups.append(raw[full * chunk_bytes :].reshape(1, -1))
    return groups


def _encode_group(block: np.ndarray, coders: list) -> list[bytes]:
    """(n, L) uint8 raw chunks -> their payloads: deflated, or stored where deflate does not help.

    The first chunk is deflated by every coder and picks the coder for the rest (see
    :data:`ISAL_LEVELS`); with the first coder, a poorly compressed chunk also tries the second.
    """
    payloads = []
    coder = coders[0]
    for i, (raw_chunk, packed) in enumerate(zip(block, zip_transform(block), strict=True)):
        if i == 0:
            trials = [encode(packed) for encode in coders]
            pick = min(range(len(trials)), key=lambda k: len(trials[k]))  # ties: the first
            coder, data = coders[pick], trials[pick]
        else:
            data = coder(packed)
            if coder is coders[0] and len(coders) > 1 and len(data) > RETRY_RATIO * packed.size:
                again = coders[1](packed)
                if len(again) < len(data):
                    data = again
        payloads.append(data if len(data) < raw_chunk.size else raw_chunk.tobytes())
    return payloads


def _default_threads() -> int:
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_THREADS, cpus))


def write_exr_zip(path: str | os.PathLike, pixels: np.ndarray, threads: int | None = None) -> int:
    """Write float32 pixels as a lossless ZIP float EXR, atomically, with our encoder.

    The transforms run vectorised over groups of chunks (:data:`GROUP_BYTES`); each chunk is
    deflated by ISA-L when the ``isal`` package is installed (at the better of
    :data:`ISAL_LEVELS` for its group), else by zlib at level 1 (several times slower; see
    :func:`exr_deflate`). Deflate and the numpy transforms release the GIL, so groups are
    encoded on ``threads`` threads. The bytes depend only on the pixels and the deflate
    library, not on ``threads``.

    Parameters
    ----------
    path : str or os.PathLike
    pixels : (H, W) or (H, W, C) float
        Row 0 = top of the image; C in 1..4 (channels ``Y``, ``R G``, ``R G B``, ``R G B A``).
        Converted to float32; every float32 bit pattern (-0, subnormals, inf, NaN payloads) is
        kept.
    threads : int, optional
        Encoding threads; default the usable CPUs, at most :data:`MAX_THREADS`.

    Returns
    -------
    int
        Bytes written.
    """
    path = os.fspath(path)
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or pixels.shape[2] not in CHANNEL_NAMES or min(pixels.shape) < 1:
        raise ValueError(f"pixels must be (H, W) or (H, W, 1..4) with H, W >= 1, not {pixels.shape}")
    if os.path.isdir(path):
        raise UserError("is a folder: give the image file to write, e.g. height.exr", path)
    h, w, c = pixels.shape
    names = CHANNEL_NAMES[c]
    order = sorted(range(c), key=lambda i: names[i])  # file order: channel names alphabetically
    coders = _deflaters()
    header = exr_header(h, w, names)
    n_chunks = -(-h // LINES_PER_CHUNK)
    chunk_bytes = LINES_PER_CHUNK * c * w * 4
    batch_lines = max(1, BATCH_BYTES // chunk_bytes) * LINES_PER_CHUNK
    threads = _default_threads() if threads is None else max(1, int(threads))
    offsets = np.zeros(n_chunks, dtype="<u8")
    pool = ThreadPoolExecutor(threads) if threads > 1 and n_chunks > 1 else None
    try:
        with atomic_open(path) as f:
            f.write(header)
            f.write(offsets.tobytes())  # placeholder: rewritten once the chunks' sizes are known
            position = len(header) + offsets.nbytes
            chunk = 0
            for r0 in range(0, h, batch_lines):
                raw = _planar_rows(pixels, r0, min(h, r0 + batch_lines), order).reshape(-1).view(np.uint8)
                groups = _chunk_groups(raw, chunk_bytes)
                encoded = (
                    pool.map(_encode_group, groups, [coders] * len(groups))
                    if pool
                    else (_encode_group(g, coders) for g in groups)
                )
                for payloads in encoded:
                    for data in payloads:
                        f.write(struct.pack("<ii", chunk * LINES_PER_CHUNK, len(data)))
                        f.write(data)
                        offsets[chunk] = position
                        position += 8 + len(data)
                        chunk += 1
            f.seek(len(header))
            f.write(offsets.tobytes())
    except OSError as exc:
        raise UserError(f"cannot write image: {exc.strerror or exc}", path) from exc
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return position
