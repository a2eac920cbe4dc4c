"""The Cython cone kernel (pipeline/geometry/_cone.pyx) against the numba kernel it was ported from
(pipeline/geometry/cone_kernel.py): the same float64 ratios to the bit, so the same cone.png, on
depth maps of every kind the bake meets; and a cone bake with the extension loads no numba.

Correctness against the definition is tests/test_cone.py's and tests/test_cone_bruteforce.py's
(they run whichever kernel cone.py picks, the extension where it is built).
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.bake.samples import brick_wall_height
from pipeline.geometry import cone as cone_mod
from pipeline.geometry.cone import encode_cone, relaxed_cone_map

ROOT = Path(__file__).resolve().parents[1]
_cone = pytest.importorskip("pipeline.geometry._cone", reason="the Cython cone kernel is not built")


def _numba_band():
    pytest.importorskip("numba", reason="the reference (numba) kernel needs numba")
    from pipeline.geometry.cone_kernel import band

    return band


def _brick(size):
    """The demo's depth map, analytically: the brick wall (pipeline/bake/samples.py) at the texel
    centres of a size x size map over [-1, 1]^2 (row 0 at y = 1), as depth = (max - h) / (max - min)
    on the 16-bit grid the bake's cone stage reads (depth.png: uint16 / 65535)."""
    t = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(t, -t)
    h = brick_wall_height(x, y)
    depth = (h.max() - h) / (h.max() - h.min())
    return (np.rint(depth * 65535.0).astype(np.float32) / np.float32(65535.0)).astype(np.float32)


def _noise(shape, seed):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


def _terraced(shape, seed, levels=6):
    """Quantised noise: long runs of ties between a texel's depth and its neighbours'."""
    return (np.round(np.random.default_rng(seed).random(shape) * levels) / levels).astype(np.float32)


def _ratios(band, depth, tile, max_ratio=1.0):
    """The float64 ratios of the whole map, band by band in cone.py's order (one thread)."""
    depth = cone_mod._check_depth(depth)
    h, w = depth.shape
    sides = cone_mod.descending_sides(depth, tile)
    pyramid, offsets, rows, cols = cone_mod._side_pyramid(depth, sides)
    tables = cone_mod._distance_tables(h, w)
    out = np.full((h, w), np.nan)  # (every texel must be written)
    for r0 in range(0, h, cone_mod._BAND_ROWS):
        stop = min(h, r0 + cone_mod._BAND_ROWS)
        band(depth, sides, pyramid, offsets, rows, cols, tile, max_ratio, cone_mod._PRUNE_SLACK, r0, stop, *tables, out)
    return out


def _tiny_gaps(shape, seed):
    """Depths a float32 step or a subnormal apart: squares of their differences underflow float32,
    the case the kernel's float32 bounds must still keep (pipeline/geometry/_cone_simd.h)."""
    levels = np.array([0.0, 1e-45, 3e-45, 1e-30, 2e-30, 1e-20, 0.5, np.nextafter(0.5, 1, dtype=np.float32), 0.75])
    return np.random.default_rng(seed).choice(levels, size=shape).astype(np.float32)


def _ulp_steps(shape, seed):
    """A slope of single float32 steps around 0.5 with noise of a few steps: near-ties everywhere."""
    r = np.random.default_rng(seed).integers(0, 4, size=shape) + np.arange(shape[1])[None, :]
    return (np.float32(0.5) + r.astype(np.float32) * np.spacing(np.float32(0.5))).astype(np.float32)


MAPS = [
    ("brick 256", lambda: _brick(256)),
    ("brick 512", lambda: _brick(512)),
    ("noise 128", lambda: _noise((128, 128), 1)),
    ("terraced 96x80", lambda: _terraced((96, 80), 2)),
    ("constant 64", lambda: np.full((64, 64), 0.375, np.float32)),
    ("odd 37x53", lambda: _noise((37, 53), 3)),
    ("odd terraced 53x37", lambda: _terraced((53, 37), 4, levels=3)),
    ("one row 1x9", lambda: _noise((1, 9), 5)),
    ("one texel", lambda: np.full((1, 1), 0.5, np.float32)),
    ("tiny gaps 48x40", lambda: _tiny_gaps((48, 40), 6)),
    ("ulp steps 33x70", lambda: _ulp_steps((33, 70), 7)),
]


@pytest.mark.parametrize("tile", [True, False], ids=["tile", "clamp"])
@pytest.mark.parametrize("name,make", MAPS, ids=[m[0] for m in MAPS])
def test_cython_kernel_is_the_numba_kernel_to_the_bit(name, make, tile):
    depth = make()
    want = _ratios(_numba_band(), depth, tile)
    got = _ratios(_cone.band, depth, tile)
    assert np.all(np.isfinite(want))
    assert np.array_equal(got, want)
    # and so the stored map (relaxed_cone_map rounds once to float32, then the 16-bit sqrt encoding)
    assert np.array_equal(encode_cone(got.astype(np.float32)), encode_cone(want.astype(np.float32)))
    if name.startswith(("brick", "noise", "odd", "terraced")):
        assert (want < 1.0).mean() > 0.5  # the case does constrain most cones: the search ran


@pytest.mark.parametrize("max_ratio", [1.0, 0.02, 2.0**-20])
def test_capped_ratios_are_the_numba_ratios(max_ratio):
    # a small cap makes every search start low in the pyramid; 1.0 from its top
    depth = _terraced((40, 72), 6, levels=20)
    for tile in (True, False):
        want = _ratios(_numba_band(), depth, tile, max_ratio)
        assert np.array_equal(_ratios(_cone.band, depth, tile, max_ratio), want)
        assert want.max() <= max_ratio


def test_relaxed_cone_map_runs_the_extension(monkeypatch):
    assert cone_mod._kernel() is _cone.band
    depth = _brick(128)
    got = relaxed_cone_map(depth, tile=False)  # (threads over bands)
    numba_band = _numba_band()
    monkeypatch.setattr(cone_mod, "_kernel", lambda: numba_band)
    assert np.array_equal(got, relaxed_cone_map(depth, tile=False))


def test_without_the_extension_cone_runs_the_numba_kernel(monkeypatch):
    numba_band = _numba_band()
    monkeypatch.setitem(sys.modules, "pipeline.geometry._cone", None)  # (the import then fails)
    assert cone_mod._kernel() is numba_band


BAKE = r"""
import sys
import numpy as np
from pipeline.geometry.cone import _kernel, encode_cone, relaxed_cone_map

depth = np.random.default_rng(0).random((40, 24)).astype(np.float32)
cone = relaxed_cone_map(depth, tile=False)
encode_cone(cone)
print("RESULT", _kernel().__module__, "numba" in sys.modules, float(cone.min()))
"""


def test_cone_bake_imports_no_numba():
    run = subprocess.run([sys.executable, "-c", BAKE], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    module, numba_loaded, low = run.stdout.split("RESULT ", 1)[1].split()
    assert module == "pipeline.geometry._cone"
    assert numba_loaded == "False"
    assert 0.5 / 40 * (1 - 1e-6) <= float(low) < 1.0
