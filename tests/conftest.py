"""Shared fixtures: one headless GL context per session, checked for GL errors around each use;
a temporary cone-map cache; the scaled-cube low-poly; the golden-image comparison.

Helpers that are not fixtures live in ``tests/helpers/`` (data paths, meshes, bake read-back)."""

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# CI (CI=true) draws the fuzz tests' examples from hypothesis's fixed seed, so whether a submission
# lands never depends on the draw; a developer's run draws new examples every time.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI") == "true":
    settings.load_profile("ci")

GOLDEN = Path(__file__).resolve().parent / "golden"
GOLDEN_SSIM_TOLERANCE = 0.97  # llvmpipe reproduces itself exactly; a GPU's rounding and filtering differ a little
UPDATE_GOLDEN = os.environ.get("PARALLAX_UPDATE_GOLDEN") == "1"


@pytest.fixture(scope="session", autouse=True)
def cone_cache_dir(tmp_path_factory):
    """Cone maps baked by the viewer during the tests are cached in a temporary folder, not the
    user's ~/.cache (viewer/conemap.py reads PARALLAX_CACHE_DIR)."""
    previous = os.environ.get("PARALLAX_CACHE_DIR")
    folder = tmp_path_factory.mktemp("parallax-cache")
    os.environ["PARALLAX_CACHE_DIR"] = str(folder)
    yield folder
    if previous is None:
        os.environ.pop("PARALLAX_CACHE_DIR", None)
    else:
        os.environ["PARALLAX_CACHE_DIR"] = previous


@pytest.fixture(scope="session")
def scaled_cube(tmp_path_factory):
    """Path of ``cube.obj`` scaled by 4.16 (``helpers.meshes.scaled_cube_obj``), written once per
    session: the low-poly of ``bumpy-cube.obj``. Tests read it, never change it."""
    from helpers.meshes import scaled_cube_obj

    return scaled_cube_obj(tmp_path_factory.mktemp("scaled-cube"))


@pytest.fixture(scope="session")
def baked(tmp_path_factory):
    """The good asset of the ``parallax check`` tests: ``bumpy-cube.obj`` baked onto the scaled cube
    at 128², once per session (``helpers.assets.bake_once``). Tests read it, never change it."""
    from helpers.assets import bake_once

    return bake_once(tmp_path_factory)


@pytest.fixture
def asset(baked, tmp_path):
    """A private copy of ``baked`` for a test to corrupt."""
    import shutil

    dst = tmp_path / "asset"
    shutil.copytree(baked, dst)
    return dst


@pytest.fixture(scope="session")
def gl_session_ctx():
    """A standalone OpenGL 3.3+ context (EGL first) for the whole session."""
    from viewer.context import standalone_context

    ctx = standalone_context()
    yield ctx
    ctx.release()


@pytest.fixture
def gl_ctx(gl_session_ctx):
    """The session context, asserting GL_NO_ERROR before and after the test."""
    before = gl_session_ctx.error
    assert before == "GL_NO_ERROR", f"GL error pending before the test: {before}"
    yield gl_session_ctx
    after = gl_session_ctx.error
    assert after == "GL_NO_ERROR", f"the test left a GL error: {after}"


@pytest.fixture
def golden(tmp_path):
    """``golden(image, name)``: compare an (h, w, 3) image in [0, 1] with ``tests/golden/<name>``
    by SSIM (RGB, 7 x 7 window); on failure write golden | render | 4 x |difference| to a temporary
    folder and name it. ``PARALLAX_UPDATE_GOLDEN=1`` (re)writes the golden image instead and skips
    the test: an image compared with itself proves nothing."""
    from skimage.metrics import structural_similarity

    from pipeline.asset.images import read_image, write_png

    def check(image, name, tolerance=GOLDEN_SSIM_TOLERANCE):
        path = GOLDEN / name
        if UPDATE_GOLDEN:
            GOLDEN.mkdir(exist_ok=True)
            write_png(path, image, bits=8)
            pytest.skip(f"{name}: golden image rewritten (PARALLAX_UPDATE_GOLDEN=1), nothing compared")
        assert path.is_file(), f"no golden image {path}: run with PARALLAX_UPDATE_GOLDEN=1 to create it"
        reference = read_image(path)[:, :, :3]
        assert reference.shape == image.shape, (reference.shape, image.shape)
        ssim = structural_similarity(reference, image, channel_axis=2, data_range=1.0)
        if ssim < tolerance:
            diff_path = tmp_path / f"diff_{path.name}"
            write_png(
                diff_path,
                np.concatenate([reference, image, np.clip(4.0 * np.abs(reference - image), 0, 1)], axis=1),
                bits=8,
            )
            pytest.fail(
                f"{name}: SSIM {ssim:.4f} < {tolerance} against {path}; "
                f"golden | render | 4x diff written to {diff_path}"
            )
        return ssim

    return check
