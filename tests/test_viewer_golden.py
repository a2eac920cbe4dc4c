"""Golden images: every technique (and the heat-map view) of the analytic bump set, fixed camera.

Compared with SSIM (RGB, 7 x 7 window) against ``tests/golden/viewer_*.png``; a failure writes
golden | render | 4 x |difference| to a temporary folder and names it. Regenerate (after a
deliberate change, then look at the images) with ``PARALLAX_UPDATE_GOLDEN=1 pytest tests/test_viewer_golden.py``.
"""

import pytest

from viewer.offscreen import render_offscreen
from viewer.procedural import bumps_texture_set
from viewer.renderer import Renderer
from viewer.scene import plane_scene
from viewer.settings import RenderSettings
from viewer.techniques import TECHNIQUE_NAMES

SIZE = 96
CASES = [(name, "shaded") for name in TECHNIQUE_NAMES] + [("relief", "samples"), ("pom", "normals")]


@pytest.fixture(scope="module")
def golden_renderer(gl_session_ctx):
    scene = plane_scene(bumps_texture_set(128, 4, 0.08), 0.08)
    renderer = Renderer(gl_session_ctx, scene, displaced_grid=128)
    yield renderer, scene.camera(45.0, 20.0, fit=True)
    renderer.release()


@pytest.mark.parametrize("name, view", CASES)
def test_golden_image(gl_ctx, golden_renderer, golden, name, view):
    renderer, camera = golden_renderer
    image = render_offscreen(renderer, name, camera, (SIZE, SIZE), RenderSettings(debug_view=view)).color
    golden(image, f"viewer_{name}.png" if view == "shaded" else f"viewer_{name}_{view}.png")
