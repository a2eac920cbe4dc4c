"""Draw a :class:`~viewer.scene.Scene` with any technique, on screen or into an offscreen target.

The renderer owns the GL objects of one scene on one context: the three map textures (rows flipped
on upload: GL's t = 0 is the bottom row, the arrays' row 0 is the top), the cone texture of the
``cone`` technique (:mod:`viewer.conemap`, made on first use: baking it can take seconds), the
base mesh, the dense mesh of the displaced reference (built on first use), one program per
technique and pixel-depth-offset variant, the probe object (``RenderSettings.probe``) and the
reference's shadow map (drawn from the point light when ``displaced`` is drawn with shadows;
shaders/shadow_map.glsl).
"""

import math
import time
from dataclasses import dataclass

import moderngl
import numpy as np

from viewer.geometry import VERTEX_ATTRIBUTES, VERTEX_FORMAT
from viewer.settings import RenderSettings
from viewer.shaders import build_program
from viewer.techniques import technique as lookup_technique

BACKGROUND = (0.08, 0.08, 0.09)
TEXTURE_UNITS = {"u_albedo_map": 0, "u_normal_map": 1, "u_depth_map": 2}
VERTEX_DEPTH_UNIT = 3  # u_depth_vertex_map: the depth texture through a plain bilinear sampler
CONE_UNIT = 4          # u_cone_map: RG = depth, sqrt(cone ratio); bilinear, no mipmaps
SHADOW_UNITS = {"u_shadow_map": 5, "u_shadow_depth": 6}  # the reference's shadow map: compare / plain
SHADOW_MAP_SIZE = 2048
PROBE_COLOR = (0.75, 0.18, 0.12)  # linear RGB of the probe object: a red that no texture set has
SURFACE_ID, PROBE_ID = 1.0, 2.0   # out_stats.a of surface.frag and probe.frag


@dataclass(frozen=True)
class RenderResult:
    """One offscreen frame, row 0 = top.

    Attributes
    ----------
    color : (h, w, 3) float32
        Display-encoded (sRGB) colour in [0, 1]; background ``BACKGROUND``.
    coverage : (h, w) bool
        Pixels the surface covers.
    samples : (h, w) float32
        Depth-map reads made by the fragment shader for the pixel (0 off the surface).
    depth : (h, w) float32
        Depth-map value at the final uv (0 off the surface).
    probe : (h, w) bool or None
        Pixels where the probe object is in front (all False without a probe; None = not read).
    strength : (h, w) float32 or None
        Parallax strength after the LOD fade (1 = full parallax, 0 = normal mapping; 0 off the surface).
    """

    color: np.ndarray
    coverage: np.ndarray
    samples: np.ndarray
    depth: np.ndarray
    probe: np.ndarray = None
    strength: np.ndarray = None

    @property
    def surface(self):
        """(h, w) bool: pixels the surface itself covers (the coverage less the probe's)."""
        return self.coverage if self.probe is None else self.coverage & ~self.probe

    @property
    def mean_samples(self):
        """Mean depth-map reads per pixel of the surface (0 when none is covered)."""
        surface = self.surface
        return float(self.samples[surface].mean()) if surface.any() else 0.0


def upload_texture(ctx, pixels, repeat, dtype="f4", anisotropy=1.0, mipmaps=True):
    """An (h, w[, c]) float array (row 0 = top) as a texture (rows flipped for GL).

    Parameters
    ----------
    mipmaps : bool
        True: mipmapped, trilinear. False: one level, NEAREST (the cone map).

    Returns
    -------
    moderngl.Texture
    """
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    data = np.ascontiguousarray(pixels[::-1], dtype=np.float16 if dtype == "f2" else np.float32)
    tex = ctx.texture((w, h), c, data.tobytes(), dtype=dtype)
    tex.repeat_x = tex.repeat_y = bool(repeat)
    if mipmaps:
        tex.build_mipmaps()
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        tex.anisotropy = float(anisotropy)
    else:
        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    return tex


class Renderer:
    """GL resources for one scene.

    Parameters
    ----------
    ctx : moderngl.Context
        From :mod:`viewer.context` (or a moderngl-window window).
    scene : viewer.scene.Scene
    displaced_grid : int
        Quads per side of the displaced plane (assets use a triangle budget instead).
    """

    def __init__(self, ctx, scene, displaced_grid=512):
        self.ctx = ctx
        self.scene = scene
        self.displaced_grid = int(displaced_grid)
        maps = scene.maps
        self.textures = {
            "u_albedo_map": upload_texture(ctx, maps.albedo, scene.repeat, "f2"),
            "u_normal_map": upload_texture(ctx, maps.normal, scene.repeat, "f2"),
            "u_depth_map": upload_texture(ctx, maps.depth, scene.repeat, "f4", anisotropy=1.0),
        }
        self.vertex_depth_sampler = ctx.sampler(
            repeat_x=scene.repeat, repeat_y=scene.repeat, filter=(moderngl.LINEAR, moderngl.LINEAR),
            anisotropy=1.0, texture=self.textures["u_depth_map"])
        self._programs = {}
        self._buffers = {}
        self._vaos = {}
        self._anisotropy = None
        self._probe = None  # (kind, height scale, program, vbo, ibo, vao) of the probe object
        self._shadow = None  # the reference's shadow map: dict of GL objects, 'key' = what it shows

    # --- resources --------------------------------------------------------------------------------
    @staticmethod
    def _variant(technique, depth_offset=False):
        """(Technique, whether the pixel-depth-offset program applies)."""
        t = lookup_technique(technique)
        return t, bool(depth_offset) and t.parallax

    def program(self, technique, depth_offset=False):
        """The compiled program of a technique (cached), with ``USE_DEPTH_OFFSET`` when asked
        (parallax techniques only: the others write their own depth)."""
        t, pdo = self._variant(technique, depth_offset)
        key = (t.name, pdo)
        if key not in self._programs:
            defines = t.defines + (("USE_DEPTH_OFFSET",) if pdo else ())
            self._programs[key] = build_program(self.ctx, "surface.vert", "surface.frag", defines)
        return self._programs[key]

    def mesh_for(self, technique):
        """'displaced' or 'base': which vertex buffers a technique draws."""
        return "displaced" if lookup_technique(technique).displaced else "base"

    def vertex_count(self, technique):
        """Vertices the technique draws (for the displaced reference's cost)."""
        return self._mesh_buffers(self.mesh_for(technique))[2]

    def cone_texture(self):
        """The cone map texture (made, and if need be baked, on first use)."""
        if "u_cone_map" not in self.textures:
            from viewer.conemap import cone_texture_pixels

            pixels = cone_texture_pixels(self.scene.maps, tile=self.scene.repeat)
            self.textures["u_cone_map"] = upload_texture(self.ctx, pixels, self.scene.repeat, "f4", mipmaps=False)
        return self.textures["u_cone_map"]

    def _mesh_buffers(self, which):
        if which not in self._buffers:
            mesh = self.scene.mesh if which == "base" else self.scene.displaced_mesh(self.displaced_grid)
            vbo = self.ctx.buffer(mesh.interleaved().tobytes())
            ibo = self.ctx.buffer(np.ascontiguousarray(mesh.faces, dtype=np.uint32).tobytes())
            self._buffers[which] = (vbo, ibo, len(mesh.positions))
        return self._buffers[which]

    def _vao(self, technique, depth_offset=False):
        t, pdo = self._variant(technique, depth_offset)
        key = (t.name, pdo)
        if key not in self._vaos:
            vbo, ibo, _ = self._mesh_buffers(self.mesh_for(t))
            self._vaos[key] = self.ctx.vertex_array(
                self.program(t, pdo), [(vbo, VERTEX_FORMAT, *VERTEX_ATTRIBUTES)],
                index_buffer=ibo, index_element_size=4, skip_errors=True)
        return self._vaos[key]

    def _probe_vao(self, kind, height_scale):
        if self._probe is not None and self._probe[:2] != (kind, height_scale):
            for obj in self._probe[2:]:
                obj.release()
            self._probe = None
        if self._probe is None:
            positions, normals, faces = self.scene.probe_mesh(kind, height_scale)
            program = build_program(self.ctx, "probe.vert", "probe.frag")
            vbo = self.ctx.buffer(np.ascontiguousarray(np.hstack([positions, normals]), dtype=np.float32).tobytes())
            ibo = self.ctx.buffer(np.ascontiguousarray(faces, dtype=np.uint32).tobytes())
            vao = self.ctx.vertex_array(program, [(vbo, "3f 3f", "in_position", "in_normal")],
                                        index_buffer=ibo, index_element_size=4, skip_errors=True)
            self._probe = (kind, height_scale, program, vbo, ibo, vao)
        return self._probe[2], self._probe[5]

    def light_frustum(self, settings, height_scale):
        """The point light's view of the scene for the reference's shadow map.

        Returns
        -------
        view_proj : (4, 4) float64
            World -> the light's clip space (looking at the scene's centre).
        near, far : float
            World units.
        tan_half_fov : float
        """
        from viewer.camera import look_at, perspective

        light = np.asarray(self.scene.light_position(settings), dtype=np.float64)
        centre, radius = self.scene.mesh.bounds
        radius = radius + self.scene.displace_scale(height_scale)  # the relief reaches below the base
        distance = float(np.linalg.norm(light - centre))
        half = math.asin(min(radius / max(distance, 1e-9), 0.98)) * 1.05
        direction = (centre - light) / max(distance, 1e-9)
        up = (0.0, 0.0, 1.0) if abs(direction[2]) < 0.9 else (0.0, 1.0, 0.0)
        near, far = max(distance - radius, 0.02 * distance), distance + radius
        view_proj = perspective(math.degrees(2.0 * half), 1.0, near, far) @ look_at(light, centre, up)
        return view_proj, near, far, math.tan(half)

    def _shadow_map(self, settings, height_scale):
        """Render (or reuse) the reference's shadow map; returns its uniforms."""
        view_proj, near, far, tan_half = self.light_frustum(settings, height_scale)
        key = (tuple(np.round(view_proj.ravel(), 9)), float(height_scale))
        ctx = self.ctx
        if self._shadow is None:
            depth = ctx.depth_texture((SHADOW_MAP_SIZE, SHADOW_MAP_SIZE))
            self._shadow = {
                "depth": depth,
                "fbo": ctx.framebuffer(depth_attachment=depth),
                "compare": ctx.sampler(texture=depth, filter=(moderngl.LINEAR, moderngl.LINEAR),
                                       compare_func="<=", repeat_x=False, repeat_y=False),
                "plain": ctx.sampler(texture=depth, filter=(moderngl.NEAREST, moderngl.NEAREST),
                                     compare_func="", repeat_x=False, repeat_y=False),
                "program": build_program(ctx, "surface.vert", "depth_only.frag", ("USE_DISPLACEMENT",)),
                "key": None,
            }
            vbo, ibo, _ = self._mesh_buffers("displaced")
            self._shadow["vao"] = ctx.vertex_array(self._shadow["program"], [(vbo, VERTEX_FORMAT, *VERTEX_ATTRIBUTES)],
                                                   index_buffer=ibo, index_element_size=4, skip_errors=True)
        shadow = self._shadow
        if shadow["key"] != key:
            previous, viewport = ctx.fbo, ctx.viewport
            shadow["fbo"].use()
            shadow["fbo"].viewport = (0, 0, SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)
            shadow["fbo"].clear(depth=1.0)
            program = shadow["program"]
            self._set_uniforms(program, {"u_view_proj": view_proj, "u_displace_scale": self.scene.displace_scale(height_scale)})
            self.vertex_depth_sampler.use(location=VERTEX_DEPTH_UNIT)
            program["u_depth_vertex_map"].value = VERTEX_DEPTH_UNIT
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.polygon_offset = (1.5, 2.0)  # slope-scaled bias against self-shadowing
            shadow["vao"].render(moderngl.TRIANGLES)
            ctx.polygon_offset = (0.0, 0.0)
            previous.use()
            ctx.viewport = viewport
            shadow["key"] = key
        return {"u_light_view_proj": view_proj, "u_light_near_far": (float(near), float(far)),
                "u_light_tan_half_fov": float(tan_half),
                "u_shadow_reach": float(self.scene.mesh.bounds[1] + self.scene.displace_scale(height_scale))}

    def release(self):
        """Free every GL object this renderer made."""
        shadow = [self._shadow[k] for k in ("vao", "program", "compare", "plain", "fbo", "depth")] if self._shadow else []
        for obj in (*self._vaos.values(), *self._programs.values(), self.vertex_depth_sampler,
                    *self.textures.values(), *shadow,
                    *(b for v, i, _ in self._buffers.values() for b in (v, i)),
                    *(self._probe[2:] if self._probe else ())):
            obj.release()
        self._vaos, self._programs, self._buffers, self.textures, self._probe = {}, {}, {}, {}, None
        self._shadow = None

    # --- drawing ----------------------------------------------------------------------------------
    def uniforms(self, technique, camera, aspect, settings):
        """Uniform name -> value for one draw (matrices as (4, 4) arrays)."""
        t = lookup_technique(technique)
        scene = self.scene
        scale = scene.height_scale if settings.height_scale is None else settings.height_scale
        discard = scene.discard_outside if settings.discard_outside is None else settings.discard_outside
        return {
            "u_view_proj": camera.view_projection(aspect),
            "u_eye": tuple(camera.eye),
            "u_light": tuple(scene.light_position(settings)),
            "u_light_color": (1.0, 1.0, 1.0),
            "u_ambient": settings.ambient,
            "u_specular": settings.specular,
            "u_shininess": settings.shininess,
            "u_height_scale": scale,
            "u_displace_scale": scene.displace_scale(scale),
            "u_min_layers": float(settings.min_layers),
            "u_max_layers": float(settings.max_layers),
            "u_refine_steps": int(settings.refine_steps),
            "u_search_anisotropy": float(settings.search_anisotropy),
            "u_cone_steps": int(settings.cone_steps),
            "u_cone_refine_steps": int(settings.cone_refine_steps),
            "u_cone_tolerance": float(settings.cone_tolerance),
            "u_cone_skip": float(settings.cone_skip),
            "u_shadows": bool(settings.shadows),
            "u_shadow_strength": float(settings.shadow_strength),
            "u_shadow_samples": int(settings.shadow_samples),
            "u_shadow_softness": math.radians(settings.shadow_softness_deg),
            "u_lod_fade": bool(settings.lod_fade),
            "u_lod_fade_start": float(settings.lod_fade_start),
            "u_lod_fade_end": float(settings.lod_fade_end),
            "u_discard_outside": bool(discard),
            "u_normal_mapping": bool(settings.normal_mapping and t.normal_mapping),
            "u_green_sign": scene.maps.green_sign,
            "u_debug_view": settings.debug_index,
            "u_heat_max": float(max(settings.max_layers, settings.cone_steps) + settings.refine_steps + 2
                                + (settings.shadow_samples if settings.shadows else 0)),
            "u_probe_color": PROBE_COLOR,
        }

    @staticmethod
    def _set_uniforms(program, values):
        for name, value in values.items():
            if name not in program:
                continue  # compiled out for this technique
            if isinstance(value, np.ndarray) and value.shape == (4, 4):  # GL is column-major
                program[name].write(np.ascontiguousarray(value.T, dtype=np.float32).tobytes())
            else:
                program[name].value = value

    def draw(self, technique, camera, aspect, settings=None):
        """Draw into the bound framebuffer (depth test on; the caller clears): the surface, then the
        probe object when ``settings.probe`` names one.

        Parameters
        ----------
        technique : str or Technique
        camera : viewer.camera.OrbitCamera
        aspect : float
            Viewport width / height.
        settings : RenderSettings, optional
        """
        settings = settings or RenderSettings()
        if self._anisotropy != settings.anisotropy:
            # Never on the depth map: the search reads it at points along the ray, and anisotropic
            # footprints (stretched along that same ray at grazing angles) would average across
            # the crossing; Mesa llvmpipe 22 also returns wrong texels for anisotropic textureGrad.
            for name in ("u_albedo_map", "u_normal_map"):
                self.textures[name].anisotropy = float(settings.anisotropy)
            self._anisotropy = settings.anisotropy
        program = self.program(technique, settings.depth_offset)
        values = self.uniforms(technique, camera, aspect, settings)
        if "u_shadow_map" in program:
            if settings.shadows or settings.debug_view == "shadow":
                values.update(self._shadow_map(settings, values["u_height_scale"]))
                for name, unit in SHADOW_UNITS.items():
                    self._shadow["compare" if name == "u_shadow_map" else "plain"].use(location=unit)
            for name, unit in SHADOW_UNITS.items():
                # always on their own units: a sampler2DShadow left on unit 0 beside the sampler2D
                # albedo would make the draw invalid
                program[name].value = unit
        self._set_uniforms(program, values)
        for name, unit in TEXTURE_UNITS.items():
            self.textures[name].use(location=unit)
            if name in program:
                program[name].value = unit
        if "u_depth_vertex_map" in program:
            self.vertex_depth_sampler.use(location=VERTEX_DEPTH_UNIT)
            program["u_depth_vertex_map"].value = VERTEX_DEPTH_UNIT
        if "u_cone_map" in program:
            self.cone_texture().use(location=CONE_UNIT)
            program["u_cone_map"].value = CONE_UNIT
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        self._vao(technique, settings.depth_offset).render(moderngl.TRIANGLES)
        if settings.probe:
            scale = self.scene.height_scale if settings.height_scale is None else settings.height_scale
            probe_program, probe_vao = self._probe_vao(settings.probe, scale)
            self._set_uniforms(probe_program, values)
            probe_vao.render(moderngl.TRIANGLES)


class OffscreenTarget:
    """A framebuffer with the colour (RGBA8) and statistics (RGBA32F) attachments surface.frag writes."""

    def __init__(self, ctx, size):
        self.ctx = ctx
        self.size = (int(size[0]), int(size[1]))
        self.color = ctx.texture(self.size, 4, dtype="f1")
        self.stats = ctx.texture(self.size, 4, dtype="f4")
        self.depth = ctx.depth_renderbuffer(self.size)
        self.fbo = ctx.framebuffer(color_attachments=[self.color, self.stats], depth_attachment=self.depth)

    def clear(self):
        self.fbo.use()
        self.fbo.clear(*BACKGROUND, 0.0, depth=1.0)

    def read(self):
        """RenderResult of what is in the target (rows flipped to row 0 = top)."""
        w, h = self.size
        rgba = np.frombuffer(self.fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)[::-1]
        stats = np.frombuffer(self.fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)[::-1]
        coverage = rgba[:, :, 3] > 127
        probe = coverage & (stats[:, :, 3] > 0.5 * (SURFACE_ID + PROBE_ID))
        return RenderResult(color=rgba[:, :, :3].astype(np.float32) / 255.0, coverage=coverage,
                            samples=np.where(coverage, stats[:, :, 0], 0.0).astype(np.float32),
                            depth=np.where(coverage, stats[:, :, 1], 0.0).astype(np.float32),
                            probe=probe,
                            strength=np.where(coverage & ~probe, stats[:, :, 2], 0.0).astype(np.float32))

    def release(self):
        if self.ctx.fbo is self.fbo:
            # Creating the next framebuffer re-binds the current one: it must not be a deleted name.
            self.ctx.detect_framebuffer(0).use()
        for obj in (self.fbo, self.color, self.stats, self.depth):
            obj.release()


def render_offscreen(renderer, technique, camera, size, settings=None, target=None):
    """Draw one frame offscreen and read it back.

    Parameters
    ----------
    renderer : Renderer
    technique : str
    camera : OrbitCamera
    size : (int, int)
        Width, height in pixels.
    settings : RenderSettings, optional
    target : OffscreenTarget, optional
        Reused when given (must have ``size``).

    Returns
    -------
    RenderResult
    """
    own = target is None
    target = target or OffscreenTarget(renderer.ctx, size)
    try:
        target.clear()
        target.fbo.viewport = (0, 0, *target.size)
        renderer.draw(technique, camera, target.size[0] / target.size[1], settings)
        return target.read()
    finally:
        if own:
            target.release()


def frame_time_ms(renderer, technique, camera, size, settings=None, frames=5, target=None):
    """Median wall time of one frame, ms: clear + draw + ``glFinish``, after one warm-up frame.

    On a software rasteriser (llvmpipe) this is CPU time; on a GPU, GPU time plus submission.
    """
    own = target is None
    target = target or OffscreenTarget(renderer.ctx, size)
    try:
        times = []
        for i in range(int(frames) + 1):
            start = time.perf_counter()
            target.clear()
            renderer.draw(technique, camera, target.size[0] / target.size[1], settings)
            renderer.ctx.finish()
            if i:  # the first frame includes compilation and uploads
                times.append((time.perf_counter() - start) * 1000.0)
        return float(np.median(times))
    finally:
        if own:
            target.release()
