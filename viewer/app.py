"""``parallax view``: the interactive window (moderngl-window ``WindowConfig``).

Keys (also shown in the window's text line; F1 prints this list):

======================  =====================================================================
1 .. 9, 0               technique (flat, normal, parallax, parallax-limited, steep,
                        steep-adaptive, pom, relief, displaced; 0: cone)
+ / -                   height scale x 1.1 / / 1.1
] / [                   max layers +4 / -4 (with Shift: min layers +1 / -1)
. / ,                   relief refinement steps +1 / -1
D (Shift+D)             next (previous) debug view: shaded, depth, normals, uv, tangent,
                        bitangent, samples (heat map of depth samples per pixel), shadow,
                        lod (search mip level)
S                       soft self-shadows on / off
K (Shift+K)             shadow strength -0.1 (+0.1)
F                       LOD fade (parallax -> normal mapping with the mip level) on / off
O                       pixel depth offset on / off
B                       probe sphere pushed into the surface on / off
L                       light auto-orbit on / off
arrows                  move the light (left/right: azimuth, up/down: elevation)
N                       normal map on / off
C                       discard fragments whose shifted uv leaves [0, 1] on / off
H                       the high-poly mesh itself (view --high HIGH) / back to the technique
Space                   reset camera and light
F12 or P                screenshot (PNG in the current folder)
mouse drag / scroll     orbit / zoom
Esc                     quit
======================  =====================================================================
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import moderngl
import moderngl_window
import numpy as np

from viewer.renderer import BACKGROUND, Renderer
from viewer.settings import DEBUG_VIEWS, RenderSettings
from viewer.shaders import build_program
from viewer.techniques import TECHNIQUES
from viewer.techniques import technique as lookup_technique

if TYPE_CHECKING:
    from viewer.camera import OrbitCamera
    from viewer.geometry import SurfaceMesh
    from viewer.scene import Scene

KEY_HELP = __doc__[__doc__.index("Keys") :]
LIGHT_ORBIT_DEG_PER_S = 40.0
POLAR_LIMIT = 89.0
PLANAR_COS = 0.9998  # every normal within ~1 deg of the mean: a flat asset, seen from its front only
FRAME_TIME_SMOOTHING = 0.1  # weight of the newest frame in the HUD's running mean


def is_planar(scene: Scene) -> bool:
    """True for the lecture's plane and for flat assets (all normals within ~1 deg of their mean):
    surfaces that only have a front, for which the camera's polar angle stays below 90 deg."""
    if scene.is_plane:
        return True
    normals = np.asarray(scene.mesh.normals, dtype=np.float64)
    mean = normals.mean(axis=0)
    length = np.linalg.norm(mean)
    return bool(length > 1e-6 and (normals @ (mean / length)).min() >= PLANAR_COS)


@dataclass
class ViewState:
    """What the user has changed (mutable: it is the window's state, not configuration).

    Attributes
    ----------
    technique : str
    settings : RenderSettings
    polar_deg, azimuth_deg : float
        Camera orbit.
    zoom : float
    light_auto : bool
        Orbit the light about the polar axis.
    height_scale : float
        Current height scale (UV units), mirrored into ``settings``.
    screenshot_requested : bool
    last_screenshot : str or None
    high_available : bool
        A high-poly mesh was given (``view --high``): the H key shows it.
    show_high : bool
        Draw the high-poly mesh instead of the technique.
    frame_ms, draw_ms : float or None
        Running means of the frame interval and of the surface draw's GPU time (time query;
        None until measured), shown in the HUD.
    """

    technique: str
    settings: RenderSettings
    height_scale: float
    polar_deg: float = 35.0
    azimuth_deg: float = 0.0
    zoom: float = 1.0
    light_auto: bool = False
    screenshot_requested: bool = False
    last_screenshot: object = None
    high_available: bool = False
    show_high: bool = False
    frame_ms: float | None = None
    draw_ms: float | None = None
    defaults: dict = field(default_factory=dict)

    def record_times(self, frame_ms: float | None = None, draw_ms: float | None = None) -> None:
        """Fold one frame's times (ms; None = not measured) into the HUD's running means."""

        def mean(old, new):
            if new is None or not np.isfinite(new) or new <= 0.0:
                return old
            return new if old is None else old + FRAME_TIME_SMOOTHING * (new - old)

        self.frame_ms = mean(self.frame_ms, frame_ms)
        self.draw_ms = mean(self.draw_ms, draw_ms)

    def status_line(self) -> str:
        """The one text line the window shows."""
        s = self.settings
        t = lookup_technique(self.technique)
        parts = [f"[{t.key}] {t.name}", f"scale {self.height_scale:.4f}"]
        if self.show_high:
            parts[0] = f"[H] high-poly (was {t.name})"
        if t.layered:
            parts.append(f"layers {s.min_layers}..{s.max_layers}")
        if t.name == "relief":
            parts.append(f"steps {s.refine_steps}")
        if t.cone:
            parts.append(f"cone steps {s.cone_steps}")
        toggles = [
            name
            for name, on in (
                ("shadows", s.shadows),
                ("lod fade", s.lod_fade),
                ("depth offset", s.depth_offset),
                ("probe", s.probe),
            )
            if on
        ]
        if s.shadows:
            toggles[0] = f"shadows {s.shadow_strength:.2f}"
        if toggles:
            parts.append(" + ".join(toggles))
        parts.append(f"view {s.debug_view}")
        if not s.normal_mapping:
            parts.append("normal map off")
        parts.append(f"cam {self.polar_deg:.0f}/{self.azimuth_deg:.0f} deg")
        parts.append(f"light {s.light_azimuth_deg % 360:.0f}{' auto' if self.light_auto else ''}")
        if self.frame_ms is not None or self.draw_ms is not None:
            times = [
                f"{self.draw_ms:.2f} ms draw" if self.draw_ms is not None else None,
                f"{self.frame_ms:.1f} ms frame" if self.frame_ms is not None else None,
            ]
            parts.append(" / ".join(t for t in times if t))
        return "  |  ".join(parts)


def apply_action(state: ViewState, action: str, scene_discard: bool = True) -> ViewState:
    """Change ``state`` for one named action (what a key does; tests call it directly).

    Actions: 'technique:<name>', 'scale_up', 'scale_down', 'layers_up', 'layers_down',
    'min_layers_up', 'min_layers_down', 'steps_up', 'steps_down', 'debug_next', 'debug_prev',
    'light_auto', 'light_left', 'light_right', 'light_up', 'light_down', 'normal_map',
    'discard', 'shadows', 'shadow_strength_up', 'shadow_strength_down', 'lod_fade', 'depth_offset',
    'probe', 'high' (only with a high-poly mesh), 'reset', 'screenshot'.
    """
    s = state.settings
    if action.startswith("technique:"):
        state.technique = lookup_technique(action.split(":", 1)[1]).name
    elif action in ("scale_up", "scale_down"):
        state.height_scale = float(np.clip(state.height_scale * (1.1 if action == "scale_up" else 1 / 1.1), 1e-4, 0.5))
        state.settings = s.replace(height_scale=state.height_scale)
    elif action in ("layers_up", "layers_down"):
        top = int(np.clip(s.max_layers + (4 if action == "layers_up" else -4), s.min_layers, 256))
        state.settings = s.replace(max_layers=top)
    elif action in ("min_layers_up", "min_layers_down"):
        low = int(np.clip(s.min_layers + (1 if action == "min_layers_up" else -1), 1, s.max_layers))
        state.settings = s.replace(min_layers=low)
    elif action in ("steps_up", "steps_down"):
        state.settings = s.replace(
            refine_steps=int(np.clip(s.refine_steps + (1 if action == "steps_up" else -1), 0, 32))
        )
    elif action in ("debug_next", "debug_prev"):
        i = DEBUG_VIEWS.index(s.debug_view) + (1 if action == "debug_next" else -1)
        state.settings = s.replace(debug_view=DEBUG_VIEWS[i % len(DEBUG_VIEWS)])
    elif action == "light_auto":
        state.light_auto = not state.light_auto
    elif action in ("light_left", "light_right"):
        state.settings = s.replace(light_azimuth_deg=s.light_azimuth_deg + (-10.0 if action == "light_left" else 10.0))
    elif action in ("light_up", "light_down"):
        polar = float(np.clip(s.light_polar_deg + (-5.0 if action == "light_up" else 5.0), 0.0, 85.0))
        state.settings = s.replace(light_polar_deg=polar)
    elif action == "normal_map":
        state.settings = s.replace(normal_mapping=not s.normal_mapping)
    elif action == "shadows":
        state.settings = s.replace(shadows=not s.shadows)
    elif action in ("shadow_strength_up", "shadow_strength_down"):
        step = 0.1 if action == "shadow_strength_up" else -0.1
        state.settings = s.replace(shadow_strength=float(np.clip(round(s.shadow_strength + step, 2), 0.0, 1.0)))
    elif action == "lod_fade":
        state.settings = s.replace(lod_fade=not s.lod_fade)
    elif action == "depth_offset":
        state.settings = s.replace(depth_offset=not s.depth_offset)
    elif action == "probe":
        state.settings = s.replace(probe=None if s.probe else "sphere")
    elif action == "discard":
        current = scene_discard if s.discard_outside is None else s.discard_outside
        state.settings = s.replace(discard_outside=not current)
    elif action == "reset":
        for key, value in state.defaults.items():
            setattr(state, key, value)
        state.light_auto = False
    elif action == "screenshot":
        state.screenshot_requested = True
    elif action == "high":
        state.show_high = state.high_available and not state.show_high
    else:
        raise ValueError(f"unknown action {action!r}")
    return state


def build_keymap(keys: type) -> dict[tuple[int, bool], str]:
    """(key, shift) -> action for a moderngl-window key class; keys it lacks are left out."""
    table = [(f"NUMBER_{t.key}", False, f"technique:{t.name}") for t in TECHNIQUES]
    table += [(f"NUMPAD_{t.key}", False, f"technique:{t.name}") for t in TECHNIQUES]
    table += [
        ("EQUAL", False, "scale_up"),
        ("EQUAL", True, "scale_up"),
        ("MINUS", False, "scale_down"),
        ("RIGHT_BRACKET", False, "layers_up"),
        ("LEFT_BRACKET", False, "layers_down"),
        ("RIGHT_BRACKET", True, "min_layers_up"),
        ("LEFT_BRACKET", True, "min_layers_down"),
        ("PERIOD", False, "steps_up"),
        ("COMMA", False, "steps_down"),
        ("D", False, "debug_next"),
        ("D", True, "debug_prev"),
        ("L", False, "light_auto"),
        ("LEFT", False, "light_left"),
        ("RIGHT", False, "light_right"),
        ("UP", False, "light_up"),
        ("DOWN", False, "light_down"),
        ("N", False, "normal_map"),
        ("C", False, "discard"),
        ("SPACE", False, "reset"),
        ("H", False, "high"),
        ("S", False, "shadows"),
        ("K", False, "shadow_strength_down"),
        ("K", True, "shadow_strength_up"),
        ("F", False, "lod_fade"),
        ("O", False, "depth_offset"),
        ("B", False, "probe"),
        ("F12", False, "screenshot"),
        ("P", False, "screenshot"),
        ("F1", False, "help"),
    ]
    out = {}
    for name, shift, action in table:
        key = getattr(keys, name, None)
        if key is None or key == "undefined":
            continue
        out[key, shift] = action
    return out


class TextOverlay:
    """One line of text drawn with Pillow into a texture and blended over the frame."""

    def __init__(self, ctx: moderngl.Context, font_size: int = 15) -> None:
        from viewer.compare import _font

        self.ctx = ctx
        self.font = _font(font_size)
        self.program = build_program(ctx, "overlay.vert", "overlay.frag")
        corners = np.array([0, 0, 1, 0, 0, 1, 1, 1], dtype=np.float32)
        self.vbo = ctx.buffer(corners.tobytes())
        self.vao = ctx.vertex_array(self.program, [(self.vbo, "2f", "in_corner")])
        self.texture = None
        self.text = None

    def _update(self, text):
        from PIL import Image, ImageDraw

        _, _, right, bottom = self.font.getbbox(text or " ")
        image = Image.new("RGBA", (int(right) + 12, int(bottom) + 8), (0, 0, 0, 150))
        ImageDraw.Draw(image).text((6, 3), text, fill=(255, 255, 255, 255), font=self.font)
        pixels = np.asarray(image, dtype=np.float32) / 255.0
        pixels[:, :, :3] *= pixels[:, :, 3:4]  # premultiplied alpha
        data = (np.clip(pixels[::-1], 0, 1) * 255 + 0.5).astype(np.uint8)
        if self.texture is not None:
            self.texture.release()
        self.texture = self.ctx.texture((image.width, image.height), 4, data.tobytes())
        self.text = text

    def draw(self, text: str, screen_size: tuple[int, int], x: int = 8, y: int = 8) -> None:
        if text != self.text:
            self._update(text)
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.ONE, moderngl.ONE_MINUS_SRC_ALPHA
        self.texture.use(location=0)
        self.program["u_text"].value = 0
        self.program["u_rect"].value = (float(x), float(y), float(self.texture.width), float(self.texture.height))
        self.program["u_screen"].value = (float(screen_size[0]), float(screen_size[1]))
        self.vao.render(moderngl.TRIANGLE_STRIP)
        self.ctx.disable(moderngl.BLEND)


class ParallaxWindow(moderngl_window.WindowConfig):
    """The viewer window. Subclassed per run by :func:`window_class` with the scene to show."""

    gl_version = (3, 3)
    title = "parallax view"
    window_size = (1100, 800)
    aspect_ratio = None
    resizable = True
    vsync = True
    samples = 0
    clear_color = None
    log_level = logging.WARNING
    scene = None
    initial_technique = "pom"
    initial_settings = RenderSettings()
    screenshot_dir = "."
    high = None  # SurfaceMesh of the high-poly (view --high), drawn while H is on

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if self.scene is None:
            raise RuntimeError("ParallaxWindow needs a scene: create it with viewer.app.window_class(scene)")
        self.renderer = Renderer(self.ctx, self.scene, high=self.high)
        self.planar = is_planar(self.scene)
        try:
            self.timer = self.ctx.query(time=True)
        except (moderngl.Error, AttributeError):  # no timer queries on this GL: frame interval only
            self.timer = None
        self.overlay = TextOverlay(self.ctx)
        scale = (
            self.scene.height_scale
            if self.initial_settings.height_scale is None
            else self.initial_settings.height_scale
        )
        self.state = ViewState(
            lookup_technique(self.initial_technique).name,
            self.initial_settings.replace(height_scale=scale),
            scale,
            high_available=self.high is not None,
        )
        self.state.defaults = {
            "polar_deg": self.state.polar_deg,
            "azimuth_deg": 0.0,
            "zoom": 1.0,
            "settings": self.state.settings,
            "height_scale": scale,
        }
        self.keymap = build_keymap(self.wnd.keys)
        self._update_title()

    # --- events -----------------------------------------------------------------------------------
    def on_key_event(self, key: int, action: Any, modifiers: Any) -> None:
        if action != self.wnd.keys.ACTION_PRESS:
            return
        name = self.keymap.get((key, bool(getattr(modifiers, "shift", False)))) or self.keymap.get((key, False))
        if name == "help":
            print(KEY_HELP)
        elif name:
            apply_action(self.state, name, self.scene.discard_outside)
            self._update_title()

    def on_mouse_drag_event(self, x: int, y: int, dx: int, dy: int) -> None:
        s = self.state
        s.azimuth_deg = (s.azimuth_deg - dx * 0.4) % 360.0
        limit = POLAR_LIMIT if self.planar else 179.0
        s.polar_deg = float(np.clip(s.polar_deg - dy * 0.4, 0.0 if self.planar else -limit, limit))

    def on_mouse_scroll_event(self, x_offset: float, y_offset: float) -> None:
        self.state.zoom = float(np.clip(self.state.zoom * (1.1**y_offset), 0.2, 20.0))

    def on_resize(self, width: int, height: int) -> None:
        pass  # moderngl-window has set the viewport (in framebuffer pixels, HiDPI-aware)

    # --- frame ------------------------------------------------------------------------------------
    def camera(self) -> OrbitCamera:
        s = self.state
        return self.scene.camera(s.polar_deg, s.azimuth_deg, zoom=s.zoom)

    def on_render(self, time_s: float, frame_time: float) -> None:
        s = self.state
        if s.light_auto:
            s.settings = s.settings.replace(
                light_azimuth_deg=s.settings.light_azimuth_deg + LIGHT_ORBIT_DEG_PER_S * frame_time
            )
        fbo = self.wnd.fbo
        fbo.use()
        fbo.viewport = self.wnd.viewport
        fbo.clear(*BACKGROUND, 1.0, depth=1.0)
        width, height = self.wnd.viewport[2:]
        technique = "high" if s.show_high else s.technique
        settings = s.settings.replace(shadows=False, depth_offset=False, lod_fade=False) if s.show_high else s.settings
        if self.timer is not None:
            with self.timer:
                self.renderer.draw(technique, self.camera(), width / max(height, 1), settings)
            draw_ms = self.timer.elapsed / 1e6  # ns; waits for this draw, one frame's stall
        else:
            draw_ms = None
            self.renderer.draw(technique, self.camera(), width / max(height, 1), settings)
        s.record_times(frame_time * 1000.0 if frame_time else None, draw_ms)
        self.overlay.draw(s.status_line() + "   (F1: keys)", (width, height))
        if s.screenshot_requested:
            s.screenshot_requested = False
            s.last_screenshot = self.screenshot()

    def screenshot(self, path: str | None = None) -> str:
        """Write the current frame to a PNG (default ``parallax-<technique>-<time>.png``)."""
        import os

        from pipeline.asset.images import write_png

        width, height = self.wnd.buffer_size
        data = self.wnd.fbo.read(viewport=(0, 0, width, height), components=3)
        pixels = np.frombuffer(data, np.uint8).reshape(height, width, 3)[::-1].astype(np.float32) / 255.0
        if path is None:
            path = os.path.join(
                self.screenshot_dir, f"parallax-{self.state.technique}-{time.strftime('%Y%m%d-%H%M%S')}.png"
            )
        write_png(path, pixels, bits=8)
        print(f"screenshot: {path}")
        return path

    def _update_title(self):
        self.wnd.title = f"parallax view: {self.scene.name}: {self.state.status_line()}"


def window_class(
    scene: Scene,
    technique: str = "pom",
    settings: RenderSettings | None = None,
    screenshot_dir: str = ".",
    high: SurfaceMesh | None = None,
) -> type:
    """A :class:`ParallaxWindow` subclass bound to one scene (moderngl-window instantiates it);
    ``high``: the high-poly SurfaceMesh the H key shows (:func:`viewer.highpoly.load_high`)."""
    return type(
        "ParallaxView",
        (ParallaxWindow,),
        {
            "scene": scene,
            "initial_technique": lookup_technique(technique).name,
            "initial_settings": settings or RenderSettings(),
            "screenshot_dir": screenshot_dir,
            "title": f"parallax view: {scene.name}",
            "high": high,
        },
    )


def run_viewer(
    scene: Scene,
    technique: str = "pom",
    settings: RenderSettings | None = None,
    size: tuple[int, int] = (1100, 800),
    window: str = "pyglet",
    high: SurfaceMesh | None = None,
) -> int:
    """Open the window and run until it is closed. Returns 0."""
    from viewer.context import window_config_instance

    config = window_config_instance(window_class(scene, technique, settings, high=high), window=window, size=size)
    moderngl_window.run_window_config_instance(config)
    return 0
