"""Beyond the lecture: relaxed cone step mapping, soft self-shadows, LOD fade and pixel
depth offset, each measured against analytic ground truth, real data or the displaced reference.
"""

import dataclasses
import math

import numpy as np
import pytest

from helpers.data import texture_file
from viewer.compare import compare_scene
from viewer.maps import load_texture_set, srgb_to_linear
from viewer.offscreen import render_offscreen
from viewer.procedural import bumps_texture_set, dome_height, domes_texture_set
from viewer.renderer import Renderer
from viewer.scene import plane_scene
from viewer.settings import RenderSettings

ANGLES = (0.0, 30.0, 60.0, 75.0)


def luminance(color):
    """Rec. 709 luminance of display-encoded colour, linearised."""
    return srgb_to_linear(color) @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def bevy_set():
    return load_texture_set(
        **{
            key: texture_file("bevy-parallax_example", f"cube_{name}.png")
            for key, name in (("albedo", "color"), ("normal", "normal"), ("depth", "depth"))
        }
    )


def godot_bricks():
    """Godot's brick set (1000², +Y green, depth): bricks with deep mortar grooves."""
    return load_texture_set(
        **{
            key: texture_file("godot-material_testers", f"texture_bricks{suffix}.jpg")
            for key, suffix in (("albedo", ""), ("normal", "_normal"), ("depth", "_depth"))
        }
    )


# --- every new path renders ----------------------------------------------------------------------


def test_new_techniques_and_toggles_render_without_gl_errors(gl_ctx):
    scene = plane_scene(bumps_texture_set(64, 3, 0.08), 0.08)
    renderer = Renderer(gl_ctx, scene, displaced_grid=64)
    camera = scene.camera(50.0, 20.0, fit=True)
    base = RenderSettings(light_polar_deg=65.0)
    try:
        plain = {}
        for name in ("pom", "relief", "cone"):
            plain[name] = render_offscreen(renderer, name, camera, (64, 64), base)
            for toggles in (
                {"shadows": True},
                {"lod_fade": True},
                {"depth_offset": True, "probe": "sphere"},
                {"shadows": True, "lod_fade": True, "depth_offset": True},
            ):
                result = render_offscreen(renderer, name, camera, (64, 64), base.replace(**toggles))
                assert gl_ctx.error == "GL_NO_ERROR", (name, toggles)
                assert result.coverage.mean() > 0.15 and result.color[result.coverage].mean() > 0.05, (name, toggles)
            for view in ("shadow", "lod"):
                result = render_offscreen(renderer, name, camera, (64, 64), base.replace(debug_view=view))
                assert result.color[result.coverage].std() > 0.01, (name, view)
        assert plain["cone"].mean_samples >= 1.0
        probe = render_offscreen(renderer, "displaced", camera, (64, 64), base.replace(probe="sphere"))
        assert probe.probe.sum() > 20 and not plain["pom"].probe.any()
    finally:
        renderer.release()


GOLDEN_CASES = [
    ("pom", {"shadows": True}),
    ("relief", {"shadows": True}),
    ("cone", {"shadows": True}),
    ("displaced", {"shadows": True}),
    ("pom", {"depth_offset": True, "probe": "sphere"}),
    ("cone", {"depth_offset": True, "probe": "sphere"}),
    ("cone", {"debug_view": "samples"}),
    ("pom", {"debug_view": "shadow"}),
]


@pytest.fixture(scope="module")
def golden_scene(gl_session_ctx):
    """The golden images' scene (tests/test_viewer_golden.py): bumps, 45 degrees, 96 px."""
    scene = plane_scene(bumps_texture_set(128, 4, 0.08), 0.08)
    renderer = Renderer(gl_session_ctx, scene, displaced_grid=128)
    yield renderer, scene.camera(45.0, 20.0, fit=True)
    renderer.release()


@pytest.mark.parametrize("name, changes", GOLDEN_CASES)
def test_golden_image(gl_ctx, golden_scene, golden, name, changes):
    renderer, camera = golden_scene
    settings = RenderSettings(light_polar_deg=62.0).replace(**changes)
    image = render_offscreen(renderer, name, camera, (96, 96), settings).color
    parts = [k.replace("_", "-") if v is True else f"{k.replace('_', '-')}-{v}" for k, v in sorted(changes.items())]
    golden(image, f"viewer_{name}-{'-'.join(parts)}.png")


@pytest.mark.parametrize("view", ["shaded", "lod"])
def test_lod_fade_golden(gl_ctx, golden, view):
    """The bump set repeated 16 times, seen from close above the plane at 75 degrees: the parallax
    fades out towards the back (levels 1.5 .. 3.5; the LOD view too)."""
    from viewer.camera import OrbitCamera

    scene = plane_scene(bumps_texture_set(128, 4, 0.08), 0.08, tiles=16)
    renderer = Renderer(gl_ctx, scene)
    camera = OrbitCamera((0.0, 0.1, 0.0), 0.3, 75.0, 20.0, 60.0)
    settings = RenderSettings(lod_fade=True, lod_fade_start=1.5, lod_fade_end=3.5, debug_view=view)
    try:
        image = render_offscreen(renderer, "pom", camera, (96, 96), settings).color
    finally:
        renderer.release()
    golden(image, f"viewer_pom-lod-fade-{view}.png")


# --- relaxed cone step mapping: POM's error with at most half its samples -------------------------


def test_cone_reaches_pom_error_with_less_than_half_its_samples(gl_ctx):
    """Bevy's parallax cube (348 x 348, real data) at 0, 30, 60, 75 degrees, 256 px: `cone` against
    `displaced` is at least as close as 32-layer POM (the default 8 .. 32 adaptive layers, and a
    fixed 32), by SSIM and MAE, and reads the depth at most 0.45 times as often (the issue asks
    for half; measured 0.31 .. 0.41 of adaptive POM, 0.10 .. 0.33 of fixed-32 POM)."""
    scene = plane_scene(bevy_set(), 0.1)
    rows, _ = compare_scene(gl_ctx, scene, angles=ANGLES, size=256, techniques=("pom", "cone"), frames=0)
    fixed, _ = compare_scene(
        gl_ctx,
        scene,
        angles=ANGLES,
        size=256,
        techniques=("pom",),
        frames=0,
        settings=RenderSettings(min_layers=32, max_layers=32),
    )
    by = {(r["technique"], r["angle"]): r for r in rows}
    by.update({("pom32", r["angle"]): r for r in fixed if r["technique"] == "pom"})
    print(
        "\n".join(
            f"{name:6s} {a:4.0f}  SSIM {by[name, a]['ssim']:.4f}  MAE {by[name, a]['mae']:.4f}  "
            f"samples/px {by[name, a]['samples_per_pixel']:.2f}"
            for a in ANGLES
            for name in ("pom", "pom32", "cone")
        )
    )
    for angle in ANGLES:
        cone = by["cone", angle]
        for pom in (by["pom", angle], by["pom32", angle]):
            # within rounding of POM at each angle (a GPU filters a little differently) ...
            assert cone["ssim"] >= pom["ssim"] - 0.0015, (angle, cone, pom)
            assert cone["mae"] <= pom["mae"] * 1.02, (angle, cone, pom)
        assert cone["samples_per_pixel"] <= 0.45 * by["pom", angle]["samples_per_pixel"], (angle, cone)
    # ... and on average better than adaptive POM, level with fixed-32 POM (SSIM 0.94261 vs 0.94266)
    mean = lambda name, key: float(np.mean([by[name, a][key] for a in ANGLES]))
    assert mean("cone", "ssim") > mean("pom", "ssim") and mean("cone", "mae") < mean("pom", "mae")
    assert mean("cone", "ssim") >= mean("pom32", "ssim") - 0.0005 and mean("cone", "mae") <= mean("pom32", "mae")


def test_cone_on_a_constant_depth_finds_the_plane_exactly(gl_ctx):
    """Depth 0.6 everywhere: every technique's ray meets the plane z = -0.6 s; cone must land on it
    (depth read back 0.6, uv as `pom` finds it) with at most 3 depth reads per pixel."""
    maps = bumps_texture_set(64, 3, 0.08)
    maps = dataclasses.replace(maps, depth=np.full_like(maps.depth, 0.6))
    scene = plane_scene(maps, 0.08)
    renderer = Renderer(gl_ctx, scene)
    camera = scene.camera(60.0, 10.0, fit=True)
    try:
        pom = render_offscreen(renderer, "pom", camera, (64, 64))
        cone = render_offscreen(renderer, "cone", camera, (64, 64))
    finally:
        renderer.release()
    assert np.array_equal(pom.coverage, cone.coverage)
    assert np.abs(cone.depth[cone.coverage] - 0.6).max() < 1e-3
    assert np.abs(cone.color - pom.color)[cone.coverage].max() <= 2.0 / 255
    assert cone.samples[cone.coverage].max() <= 3.0 and pom.samples[pom.coverage].min() > 3.0


def test_cone_texture_never_widens_the_baked_cone():
    """The bilinear blend of the min-filtered cone channel (viewer/conemap.py) never exceeds the
    stored value of the texel under the sample point, anywhere in the map (random depth)."""
    from viewer.conemap import cone_texture_pixels, cone_values
    from viewer.maps import MaterialMaps

    rng = np.random.default_rng(3)
    depth = rng.random((24, 20)).astype(np.float32)
    maps = MaterialMaps(np.ones((1, 1, 3), np.float32), np.ones((1, 1, 3), np.float32) * 0.5, depth)
    e = cone_values(maps, tile=True)
    g = cone_texture_pixels(maps, tile=True)[:, :, 1]
    h, w = depth.shape
    x = rng.random(4000) * w - 0.5  # texel-centre coordinates: column c has its centre at c
    y = rng.random(4000) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    blend = sum(
        g[(y0 + dy) % h, (x0 + dx) % w] * (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        for dy in (0, 1)
        for dx in (0, 1)
    )
    nearest = e[np.rint(y).astype(int) % h, np.rint(x).astype(int) % w]
    assert np.all(blend <= nearest + 1e-6)
    assert np.all(e > 0) and e.max() <= 1.0


def test_cone_map_cache_and_asset_cone_png(tmp_path, monkeypatch):
    """A baked cone map is cached on disk as a cone.png (read back identically); an asset's own
    cone.png is used as it is."""
    from helpers.viewer import make_asset
    from pipeline.asset.cone_png import write_cone_png
    from pipeline.geometry.cone import encode_cone, relaxed_cone_map
    from viewer import conemap
    from viewer.scene import load_scene

    monkeypatch.setenv("PARALLAX_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(conemap, "_MEMORY", {})
    depth = bumps_texture_set(32, 2, 0.05).depth
    first = conemap.baked_cone_values(depth, tile=True)
    files = list((tmp_path / "cache" / "cone").glob("*.png"))
    assert [f.stem for f in files] == [conemap.depth_key(depth, True)]
    monkeypatch.setattr(conemap, "_MEMORY", {})
    again = conemap.baked_cone_values(depth, tile=True)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_allclose(first, encode_cone(relaxed_cone_map(depth, tile=True)), atol=1e-7)
    assert conemap.depth_key(depth, False) != conemap.depth_key(depth, True)

    folder = tmp_path / "asset"
    make_asset(folder)
    import json

    manifest = json.loads((folder / "asset.json").read_text())
    scene = load_scene(str(folder))
    marker = np.full(scene.maps.depth.shape, 0.25)  # not a cone map of this depth: proves it is read
    write_cone_png(folder / "cone.png", marker)
    manifest["files"]["cone"] = {"path": "cone.png"}
    (folder / "asset.json").write_text(json.dumps(manifest))
    scene = load_scene(str(folder))
    assert scene.maps.sources["cone"].endswith("cone.png")
    np.testing.assert_allclose(conemap.cone_values(scene.maps, tile=False), 0.5, atol=1e-4)


# --- soft self-shadows ------------------------------------------------------------------------------

K_DOMES, S_DOMES = 3, 0.08


def dome_surface_z(x, y):
    """World z of the displaced dome field on the unit plane (x, y in [-0.5, 0.5])."""
    return -S_DOMES * (1.0 - dome_height(x + 0.5, y + 0.5, K_DOMES)[0])


def pixel_rays(camera, size):
    inv = np.linalg.inv(camera.view_projection(1.0))
    cols, rows = np.meshgrid(np.arange(size), np.arange(size))
    ndc = np.stack([(cols + 0.5) / size * 2 - 1, 1 - (rows + 0.5) / size * 2], -1).reshape(-1, 2)
    ends = [np.c_[ndc, np.full(len(ndc), z), np.ones(len(ndc))] @ inv.T for z in (-1.0, 1.0)]
    near, far = (e[:, :3] / e[:, 3:] for e in ends)
    direction = far - near
    return near, direction / np.linalg.norm(direction, axis=1, keepdims=True)


def dome_eye_hits(camera, size, steps=600):
    """Where each pixel's ray first meets the analytic dome field: (size, size, 3) points and a mask."""
    origin, direction = pixel_rays(camera, size)
    t0 = -origin[:, 2] / direction[:, 2]
    t1 = (-S_DOMES - origin[:, 2]) / direction[:, 2]
    t = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0.0, 1.0, steps)[None]
    p = origin[:, None] + t[..., None] * direction[:, None]
    below = p[..., 2] <= dome_surface_z(p[..., 0], p[..., 1])
    hit = p[np.arange(len(p)), np.argmax(below, axis=1)]
    ok = below.any(axis=1) & (np.abs(hit[:, 0]) < 0.5) & (np.abs(hit[:, 1]) < 0.5)
    return hit.reshape(size, size, 3), ok.reshape(size, size)


def dome_light_excess(points, light, steps=300):
    """Highest elevation of the dome field seen from each point towards the light, minus the light's
    elevation, radians: > 0 in shadow (the model of shaders/shadow.glsl, exactly)."""
    p = points.reshape(-1, 3)
    to_light = light[None] - p
    run = to_light[:, :2] / np.linalg.norm(to_light[:, :2], axis=1, keepdims=True)
    elevation = np.arctan2(to_light[:, 2], np.linalg.norm(to_light[:, :2], axis=1))
    dist = np.linspace(1e-3, 0.6, steps)
    q = p[:, None, :2] + dist[None, :, None] * run[:, None]
    rise = dome_surface_z(q[..., 0], q[..., 1]) - p[:, 2:3]
    return (np.arctan2(rise, dist[None]).max(axis=1) - elevation).reshape(points.shape[:2])


def dome_facing(points, light):
    """N . L of the analytic surface at the points (the floor between domes faces up)."""
    _, dh_du, dh_dv = dome_height(points[..., 0] + 0.5, points[..., 1] + 0.5, K_DOMES)
    n = np.stack([-S_DOMES * dh_du, -S_DOMES * dh_dv, np.ones_like(dh_du)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    to_light = light - points
    return (n * to_light).sum(-1) / np.linalg.norm(to_light, axis=-1)


@pytest.fixture(scope="module")
def dome_scene(gl_session_ctx):
    scene = plane_scene(domes_texture_set(128, K_DOMES, 0.35, S_DOMES), S_DOMES)
    renderer = Renderer(gl_session_ctx, scene)
    camera = scene.camera(35.0, 20.0, fit=True)
    settings = RenderSettings(light_polar_deg=68.0, light_azimuth_deg=30.0, specular=0.0)
    hits, inside = dome_eye_hits(camera, 96)
    light = scene.light_position(settings)
    yield renderer, camera, settings, hits, inside, dome_light_excess(hits, light), dome_facing(hits, light)
    renderer.release()


@pytest.mark.parametrize("name", ["pom", "relief", "cone", "displaced"])
def test_shadows_darken_the_lee_of_the_domes(gl_ctx, dome_scene, name):
    """Domes on a flat floor, light 22 degrees above the horizon: where the analytic height field
    hides the light (by more than the penumbra) on floor facing the light, shadows on must darken
    the pixel (measured: luminance ratio on / off ~0.40 with strength 0.85); where it clears
    everything, nothing may change. `displaced` is shadow-mapped (the reference's shadows)."""
    renderer, camera, settings, _, inside, excess, facing = dome_scene
    soft = math.radians(settings.shadow_softness_deg)
    off = render_offscreen(renderer, name, camera, (96, 96), settings)
    on = render_offscreen(renderer, name, camera, (96, 96), settings.replace(shadows=True))
    ratio = luminance(on.color) / np.maximum(luminance(off.color), 1e-4)
    judged = inside & off.coverage & (facing > 0.15)  # cast shadows: the surface itself faces the light
    shadowed = judged & (excess > soft + 0.05)
    lit = judged & (excess < -soft - 0.05)
    assert shadowed.sum() > 60 and lit.sum() > 1000  # the expectation itself: both regions exist
    assert np.median(ratio[shadowed]) < 0.5 and (ratio[shadowed] < 0.7).mean() > 0.95, np.percentile(
        ratio[shadowed], [10, 50, 90]
    )
    assert (ratio[lit] > 0.97).mean() > 0.95 and np.median(ratio[lit]) > 0.995
    if name != "displaced":
        assert on.mean_samples > off.mean_samples  # the shadow rays are counted


def test_shadows_bring_the_techniques_closer_to_the_shadow_mapped_reference(gl_ctx):
    """Bevy's cube (real data), light 25 degrees above the horizon, 0 / 30 / 60 degrees: against
    `displaced` with its shadow-mapped soft shadows, pom, relief and cone with shadows are closer
    (SSIM and MAE) than without. (At 75 degrees the displaced surface's own silhouette, which no
    parallax technique has, dominates the error either way.)"""
    from viewer.compare import image_metrics

    scene = plane_scene(bevy_set(), 0.1)
    renderer = Renderer(gl_ctx, scene)
    settings = RenderSettings(light_polar_deg=65.0)
    lines = []
    try:
        for angle in (0.0, 30.0, 60.0):
            camera = scene.camera(angle, 0.0, fit=True)
            reference = render_offscreen(renderer, "displaced", camera, (160, 160), settings.replace(shadows=True))
            for name in ("pom", "relief", "cone"):
                plain = image_metrics(render_offscreen(renderer, name, camera, (160, 160), settings), reference)
                shadowed = image_metrics(
                    render_offscreen(renderer, name, camera, (160, 160), settings.replace(shadows=True)), reference
                )
                lines.append(
                    f"{name:6s} {angle:3.0f}  SSIM {plain['ssim']:.3f} -> {shadowed['ssim']:.3f}  "
                    f"MAE {plain['mae']:.4f} -> {shadowed['mae']:.4f}"
                )
                assert shadowed["ssim"] > plain["ssim"] + 0.004 and shadowed["mae"] < plain["mae"], lines[-1]
    finally:
        renderer.release()
        print("\n".join(lines))


def test_shadow_penumbra_widens_with_softness_and_strength_scales(gl_ctx, dome_scene):
    renderer, camera, settings, _, inside, _, facing = dome_scene
    off = render_offscreen(renderer, "pom", camera, (96, 96), settings)
    mask = inside & off.coverage & (facing > 0.15)

    def ratio(**changes):
        on = render_offscreen(renderer, "pom", camera, (96, 96), settings.replace(shadows=True, **changes))
        return (luminance(on.color) / np.maximum(luminance(off.color), 1e-4))[mask]

    hard, soft = ratio(shadow_softness_deg=0.0), ratio(shadow_softness_deg=10.0)
    partial = lambda r: ((r > 0.45) & (r < 0.92)).mean()
    assert partial(soft) > 2.0 * partial(hard) + 0.005, (partial(hard), partial(soft))
    half = ratio(shadow_strength=0.4)
    full = ratio()
    deep = full < 0.6
    assert deep.sum() > 30 and np.median(half[deep]) > np.median(full[deep]) + 0.2


# --- LOD fade ---------------------------------------------------------------------------------------


def flicker(renderer, name, camera, settings, size=128, frames=5, step_deg=0.05):
    """Mean absolute change between frames while the camera orbits by ``step_deg`` per frame."""
    images = [
        render_offscreen(
            renderer,
            name,
            dataclasses.replace(camera, azimuth_deg=camera.azimuth_deg + step_deg * k),
            (size, size),
            settings,
        )
        for k in range(frames)
    ]
    change = np.abs(np.diff(np.stack([i.color for i in images]), axis=0)).mean(axis=(0, 3))
    return float(change[images[0].coverage].mean())


def test_lod_fade_makes_distant_surfaces_cheap_and_plain_normal_mapping(gl_ctx):
    """The bump set repeated 1 .. 64 times on the plane (mip level ~0 .. 6 at 128 px): with the fade
    (levels 3 .. 5) POM's depth reads per pixel fall from ~15 to 0, the faded surface is exactly
    `normal`, and where the level is low it is exactly POM."""
    maps = bumps_texture_set(128, 4, 0.08)
    fade = RenderSettings(lod_fade=True)
    spp = {}
    for tiles in (1, 16, 64):
        scene = plane_scene(maps, 0.08, tiles=tiles)
        renderer = Renderer(gl_ctx, scene)
        camera = scene.camera(55.0, 20.0, fit=True)
        try:
            pom = render_offscreen(renderer, "pom", camera, (128, 128))
            faded = render_offscreen(renderer, "pom", camera, (128, 128), fade)
            normal = render_offscreen(renderer, "normal", camera, (128, 128))
        finally:
            renderer.release()
        spp[tiles] = (pom.mean_samples, faded.mean_samples, float(np.median(faded.strength[faded.surface])))
        if tiles == 1:
            assert np.array_equal(pom.color, faded.color)
        if tiles == 64:
            assert np.abs(faded.color - normal.color).max() <= 1.0 / 255
    print(spp)
    assert all(pom > 12.0 for pom, _, _ in spp.values())  # without the fade the cost stays
    assert spp[1][1] == spp[1][0] and spp[1][2] == 1.0
    assert 0.0 < spp[16][1] < 0.5 * spp[16][0] and 0.0 < spp[16][2] < 0.5
    assert spp[64][1] == 0.0 and spp[64][2] == 0.0


def test_lod_fade_stops_the_cone_shimmering_at_distance(gl_ctx):
    """Godot bricks repeated 4 times at 70 degrees: the cone search (LOD 0 reads) changes more
    from frame to frame than normal mapping under a slow orbit (measured +36 %; +23 % with 8
    repeats, +10 % with 16, where the fine relief is averaged away in the mip chain as well);
    faded out it is normal mapping, as stable, and reads nothing."""
    scene = plane_scene(godot_bricks(), 0.1, tiles=4)
    renderer = Renderer(gl_ctx, scene)
    camera = scene.camera(70.0, 20.0, fit=True)
    try:
        normal = flicker(renderer, "normal", camera, RenderSettings())
        cone = flicker(renderer, "cone", camera, RenderSettings())
        faded = flicker(renderer, "cone", camera, RenderSettings(lod_fade=True))
        cost = render_offscreen(renderer, "cone", camera, (128, 128), RenderSettings(lod_fade=True)).mean_samples
    finally:
        renderer.release()
    print(f"frame-to-frame change: normal {normal:.5f}, cone {cone:.5f}, cone + LOD fade {faded:.5f}")
    assert cone > 1.2 * normal
    assert faded <= 1.05 * normal
    assert cost == 0.0


# --- pixel depth offset -----------------------------------------------------------------------------


def probe_masks(gl_ctx, scene, names, angle=45.0, size=160):
    renderer = Renderer(gl_ctx, scene)
    camera = scene.camera(angle, 20.0, fit=True)
    settings = RenderSettings(probe="sphere")
    try:
        out = {"displaced": render_offscreen(renderer, "displaced", camera, (size, size), settings).probe}
        for name in names:
            out[name] = render_offscreen(renderer, name, camera, (size, size), settings).probe
            out[name + "+pdo"] = render_offscreen(
                renderer, name, camera, (size, size), settings.replace(depth_offset=True)
            ).probe
    finally:
        renderer.release()
    return out


def test_depth_offset_on_a_constant_depth_meets_the_sphere_where_the_reference_does(gl_ctx):
    """Depth 1 everywhere: the surface is the plane z = -s. With the depth offset the sphere shows
    exactly where it does against that plane in `displaced` (real depth); without, the polygon at
    z = 0 hides the whole band between."""
    maps = bumps_texture_set(64, 3, 0.06)
    scene = plane_scene(dataclasses.replace(maps, depth=np.ones_like(maps.depth)), 0.06)
    masks = probe_masks(gl_ctx, scene, ("pom", "cone"))
    ref = masks["displaced"]
    for name in ("pom", "cone"):
        assert (masks[name] ^ ref).sum() > 0.2 * ref.sum()
        assert (masks[name + "+pdo"] ^ ref).sum() <= 0.01 * ref.sum() + 2, name


def test_depth_offset_follows_the_relief(gl_ctx):
    """Godot bricks (real data) with a sphere pushed into them: with the depth offset the sphere
    shows in the grooves and hides under the bricks as in `displaced`; the pixels where the
    reference sees the sphere below the polygon must change, and the mask gets closer to the
    reference (measured: 98 % of those pixels change, 2 % shown wrongly, mismatch down to 3-11 %)."""
    masks = probe_masks(gl_ctx, plane_scene(godot_bricks(), 0.1), ("pom", "relief", "cone"))
    ref = masks["displaced"]
    print({k: int(v.sum()) for k, v in masks.items()}, {k: int((masks[k] ^ ref).sum()) for k in masks})
    for name in ("pom", "relief", "cone"):
        plain, offset = masks[name], masks[name + "+pdo"]
        must_change = ref & ~plain  # the reference sees the sphere below the polygon, in a groove
        assert must_change.sum() > 0.1 * ref.sum()
        assert offset[must_change].mean() > 0.85, name
        assert not (plain & ~offset).any()  # the offset only ever pushes the surface back
        hidden = offset & ~ref  # shown although the relief covers it in the reference
        assert hidden.sum() <= 0.05 * ref.sum(), name
        assert (offset ^ ref).sum() < 0.3 * (plain ^ ref).sum(), name
