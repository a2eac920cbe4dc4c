"""Unreal Engine 5: a DirectX normal map, a height map and an editor Python script.

Unreal's tangent-space normal maps are DirectX-convention (green = -Y), so green is flipped here.
The engine's ``ParallaxOcclusionMapping`` material function
(``/Engine/Functions/Engine_MaterialFunctions01/Texturing/ParallaxOcclusionMapping``) marches a
height map (white = high) with ``Height Ratio`` = the depth range in UV units along the
tangent-space view ray (it divides by the view z as we do: ``Height Ratio = height_scale_uv``) and
``Reference Plane`` = the height-map value that lies on the polygon: ``1 - depth_of_zero_height``
places the relief around the low-poly surface where the bake found it (``1`` = everything below
the polygon, as our own viewer draws it; docs/ENGINES.md).

The script runs inside the editor (``py <name>_unreal.py`` in the Output Log, or
``UnrealEditor-Cmd <project> -run=pythonscript -script=...``): it imports the GLB and the two
textures into ``/Game/Parallax/<name>``, builds a parent material around the POM function with
scalar and texture parameters, and a material instance (``MaterialInstanceConstantFactoryNew``)
that sets them. It cannot run outside Unreal; its values are module constants, checked by tests.
"""

import os

import numpy as np

from pipeline.export.source import AssetSource, write_png_u16

ENGINE = "unreal"
POM_FUNCTION = (
    "/Engine/Functions/Engine_MaterialFunctions01/Texturing/ParallaxOcclusionMapping.ParallaxOcclusionMapping"
)

SCRIPT = '''"""Unreal Editor script written by parallax export: import {name} and build its POM material.

Run in the editor's Python console: py "{script}" (Edit > Plugins > Python Editor Script Plugin).
"""

import os

NAME = {name!r}
DESTINATION = "/Game/Parallax/" + NAME
MESH_FILE = {mesh!r}
NORMAL_FILE = {normal!r}
HEIGHT_FILE = {height!r}
HEIGHT_RATIO = {height_ratio!r}        # UV units: parallax.height_scale_uv
REFERENCE_PLANE = {reference_plane!r}  # height-map value on the polygon: 1 - depth_of_zero_height
MIN_STEPS = {min_steps!r}
MAX_STEPS = {max_steps!r}
POM_FUNCTION = {pom!r}
HERE = os.path.dirname(os.path.abspath(__file__))


def import_files(unreal):
    tasks = []
    for file in (MESH_FILE, NORMAL_FILE, HEIGHT_FILE):
        task = unreal.AssetImportTask()
        task.set_editor_property("filename", os.path.join(HERE, file))
        task.set_editor_property("destination_path", DESTINATION)
        task.set_editor_property("automated", True)
        task.set_editor_property("replace_existing", True)
        task.set_editor_property("save", True)
        tasks.append(task)
    unreal.AssetToolsHelpers.get_asset_tools().import_asset_tasks(tasks)
    load = unreal.EditorAssetLibrary.load_asset
    normal = load(DESTINATION + "/" + os.path.splitext(NORMAL_FILE)[0])
    height = load(DESTINATION + "/" + os.path.splitext(HEIGHT_FILE)[0])
    # the normal map is DirectX-convention already (green flipped by the export): no flip here
    normal.set_editor_property("compression_settings", unreal.TextureCompressionSettings.TC_NORMALMAP)
    normal.set_editor_property("flip_green_channel", False)
    normal.set_editor_property("srgb", False)
    height.set_editor_property("compression_settings", unreal.TextureCompressionSettings.TC_GRAYSCALE)
    height.set_editor_property("srgb", False)
    return normal, height


def build_material(unreal, normal, height):
    tools = unreal.AssetToolsHelpers.get_asset_tools()
    mel = unreal.MaterialEditingLibrary
    material = tools.create_asset("M_" + NAME + "_POM", DESTINATION, unreal.Material, unreal.MaterialFactoryNew())
    pom = mel.create_material_expression(material, unreal.MaterialExpressionMaterialFunctionCall, -600, 0)
    pom.set_editor_property("material_function", unreal.load_asset(POM_FUNCTION))
    height_param = mel.create_material_expression(
        material, unreal.MaterialExpressionTextureObjectParameter, -1000, -200)
    height_param.set_editor_property("parameter_name", "Height")
    height_param.set_editor_property("texture", height)
    scalars = {{}}
    for i, (param, value) in enumerate((("HeightRatio", HEIGHT_RATIO), ("ReferencePlane", REFERENCE_PLANE),
                                        ("MinSteps", float(MIN_STEPS)), ("MaxSteps", float(MAX_STEPS)))):
        node = mel.create_material_expression(material, unreal.MaterialExpressionScalarParameter, -1000, 100 * i)
        node.set_editor_property("parameter_name", param)
        node.set_editor_property("default_value", value)
        scalars[param] = node
    channel = mel.create_material_expression(material, unreal.MaterialExpressionConstant4Vector, -1000, 500)
    channel.set_editor_property("constant", unreal.LinearColor(1.0, 0.0, 0.0, 0.0))
    mel.connect_material_expressions(height_param, "", pom, "Heightmap Texture")
    mel.connect_material_expressions(scalars["HeightRatio"], "", pom, "Height Ratio")
    mel.connect_material_expressions(scalars["ReferencePlane"], "", pom, "Reference Plane")
    mel.connect_material_expressions(scalars["MinSteps"], "", pom, "Min Steps")
    mel.connect_material_expressions(scalars["MaxSteps"], "", pom, "Max Steps")
    mel.connect_material_expressions(channel, "", pom, "Heightmap Channel")
    normal_sample = mel.create_material_expression(material, unreal.MaterialExpressionTextureSampleParameter2D, -300, 0)
    normal_sample.set_editor_property("parameter_name", "Normal")
    normal_sample.set_editor_property("texture", normal)
    normal_sample.set_editor_property("sampler_type", unreal.MaterialSamplerType.SAMPLERTYPE_NORMAL)
    mel.connect_material_expressions(pom, "Parallax UVs", normal_sample, "UVs")
    mel.connect_material_property(normal_sample, "RGB", unreal.MaterialProperty.MP_NORMAL)
    mel.connect_material_property(pom, "Pixel Depth Offset", unreal.MaterialProperty.MP_PIXEL_DEPTH_OFFSET)
    mel.recompile_material(material)

    factory = unreal.MaterialInstanceConstantFactoryNew()
    factory.set_editor_property("initial_parent", material)
    instance = tools.create_asset("MI_" + NAME, DESTINATION, unreal.MaterialInstanceConstant, factory)
    mel.set_material_instance_scalar_parameter_value(instance, "HeightRatio", HEIGHT_RATIO)
    mel.set_material_instance_scalar_parameter_value(instance, "ReferencePlane", REFERENCE_PLANE)
    mel.set_material_instance_scalar_parameter_value(instance, "MinSteps", float(MIN_STEPS))
    mel.set_material_instance_scalar_parameter_value(instance, "MaxSteps", float(MAX_STEPS))
    mel.set_material_instance_texture_parameter_value(instance, "Height", height)
    mel.set_material_instance_texture_parameter_value(instance, "Normal", normal)
    unreal.EditorAssetLibrary.save_directory(DESTINATION)
    return instance


def main():
    import unreal

    normal, height = import_files(unreal)
    instance = build_material(unreal, normal, height)
    unreal.log("parallax: built " + instance.get_path_name())


if __name__ == "__main__":
    main()
'''


def height_ratio(height_scale_uv: float) -> float:
    """POM ``Height Ratio`` of our UV-unit depth range (the same formula)."""
    return float(height_scale_uv)


def reference_plane(depth_of_zero_height: float) -> float:
    """POM ``Reference Plane``: the height-map value (white = high) of the low-poly surface."""
    return float(1.0 - depth_of_zero_height)


def write(asset: AssetSource, out: str, *, min_layers: int = 8, max_layers: int = 32) -> dict:
    """Write the Unreal files into ``out``; returns ``files`` and ``settings``."""
    name = asset.name
    normal, height, glb, script = f"{name}_normal_dx.png", f"{name}_height.png", f"{name}.glb", f"{name}_unreal.py"
    write_png_u16(os.path.join(out, normal), asset.normal_dx_u16())
    write_png_u16(os.path.join(out, height), np.uint16(65535) - asset.depth_u16)
    asset.copy("mesh", os.path.join(out, glb))
    settings = {
        "HeightRatio": height_ratio(asset.height_scale_uv),
        "ReferencePlane": reference_plane(asset.depth_of_zero_height),
        "MinSteps": int(min_layers),
        "MaxSteps": int(max_layers),
    }
    text = SCRIPT.format(
        name=name,
        script=script,
        mesh=glb,
        normal=normal,
        height=height,
        height_ratio=settings["HeightRatio"],
        reference_plane=settings["ReferencePlane"],
        min_steps=settings["MinSteps"],
        max_steps=settings["MaxSteps"],
        pom=POM_FUNCTION,
    )
    with open(os.path.join(out, script), "w", encoding="utf-8") as f:
        f.write(text)
    return {"files": {normal: "png16", height: "png16", glb: "glb", script: "python"}, "settings": settings}
