"""The three.js page of ``parallax export --engine three`` in real headless Chromium, against our
own ``parallax render`` of the same view (SwiftShader WebGL 2 vs Mesa llvmpipe OpenGL)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest
from skimage.metrics import structural_similarity
from test_export import bake_brick

from parallax.cli import main
from pipeline.asset.images import read_image

CHROMIUM = next(
    (shutil.which(name) for name in ("chromium", "chromium-browser", "google-chrome") if shutil.which(name)), None
)
SIZE = 256


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium; tools/setup.sh does)")
    root = tmp_path_factory.mktemp("web")
    manifest = bake_brick(root)
    assert main(["export", manifest["_dir"], "--engine", "three", "--out", str(root / "three"), "--quiet"]) == 0
    return manifest, root / "three" / "brick.html"


def screenshot(html, query, out):
    """The page at ``?query`` as Chromium shows it after 10 s of virtual time (the page loads
    three.js from data: URLs, then draws once)."""
    run = subprocess.run(
        [
            CHROMIUM,
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--allow-file-access-from-files",
            f"--window-size={SIZE},{SIZE}",
            "--virtual-time-budget=10000",
            "--enable-logging=stderr",
            "--v=0",
            f"--screenshot={out}",
            f"file://{html}?{query}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0 and Path(out).is_file(), run.stderr[-2000:]
    errors = [
        line
        for line in run.stderr.splitlines()
        if "CONSOLE" in line and re.search(r"Shader Error|parallax page|INVALID_OPERATION", line)
    ]
    assert not errors, "\n".join(errors)
    return read_image(out)[:, :, :3]


@pytest.mark.parametrize("technique, angle, azimuth", [("pom", 60, 0), ("cone", 45, 30)])
def test_page_matches_parallax_render(gl_ctx, page, tmp_path, technique, angle, azimuth):
    from parallax.view_commands import render_image
    from viewer.scene import load_scene

    manifest, html = page
    shot = screenshot(html, f"technique={technique}&angle={angle}&azimuth={azimuth}&size={SIZE}", tmp_path / "page.png")
    ours = render_image(load_scene(manifest["_dir"]), technique, SIZE, float(angle), float(azimuth), ctx=gl_ctx)
    assert shot.shape == ours.color.shape
    ssim = structural_similarity(shot, ours.color, channel_axis=2, data_range=1.0)
    assert ssim >= 0.9, f"{technique} at {angle} deg: SSIM {ssim:.3f}"
    # the same pixels are covered: framing and camera agree, not just the look
    covered = (abs(shot - ours.color).max(axis=2) < 0.1) | ~ours.coverage
    assert covered.mean() > 0.97
