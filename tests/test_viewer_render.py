"""Headless rendering: every technique, the parallax geometry against its analytic answer, the
texture conventions (depth vs height, green), fidelity against the displaced reference on real data.
"""

import dataclasses

import numpy as np
import pytest

from helpers.data import texture_file
from pipeline.asset.images import read_image, write_png
from viewer.compare import compare_scene, image_metrics
from viewer.maps import MaterialMaps, load_texture_set, srgb_to_linear
from viewer.offscreen import render_offscreen
from viewer.procedural import bumps_texture_set, texel_uv
from viewer.renderer import Renderer
from viewer.scene import plane_scene
from viewer.settings import DEBUG_VIEWS, RenderSettings
from viewer.techniques import TECHNIQUE_NAMES, technique

PARALLAX_TECHNIQUES = ("parallax", "parallax-limited", "steep", "steep-adaptive", "pom", "relief")


def godot(name):
    return texture_file("godot-material_testers", name)


def bevy(name):
    return texture_file("bevy-parallax_example", name)


def godot_bricks(**kw):
    return load_texture_set(
        albedo=godot("texture_bricks.jpg"),
        normal=godot("texture_bricks_normal.jpg"),
        depth=godot("texture_bricks_depth.jpg"),
        **kw,
    )


def luminance(color):
    return color @ np.array([0.2126, 0.7152, 0.0722], np.float32)


# --- every technique ------------------------------------------------------------------------------


def test_every_technique_and_debug_view_renders_without_gl_errors(gl_ctx):
    scene = plane_scene(bumps_texture_set(64, 3, 0.08), 0.08)
    renderer = Renderer(gl_ctx, scene, displaced_grid=64)
    camera = scene.camera(50.0, 20.0, fit=True)
    try:
        for name in TECHNIQUE_NAMES:
            result = render_offscreen(renderer, name, camera, (64, 64))
            assert gl_ctx.error == "GL_NO_ERROR", name
            covered = result.color[result.coverage]
            assert result.coverage.mean() > 0.15, name
            assert covered.mean() > 0.08, f"{name} rendered a (near) black surface"
            expected_reads = technique(name).parallax
            assert (result.mean_samples >= 1.0) == expected_reads, name
        for view in DEBUG_VIEWS:
            result = render_offscreen(renderer, "relief", camera, (64, 64), RenderSettings(debug_view=view))
            assert result.color[result.coverage].std() > 0.01, f"debug view {view} is uniform"
        assert gl_ctx.error == "GL_NO_ERROR"
    finally:
        renderer.release()


def test_zero_depth_makes_every_technique_normal_mapping(gl_ctx):
    """Depth 0 everywhere: no technique may shift uv, so all equal `normal` (displaced up to raster)."""
    maps = bumps_texture_set(64, 3, 0.08)
    maps = dataclasses.replace(maps, depth=np.zeros_like(maps.depth))
    scene = plane_scene(maps, 0.08)
    renderer = Renderer(gl_ctx, scene, displaced_grid=32)
    camera = scene.camera(60.0, 15.0, fit=True)
    try:
        reference = render_offscreen(renderer, "normal", camera, (64, 64))
        for name in PARALLAX_TECHNIQUES:
            result = render_offscreen(renderer, name, camera, (64, 64))
            assert np.array_equal(result.coverage, reference.coverage), name
            assert np.abs(result.color - reference.color).max() <= 1.5 / 255, name
        displaced = render_offscreen(renderer, "displaced", camera, (64, 64))
        assert np.abs(displaced.color - reference.color)[reference.coverage & displaced.coverage].mean() < 2 / 255
    finally:
        renderer.release()


def test_image_rows_and_uv_origin(gl_ctx):
    """Head-on, the texture appears upright: its file row 0 (v = 1) at the top of the image."""
    albedo = np.zeros((32, 32, 3), np.float32)
    albedo[:16] = [1.0, 0.0, 0.0]  # top half of the file: red
    albedo[16:] = [0.0, 0.0, 1.0]  # bottom: blue
    albedo[:, 16:, 1] = 1.0  # right half gets green
    maps = MaterialMaps(albedo, np.array([[[0.5, 0.5, 1.0]]], np.float32), np.zeros((1, 1), np.float32))
    scene = plane_scene(maps)
    renderer = Renderer(gl_ctx, scene)
    try:
        img = render_offscreen(
            renderer, "flat", scene.camera(0.0, fit=True), (64, 64), RenderSettings(debug_view="uv")
        ).color
        assert img[16, 32, 1] > 0.6 and img[48, 32, 1] < 0.4, "v must grow upwards"
        assert img[32, 16, 0] < 0.4 and img[32, 48, 0] > 0.6, "u must grow to the right"
        img = render_offscreen(renderer, "flat", scene.camera(0.0, fit=True), (64, 64)).color
        assert img[12, 12, 0] > img[12, 12, 2] and img[52, 12, 2] > img[52, 12, 0]
        assert img[12, 52, 1] > img[12, 12, 1]
    finally:
        renderer.release()


# --- the parallax offset, analytically ------------------------------------------------------------


def line_row(result, column):
    """Sub-pixel row of the dark line in one image column (darkness-weighted centroid)."""
    lum = luminance(result.color[:, column])
    dark = np.where(result.coverage[:, column], np.clip(lum.max() - lum - 0.05, 0.0, None), 0.0)
    rows = np.arange(len(lum))
    peak = int(np.argmax(dark))
    window = slice(max(peak - 4, 0), peak + 5)
    return float((rows[window] * dark[window]).sum() / dark[window].sum())


def line_texture_set(grey_value, as_height, tmp_path):
    """Albedo with a dark horizontal line at v = 0.5; a constant grey map given as depth or height."""
    from pipeline.asset.images import write_png

    albedo = np.full((128, 128, 3), 0.8, np.float32)
    albedo[62:66] = 0.05
    write_png(tmp_path / "line.png", albedo, bits=8)
    write_png(tmp_path / "grey.png", np.full((128, 128), grey_value, np.float32), bits=16)
    grey = {"height" if as_height else "depth": tmp_path / "grey.png"}
    return load_texture_set(albedo=tmp_path / "line.png", **grey)


@pytest.mark.parametrize("as_height", [False, True])
def test_depth_shift_matches_the_convention(gl_ctx, tmp_path, as_height):
    """A white map as --depth (deep everywhere) moves the line to where the plane z = -scale shows it
    (towards the eye: down the image, camera at -v); the same file as --height is the top: no shift."""
    scale, size, polar = 0.1, 128, 60.0
    scene = plane_scene(line_texture_set(1.0, as_height, tmp_path), scale)
    camera = scene.camera(polar, fit=True)
    on_plane = camera.project([[0.0, 0.0, 0.0]], (size, size))[0, 1]
    deep = camera.project([[0.0, 0.0, -scale]], (size, size))[0, 1]
    assert deep - on_plane > 4.0  # the expectation itself: the deep line is well below
    expected = on_plane if as_height else deep
    renderer = Renderer(gl_ctx, scene, displaced_grid=64)
    column = size // 2
    try:
        rows = {
            name: line_row(render_offscreen(renderer, name, camera, (size, size)), column)
            for name in ("normal", "parallax", "steep", "pom", "relief", "displaced", "parallax-limited")
        }
    finally:
        renderer.release()
    assert abs(rows["normal"] - on_plane) < 1.0
    for name in ("parallax", "steep", "pom", "relief", "displaced"):
        assert abs(rows[name] - expected) < 1.0, (name, rows[name], expected)
    if not as_height:
        # offset limiting drops the divide by V.z (= cos 60 = 0.5): about half the shift
        assert on_plane + 1.0 < rows["parallax-limited"] < deep - 1.0


def vertical_shift(image, reference):
    """Rows by which ``image`` is moved down relative to ``reference`` (phase correlation, 1/10 px),
    measured inside the surface, away from the silhouette (which does not move)."""
    from skimage.registration import phase_cross_correlation

    ys, xs = np.nonzero(image.coverage & reference.coverage)
    h, w = ys.max() - ys.min(), xs.max() - xs.min()
    window = (slice(ys.min() + h // 5, ys.max() - h // 5), slice(xs.min() + w // 4, xs.max() - w // 4))
    a, b = luminance(image.color)[window], luminance(reference.color)[window]
    shift, _, _ = phase_cross_correlation(a - a.mean(), b - b.mean(), upsample_factor=10)
    return float(shift[0])


def test_real_depth_map_as_height_shifts_features_the_other_way(gl_ctx):
    """Godot bricks: the depth map (mortar white = deep) given as --height makes the bricks deep:
    bricks then appear further towards the eye (down the image) than with the right convention."""
    correct = godot_bricks()
    wrong = dataclasses.replace(correct, depth=1.0 - correct.depth)
    shifts, diffs = {}, {}
    for label, maps in (("depth", correct), ("height", wrong)):
        scene = plane_scene(maps, 0.06)
        camera = scene.camera(55.0, fit=True)
        renderer = Renderer(gl_ctx, scene)
        try:
            flat = render_offscreen(renderer, "normal", camera, (192, 192))
            pom = render_offscreen(renderer, "pom", camera, (192, 192))
        finally:
            renderer.release()
        shifts[label] = vertical_shift(pom, flat)
        diffs[label] = pom
    mean_depth = float(correct.depth.mean())
    assert mean_depth < 0.3  # mostly high bricks: little shift when read correctly
    assert 0.5 < shifts["depth"] < shifts["height"] - 2.0, shifts
    mask = diffs["depth"].coverage & diffs["height"].coverage
    assert np.abs(diffs["depth"].color - diffs["height"].color)[mask].mean() > 0.03


# --- the green convention -------------------------------------------------------------------------


def lighting_gradient_correlation(gl_ctx, maps):
    """Correlation of (normal-mapped - flat) brightness with d(depth)/dv on screen, head-on, light from +v.

    With the right green convention a map normal tilts towards +v where depth grows with v, so
    light from +v brightens exactly there: the correlation is positive.
    """
    scene = plane_scene(maps, 0.05)
    camera = scene.camera(0.0, fit=True)
    settings = RenderSettings(light_polar_deg=60.0, light_azimuth_deg=0.0, specular=0.0)
    renderer = Renderer(gl_ctx, scene)
    try:
        shaded = render_offscreen(renderer, "normal", camera, (160, 160), settings)
        flat = render_offscreen(renderer, "flat", camera, (160, 160), settings)
        depth = render_offscreen(renderer, "flat", camera, (160, 160), settings.replace(debug_view="depth"))
    finally:
        renderer.release()
    change = luminance(srgb_to_linear(shaded.color)) - luminance(srgb_to_linear(flat.color))
    d_dv = -np.gradient(depth.color[:, :, 0], axis=0)  # rows grow downwards, v upwards
    inner = np.zeros_like(shaded.coverage)
    inner[12:-12, 12:-12] = True
    m = inner & shaded.coverage
    return float(np.corrcoef(change[m], d_dv[m])[0, 1])


def test_green_convention_of_the_real_sets(gl_ctx, tmp_path):
    """SOURCES.md: Godot and Bevy are +Y ('gl'). A green-down (DirectX) file, here Godot's cheese
    normal map with green flipped on disk, must be read as 'dx' to light the right way."""
    bricks = godot_bricks()
    assert lighting_gradient_correlation(gl_ctx, bricks) > 0.3
    assert lighting_gradient_correlation(gl_ctx, dataclasses.replace(bricks, normal_y="dx")) < -0.3
    bevy_set = load_texture_set(normal=bevy("cube_normal.png"), depth=bevy("cube_depth.png"))
    assert lighting_gradient_correlation(gl_ctx, bevy_set) > 0.3
    rgb = read_image(godot("texture_cheese_normal.png"))[:, :, :3]
    write_png(tmp_path / "cheese_normal_dx.png", np.dstack([rgb[:, :, 0], 1.0 - rgb[:, :, 1], rgb[:, :, 2]]), bits=8)
    dx = load_texture_set(
        normal=tmp_path / "cheese_normal_dx.png", depth=godot("texture_cheese_depth.png"), normal_y="dx"
    )
    assert lighting_gradient_correlation(gl_ctx, dx) > 0.3
    assert lighting_gradient_correlation(gl_ctx, dataclasses.replace(dx, normal_y="gl")) < -0.3


def test_procedural_normal_map_agrees_with_its_depth(gl_ctx):
    """The analytic set's normal map is the exact gradient of its depth: strong positive correlation."""
    assert lighting_gradient_correlation(gl_ctx, bumps_texture_set(128, 3, 0.05)) > 0.8
    assert lighting_gradient_correlation(gl_ctx, bumps_texture_set(128, 3, 0.05, normal_y="dx")) > 0.8


# --- awkward real inputs --------------------------------------------------------------------------


def rgba_depth(tmp_path, grey):
    """A grey depth map rewritten as RGBA (R = G = B = depth, alpha varying from 0.87 to 1, as
    exported by painting tools): the depth must come from RGB, not alpha."""
    depth = read_image(grey)[:, :, 0]
    alpha = 0.87 + 0.13 * (np.indices(depth.shape).sum(axis=0) % 7) / 6.0
    path = tmp_path / f"{grey.stem}_rgba.png"
    write_png(path, np.dstack([depth, depth, depth, alpha]), bits=8)
    return path


# height scales as the sets' own materials use them (Godot heightmap_scale 8 = 0.08, Bevy's example 0.1)
@pytest.mark.parametrize(
    "texture_set, albedo, normal, grey, scale, kind",
    [
        (
            "godot-material_testers",
            "texture_rock_albedo.png",
            "texture_rock_normal.png",
            "texture_rock_depth.png",
            0.08,
            "palettised, non-square 1024x666",
        ),
        (
            "godot-material_testers",
            "texture_cheese_albedo.png",
            "texture_cheese_normal.png",
            "texture_cheese_depth.png",
            0.08,
            "8-bit grey depth, 490x490",
        ),
        (
            "godot-material_testers",
            "texture_cheese_albedo.png",
            "texture_cheese_normal.png",
            "texture_cheese_depth.png",
            0.08,
            "RGBA depth",
        ),
        ("bevy-parallax_example", "cube_color.png", "cube_normal.png", "cube_depth.png", 0.1, "albedo 640, maps 348"),
    ],
)
def test_awkward_real_inputs_render(gl_ctx, tmp_path, texture_set, albedo, normal, grey, scale, kind):
    albedo, normal, grey = (texture_file(texture_set, name) for name in (albedo, normal, grey))
    if kind == "RGBA depth":
        grey_depth = load_texture_set(depth=grey).depth
        grey = rgba_depth(tmp_path, grey)
    maps = load_texture_set(albedo=albedo, normal=normal, depth=grey)
    if kind == "RGBA depth":
        assert np.abs(maps.depth - grey_depth).max() < 1e-6  # luminance of R = G = B, alpha ignored
    assert maps.depth.shape == maps.normal.shape[:2]
    assert 0.0 <= maps.depth.min() < 0.1 and maps.depth.max() > 0.45, kind
    scene = plane_scene(maps, scale)
    renderer = Renderer(gl_ctx, scene, displaced_grid=64)
    try:
        camera = scene.camera(45.0, fit=True)
        pom = render_offscreen(renderer, "pom", camera, (128, 128))
        normal_only = render_offscreen(renderer, "normal", camera, (128, 128))
    finally:
        renderer.release()
    assert pom.coverage.mean() > 0.3
    assert luminance(pom.color[pom.coverage]).mean() > 0.1, kind
    assert pom.mean_samples > 1.5, f"{kind}: the search found no depth"
    change = np.abs(pom.color - normal_only.color).max(axis=2)[pom.coverage]
    assert np.percentile(change, 95) > 0.05, f"{kind}: no parallax visible"


# --- fidelity against the displaced reference -----------------------------------------------------


def test_fidelity_against_displaced_at_a_grazing_angle(gl_ctx):
    """Godot bricks at 65 degrees, 256 px. Metric: mean SSIM vs `displaced` over covered pixels
    (MAE must agree). pom and relief beat parallax and steep; every parallax technique beats normal."""
    scene = plane_scene(godot_bricks(), 0.06)
    rows, _ = compare_scene(
        gl_ctx, scene, angles=(65.0,), size=256, techniques=("normal",) + PARALLAX_TECHNIQUES, frames=0
    )
    ssim = {r["technique"]: r["ssim"] for r in rows}
    mae = {r["technique"]: r["mae"] for r in rows}
    print("\n".join(f"{k:18s} SSIM {ssim[k]:.3f}  MAE {mae[k]:.4f}" for k in ssim))
    for metric, better in ((ssim, lambda a, b: a > b), (mae, lambda a, b: a < b)):
        for good in ("pom", "relief"):
            for weak in ("parallax", "steep"):
                assert better(metric[good], metric[weak]), (good, weak, metric)
        for name in PARALLAX_TECHNIQUES:
            assert better(metric[name], metric["normal"]), (name, metric)
    assert ssim["displaced"] == pytest.approx(1.0)


def test_search_reads_depth_at_the_footprints_short_axis(gl_ctx):
    """At 75 degrees the isotropic mip level (long axis) blurs the bricks' steps; the default search
    footprint (short axis, parallax.glsl) must be measurably closer to `displaced`."""
    scene = plane_scene(godot_bricks(), 0.06)
    renderer = Renderer(gl_ctx, scene)
    camera = scene.camera(75.0, fit=True)
    try:
        reference = render_offscreen(renderer, "displaced", camera, (192, 192))
        sharp = render_offscreen(renderer, "pom", camera, (192, 192))
        blurred = render_offscreen(renderer, "pom", camera, (192, 192), RenderSettings(search_anisotropy=64.0))
    finally:
        renderer.release()
    assert image_metrics(sharp, reference)["ssim"] > image_metrics(blurred, reference)["ssim"] + 0.03


def test_image_metrics_are_zero_for_identical_and_grow_with_error(gl_ctx):
    scene = plane_scene(bumps_texture_set(64, 3, 0.08), 0.08)
    renderer = Renderer(gl_ctx, scene)
    try:
        a = render_offscreen(renderer, "pom", scene.camera(45.0, fit=True), (64, 64))
        b = render_offscreen(renderer, "flat", scene.camera(45.0, fit=True), (64, 64))
    finally:
        renderer.release()
    same = image_metrics(a, a)
    assert same["ssim"] == pytest.approx(1.0) and same["mae"] == 0.0
    other = image_metrics(b, a)
    assert other["ssim"] < 0.95 and other["mae"] > 0.01
    assert other["pixels"] == int((a.coverage | b.coverage).sum())


def test_texel_uv_follows_the_row_convention():
    u, v = texel_uv(4, 2)
    assert u[0, 0] == pytest.approx(0.125) and v[0, 0] == pytest.approx(0.75) and v[1, 0] == pytest.approx(0.25)
