"""``parallax check`` and ``parallax diff``: checks by family (files, maps, green, structure, mesh,
validator), the runner, the report writers and thresholds (docs/CHECKS.md).
"""

from pipeline.check.runner import check_asset

__all__ = ["check_asset"]
