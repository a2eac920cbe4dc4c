"""The interactive viewer's WindowConfig, built under moderngl-window's headless backend (EGL)."""

import numpy as np
import pytest
from moderngl_window.context.base import BaseKeys

from helpers.viewer import FakeKeys
from pipeline.asset.images import read_image
from viewer.app import KEY_HELP, ViewState, apply_action, build_keymap, window_class
from viewer.context import window_config_instance
from viewer.procedural import bumps_texture_set
from viewer.scene import plane_scene
from viewer.settings import DEBUG_VIEWS, RenderSettings
from viewer.techniques import TECHNIQUES


@pytest.fixture
def window(tmp_path):
    scene = plane_scene(bumps_texture_set(64, 3, 0.08), 0.08)
    config = window_config_instance(
        window_class(scene, "relief", screenshot_dir=str(tmp_path)), window="headless", size=(200, 150)
    )
    yield config
    config.renderer.release()
    config.wnd.destroy()


def frame(config, dt=1 / 60):
    config.wnd.use()
    config.wnd.render(0.0, dt)
    data = config.wnd.fbo.read(components=3)
    return np.frombuffer(data, np.uint8).reshape(150, 200, 3)[::-1]


def test_window_builds_and_renders_a_frame_headless(window):
    image = frame(window)
    assert window.ctx.error == "GL_NO_ERROR"
    assert image[40:, :].mean() > 20, "the surface should be visible below the text line"
    text_band = image[8:20, 8:120]
    assert text_band.max() > 200, "the on-screen text line is missing"
    assert "relief" in window.wnd.title and "steps 5" in window.state.status_line()


def test_actions_change_the_state_and_the_frame(window, tmp_path):
    state = window.state
    before = frame(window)
    apply_action(state, "technique:flat")
    assert state.technique == "flat"
    assert np.abs(frame(window).astype(int) - before).mean() > 1.0
    scale = state.height_scale
    apply_action(state, "scale_up")
    assert state.height_scale == pytest.approx(scale * 1.1) and state.settings.height_scale == state.height_scale
    apply_action(state, "layers_up")
    assert state.settings.max_layers == RenderSettings().max_layers + 4
    apply_action(state, "min_layers_down")
    assert state.settings.min_layers == RenderSettings().min_layers - 1
    apply_action(state, "steps_down")
    assert state.settings.refine_steps == RenderSettings().refine_steps - 1
    for view in DEBUG_VIEWS[1:] + DEBUG_VIEWS[:1]:
        apply_action(state, "debug_next")
        assert state.settings.debug_view == view
        frame(window)
    apply_action(state, "debug_prev")
    assert state.settings.debug_view == DEBUG_VIEWS[-1]
    apply_action(state, "normal_map")
    assert state.settings.normal_mapping is False
    apply_action(state, "discard")
    assert state.settings.discard_outside is False  # the plane's default was on

    azimuth = state.settings.light_azimuth_deg
    apply_action(state, "light_auto")
    frame(window, dt=0.5)
    assert state.settings.light_azimuth_deg == pytest.approx(azimuth + 20.0)

    window.on_mouse_drag_event(0, 0, 10, -25)
    assert state.azimuth_deg == pytest.approx(356.0) and state.polar_deg == pytest.approx(45.0)
    window.on_mouse_scroll_event(0.0, 2.0)
    assert state.zoom == pytest.approx(1.21)

    apply_action(state, "reset")
    assert (state.polar_deg, state.azimuth_deg, state.zoom, state.light_auto) == (35.0, 0.0, 1.0, False)
    assert state.settings.debug_view == "shaded" and state.height_scale == pytest.approx(0.08)

    apply_action(state, "screenshot")
    frame(window)
    shot = read_image(state.last_screenshot)
    assert state.last_screenshot.startswith(str(tmp_path)) and shot.shape == (150, 200, 3)
    assert window.ctx.error == "GL_NO_ERROR"


def test_unknown_action_is_refused():
    state = ViewState("pom", RenderSettings(), 0.05)
    with pytest.raises(ValueError):
        apply_action(state, "explode")


def test_keymap_numbers_select_techniques_and_documented_keys_exist():
    keymap = build_keymap(FakeKeys)
    for t in TECHNIQUES:
        assert keymap[FakeKeys.__dict__[f"NUMBER_{t.key}"], False] == f"technique:{t.name}"
    assert keymap[FakeKeys.EQUAL, False] == "scale_up" and keymap[FakeKeys.MINUS, False] == "scale_down"
    assert keymap[FakeKeys.RIGHT_BRACKET, True] == "min_layers_up"
    assert keymap[FakeKeys.F12, False] == keymap[FakeKeys.P, False] == "screenshot"
    assert keymap[FakeKeys.D, False] == "debug_next" and keymap[FakeKeys.L, False] == "light_auto"
    for label in ("1 .. 9", "F12", "heat map", "Shift"):
        assert label in KEY_HELP
    assert build_keymap(BaseKeys) == {}  # 'undefined' keys are left out
