"""The sources of a :class:`~viewer.scene.Scene` besides a texture set on the plane: a baked asset
folder (:mod:`viewer.loaders.asset`) and a bare glTF file (:mod:`viewer.loaders.glb`), both built
from glTF primitives and embedded textures (:mod:`viewer.loaders.primitives`).
"""
