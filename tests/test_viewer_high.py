"""The high-poly as the reference, and the displaced reference on a real multi-chart bake.

Spot (tests/data/meshes/spot, Keenan Crane, CC0) baked at 256² onto its Catmull-Clark control mesh
(372 triangles, 102 xatlas charts, d0 = 0.57) and onto a 1000-face decimation of itself (d0 = 0.77).
"""

import hashlib
import json
import shutil

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from helpers.data import mesh_file
from helpers.viewer import make_asset
from parallax.cli import main
from pipeline.asset.images import read_image
from viewer.compare import compare, flat_albedo_scene
from viewer.displacement import boundary_edges, displaced_positions, weld_corners
from viewer.highpoly import load_high
from viewer.offscreen import render_offscreen
from viewer.renderer import Renderer
from viewer.scene import load_scene
from viewer.settings import RenderSettings

HIGH = "spot/spot_triangulated.obj"
CONTROL = "spot/spot_control_mesh.obj"


def bake(folder, *args):
    assert main(["bake", str(mesh_file(HIGH)), "--out", str(folder), "--resolution", "256", "--quiet", *args]) == 0
    return folder


@pytest.fixture(scope="module")
def spot_control(tmp_path_factory):
    """Spot baked onto its control mesh: a cage far from the surface, many small charts."""
    return bake(tmp_path_factory.mktemp("spot") / "control", "--low", str(mesh_file(CONTROL)))


@pytest.fixture(scope="module")
def spot_decimated(tmp_path_factory):
    """Spot baked onto a decimation of itself: a low-poly close to the high-poly."""
    return bake(tmp_path_factory.mktemp("spot") / "decimated", "--target-faces", "1000")


def sha256(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def covered_ssim(a, b):
    _, full = structural_similarity(a.color, b.color, channel_axis=2, data_range=1.0, full=True)
    return float(full.mean(axis=2)[a.coverage | b.coverage].mean())


# --- the high-poly: render, compare, the sha256 check -------------------------------------------
def test_render_draws_the_high_poly_with_the_low_polys_camera(gl_ctx, spot_control, tmp_path, capsys):
    out = tmp_path / "high.png"
    assert (
        main(
            [
                "render",
                str(spot_control),
                "--technique",
                "high",
                "--high",
                str(mesh_file(HIGH)),
                "--size",
                "96",
                "--angle",
                "60",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    image = read_image(out)[:, :, :3]
    covered = np.abs(image - image[0, 0]).max(axis=2) > 0.02
    assert 0.05 < covered.mean() < 0.6
    # the same frame as the low-poly's: the control cage encloses the surface, so the high-poly's
    # pixels lie inside the low-poly's (up to a rim of anti-aliasing-free rounding)
    low = tmp_path / "low.png"
    assert (
        main(["render", str(spot_control), "--technique", "normal", "--size", "96", "--angle", "60", "--out", str(low)])
        == 0
    )
    low_covered = np.abs(read_image(low)[:, :, :3] - image[0, 0]).max(axis=2) > 0.02
    assert (covered & ~low_covered).sum() < 0.02 * covered.sum()

    assert main(["render", str(spot_control), "--technique", "high", "--size", "96", "--out", str(out)]) == 2
    assert "--high" in capsys.readouterr().err


def test_a_different_high_poly_is_refused_naming_both(spot_control, tmp_path, capsys):
    wrong = mesh_file(CONTROL)
    code = main(
        [
            "render",
            str(spot_control),
            "--technique",
            "high",
            "--high",
            str(wrong),
            "--size",
            "64",
            "--out",
            str(tmp_path / "x.png"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "x.png").exists()
    recorded = json.loads((spot_control / "asset.json").read_text())["inputs"]["high"]
    assert sha256(wrong) in err and recorded["sha256"] in err and str(wrong) in err
    assert "spot_triangulated" in err  # the file the manifest records, named (never opened)
    code = main(
        [
            "compare",
            str(spot_control),
            "--high",
            str(wrong),
            "--out",
            str(tmp_path / "c"),
            "--angles",
            "30",
            "--size",
            "32",
            "--techniques",
            "normal",
            "--frames",
            "0",
        ]
    )
    assert code == 2 and not (tmp_path / "c").exists()


def test_compare_uses_the_high_poly_and_says_so(gl_ctx, spot_control, tmp_path, capsys):
    doc = compare(
        str(spot_control),
        tmp_path / "high",
        angles=(60.0,),
        size=64,
        techniques=("normal", "pom"),
        frames=0,
        ctx=gl_ctx,
        high=str(mesh_file(HIGH)),
        displaced_triangles=1 << 15,
    )
    assert doc["reference"] == "high"
    assert str(mesh_file(HIGH)) in doc["metrics"]["reference"] and "sha256 matches" in doc["metrics"]["reference"]
    rows = {r["technique"]: r for r in doc["results"]}
    assert set(rows) == {"normal", "pom", "high"} and rows["high"]["reference"] and rows["high"]["ssim"] == 1.0
    assert "reference: high" in capsys.readouterr().out
    assert json.loads((tmp_path / "high" / "compare.json").read_text())["reference"] == "high"

    # without --high and no stored reference: displaced, and it says so
    doc = compare(
        str(spot_control),
        tmp_path / "plain",
        angles=(60.0,),
        size=64,
        techniques=("normal",),
        frames=0,
        ctx=gl_ctx,
        displaced_triangles=1 << 15,
    )
    assert doc["reference"] == "displaced" and "no --high" in doc["metrics"]["reference"]
    assert "reference: displaced (no --high" in capsys.readouterr().out


def test_a_reference_mesh_stored_in_the_asset_is_used(gl_ctx, spot_control, tmp_path):
    asset = tmp_path / "asset"
    shutil.copytree(spot_control, asset)
    shutil.copy(mesh_file(HIGH), asset / "reference.obj")
    manifest = json.loads((asset / "asset.json").read_text())
    manifest["files"]["reference"] = {"path": "reference.obj", "sha256": sha256(asset / "reference.obj")}
    (asset / "asset.json").write_text(json.dumps(manifest))
    doc = compare(
        str(asset),
        tmp_path / "out",
        angles=(45.0,),
        size=48,
        techniques=("normal",),
        frames=0,
        ctx=gl_ctx,
        quiet=True,
        displaced_triangles=1 << 15,
    )
    assert doc["reference"] == "high" and "reference.obj" in doc["metrics"]["reference"]
    manifest["files"]["reference"]["sha256"] = "0" * 64
    (asset / "asset.json").write_text(json.dumps(manifest))
    from pipeline.errors import UserError

    with pytest.raises(UserError, match="sha256"):
        compare(
            str(asset),
            tmp_path / "out2",
            angles=(45.0,),
            size=48,
            techniques=("normal",),
            frames=0,
            ctx=gl_ctx,
            quiet=True,
            displaced_triangles=1 << 15,
        )


def test_pom_and_cone_on_the_control_mesh_beat_normal_mapping_against_the_high_poly(gl_ctx, spot_control):
    """The cage lies outside the high-poly, so a fifth of its pixels have no high-poly behind
    them. Marching below the curved reference (the cage's per-vertex curvature), the rays there
    leave the relief through its top and are discarded: the silhouette moves onto the high-poly's.
    Measured (256² bake, 160 px, mean of azimuths 0/90/180/270, SSIM vs the high-poly over the
    union of both coverages; 30 / 60 deg): normal 0.6196 / 0.6330, pom 0.7546 / 0.7583, cone
    0.7553 / 0.7574; curvature off: pom 0.6195 / 0.6331 (the tie with normal mapping there was
    before), cone 0.6194 / 0.6328; pom ignoring d0 0.36 / 0.39, pom without the chart clamp
    0.71 / 0.70. Covered pixels at 60 deg: high-poly 5183, normal 6493, pom 5413, cone 5476."""
    scene = flat_albedo_scene(load_scene(str(spot_control)))
    high = load_high(mesh_file(HIGH), scene.manifest).mesh
    variants = {
        "normal": ("normal", RenderSettings()),
        "pom": ("pom", RenderSettings()),
        "cone": ("cone", RenderSettings()),
        "pom flat": ("pom", RenderSettings(curvature=False)),
        "cone flat": ("cone", RenderSettings(curvature=False)),
        "ignored": ("pom", RenderSettings(reference_depth=0.0)),
        "loose": ("pom", RenderSettings(chart_clamp=False)),
    }
    renderer = Renderer(gl_ctx, scene, high=high)
    try:
        for angle in (30.0, 60.0):
            scores = {k: [] for k in variants}
            covered = {k: [] for k in (*variants, "high")}
            for azimuth in (0.0, 90.0, 180.0, 270.0):
                camera = scene.camera(angle, azimuth, fit=True)
                reference = render_offscreen(renderer, "high", camera, (160, 160))
                covered["high"].append(reference.coverage.sum())
                for key, (name, settings) in variants.items():
                    image = render_offscreen(renderer, name, camera, (160, 160), settings)
                    scores[key].append(covered_ssim(image, reference))
                    covered[key].append(image.coverage.sum())
            mean = {k: float(np.mean(v)) for k, v in scores.items()}
            pixels = {k: float(np.mean(v)) for k, v in covered.items()}
            # the target, by a wide margin (measured +0.12 .. +0.14)
            assert mean["pom"] >= mean["normal"] + 0.08 and mean["cone"] >= mean["normal"] + 0.08, (angle, mean)
            # what the curvature buys: without it both tie with normal mapping
            assert abs(mean["pom flat"] - mean["normal"]) < 0.005 and abs(mean["cone flat"] - mean["normal"]) < 0.005
            assert mean["pom"] > mean["pom flat"] + 0.08 and mean["cone"] > mean["cone flat"] + 0.08, (angle, mean)
            # the silhouette: normal mapping and the flat march draw every cage pixel; the curved
            # march comes within a fifth of that excess of the high-poly's coverage
            assert pixels["pom flat"] == pixels["normal"] > 1.2 * pixels["high"], (angle, pixels)
            for key in ("pom", "cone"):
                assert abs(pixels[key] - pixels["high"]) < 0.25 * (pixels["normal"] - pixels["high"]), (angle, pixels)
            # the reference plane and the chart clamp are still needed
            assert mean["pom"] > mean["ignored"] + 0.2, (angle, mean)
            assert mean["pom"] > mean["loose"] + 0.03, (angle, mean)
    finally:
        renderer.release()


def test_every_technique_draws_the_curved_cage(gl_ctx, spot_control):
    """With the curvature on (the default) the techniques that ignore it (parallax offset,
    offset limiting) keep drawing every cage pixel, the marching ones drop the silhouette, and
    shadows and pixel depth offset work on top of the curved march (no GL error, same outline)."""
    scene = flat_albedo_scene(load_scene(str(spot_control)))
    camera = scene.camera(60.0, 90.0, fit=True)
    renderer = Renderer(gl_ctx, scene)
    try:
        base = render_offscreen(renderer, "normal", camera, (96, 96)).coverage
        for name in ("parallax", "parallax-limited"):
            assert np.array_equal(render_offscreen(renderer, name, camera, (96, 96)).coverage, base), name
        pom = render_offscreen(renderer, "pom", camera, (96, 96))
        assert pom.coverage.sum() < 0.95 * base.sum() and not (pom.coverage & ~base).any()
        for name in ("steep", "steep-adaptive", "relief", "cone"):
            coverage = render_offscreen(renderer, name, camera, (96, 96)).coverage
            assert (coverage ^ pom.coverage).sum() < 0.05 * pom.coverage.sum(), name
        extras = RenderSettings(shadows=True, depth_offset=True)
        for name in ("pom", "cone"):
            image = render_offscreen(renderer, name, camera, (96, 96), extras)
            plain = render_offscreen(renderer, name, camera, (96, 96))
            assert (image.coverage ^ plain.coverage).sum() <= 2, name
            assert np.abs(image.color - plain.color)[image.coverage & plain.coverage].max() > 0.05, name  # shadows
        assert gl_ctx.error == "GL_NO_ERROR"
    finally:
        renderer.release()


# --- the displaced reference on a multi-chart bake ------------------------------------------------
def test_displaced_is_closed_across_uv_seams(gl_ctx, spot_control):
    """Welded, the displaced mesh opens no edge the low-poly does not (the low-poly is closed);
    unwelded, every UV seam (102 charts) cracks open."""
    scene = load_scene(str(spot_control))
    low_boundary = boundary_edges(scene.mesh.faces, weld_corners(scene.mesh.positions))
    assert len(low_boundary) == 0
    counts = {}
    for weld in (True, False):
        renderer = Renderer(gl_ctx, scene, weld_seams=weld, displaced_triangles=1 << 15)
        try:
            mesh, attributes, _ = renderer.displaced_vertices()
        finally:
            renderer.release()
        moved = displaced_positions(mesh, attributes, scene.displace_scale(), scene.reference_depth).astype(np.float32)
        counts[weld] = len(boundary_edges(mesh.faces, weld_corners(moved)))
    level = scene.displaced_level(1 << 15)
    assert counts[True] == len(low_boundary) * level == 0, counts
    assert counts[False] > 1000, counts  # measured 4784


def test_displaced_covers_what_normal_mapping_covers(gl_ctx, spot_decimated):
    """On the decimated bake (low-poly close to the high-poly), the displaced silhouette differs
    from the low-poly's only by the relief: measured 23 .. 44 of 4000 .. 6100 pixels differ
    (160 px, 30 / 60 / 90 deg, < 0.8 %); the high-poly's coverage is within 0.2 % of the
    displaced one's."""
    scene = load_scene(str(spot_decimated))
    high = load_high(mesh_file(HIGH), scene.manifest).mesh
    renderer = Renderer(gl_ctx, scene, high=high, displaced_triangles=1 << 17)
    try:
        for angle in (30.0, 60.0, 90.0):
            camera = scene.camera(angle, 135.0, fit=True)
            normal, displaced, reference = (
                render_offscreen(renderer, t, camera, (160, 160)).coverage for t in ("normal", "displaced", "high")
            )
            assert (normal ^ displaced).sum() < 0.015 * normal.sum(), angle
            assert abs(int(displaced.sum()) - int(reference.sum())) < 0.01 * reference.sum(), angle
    finally:
        renderer.release()


# --- the window -----------------------------------------------------------------------------------
@pytest.fixture
def asset_window(spot_decimated, tmp_path):
    from viewer.app import window_class
    from viewer.context import window_config_instance

    scene = load_scene(str(spot_decimated))
    high = load_high(mesh_file(HIGH), scene.manifest).mesh
    config = window_config_instance(
        window_class(scene, "pom", screenshot_dir=str(tmp_path), high=high), window="headless", size=(160, 120)
    )
    yield config
    config.renderer.release()
    config.wnd.destroy()


def frame(config):
    config.wnd.use()
    config.wnd.render(0.0, 1 / 60)
    data = config.wnd.fbo.read(components=3)
    return np.frombuffer(data, np.uint8).reshape(120, 160, 3)[::-1]


def test_h_shows_the_high_poly_and_the_hud_shows_frame_times(asset_window):
    from helpers.viewer import FakeKeys
    from viewer.app import apply_action, build_keymap

    assert build_keymap(FakeKeys)[FakeKeys.H, False] == "high"
    state = asset_window.state
    low = frame(asset_window)
    assert state.high_available and not state.show_high
    apply_action(state, "high")  # what H does (the headless window has no key codes)
    assert state.show_high and "high-poly" in state.status_line()
    high = frame(asset_window)
    assert np.abs(high.astype(int) - low).mean() > 1.0
    assert asset_window.ctx.error == "GL_NO_ERROR"
    apply_action(state, "high")
    assert not state.show_high
    for _ in range(3):
        frame(asset_window)
    assert state.frame_ms is not None and " ms frame" in state.status_line()
    assert state.draw_ms is None or (state.draw_ms > 0 and " ms draw" in state.status_line())


def test_h_does_nothing_without_a_high_poly():
    from viewer.app import ViewState, apply_action

    state = ViewState("pom", RenderSettings(), 0.05)
    apply_action(state, "high")
    assert not state.show_high


def test_a_flat_asset_keeps_the_camera_in_front(tmp_path):
    from viewer.app import is_planar, window_class
    from viewer.context import window_config_instance

    make_asset(tmp_path / "plane")
    scene = load_scene(str(tmp_path / "plane"))
    assert not scene.is_plane and is_planar(scene)
    config = window_config_instance(window_class(scene, "pom"), window="headless", size=(64, 48))
    try:
        config.on_mouse_drag_event(0, 0, 0, -400)  # far past the horizon
        assert config.state.polar_deg == pytest.approx(89.0)
        config.on_mouse_drag_event(0, 0, 0, 1000)
        assert config.state.polar_deg == 0.0
    finally:
        config.renderer.release()
        config.wnd.destroy()


def test_a_curved_asset_orbits_all_round(spot_decimated):
    from viewer.app import is_planar

    assert not is_planar(load_scene(str(spot_decimated)))


def test_a_bare_glb_brings_its_reference_depth(spot_control, tmp_path):
    """The GLB alone (no asset.json beside it): d0 from material.extras.parallax."""
    manifest = json.loads((spot_control / "asset.json").read_text())
    glb = tmp_path / "spot.glb"
    shutil.copy(spot_control / manifest["files"]["mesh"]["path"], glb)
    scene = load_scene(str(glb))
    assert scene.manifest is None
    assert scene.reference_depth == pytest.approx(manifest["parallax"]["depth_of_zero_height"], abs=1e-6)
    assert 0.3 < scene.reference_depth < 0.9


@pytest.fixture(scope="module")
def teapot_decimated(tmp_path_factory):
    """The teapot (tests/data) baked onto its 2000-face decimation at 512²."""
    folder = tmp_path_factory.mktemp("teapot") / "asset"
    assert (
        main(
            [
                "bake",
                str(mesh_file("teapot.obj")),
                "--out",
                str(folder),
                "--resolution",
                "512",
                "--quiet",
                "--target-faces",
                "2000",
            ]
        )
        == 0
    )
    return folder


def test_pom_and_cone_are_no_worse_than_normal_mapping_on_the_decimated_teapot(gl_ctx, teapot_decimated):
    """Against the high-poly, the manifest's height scale and d0, 30 and 60 deg, mean of 4 azimuths
    (measured at 128 px, curvature on: normal 0.94034 / 0.95713, pom 0.94035 / 0.95715, cone
    0.94034 / 0.95715, the same with the curvature off; pom ignoring d0 0.91437 / 0.91498). The
    relief of a decimation is thin (d0 = 0.58, 0.0037 uv) and the low-poly cuts through the
    high-poly, so parallax changes little and the curved march drops no silhouette pixel the
    high-poly covers, but it must not lose; ignoring d0 does (with the curvature it then drops
    silhouette pixels: 2619 of 2685 at 30 deg)."""
    scene = flat_albedo_scene(load_scene(str(teapot_decimated)))
    high = load_high(mesh_file("teapot.obj"), scene.manifest).mesh
    variants = {
        "normal": ("normal", RenderSettings()),
        "pom": ("pom", RenderSettings()),
        "cone": ("cone", RenderSettings()),
        "ignored": ("pom", RenderSettings(reference_depth=0.0)),
        "pom flat": ("pom", RenderSettings(curvature=False)),
    }
    renderer = Renderer(gl_ctx, scene, high=high)
    try:
        for angle in (30.0, 60.0):
            scores = {k: [] for k in variants}
            for azimuth in (0.0, 90.0, 180.0, 270.0):
                camera = scene.camera(angle, azimuth, fit=True)
                reference = render_offscreen(renderer, "high", camera, (128, 128))
                for key, (name, settings) in variants.items():
                    image = render_offscreen(renderer, name, camera, (128, 128), settings)
                    scores[key].append(covered_ssim(image, reference))
            mean = {k: float(np.mean(v)) for k, v in scores.items()}
            assert mean["pom"] >= mean["normal"] - 1e-4 and mean["cone"] >= mean["normal"] - 1e-4, (angle, mean)
            assert mean["pom"] >= mean["pom flat"] - 1e-4, (angle, mean)
            assert mean["ignored"] < mean["pom"], (angle, mean)
    finally:
        renderer.release()
