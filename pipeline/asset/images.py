"""Image files through OpenImageIO: exact 16-bit PNG, float EXR, and forgiving readers; plus our
own streaming PNG encoder for the bake's maps (:func:`write_png_rows`).

Arrays are ``(H, W, C)`` with row 0 the TOP of the image (as stored on disk; see
docs/CONVENTIONS.md). Integer files decode to float32 in [0, 1]; float files (EXR) keep their values.
"""

from __future__ import annotations

import hashlib
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from pipeline.asset.files import atomic_open, atomic_path
from pipeline.errors import UserError


@dataclass(frozen=True)
class ImageInfo:
    """What a file holds: ``width``, ``height``, ``channels``, ``bits`` (8, 16 or 32), ``format`` (e.g. 'png'),
    ``is_float`` and, for palettised PNGs, ``palette=True`` (OpenImageIO expands them to RGB)."""

    width: int
    height: int
    channels: int
    bits: int
    format: str
    is_float: bool
    palette: bool = False


DEFAULT_MAX_TEXELS = 16384 * 16384 * 4  # channel values in one image: a 16384² RGBA map


def max_texels() -> int:
    """The most channel values (width x height x channels) an image may hold before it is read:
    ``PARALLAX_MAX_TEXELS`` from the environment, else :data:`DEFAULT_MAX_TEXELS`."""
    text = os.environ.get("PARALLAX_MAX_TEXELS", "").strip()
    if not text:
        return DEFAULT_MAX_TEXELS
    try:
        value = int(float(text))
    except ValueError:
        raise UserError(
            f"PARALLAX_MAX_TEXELS={text!r} is not a number (channel values per image, e.g. {DEFAULT_MAX_TEXELS})"
        ) from None
    if value < 1:
        raise UserError(f"PARALLAX_MAX_TEXELS={text!r} must be at least 1")
    return value


def _one_line(text):
    """OpenImageIO's messages span lines: one line for the CLI's one ``error:`` line."""
    return " ".join(str(text or "").split())


def _last_error(source):
    """``source.geterror()`` on one line; a damaged file can put bytes that are not UTF-8 into it."""
    try:
        return _one_line(source.geterror())
    except UnicodeDecodeError:
        return "the file holds damaged header data"


def _check_size(spec, path):
    """Refuse an image whose header promises more pixels than the limit, before reading them."""
    w, h, c = int(spec.width), int(spec.height), int(spec.nchannels)
    if w < 1 or h < 1 or c < 1:
        raise UserError(f"image header gives an empty size ({w} x {h}, {c} channels): the file is damaged", path)
    limit = max_texels()
    if w * h * c > limit:
        raise UserError(
            f"image is {w} x {h} x {c} channels = {w * h * c} values, more than the limit {limit} "
            "(set PARALLAX_MAX_TEXELS to raise it, or give a smaller map)",
            path,
        )


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError as exc:  # pragma: no cover - dependency is required
        raise UserError("OpenImageIO is not installed: pip install openimageio") from exc
    return oiio


def image_info(path: str | os.PathLike) -> ImageInfo:
    """Read a file's header only.

    Returns
    -------
    ImageInfo
    """
    oiio = _oiio()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise UserError("file not found", path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise UserError(f"cannot read image ({_last_error(oiio) or 'unknown format'})", path)
    try:
        spec = inp.spec()
        _check_size(spec, path)
        fmt = inp.format_name()
        bits = spec.get_int_attribute("oiio:BitsPerSample", 0) or spec.format.size() * 8
        palette = (
            spec.get_string_attribute("png:ColorType", "") == "palette"
            or spec.get_int_attribute("png:ColorType", -1) == 3
        )
        return ImageInfo(
            spec.width,
            spec.height,
            spec.nchannels,
            int(bits),
            fmt,
            spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE),
            bool(palette),
        )
    finally:
        inp.close()


def read_image(path: str | os.PathLike, channel: str | int | None = None) -> np.ndarray:
    """Read an image to float32.

    Parameters
    ----------
    path : str or os.PathLike
        Any format OpenImageIO reads (PNG incl. palettised and 16-bit, JPEG, EXR, TIFF, ...).
    channel : {None, 'r', 'g', 'b', 'a'} or int
        Return only this channel as ``(H, W, 1)``.

    Returns
    -------
    pixels : (H, W, C) float32
        Row 0 = top of the image. Integer files scaled to [0, 1].
    """
    oiio = _oiio()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise UserError("file not found", path)
    # keep alpha unassociated: an RGBA file here is data (normal + depth), not a premultiplied colour
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise UserError(f"cannot read image ({_last_error(oiio) or 'unknown format'})", path)
    try:
        spec = inp.spec()
        _check_size(spec, path)
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
        err = _last_error(inp)
    except MemoryError:
        raise UserError(
            f"image ({spec.width} x {spec.height} x {spec.nchannels}) does not fit in memory: give a smaller map", path
        ) from None
    finally:
        inp.close()
    if pixels is None or (err and "truncat" in err.lower()) or (isinstance(pixels, np.ndarray) and pixels.size == 0):
        raise UserError(f"cannot decode image ({err or 'no pixels'}): the file may be truncated", path)
    if err:
        raise UserError(f"cannot decode image ({err})", path)
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if channel is not None:
        idx = {"r": 0, "g": 1, "b": 2, "a": 3}.get(channel, channel) if isinstance(channel, str) else channel
        if not isinstance(idx, int) or idx >= pixels.shape[2]:
            raise UserError(f"has {pixels.shape[2]} channel(s); channel {channel!r} does not exist", path)
        pixels = pixels[:, :, idx : idx + 1]
    return pixels


class ImageBands:
    """An open image read in bands of rows, to float32 exactly as :func:`read_image` reads it.

    Made by :func:`read_image_rows`. Iterate once for ``(r0, pixels)`` in row order, ``pixels`` :
    (r1 - r0, W, C) float32 (row 0 = top, integer files scaled to [0, 1]); the file is closed at
    the end, by :meth:`close`, or when the object is collected.

    Attributes
    ----------
    shape : (int, int, int)
        ``(height, width, channels)`` from the header.
    """

    def __init__(self, inp, path: str, band_rows: int) -> None:
        spec = inp.spec()
        self._inp, self._path, self._step = inp, path, max(1, int(band_rows))
        self.shape = (int(spec.height), int(spec.width), int(spec.nchannels))

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._inp is not None:
            self._inp.close()
            self._inp = None

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        oiio = _oiio()
        h, w, c = self.shape
        try:
            for r0 in range(0, h, self._step):
                if self._inp is None:
                    raise UserError("image was closed before it was read", self._path)
                r1 = min(h, r0 + self._step)
                pixels = self._inp.read_scanlines(0, 0, r0, r1, 0, 0, c, oiio.FLOAT)
                err = _last_error(self._inp)
                if (
                    pixels is None
                    or (err and "truncat" in err.lower())
                    or (isinstance(pixels, np.ndarray) and pixels.size == 0)
                ):
                    raise UserError(
                        f"cannot decode image ({err or 'no pixels'}): the file may be truncated", self._path
                    )
                if err:
                    raise UserError(f"cannot decode image ({err})", self._path)
                yield r0, np.asarray(pixels, dtype=np.float32).reshape(r1 - r0, w, c)
        finally:
            self.close()


def read_image_rows(path: str | os.PathLike, band_rows: int) -> ImageBands:
    """Open an image for reading in bands of rows (memory: one band, whatever the image's size).

    The header is read and the texel limit (:func:`max_texels`) enforced before this returns;
    pixels are then decoded band by band, in order (OpenImageIO decodes PNG and EXR scanlines
    sequentially), with the same values and the same errors as :func:`read_image`.

    Parameters
    ----------
    path : str or os.PathLike
    band_rows : int
        Rows per band (>= 1).

    Returns
    -------
    ImageBands
        Raises :class:`~pipeline.errors.UserError` during iteration at the band that does not
        decode (truncated or corrupt file).
    """
    oiio = _oiio()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise UserError("file not found", path)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # as read_image: alpha is data
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise UserError(f"cannot read image ({_last_error(oiio) or 'unknown format'})", path)
    try:
        _check_size(inp.spec(), path)
    except UserError:
        inp.close()
        raise
    return ImageBands(inp, path, band_rows)


def _write(path, pixels, typedesc, attrs=()):
    oiio = _oiio()
    path = os.fspath(path)
    pixels = np.ascontiguousarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, typedesc)
    spec.attribute("oiio:UnassociatedAlpha", 1)  # alpha is data: never premultiply
    for key, value in attrs:
        spec.attribute(key, value)
    if os.path.isdir(path):
        raise UserError("is a folder: give the image file to write, e.g. out.png", path)
    try:
        with atomic_path(path) as tmp:
            out = oiio.ImageOutput.create(tmp)
            if out is None or not out.open(tmp, spec):
                raise UserError(f"cannot write image ({_last_error(oiio)})", path)
            ok = out.write_image(pixels)
            out.close()
            if not ok:
                raise UserError(f"cannot write image ({_last_error(out)})", path)
    except OSError as exc:
        raise UserError(f"cannot write image: {exc.strerror or exc}", path) from exc
    return path


def quantize(pixels: np.ndarray, bits: int) -> np.ndarray:
    """Float [0, 1] -> unsigned integers, round to nearest. ``bits`` is 8 or 16."""
    top = (1 << bits) - 1
    q = np.array(pixels, dtype=np.float32)  # a copy, scaled in place
    np.clip(q, 0.0, 1.0, out=q)
    q *= top
    np.rint(q, out=q)
    return q.astype(np.uint16 if bits == 16 else np.uint8)


def write_png(path: str | os.PathLike, pixels: np.ndarray, bits: int = 16) -> str:
    """Write float [0, 1] pixels ``(H, W[, C])`` (row 0 = top) as an 8- or 16-bit PNG, atomically."""
    oiio = _oiio()
    q = quantize(pixels, bits)
    # zlib level 1 with the SUB row filter: as small as the default (level 6, adaptive filters) on
    # baked maps, and about 2.5x faster to write
    return _write(
        path, q, oiio.UINT16 if bits == 16 else oiio.UINT8, attrs=(("png:compressionLevel", 1), ("png:filter", 16))
    )


def write_exr(path: str | os.PathLike, pixels: np.ndarray) -> str:
    """Write float32 pixels ``(H, W[, C])``, C in 1..4 (row 0 = top), as a lossless (zip) float EXR,
    atomically, with our encoder (:func:`pipeline.asset.exr_write.write_exr_zip`: no time stamp,
    so identical pixels give identical bytes); returns the path."""
    from pipeline.asset.exr_write import write_exr_zip

    write_exr_zip(path, pixels)
    return os.fspath(path)


_PNG_COLOR_TYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> grey, grey + alpha, RGB, RGBA


def isal_zlib():
    """ISA-L's zlib module (``isal.isal_zlib``) where the ``isal`` package is installed, else None:
    the deflate and CRC of our PNG and EXR encoders."""
    try:
        from isal import isal_zlib as module
    except ImportError:
        return None
    return module


def _compressor():
    """A zlib-format deflate stream at the fastest level: ISA-L's when installed, else zlib's."""
    module = isal_zlib()
    return module.compressobj(1) if module else zlib.compressobj(1, zlib.DEFLATED, 15, 8, zlib.Z_FILTERED)


def _png_kernel():
    """The compiled UP filter (pipeline/asset/_kernels.pyx), or None where it was not built."""
    try:
        from pipeline.asset import _kernels
    except ImportError:
        return None
    return _kernels


def _crc32():
    """``crc32(data, value)``: ISA-L's when installed (15 x faster than zlib's here), else zlib's."""
    module = isal_zlib()
    return module.crc32 if module else zlib.crc32


def write_png_rows(
    path: str | os.PathLike,
    height: int,
    width: int,
    channels: int,
    bits: int,
    rows: Callable[[int, int], np.ndarray | tuple[np.ndarray, np.ndarray]],
    chunk_rows: int = 256,
) -> tuple[str, int]:
    """Write an 8- or 16-bit PNG from already-quantized rows, streaming, atomically.

    The encoder is ours (numpy + deflate), not OpenImageIO's: the UP row filter (each byte minus
    the byte above: on baked maps 7 % smaller than SUB, as fast; 16-bit rows through the compiled
    kernel of pipeline/asset/_kernels.pyx where it is built) and the fastest deflate level,
    from ISA-L when the ``isal`` package is installed (5-6x faster than zlib and 4 % smaller),
    else zlib level 1 with the Z_FILTERED strategy. Deflate and sha256 release the GIL, so maps
    written from several threads compress in parallel. No colour chunks (sRGB, gAMA) are written:
    baked maps are linear data. Output bytes depend only on the pixels and the deflate library.

    Parameters
    ----------
    path : str or os.PathLike
    height, width, channels : int
        Image size; 1 = grey, 2 = grey + alpha, 3 = RGB, 4 = RGBA.
    bits : {8, 16}
    rows : callable ``rows(r0, r1) -> (r1 - r0, width[, channels])`` uint8 / uint16
        Rows ``r0 <= r < r1`` (row 0 = top of the image), already quantized to ``bits``; or a
        tuple of two such arrays whose channels follow each other (a normal map and its depth as
        RGBA: interleaved by the compiled filter, with no concatenated copy).
    chunk_rows : int
        Rows asked for and compressed at a time (bounds memory).

    Returns
    -------
    sha256 : str
        Hex digest of the file's bytes.
    size : int
        Bytes written.
    """
    path = os.fspath(path)
    if bits not in (8, 16) or channels not in _PNG_COLOR_TYPE:
        raise UserError(f"cannot write a {channels}-channel {bits}-bit PNG", path)
    dtype = np.dtype(">u2") if bits == 16 else np.dtype(np.uint8)
    row_bytes = width * channels * dtype.itemsize
    kernel = _png_kernel() if bits == 16 else None
    crc32 = _crc32()
    digest = hashlib.sha256()
    size = 0

    with atomic_open(path) as f:

        def chunk(kind, data):
            nonlocal size
            head = struct.pack(">I", len(data)) + kind
            crc = struct.pack(">I", crc32(data, crc32(kind)) & 0xFFFFFFFF)
            for part in (head, data, crc):
                f.write(part)
                digest.update(part)
            size += len(head) + len(data) + len(crc)

        sig = b"\x89PNG\r\n\x1a\n"
        f.write(sig)
        digest.update(sig)
        size += len(sig)
        chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, _PNG_COLOR_TYPE[channels], 0, 0, 0))
        comp = _compressor()
        # the row above row 0 is zeros: raw bytes (numpy path) or native samples (the kernel's)
        above = np.zeros(width * channels, dtype=np.uint16) if kernel else np.zeros(row_bytes, dtype=np.uint8)
        lines = np.empty((min(chunk_rows, height), 1 + row_bytes), dtype=np.uint8)
        for r0 in range(0, height, chunk_rows):
            r1 = min(height, r0 + chunk_rows)
            parts = rows(r0, r1)
            parts = [np.asarray(p) for p in (parts if isinstance(parts, tuple) else (parts,))]
            counts = [1 if p.ndim == 2 else int(np.prod(p.shape[2:])) for p in parts]
            if len(parts) > 2 or sum(counts) != channels or any(p.shape[:2] != (r1 - r0, width) for p in parts):
                raise ValueError(f"rows({r0}, {r1}) gave shapes {[p.shape for p in parts]}")
            out = lines[: r1 - r0]
            if kernel:
                flat = [np.ascontiguousarray(p, dtype=np.uint16).reshape(r1 - r0, -1) for p in parts]
                second = flat[1] if len(flat) == 2 else np.empty((r1 - r0, 0), dtype=np.uint16)
                kernel.up_filter16(flat[0], counts[0], second, second.shape[1] // width, above, out)
            else:
                block = (
                    parts[0] if len(parts) == 1 else np.concatenate([p.reshape(r1 - r0, width, -1) for p in parts], 2)
                )
                raw = block.astype(dtype, copy=False).reshape(r1 - r0, width * channels).view(np.uint8)
                out[:, 0] = 2  # filter type UP: each byte minus the byte above it
                np.subtract(raw[0], above, out=out[0, 1:])
                np.subtract(raw[1:], raw[:-1], out=out[1:, 1:])
                above = raw[-1].copy()
            data = comp.compress(out)
            if data:
                chunk(b"IDAT", data)
        chunk(b"IDAT", comp.flush())
        chunk(b"IEND", b"")
    return digest.hexdigest(), size
