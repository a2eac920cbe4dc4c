"""Where the tests' third-party data lives: ``tests/data`` (small, redistributable, see its SOURCES.md).

Nothing here reads outside the repository, so a clean clone with nothing beside it passes.
"""

from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
MESHES = DATA / "meshes"
TEXTURES = DATA / "textures"
BEVY = TEXTURES / "bevy-parallax_example"
GODOT = TEXTURES / "godot-material_testers"


def data_file(*parts: str) -> Path:
    """``tests/data/<parts...>``, failing the test with the missing path named when it is absent.

    Parameters
    ----------
    *parts : str
        Path components below ``tests/data`` (``"meshes", "cube.obj"``).

    Returns
    -------
    Path
        Absolute path of an existing file.
    """
    path = DATA.joinpath(*parts)
    if not path.is_file():
        pytest.fail(f"{path}: test data file missing (tests/data/SOURCES.md lists what belongs there)", pytrace=False)
    return path


def mesh_file(name: str) -> Path:
    """``tests/data/meshes/<name>`` (``name`` may hold a subfolder: ``"spot/spot_triangulated.obj"``)."""
    return data_file("meshes", *name.split("/"))


def texture_file(texture_set: str, name: str) -> Path:
    """``tests/data/textures/<texture_set>/<name>``."""
    return data_file("textures", texture_set, name)
