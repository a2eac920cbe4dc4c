"""The PNG encoder's compiled UP filter (pipeline/asset/_kernels.pyx): the bytes of the numpy path,
for one source or two interleaved ones, across chunk borders; files read back exactly."""

import hashlib

import numpy as np
import pytest

from pipeline.asset import images
from pipeline.asset.images import read_image, write_png_rows


def _write(path, q, parts, chunk_rows):
    h, w = q.shape[:2]
    c = 1 if q.ndim == 2 else q.shape[2]
    return write_png_rows(path, h, w, c, 16, parts, chunk_rows=chunk_rows)


@pytest.mark.parametrize("channels, split", [(1, None), (3, None), (4, None), (4, 3), (2, 1), (4, 2)])
def test_compiled_filter_writes_the_numpy_bytes(tmp_path, monkeypatch, channels, split):
    kernels = pytest.importorskip("pipeline.asset._kernels", reason="the compiled kernels are not built")
    rng = np.random.default_rng(channels)
    # the extremes of a sample (0, 65535, bytes 0x00ff / 0xff00) and random values, borrows included
    q = rng.integers(0, 65536, size=(37, 29, channels)).astype(np.uint16)
    q[0, :4] = [[0], [65535], [0x00FF], [0xFF00]]
    q[5] = q[4]  # a row equal to the one above: all-zero filtered bytes

    def rows(a, b):
        if split is None:
            return q[a:b] if channels > 1 else q[a:b, :, 0]
        first = q[a:b, :, :split] if split > 1 else q[a:b, :, 0]
        second = q[a:b, :, split:] if channels - split > 1 else q[a:b, :, split]
        return first, second

    shas = {}
    for mode in ("compiled", "numpy"):
        if mode == "numpy":
            monkeypatch.setattr(images, "_png_kernel", lambda: None)
        path = tmp_path / f"{mode}.png"
        shas[mode] = _write(path, q, rows, chunk_rows=5)
        back = np.rint(read_image(path) * 65535).astype(np.uint16)
        assert np.array_equal(back, q), mode
        assert hashlib.sha256(path.read_bytes()).hexdigest() == shas[mode][0]
    assert shas["compiled"] == shas["numpy"]
    assert kernels.up_filter16 is not None


def test_filter_bytes_are_the_png_up_filter():
    """Against the definition (PNG spec 9.2): each byte of the big-endian row minus the byte above it
    modulo 256, the row above row 0 being zeros; ``above`` is left holding the last row."""
    kernels = pytest.importorskip("pipeline.asset._kernels", reason="the compiled kernels are not built")
    rng = np.random.default_rng(0)
    a = rng.integers(0, 65536, size=(6, 7 * 3)).astype(np.uint16)
    b = rng.integers(0, 65536, size=(6, 7)).astype(np.uint16)
    above = np.zeros(7 * 4, dtype=np.uint16)
    lines = np.empty((6, 1 + 7 * 4 * 2), dtype=np.uint8)
    kernels.up_filter16(a, 3, b, 1, above, lines)
    rgba = np.concatenate([a.reshape(6, 7, 3), b[:, :, None]], axis=2).astype(">u2").reshape(6, -1).view(np.uint8)
    prev = np.vstack([np.zeros((1, rgba.shape[1]), np.uint8), rgba[:-1]])
    want = ((rgba.astype(np.int32) - prev) % 256).astype(np.uint8)
    assert np.all(lines[:, 0] == 2) and np.array_equal(lines[:, 1:], want)
    assert np.array_equal(above, np.concatenate([a.reshape(6, 7, 3), b[:, :, None]], axis=2)[-1].reshape(-1))


def test_mismatched_rows_are_refused(tmp_path):
    q = np.zeros((8, 8, 3), np.uint16)
    with pytest.raises(ValueError):
        write_png_rows(tmp_path / "x.png", 8, 8, 4, 16, lambda a, b: q[a:b])
    with pytest.raises(ValueError):
        write_png_rows(tmp_path / "y.png", 8, 8, 4, 16, lambda a, b: (q[a:b], q[a:b]))
    assert not list(tmp_path.iterdir())  # nothing half-written
