"""Draw a :class:`~viewer.scene.Scene` with any technique into the bound framebuffer.

The renderer owns the GL objects of one scene on one context: the three map textures (rows flipped
on upload: GL's t = 0 is the bottom row, the arrays' row 0 is the top), the cone texture of the
``cone`` technique (:mod:`viewer.conemap`, made on first use: baking it can take seconds), the
chart map that keeps the parallax march inside each UV chart of an asset (:mod:`viewer.charts`,
made on first use), the base mesh, the dense mesh of the displaced reference with its welded
depths (:mod:`viewer.displacement`, built on first use), the high-poly mesh when one is given
(technique ``high``), one program per technique and pixel-depth-offset variant, the probe object
(``RenderSettings.probe``) and the reference's shadow map (:mod:`viewer.shadows`, drawn from the
point light when ``displaced`` is drawn with shadows). Frames read back into arrays:
:mod:`viewer.offscreen`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import moderngl
import numpy as np

from viewer.geometry import DISPLACED_ATTRIBUTES, DISPLACED_FORMAT, VERTEX_ATTRIBUTES, VERTEX_FORMAT
from viewer.settings import RenderSettings
from viewer.shaders import build_program
from viewer.shadows import SHADOW_UNITS, ShadowMap, light_frustum, light_uniforms
from viewer.techniques import Technique
from viewer.techniques import technique as lookup_technique

if TYPE_CHECKING:
    from viewer.camera import OrbitCamera
    from viewer.geometry import SurfaceMesh
    from viewer.scene import Scene

BACKGROUND = (0.08, 0.08, 0.09)
TEXTURE_UNITS = {"u_albedo_map": 0, "u_normal_map": 1, "u_depth_map": 2}
CHART_UNIT = 3  # u_chart_map: distance to the chart border, UV units; bilinear, no mipmaps
CONE_UNIT = 4  # u_cone_map: RG = depth, sqrt(cone ratio); bilinear, no mipmaps
PROBE_COLOR = (0.75, 0.18, 0.12)  # linear RGB of the probe object: a red that no texture set has


def upload_texture(
    ctx: moderngl.Context,
    pixels: np.ndarray,
    repeat: bool,
    dtype: str = "f4",
    anisotropy: float = 1.0,
    mipmaps: bool = True,
) -> moderngl.Texture:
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
    high : viewer.geometry.SurfaceMesh, optional
        The high-poly mesh in the low-poly's object space (``viewer.highpoly.load_high(...).mesh``),
        drawn by the technique ``high``.
    weld_seams : bool
        Weld the displaced reference's vertices across shared edges and UV seams (the default; False
        shows the cracks every seam opens without it).
    displaced_triangles : int, optional
        Triangle budget of an asset's displaced mesh (default ``viewer.scene.DISPLACED_TRIANGLES``).
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        scene: Scene,
        displaced_grid: int = 512,
        high: SurfaceMesh | None = None,
        weld_seams: bool = True,
        displaced_triangles: int | None = None,
    ) -> None:
        self.ctx = ctx
        self.scene = scene
        self.displaced_grid = int(displaced_grid)
        self.high = high
        self.weld_seams = bool(weld_seams)
        self.displaced_triangles = displaced_triangles
        maps = scene.maps
        self.textures = {
            "u_albedo_map": upload_texture(ctx, maps.albedo, scene.repeat, "f2"),
            "u_normal_map": upload_texture(ctx, maps.normal, scene.repeat, "f2"),
            "u_depth_map": upload_texture(ctx, maps.depth, scene.repeat, "f4", anisotropy=1.0),
        }
        self._programs = {}
        self._buffers = {}
        self._vaos = {}
        self._anisotropy = None
        self._probe: tuple | None = None  # (kind, height scale, program, vbo, ibo, vao) of the probe object
        self._shadow: ShadowMap | None = None  # the reference's shadow map (viewer.shadows)
        self._curvature: moderngl.Buffer | None = None  # in_curvature of the base mesh

    # --- resources --------------------------------------------------------------------------------
    @staticmethod
    def _variant(technique: str | Technique, depth_offset: bool = False) -> tuple[Technique, bool]:
        """(Technique, whether the pixel-depth-offset program applies)."""
        t = lookup_technique(technique)
        return t, bool(depth_offset) and t.parallax

    def program(self, technique: str | Technique, depth_offset: bool = False) -> moderngl.Program:
        """The compiled program of a technique (cached), with ``USE_DEPTH_OFFSET`` when asked
        (parallax techniques only: the others write their own depth)."""
        t, pdo = self._variant(technique, depth_offset)
        key = (t.name, pdo)
        if key not in self._programs:
            defines = t.defines + (("USE_DEPTH_OFFSET",) if pdo else ())
            self._programs[key] = build_program(self.ctx, "surface.vert", "surface.frag", defines)
        return self._programs[key]

    def mesh_for(self, technique: str | Technique) -> str:
        """'displaced', 'high' or 'base': which vertex buffers a technique draws."""
        t = lookup_technique(technique)
        return "displaced" if t.displaced else "high" if t.high else "base"

    @property
    def chart_clamp(self) -> bool:
        """Whether the parallax march is kept inside UV charts: for atlases (clamped textures),
        not for tiling texture sets."""
        return not self.scene.repeat

    def chart_texture(self) -> moderngl.Texture:
        """The chart map texture (:func:`viewer.charts.chart_radius_map`; 1 x 1 and unused for a
        tiling texture set), made on first use."""
        if "u_chart_map" not in self.textures:
            from viewer.charts import scene_chart_map

            pixels = scene_chart_map(self.scene) if self.chart_clamp else np.zeros((1, 1), np.float32)
            self.textures["u_chart_map"] = upload_texture(self.ctx, pixels, False, "f4", mipmaps=False)
        return self.textures["u_chart_map"]

    def curvature_buffer(self) -> moderngl.Buffer:
        """Per-vertex shape operators of the scene's mesh (``in_curvature``,
        :func:`pipeline.geometry.curvature.vertex_shape_operators`), made on first use."""
        if self._curvature is None:
            from pipeline.geometry.curvature import vertex_shape_operators

            mesh = self.scene.mesh
            shape = vertex_shape_operators(mesh.positions, mesh.normals, mesh.tangents, mesh.faces)
            self._curvature = self.ctx.buffer(np.ascontiguousarray(shape, np.float32).tobytes())
        return self._curvature

    def displaced_vertices(self) -> tuple[SurfaceMesh, np.ndarray, np.ndarray | None]:
        """The displaced reference's mesh and its per-vertex (depth, direction xyz), welded across
        shared edges and UV seams (:mod:`viewer.displacement`).

        Returns
        -------
        mesh : SurfaceMesh
        attributes : (n, 4) float32
        weld : (n,) int64 or None
            Weld id per vertex (None on the plane's grid, whose vertices are already shared).
        """
        from viewer.displacement import displaced_reference

        return displaced_reference(self.scene, self.displaced_grid, self.displaced_triangles, self.weld_seams)

    def vertex_count(self, technique: str | Technique) -> int:
        """Vertices the technique draws (for the displaced reference's cost)."""
        return self._mesh_buffers(self.mesh_for(technique))[2]

    def flat_albedo(self) -> moderngl.Texture:
        """1 x 1 albedo of the default grey: the high-poly has no UVs of the maps."""
        if "flat_albedo" not in self.textures:
            from viewer.maps import DEFAULT_ALBEDO, srgb_to_linear

            pixels = np.full((1, 1, 3), srgb_to_linear(DEFAULT_ALBEDO), np.float32)
            self.textures["flat_albedo"] = upload_texture(self.ctx, pixels, False, "f2")
        return self.textures["flat_albedo"]

    def cone_texture(self) -> moderngl.Texture:
        """The cone map texture (made, and if need be baked, on first use)."""
        if "u_cone_map" not in self.textures:
            from viewer.conemap import cone_texture_pixels

            pixels = cone_texture_pixels(self.scene.maps, tile=self.scene.repeat)
            self.textures["u_cone_map"] = upload_texture(self.ctx, pixels, self.scene.repeat, "f4", mipmaps=False)
        return self.textures["u_cone_map"]

    def _mesh_buffers(self, which):
        if which not in self._buffers:
            if which == "displaced":
                from viewer.displacement import displaced_vertex_data

                mesh, attributes, _ = self.displaced_vertices()
                data = displaced_vertex_data(mesh, attributes)
            elif which == "high":
                from pipeline.errors import UserError

                if self.high is None:
                    raise UserError("the technique 'high' needs the high-poly mesh: pass --high HIGH")
                mesh = self.high
                data = mesh.interleaved()
            else:
                mesh = self.scene.mesh
                data = mesh.interleaved()
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(np.ascontiguousarray(mesh.faces, dtype=np.uint32).tobytes())
            self._buffers[which] = (vbo, ibo, len(mesh.positions))
        return self._buffers[which]

    def _vao(self, technique, depth_offset=False):
        t, pdo = self._variant(technique, depth_offset)
        key = (t.name, pdo)
        if key not in self._vaos:
            which = self.mesh_for(t)
            vbo, ibo, _ = self._mesh_buffers(which)
            layout = (
                (DISPLACED_FORMAT, *DISPLACED_ATTRIBUTES)
                if which == "displaced"
                else (VERTEX_FORMAT, *VERTEX_ATTRIBUTES)
            )
            content = [(vbo, *layout)]
            if which == "base" and t.parallax:
                content.append((self.curvature_buffer(), "3f", "in_curvature"))
            self._vaos[key] = self.ctx.vertex_array(
                self.program(t, pdo), content, index_buffer=ibo, index_element_size=4, skip_errors=True
            )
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
            vao = self.ctx.vertex_array(
                program,
                [(vbo, "3f 3f", "in_position", "in_normal")],
                index_buffer=ibo,
                index_element_size=4,
                skip_errors=True,
            )
            self._probe = (kind, height_scale, program, vbo, ibo, vao)
        return self._probe[2], self._probe[5]

    def _shadow_uniforms(
        self, settings: RenderSettings, height_scale: float, reference_depth: float = 0.0
    ) -> dict[str, Any]:
        """Render (or reuse) the reference's shadow map; returns its uniforms."""
        frustum = light_frustum(self.scene, settings, height_scale)
        view_proj = frustum[0]
        key = (tuple(np.round(view_proj.ravel(), 9)), float(height_scale), float(reference_depth))
        if self._shadow is None:
            vbo, ibo, _ = self._mesh_buffers("displaced")
            self._shadow = ShadowMap(self.ctx, vbo, ibo)
        if self._shadow.key != key:
            self._set_uniforms(
                self._shadow.program,
                {
                    "u_view_proj": view_proj,
                    "u_displace_scale": self.scene.displace_scale(height_scale),
                    "u_reference_depth": reference_depth,
                },
            )
            self._shadow.render(key)
        return light_uniforms(self.scene, frustum, height_scale)

    def release(self) -> None:
        """Free every GL object this renderer made."""
        for obj in (*self._vaos.values(), *self._programs.values(), *self.textures.values()):
            obj.release()
        if self._shadow is not None:
            self._shadow.release()
        for obj in (
            *(b for v, i, _ in self._buffers.values() for b in (v, i)),
            *((self._curvature,) if self._curvature is not None else ()),
            *(self._probe[2:] if self._probe else ()),
        ):
            obj.release()
        self._vaos, self._programs, self._buffers, self.textures, self._probe = {}, {}, {}, {}, None
        self._shadow = None
        self._curvature = None

    # --- drawing ----------------------------------------------------------------------------------
    def uniforms(
        self, technique: str | Technique, camera: OrbitCamera, aspect: float, settings: RenderSettings
    ) -> dict[str, Any]:
        """Uniform name -> value for one draw (matrices as (4, 4) arrays)."""
        t = lookup_technique(technique)
        scene = self.scene
        scale = scene.height_scale if settings.height_scale is None else settings.height_scale
        discard = scene.discard_outside if settings.discard_outside is None else settings.discard_outside
        reference = scene.reference_depth if settings.reference_depth is None else settings.reference_depth
        return {
            "u_view_proj": camera.view_projection(aspect),
            "u_eye": tuple(camera.eye),
            "u_light": tuple(scene.light_position(settings)),
            "u_light_color": (1.0, 1.0, 1.0),
            **settings.uniforms(),  # every field whose metadata names a uniform (viewer/settings.py)
            "u_height_scale": scale,
            "u_reference_depth": float(reference),
            "u_chart_clamp": self.chart_clamp and bool(settings.chart_clamp),
            "u_displace_scale": scene.displace_scale(scale),
            "u_discard_outside": bool(discard),
            "u_normal_mapping": bool(settings.normal_mapping and t.normal_mapping),
            "u_green_sign": scene.maps.green_sign,
            "u_debug_view": settings.debug_index,
            "u_heat_max": float(
                max(settings.max_layers, settings.cone_steps)
                + settings.refine_steps
                + 2
                + (settings.shadow_samples if settings.shadows else 0)
            ),
            "u_probe_color": PROBE_COLOR,
        }

    @staticmethod
    def _set_uniforms(program: moderngl.Program, values: dict[str, Any]) -> None:
        for name, value in values.items():
            if name not in program:
                continue  # compiled out for this technique
            if isinstance(value, np.ndarray) and value.shape == (4, 4):  # GL is column-major
                program[name].write(np.ascontiguousarray(value.T, dtype=np.float32).tobytes())
            else:
                program[name].value = value

    def draw(
        self, technique: str | Technique, camera: OrbitCamera, aspect: float, settings: RenderSettings | None = None
    ) -> None:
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
                values.update(self._shadow_uniforms(settings, values["u_height_scale"], values["u_reference_depth"]))
                self._shadow.use()
            for name, unit in SHADOW_UNITS.items():
                # always on their own units: a sampler2DShadow left on unit 0 beside the sampler2D
                # albedo would make the draw invalid
                program[name].value = unit
        self._set_uniforms(program, values)
        for name, unit in TEXTURE_UNITS.items():
            self.textures[name].use(location=unit)
            if name in program:
                program[name].value = unit
        if lookup_technique(technique).high:
            self.flat_albedo().use(location=TEXTURE_UNITS["u_albedo_map"])
        if "u_chart_map" in program:
            self.chart_texture().use(location=CHART_UNIT)
            program["u_chart_map"].value = CHART_UNIT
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
