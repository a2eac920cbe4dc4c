"""What the viewer draws: a mesh with its material maps and parallax scale.

Sources:

- a texture set on the lecture's plane (:func:`plane_scene`): x, y in [-0.5, 0.5], one object
  unit = one UV unit, so the displaced reference moves vertices by exactly ``height_scale``;
- a baked asset folder (:func:`asset_scene`, docs/ASSET_FORMAT.md): the GLB's low-poly mesh, its
  ``normal.png`` and ``depth.png``, the manifest's ``parallax.height_scale_uv`` and green convention.
  Fallbacks (each a :class:`~viewer.maps.ViewerWarning`): a mesh without TANGENT gets MikkTSpace
  tangents from ``pipeline.tangents``; without NORMAL, area-weighted smooth normals;
- a bare glTF file (:func:`glb_scene`): its mesh, normal and base-colour textures, no depth.
"""

import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from pipeline.errors import UserError

from viewer.camera import OrbitCamera, spherical_direction
from viewer.geometry import SurfaceMesh, grid_mesh, plane_mesh, subdivide_mesh, with_uv_scale
from viewer.maps import (
    MaterialMaps,
    ViewerWarning,
    load_texture_set,
    read_albedo,
    read_grey,
    read_normal,
)

DEFAULT_PLANE_HEIGHT_SCALE = 0.05  # UV units: the lecture's 0.1 halved; Godot's bricks use 0.06
DISPLACED_GRID = 512               # quads per side of the displaced plane
DISPLACED_TRIANGLES = 1 << 20      # triangle budget of a subdivided asset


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

    def displaced_mesh(self, grid=DISPLACED_GRID, budget=DISPLACED_TRIANGLES):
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
        level = int(np.clip(round(math.sqrt(budget / max(len(self.mesh.faces), 1))), 1, 512))
        return subdivide_mesh(self.mesh, level)

    def displace_scale(self, height_scale=None):
        """Object units moved at depth 1 for a UV-unit ``height_scale`` (default the scene's)."""
        scale = self.height_scale if height_scale is None else height_scale
        return scale / self.uv_per_object_unit

    def camera(self, polar_deg=0.0, azimuth_deg=0.0, fov_deg=35.0, zoom=1.0, fit=False, aspect=1.0):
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

    def probe_mesh(self, kind="sphere", height_scale=None):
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

    def light_position(self, settings):
        """World position of the point light for ``settings`` (light_polar/azimuth/distance)."""
        centre, radius = self.mesh.bounds
        # light azimuth 0 = towards +v: the camera convention's azimuth 180
        direction = spherical_direction(settings.light_polar_deg, settings.light_azimuth_deg + 180.0)
        scale = 0.7071 if self.is_plane else radius
        return centre + direction * settings.light_distance * scale


def plane_scene(maps, height_scale=None, name="texture set", tiles=1):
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
    return Scene(name, with_uv_scale(plane_mesh(), tiles), maps, scale, float(tiles), is_plane=True,
                 discard_outside=tiles == 1, repeat=True, tiles=tiles)


def smooth_normals(positions, faces):
    """Area-weighted vertex normals, (n, 3) float32 unit (a zero sum gives +Z)."""
    p = positions.astype(np.float64)
    face_n = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
    out = np.zeros_like(p)
    for k in range(3):
        np.add.at(out, faces[:, k], face_n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(length > 1e-20, out / np.maximum(length, 1e-30), [0.0, 0.0, 1.0])
    return out.astype(np.float32)


def mesh_from_primitives(primitives, path):
    """Merge glTF primitives into one :class:`SurfaceMesh`, filling missing normals / tangents.

    Parameters
    ----------
    primitives : list of pipeline.gltf.Primitive
    path : str
        For messages.
    """
    if not primitives:
        raise UserError("the glTF file has no triangle primitives", path)
    parts, offset = [], 0
    for prim in primitives:
        if prim.uvs is None:
            raise UserError(f"primitive {prim.name!r} has no TEXCOORD_0: the maps cannot be applied", path)
        faces = np.asarray(prim.faces, dtype=np.int64)
        normals = prim.normals
        if normals is None:
            warnings.warn(f"{path}: primitive {prim.name!r} has no NORMAL; using area-weighted smooth "
                          "normals (the bake used its own: shading may differ)", ViewerWarning, stacklevel=3)
            normals = smooth_normals(prim.positions, faces)
        positions, uvs, tangents = prim.positions, prim.uvs, prim.tangents
        if tangents is None:
            from pipeline.geometry.tangents import generate_tangents

            warnings.warn(f"{path}: primitive {prim.name!r} has no TANGENT; generating MikkTSpace "
                          "tangents (pipeline.tangents)", ViewerWarning, stacklevel=3)
            tm = generate_tangents(positions, normals, uvs, faces)
            positions, normals, uvs, tangents, faces = tm.positions, tm.normals, tm.uvs, tm.tangents, tm.faces
        unit_n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        parts.append((positions, unit_n, uvs, tangents, faces + offset))
        offset += len(positions)
    stack = [np.concatenate([p[i] for p in parts]) for i in range(5)]
    return SurfaceMesh(stack[0].astype(np.float32), stack[1].astype(np.float32), stack[2].astype(np.float32),
                       stack[3].astype(np.float32), stack[4].astype(np.uint32))


def asset_scene(folder, albedo=None, height_scale=None):
    """A baked asset folder (docs/ASSET_FORMAT.md).

    Parameters
    ----------
    folder : str or os.PathLike
        The folder holding ``asset.json`` (or that file).
    albedo : str or MapSpec, optional
        Colour texture for the asset's UVs (default: the GLB's baseColorTexture, else grey).
    height_scale : float, optional
        Override of ``parallax.height_scale_uv``.
    """
    from pipeline.asset.gltf import read_glb
    from pipeline.asset.manifest import asset_file, load_manifest

    manifest = load_manifest(folder)
    mesh_path = asset_file(manifest, "mesh") if "mesh" in manifest.get("files", {}) else \
        os.path.join(manifest["_dir"], manifest.get("mesh", ""))
    if not os.path.isfile(mesh_path):
        raise UserError("mesh file listed in asset.json is missing", mesh_path)
    primitives = read_glb(mesh_path)
    mesh = mesh_from_primitives(primitives, mesh_path)

    normal_y = manifest.get("conventions", {}).get("normal_y", "gl")
    normal = read_normal(asset_file(manifest, "normal"))
    depth, _ = read_grey(asset_file(manifest, "depth"), "depth")
    if depth.shape != normal.shape[:2]:
        from viewer.maps import resample

        warnings.warn(f"{folder}: depth {depth.shape[1]}x{depth.shape[0]} and normal "
                      f"{normal.shape[1]}x{normal.shape[0]} differ; depth resampled", ViewerWarning, stacklevel=2)
        depth = resample(depth, normal.shape[:2])
    sources = {"normal": asset_file(manifest, "normal"), "depth": asset_file(manifest, "depth")}
    if albedo is not None:
        albedo_px, sources["albedo"] = read_albedo(albedo), str(albedo)
    else:
        base = next((p.textures.get("baseColorTexture") for p in primitives if p.textures.get("baseColorTexture")), None)
        albedo_px, sources["albedo"] = _decode_embedded(base), "glb baseColorTexture" if base else "constant"
    cone = None
    if "cone" in manifest.get("files", {}):
        from pipeline.geometry.cone import read_cone_png

        cone_path = asset_file(manifest, "cone")
        if not os.path.isfile(cone_path):
            raise UserError("cone map listed in asset.json is missing", cone_path)
        cone = read_cone_png(cone_path).astype(np.float32)
        sources["cone"] = cone_path
        if cone.shape != depth.shape:  # the depth was resampled above, or the files disagree
            warnings.warn(f"{cone_path}: cone map {cone.shape[1]}x{cone.shape[0]} and depth "
                          f"{depth.shape[1]}x{depth.shape[0]} differ; the cone map is baked again from "
                          "the depth", ViewerWarning, stacklevel=2)
            cone, sources["cone"] = None, "baked (viewer.conemap)"
    maps = MaterialMaps(albedo_px, normal, np.clip(depth, 0.0, 1.0), normal_y, sources, cone)

    parallax = manifest.get("parallax", {})
    scale = parallax.get("height_scale_uv") if height_scale is None else height_scale
    if scale is None:
        raise UserError("asset.json has no parallax.height_scale_uv; pass --height-scale", folder)
    uv_per_unit = parallax.get("uv_per_object_unit") or mesh.uv_per_object_unit()
    return Scene(manifest.get("name", os.path.basename(manifest["_dir"])), mesh, maps, float(scale),
                 float(uv_per_unit), is_plane=False, discard_outside=False, repeat=False)


def _decode_embedded(data, reader=None):
    """Embedded image bytes -> array through ``reader`` (default: albedo, sRGB-decoded); None when
    there are no bytes and no reader default applies."""
    import tempfile

    from viewer.maps import DEFAULT_ALBEDO, srgb_to_linear

    reader = reader or read_albedo
    if data is None:
        return np.full((1, 1, 3), srgb_to_linear(DEFAULT_ALBEDO), np.float32) if reader is read_albedo else None
    suffix = ".png" if data[:4] == b"\x89PNG" else ".jpg"
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "embedded" + suffix)
        with open(path, "wb") as f:
            f.write(data)
        return reader(path)


def glb_scene(path, albedo=None, height_scale=None):
    """A glTF file on its own: its mesh, ``normalTexture`` and ``baseColorTexture``.

    A GLB beside an ``asset.json`` is read as that asset (with its depth map). A bare GLB has no
    depth map the viewer can read, so every parallax technique shows plain normal mapping (a
    :class:`ViewerWarning` says so); green is taken as 'gl', as glTF defines it.
    """
    from pipeline.asset.gltf import read_glb
    from pipeline.asset.manifest import MANIFEST_NAME

    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isfile(os.path.join(folder, MANIFEST_NAME)):
        return asset_scene(folder, albedo=albedo, height_scale=height_scale)
    primitives = read_glb(path)
    mesh = mesh_from_primitives(primitives, path)
    normal_bytes = next((p.textures["normalTexture"] for p in primitives if "normalTexture" in p.textures), None)
    base_bytes = next((p.textures["baseColorTexture"] for p in primitives if "baseColorTexture" in p.textures), None)
    normal = _decode_embedded(normal_bytes, read_normal)
    sources = {"normal": "glb normalTexture" if normal is not None else "constant", "depth": "constant"}
    if normal is None:
        normal = np.array([[[0.5, 0.5, 1.0]]], np.float32)
    if albedo is not None:
        albedo_px, sources["albedo"] = read_albedo(albedo), str(albedo)
    else:
        albedo_px, sources["albedo"] = _decode_embedded(base_bytes), "glb baseColorTexture" if base_bytes else "constant"
    warnings.warn(f"{path}: a bare glTF file has no depth map for the viewer (bake an asset folder for "
                  "parallax); parallax techniques show normal mapping", ViewerWarning, stacklevel=3)
    maps = MaterialMaps(albedo_px, normal, np.zeros((1, 1), np.float32), "gl", sources)
    return Scene(os.path.splitext(os.path.basename(path))[0], mesh, maps,
                 0.0 if height_scale is None else float(height_scale), mesh.uv_per_object_unit())


def load_scene(source=None, albedo=None, normal=None, depth=None, height=None, normal_y=None,
               height_scale=None, tiles=1):
    """Resolve what the command line names into a :class:`Scene`.

    Parameters
    ----------
    source : str, optional
        An asset folder (or its asset.json), or a .glb/.gltf file (:func:`glb_scene`).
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
            raise UserError("--normal / --depth / --height describe a texture set on the plane; "
                            "an asset folder brings its own maps (only --albedo applies)", source)
        if os.path.isfile(source) and os.path.splitext(source)[1].lower() in (".glb", ".gltf"):
            scene = glb_scene(source, albedo=albedo, height_scale=height_scale)
        else:
            scene = asset_scene(source, albedo=albedo, height_scale=height_scale)
        if normal_y:
            scene = _with_normal_y(scene, normal_y)
        return scene
    maps = load_texture_set(albedo=albedo, normal=normal, depth=depth, height=height, normal_y=normal_y or "gl")
    name = os.path.basename(str(next(v for v in (albedo, normal, depth, height) if v is not None))).split(":")[0]
    return plane_scene(maps, height_scale, name=name, tiles=tiles)


def _with_normal_y(scene, normal_y):
    import dataclasses

    from pipeline.conventions import NORMAL_Y

    if normal_y not in NORMAL_Y:
        raise UserError(f"--normal-y must be one of {', '.join(NORMAL_Y)}, not {normal_y!r}")
    return dataclasses.replace(scene, maps=dataclasses.replace(scene.maps, normal_y=normal_y))
