"""Viewer test helpers: a hand-made asset folder, a key class with distinct key codes."""

from moderngl_window.context.base import BaseKeys

SCALE_UV = 0.08  # the hand-made asset's height scale, UV units


def make_asset(folder, size=1.0, tangents=True, normal_y="gl"):
    """A hand-made asset in the documented layout: a size x size plane (4 x 4 quads) with UVs
    0..1, the analytic bump maps as 16-bit PNGs, and its asset.json.

    Returns
    -------
    viewer.maps.MaterialMaps
        The bump set written (96², ``SCALE_UV``, ``normal_y``).
    """
    from pipeline.asset.gltf import write_glb
    from pipeline.asset.images import write_png
    from pipeline.asset.manifest import write_manifest
    from pipeline.conventions import SCHEMA, SCHEMA_VERSION, conventions
    from viewer.geometry import grid_mesh
    from viewer.procedural import bumps_texture_set

    folder.mkdir(parents=True, exist_ok=True)
    maps = bumps_texture_set(96, 3, SCALE_UV, normal_y)  # slopes are scale-free: z and x both scale by size
    mesh = grid_mesh(4)
    write_glb(
        folder / "plane.glb",
        mesh.positions * size,
        mesh.normals,
        mesh.uvs,
        mesh.tangents if tangents else None,
        mesh.faces,
    )
    write_png(folder / "normal.png", maps.normal, bits=16)
    write_png(folder / "depth.png", maps.depth, bits=16)
    manifest = {
        "schema": SCHEMA,
        "version": SCHEMA_VERSION,
        "name": "plane",
        "mesh": "plane.glb",
        "resolution": [96, 96],
        "padding": 0,
        "conventions": conventions(normal_y),
        "height": {"min": -SCALE_UV * size, "max": 0.0, "units": "object"},
        "parallax": {"height_scale_uv": SCALE_UV, "uv_per_object_unit": 1.0 / size, "depth_of_zero_height": 0.0},
        "files": {"mesh": {"path": "plane.glb"}, "normal": {"path": "normal.png"}, "depth": {"path": "depth.png"}},
    }
    write_manifest(str(folder), manifest)
    return maps


class FakeKeys(BaseKeys):
    """Distinct key codes, as a real toolkit's key class has (the headless one has none)."""


for _i, _name in enumerate([n for n in dir(BaseKeys) if n.isupper() and not n.startswith("ACTION")]):
    setattr(FakeKeys, _name, 1000 + _i)
