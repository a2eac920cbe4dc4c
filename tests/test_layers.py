"""The pipeline stands without the viewer: every pipeline module imports in a Python where ``viewer`` and
``parallax`` cannot be imported at all (an import by name or through importlib fails there)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BLOCKED = r"""
import importlib, importlib.abc, pkgutil, sys

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("viewer", "parallax"):
            raise ImportError(f"{name} is blocked in this test")
        return None

sys.meta_path.insert(0, Refuse())
import pipeline
names = [m.name for m in pkgutil.walk_packages(pipeline.__path__, "pipeline.")]
for name in names:
    importlib.import_module(name)
leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("viewer", "parallax"))
assert not leaked, leaked
print("IMPORTED", len(names))
"""


def test_every_pipeline_module_imports_with_the_viewer_unimportable():
    run = subprocess.run([sys.executable, "-c", BLOCKED], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    count = int(run.stdout.split("IMPORTED ", 1)[1].split()[0])
    assert count >= 40  # every module of pipeline/, not just the package
