"""The bake: high-poly -> low-poly height, depth and normal maps, packed into an asset folder.

``bake(cfg)`` with a :class:`BakeConfig` is the entry point (see ``pipeline.bake.bake``).
"""

from pipeline.bake.bake import bake
from pipeline.bake.config import BakeConfig

__all__ = ["BakeConfig", "bake"]
