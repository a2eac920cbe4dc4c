"""Blender: a script that imports the GLB and drives a displacement from the depth map.

Blender's glTF importer connects ``normalTexture`` but keeps ``extras.parallax`` only as a custom
property, so the depth map is invisible. The script (``blender --python <name>_blender.py``, or
``apply(...)`` from ``bpy``) imports the GLB, loads ``<name>_depth.png`` (16-bit, Non-Color),
turns it into height (``1 - depth``) and feeds a Displacement node into the material output,
``displacement_method = 'BOTH'`` (true displacement where the mesh is subdivided, bump elsewhere),
with a Simple subdivision modifier so a Cycles render shows the relief as geometry.

Displacement node: ``offset = (height - midlevel) * scale`` along the normal. With height =
1 - depth, ``scale = h_max - h_min`` (object units) and ``midlevel = 1 - depth_of_zero_height``,
the offset is the baked height itself: 0 on the low-poly surface.
"""

import os

from pipeline.export.source import AssetSource

ENGINE = "blender"

SCRIPT = '''"""Blender script written by parallax export: {name} with its baked relief as displacement.

    blender --python "{script}"                 # interactive
    blender -b --python "{script}" -- out.png   # background: also renders with Cycles
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
GLB_FILE = {glb!r}
DEPTH_FILE = {depth!r}
DISPLACEMENT_SCALE = {scale!r}     # h_max - h_min, object units
DISPLACEMENT_MIDLEVEL = {midlevel!r}  # 1 - depth_of_zero_height: the low-poly surface
SUBDIVISION_LEVELS = {levels!r}


def add_displacement(material, depth_path):
    """Depth image -> (1 - depth) -> Displacement -> material output; returns the Displacement node."""
    import bpy

    material.use_nodes = True
    tree = material.node_tree
    output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
    image = tree.nodes.new("ShaderNodeTexImage")
    image.name = image.label = "parallax depth"
    image.image = bpy.data.images.load(depth_path, check_existing=True)
    image.image.colorspace_settings.name = "Non-Color"
    image.interpolation = "Cubic"
    invert = tree.nodes.new("ShaderNodeMath")
    invert.name = invert.label = "parallax height = 1 - depth"
    invert.operation = "SUBTRACT"
    invert.inputs[0].default_value = 1.0
    tree.links.new(image.outputs["Color"], invert.inputs[1])
    disp = tree.nodes.new("ShaderNodeDisplacement")
    disp.name = disp.label = "parallax displacement"
    disp.space = "OBJECT"
    disp.inputs["Midlevel"].default_value = DISPLACEMENT_MIDLEVEL
    disp.inputs["Scale"].default_value = DISPLACEMENT_SCALE
    tree.links.new(invert.outputs["Value"], disp.inputs["Height"])
    tree.links.new(disp.outputs["Displacement"], output.inputs["Displacement"])
    if hasattr(material, "displacement_method"):   # Blender 4.1+
        material.displacement_method = "BOTH"
    else:
        material.cycles.displacement_method = "BOTH"
    return disp


def apply(glb_path=None, depth_path=None):
    """Import the GLB and add the displacement to every material it brings; returns those materials."""
    import bpy

    glb_path = glb_path or os.path.join(HERE, GLB_FILE)
    depth_path = depth_path or os.path.join(HERE, DEPTH_FILE)
    before = set(bpy.data.materials)
    bpy.ops.import_scene.gltf(filepath=glb_path)
    materials = [m for m in bpy.data.materials if m not in before]
    for material in materials:
        add_displacement(material, depth_path)
    for obj in bpy.context.selected_objects:
        if obj.type == "MESH":
            mod = obj.modifiers.new("parallax subdivision", "SUBSURF")
            mod.subdivision_type = "SIMPLE"
            mod.levels = mod.render_levels = SUBDIVISION_LEVELS
    return materials


def render(path, size=512):
    """A Cycles still of the imported asset (camera above it, a sun at 45 degrees)."""
    import bpy

    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 16
    scene.render.resolution_x = scene.render.resolution_y = size
    objects = [o for o in bpy.context.selected_objects if o.type == "MESH"]
    if not scene.camera:
        bpy.ops.object.camera_add(location=(0.0, -2.5, 3.0), rotation=(0.7, 0.0, 0.0))
        scene.camera = bpy.context.object
    bpy.ops.object.light_add(type="SUN", rotation=(0.6, 0.2, 0.5))
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return objects


if __name__ == "__main__":
    apply()
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    if argv:
        render(argv[0])
'''


def write(asset: AssetSource, out: str, *, subdivision_levels: int = 6) -> dict:
    """Write the Blender files into ``out``; returns ``files`` and ``settings``."""
    name = asset.name
    depth, glb, script = f"{name}_depth.png", f"{name}.glb", f"{name}_blender.py"
    asset.copy("depth", os.path.join(out, depth))
    asset.copy("mesh", os.path.join(out, glb))
    settings = {
        "Scale": asset.height_range,
        "Midlevel": 1.0 - asset.depth_of_zero_height,
        "displacement_method": "BOTH",
        "subdivision_levels": int(subdivision_levels),
    }
    with open(os.path.join(out, script), "w", encoding="utf-8") as f:
        f.write(
            SCRIPT.format(
                name=name,
                script=script,
                glb=glb,
                depth=depth,
                scale=settings["Scale"],
                midlevel=settings["Midlevel"],
                levels=int(subdivision_levels),
            )
        )
    return {"files": {depth: "png16", glb: "glb", script: "python"}, "settings": settings}
