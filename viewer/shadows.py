"""The displaced reference's shadow map: the point light's view of the relief (shaders/shadow_map.glsl).

The ``displaced`` technique, drawn with shadows (or the ``shadow`` debug view), looks its fragments
up in a depth map rendered from the point light. :func:`light_frustum` fits the light's
perspective to the scene's bounding sphere grown by the depth range; :class:`ShadowMap` owns the
depth texture, its two samplers (hardware compare for ``u_shadow_map``, plain reads for
``u_shadow_depth``) and the depth-only program, and re-renders only when what it shows changes.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import TYPE_CHECKING, Any

import moderngl
import numpy as np

from viewer.geometry import DISPLACED_ATTRIBUTES, DISPLACED_FORMAT
from viewer.shaders import build_program

if TYPE_CHECKING:
    from viewer.scene import Scene
    from viewer.settings import RenderSettings

SHADOW_UNITS = {"u_shadow_map": 5, "u_shadow_depth": 6}  # the reference's shadow map: compare / plain
SHADOW_MAP_SIZE = 2048


def light_frustum(
    scene: Scene, settings: RenderSettings, height_scale: float
) -> tuple[np.ndarray, float, float, float]:
    """The point light's view of the scene for the reference's shadow map.

    Parameters
    ----------
    scene : Scene
    settings : RenderSettings
        The light's position (``light_polar_deg``, ``light_azimuth_deg``, ``light_distance``).
    height_scale : float
        UV units: the relief reaches ``scene.displace_scale(height_scale)`` below the base mesh.

    Returns
    -------
    view_proj : (4, 4) float64
        World -> the light's clip space (looking at the scene's centre).
    near, far : float
        World units.
    tan_half_fov : float
    """
    from viewer.camera import look_at, perspective

    light = np.asarray(scene.light_position(settings), dtype=np.float64)
    centre, radius = scene.mesh.bounds
    radius = radius + scene.displace_scale(height_scale)  # the relief reaches below the base
    distance = float(np.linalg.norm(light - centre))
    half = math.asin(min(radius / max(distance, 1e-9), 0.98)) * 1.05
    direction = (centre - light) / max(distance, 1e-9)
    up = (0.0, 0.0, 1.0) if abs(direction[2]) < 0.9 else (0.0, 1.0, 0.0)
    near, far = max(distance - radius, 0.02 * distance), distance + radius
    view_proj = perspective(math.degrees(2.0 * half), 1.0, near, far) @ look_at(light, centre, up)
    return view_proj, near, far, math.tan(half)


def light_uniforms(
    scene: Scene, frustum: tuple[np.ndarray, float, float, float], height_scale: float
) -> dict[str, Any]:
    """Uniforms of shaders/shadow_map.glsl for a frustum of :func:`light_frustum`."""
    view_proj, near, far, tan_half = frustum
    return {
        "u_light_view_proj": view_proj,
        "u_light_near_far": (float(near), float(far)),
        "u_light_tan_half_fov": float(tan_half),
        "u_shadow_reach": float(scene.mesh.bounds[1] + scene.displace_scale(height_scale)),
    }


class ShadowMap:
    """The GL objects of the reference's shadow map on one context.

    Parameters
    ----------
    ctx : moderngl.Context
    vbo, ibo : moderngl.Buffer
        The displaced reference's vertex data (``DISPLACED_FORMAT``) and uint32 triangle indices.

    Attributes
    ----------
    program : moderngl.Program
        The depth-only program; its uniforms are set by the caller before :meth:`render`.
    key : hashable or None
        What the depth texture shows (None: nothing yet).
    """

    def __init__(self, ctx: moderngl.Context, vbo: moderngl.Buffer, ibo: moderngl.Buffer) -> None:
        self.ctx = ctx
        self.depth = ctx.depth_texture((SHADOW_MAP_SIZE, SHADOW_MAP_SIZE))
        self.fbo = ctx.framebuffer(depth_attachment=self.depth)
        self.compare = ctx.sampler(
            texture=self.depth,
            filter=(moderngl.LINEAR, moderngl.LINEAR),
            compare_func="<=",
            repeat_x=False,
            repeat_y=False,
        )
        self.plain = ctx.sampler(
            texture=self.depth,
            filter=(moderngl.NEAREST, moderngl.NEAREST),
            compare_func="",
            repeat_x=False,
            repeat_y=False,
        )
        self.program = build_program(ctx, "surface.vert", "depth_only.frag", ("USE_DISPLACEMENT",))
        self.vao = ctx.vertex_array(
            self.program,
            [(vbo, DISPLACED_FORMAT, *DISPLACED_ATTRIBUTES)],
            index_buffer=ibo,
            index_element_size=4,
            skip_errors=True,
        )
        self.key: Hashable | None = None

    def render(self, key: Hashable) -> None:
        """Draw the depth pass into the shadow map (the bound framebuffer and viewport are restored)
        and remember that it shows ``key``."""
        ctx = self.ctx
        previous, viewport = ctx.fbo, ctx.viewport
        self.fbo.use()
        self.fbo.viewport = (0, 0, SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)
        self.fbo.clear(depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.polygon_offset = (1.5, 2.0)  # slope-scaled bias against self-shadowing
        self.vao.render(moderngl.TRIANGLES)
        ctx.polygon_offset = (0.0, 0.0)
        previous.use()
        ctx.viewport = viewport
        self.key = key

    def use(self) -> None:
        """Bind the compare sampler to ``u_shadow_map``'s unit and the plain one to ``u_shadow_depth``'s."""
        for name, unit in SHADOW_UNITS.items():
            (self.compare if name == "u_shadow_map" else self.plain).use(location=unit)

    def release(self) -> None:
        """Free the GL objects (not the vertex buffers, which the renderer owns)."""
        for obj in (self.vao, self.program, self.compare, self.plain, self.fbo, self.depth):
            obj.release()
