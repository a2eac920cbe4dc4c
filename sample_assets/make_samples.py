"""Regenerate the sample assets deterministically: `python sample_assets/make_samples.py`.

Writes brick_wall_high.ply (320k faces, analytic relief from pipeline.samples.brick_wall_height)
and plane_low.obj (the lecture's 6-vertex plane). `parallax demo` calls the same code.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pipeline.bake.samples import ensure_sample_assets  # noqa: E402

if __name__ == "__main__":
    folder = os.path.dirname(os.path.abspath(__file__))
    for name in ("brick_wall_high.ply",):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            os.remove(path)
    for path in ensure_sample_assets(folder):
        print(path)
