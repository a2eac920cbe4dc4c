"""The bake's compiled kernels (the Cython extensions of setup.py): a bake with them writes the very
bytes a bake without them writes, neither imports numba, and the extensions are built from the
sources beside them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from helpers.data import mesh_file

ROOT = Path(__file__).resolve().parents[1]
EXTENSIONS = (
    "pipeline.asset._kernels",
    "pipeline.bake._kernels",
    "pipeline.geometry._kernels",
    "pipeline.geometry._cone",
)

BAKE = r"""
import importlib.abc, json, sys

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name in ("pipeline.asset._kernels", "pipeline.bake._kernels", "pipeline.geometry._kernels"):
            raise ImportError(f"{name} is blocked in this test")
        return None

if sys.argv[1] == "blocked":
    sys.meta_path.insert(0, Refuse())
from pipeline.asset import images
from pipeline.bake import kernels, rays
from pipeline.bake.bake import bake
from pipeline.bake.config import BakeConfig
from pipeline.geometry import padding

m = bake(BakeConfig(high=sys.argv[2], low=sys.argv[3], out=sys.argv[4], resolution=128, quiet=True))
used = [bool(rays._kernel), kernels.shading_kernel() is not None, kernels.raster_kernel() is not None,
        padding._kernels() is not None, images._png_kernel() is not None]
files = {k: e["sha256"] for k, e in m["files"].items()}
print("RESULT " + json.dumps({"files": files, "numba": "numba" in sys.modules, "used": used}))
"""


def _bake(mode, high, low, out):
    run = subprocess.run(
        [sys.executable, "-c", BAKE, mode, high, low, str(out)], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.split("RESULT ", 1)[1])


def test_compiled_bake_is_the_numpy_bake_and_imports_no_numba(tmp_path, scaled_cube):
    for name in EXTENSIONS:
        pytest.importorskip(name, reason="the compiled kernels are not built")
    high = str(mesh_file("bumpy-cube.obj"))
    compiled = _bake("compiled", high, scaled_cube, tmp_path / "compiled")
    fallback = _bake("blocked", high, scaled_cube, tmp_path / "numpy")
    assert compiled["used"] == [True] * 5
    assert fallback["used"] == [False] * 5
    assert not compiled["numba"] and not fallback["numba"]
    assert {"normal", "normal_derived", "depth", "height"} <= set(compiled["files"])
    assert compiled["files"] == fallback["files"]  # every map, the GLB: byte for byte


@pytest.mark.parametrize("name", EXTENSIONS)
def test_extension_is_built_from_its_source(name):
    module = pytest.importorskip(name, reason="the compiled kernels are not built")
    source = Path(module.__file__).parent / (name.rsplit(".", 1)[1] + ".pyx")
    if not source.exists():  # an installed wheel: no source beside it
        pytest.skip(f"{name} is installed without its source")
    # the headers an extension includes (pipeline/geometry/_cone_simd.h) count as its source
    for path in [source, *sorted(source.parent.glob(source.stem + "_*.h"))]:
        assert os.path.getmtime(module.__file__) >= os.path.getmtime(path), (
            f"{module.__file__} is older than {path}: rebuild it (pip install -e .)"
        )
