"""What the viewer draws: a mesh with its material maps and parallax scale.

Sources, resolved by :func:`load_scene`:

- a texture set on the lecture's plane (:func:`plane_scene`): x, y in [-0.5, 0.5], one object
  unit = one UV unit, so the displaced reference moves vertices by exactly ``height_scale``;
- a baked asset folder (:func:`viewer.loaders.asset.asset_scene`, docs/ASSET_FORMAT.md);
- a bare glTF file (:func:`viewer.loaders.glb.glb_scene`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pipeline.errors import UserError
from viewer.camera import OrbitCamera, spherical_direction
from viewer.geometry import SurfaceMesh, grid_mesh, plane_mesh, subdivide_mesh, with_uv_scale
from viewer.maps import MapSpec, MaterialMaps, load_texture_set

if TYPE_CHECKING:
    from viewer.settings import RenderSettings

DEFAULT_PLANE_HEIGHT_SCALE = 0.05  # UV units: the lecture's 0.1 halved; Godot's bricks use 0.06
DISPLACED_GRID = 512  # quads per side of the displaced plane
DISPLACED_TRIANGLES = 1 << 20  # triangle budget of a subdivided asset


@dataclass(frozen=True)
class Scene:
    """A surface to render.

    Attributes
    ----------
    name : str
    mesh : SurfaceMesh
    maps : MaterialMaps
    height_scale : float
        Depth range in UV units (default for the parallax techniques).
    uv_per_object_unit : float
        UV units per object unit (1 on the plane); displacement in object units is
        ``height_scale / uv_per_object_unit``.
    is_plane : bool
    discard_outside : bool
        Default for discarding fragments whose shifted uv leaves [0, 1].
    repeat : bool
        Texture wrap: repeat (tiling texture sets) or clamp to edge (atlases).
    tiles : int
        Plane only: the texture repeats ``tiles`` times per side (uv in [0, tiles]); then
        ``uv_per_object_unit = tiles``.
    reference_depth : float
        Normalised depth at which the mesh itself lies (height 0; the manifest's
        ``parallax.depth_of_zero_height``): 0 for a texture set, whose polygon is the relief's top.
    manifest : dict or None
        The asset's manifest (``_dir`` = its folder), None for other sources.
    """

    name: str
    mesh: SurfaceMesh
    maps: MaterialMaps
    height_scale: float
    uv_per_object_unit: float = 1.0
    is_plane: bool = False
    discard_outside: bool = False
    repeat: bool = False
    tiles: int = 1
    reference_depth: float = 0.0
    manifest: dict | None = None

    def displaced_level(self, budget: int = DISPLACED_TRIANGLES) -> int:
        """Subdivision level of an asset's displaced mesh: each triangle split into level^2."""
        return int(np.clip(round(math.sqrt(budget / max(len(self.mesh.faces), 1))), 1, 512))

    def displaced_mesh(self, grid: int = DISPLACED_GRID, budget: int = DISPLACED_TRIANGLES) -> SurfaceMesh:
        """The dense mesh of the ``displaced`` reference (undisplaced: the vertex shader moves it).

        Parameters
        ----------
        grid : int
            Quads per side for the plane.
        budget : int
            Approximate triangle count for an asset (each triangle split into level^2).
        """
        if self.is_plane:
            return with_uv_scale(grid_mesh(grid), self.tiles)
        return subdivide_mesh(self.mesh, self.displaced_level(budget))

    def displace_scale(self, height_scale: float | None = None) -> float:
        """Object units moved at depth 1 for a UV-unit ``height_scale`` (default the scene's)."""
        scale = self.height_scale if height_scale is None else height_scale
        return scale / self.uv_per_object_unit

    def camera(
        self,
        polar_deg: float = 0.0,
        azimuth_deg: float = 0.0,
        fov_deg: float = 35.0,
        zoom: float = 1.0,
        fit: bool = False,
        aspect: float = 1.0,
    ) -> OrbitCamera:
        """An orbit camera looking at the surface's centre.

        Parameters
        ----------
        polar_deg, azimuth_deg : float
            See :class:`~viewer.camera.OrbitCamera`.
        fov_deg : float
            Vertical field of view before fitting.
        zoom : float
            Divides the distance.
        fit : bool
            Narrow the field of view so the surface (the plane's corners, an asset's bounding-box
            corners) fills 90 % of the frame; the eye stays where it is, so the perspective is that
            of ``fov_deg``: grazing views then spend as many pixels on the surface as head-on ones.
        aspect : float
            Width / height, for ``fit``.
        """
        centre, radius = self.mesh.bounds
        half = math.radians(fov_deg) / 2.0
        distance = (0.6 / math.tan(half) if self.is_plane else 1.1 * radius / math.sin(half)) / zoom
        camera = OrbitCamera(tuple(float(c) for c in centre), distance, polar_deg, azimuth_deg, fov_deg)
        if fit:
            if self.is_plane:
                corners = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
            else:
                lo, hi = self.mesh.positions.min(axis=0), self.mesh.positions.max(axis=0)
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            clip = np.c_[corners, np.ones(len(corners))] @ camera.view_projection(aspect).T
            if np.all(clip[:, 3] > 0):  # every corner in front of the eye
                ndc = np.abs(clip[:, :2] / clip[:, 3:4]).max()
                fov = 2.0 * math.degrees(math.atan(math.tan(half) * ndc / 0.9))
                camera = OrbitCamera(camera.target, distance, polar_deg, azimuth_deg, fov)
        return camera

    def probe_mesh(
        self, kind: str = "sphere", height_scale: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The probe object pushed into the surface (``RenderSettings.probe``), for pixel depth offset.

        Plane: a sphere of radius 0.3 about the centre, its top half the depth range above the
        polygon, so it meets the relief over a ring ~0.13 .. 0.22 from the centre (for a depth range
        of 0.06): hidden where the relief rises above it, visible in the grooves. Asset: a sphere about
        the bounding-box centre, radius = the box's smallest half-extent less half the depth range
        (it pokes into the relief where the surface is nearest the centre, e.g. a cube's face centres).

        Returns
        -------
        positions (n, 3) float32, normals (n, 3) float32, faces (m, 3) uint32
        """
        from viewer.geometry import sphere_mesh

        if kind != "sphere":
            raise UserError(f"unknown probe {kind!r}: use sphere")
        depth_range = self.displace_scale(height_scale)
        if self.is_plane:
            radius = 0.3
            return sphere_mesh((0.0, 0.0, 0.5 * depth_range - radius), radius)
        lo, hi = self.mesh.positions.min(axis=0), self.mesh.positions.max(axis=0)
        radius = max(float((hi - lo).min()) / 2.0 - 0.5 * depth_range, 1e-3)
        return sphere_mesh((lo + hi) / 2.0, radius)

    def light_position(self, settings: RenderSettings) -> np.ndarray:
        """World position of the point light for ``settings`` (light_polar/azimuth/distance)."""
        centre, radius = self.mesh.bounds
        # light azimuth 0 = towards +v: the camera convention's azimuth 180
        direction = spherical_direction(settings.light_polar_deg, settings.light_azimuth_deg + 180.0)
        scale = 0.7071 if self.is_plane else radius
        return centre + direction * settings.light_distance * scale


def plane_scene(
    maps: MaterialMaps, height_scale: float | None = None, name: str = "texture set", tiles: int = 1
) -> Scene:
    """A texture set on the unit plane.

    Parameters
    ----------
    maps : MaterialMaps
    height_scale : float, optional
        UV units (default ``DEFAULT_PLANE_HEIGHT_SCALE``).
    tiles : int
        Repeats of the texture per side (1 = the lecture's plane). With more than one, the plane
        shows the texture smaller (higher mip levels: the LOD fade's case), one object unit is
        ``tiles`` UV units, and discarding uvs outside [0, 1] is off by default.
    """
    scale = DEFAULT_PLANE_HEIGHT_SCALE if height_scale is None else float(height_scale)
    tiles = int(tiles)
    if not (1 <= tiles <= 1024):
        raise UserError(f"--tiles {tiles} is out of range: use 1 .. 1024")
    return Scene(
        name,
        with_uv_scale(plane_mesh(), tiles),
        maps,
        scale,
        float(tiles),
        is_plane=True,
        discard_outside=tiles == 1,
        repeat=True,
        tiles=tiles,
    )


def asset_scene(
    folder: str | os.PathLike, albedo: str | MapSpec | None = None, height_scale: float | None = None
) -> Scene:
    """A baked asset folder: :func:`viewer.loaders.asset.asset_scene` (named here too, for callers
    that hold only this module)."""
    from viewer.loaders.asset import asset_scene as load_asset

    return load_asset(folder, albedo=albedo, height_scale=height_scale)


def load_scene(
    source: str | None = None,
    albedo: str | MapSpec | None = None,
    normal: str | MapSpec | None = None,
    depth: str | MapSpec | None = None,
    height: str | MapSpec | None = None,
    normal_y: str | None = None,
    height_scale: float | None = None,
    tiles: int = 1,
) -> Scene:
    """Resolve what the command line names into a :class:`Scene`.

    Parameters
    ----------
    source : str, optional
        An asset folder (or its asset.json), or a .glb/.gltf file (:func:`viewer.loaders.glb.glb_scene`).
        None: the texture-set flags on the plane.
    albedo, normal, depth, height : str, optional
        Texture-set maps (``FILE`` or ``FILE:channel``); with an asset only ``albedo`` applies.
    normal_y : {'gl', 'dx'}, optional
        Texture set green convention (default 'gl'); for an asset it overrides the manifest.
    height_scale : float, optional
        UV units.
    tiles : int
        Texture repeats per side of the plane (texture sets only).
    """
    if source is not None:
        if tiles != 1:
            raise UserError("--tiles applies to a texture set on the plane, not to an asset", source)
        if not os.path.exists(source):
            raise UserError("no such asset folder or file", source)
        if normal or depth or height:
            raise UserError(
                "--normal / --depth / --height describe a texture set on the plane; "
                "an asset folder brings its own maps (only --albedo applies)",
                source,
            )
        if os.path.isfile(source) and os.path.splitext(source)[1].lower() in (".glb", ".gltf"):
            from viewer.loaders.glb import glb_scene

            scene = glb_scene(source, albedo=albedo, height_scale=height_scale)
        else:
            from viewer.loaders.asset import asset_scene as load_asset

            scene = load_asset(source, albedo=albedo, height_scale=height_scale)
        if normal_y:
            scene = _with_normal_y(scene, normal_y)
        return scene
    maps = load_texture_set(albedo=albedo, normal=normal, depth=depth, height=height, normal_y=normal_y or "gl")
    name = os.path.basename(str(next(v for v in (albedo, normal, depth, height) if v is not None))).split(":")[0]
    return plane_scene(maps, height_scale, name=name, tiles=tiles)


def _with_normal_y(scene: Scene, normal_y: str) -> Scene:
    import dataclasses

    from pipeline.conventions import NORMAL_Y

    if normal_y not in NORMAL_Y:
        raise UserError(f"--normal-y must be one of {', '.join(NORMAL_Y)}, not {normal_y!r}")
    return dataclasses.replace(scene, maps=dataclasses.replace(scene.maps, normal_y=normal_y))
