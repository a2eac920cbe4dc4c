"""The bake against analytic ground truth, real data, determinism and its CLI.

Tolerances are ones a correct ray-cast baker meets at these tessellations and resolutions; each
test states where its error budget comes from.
"""

import hashlib
import os

import numpy as np
import pytest

from helpers.bake import angle_deg, texel_frames
from helpers.data import mesh_file
from helpers.meshes import write_obj
from parallax.cli import main
from pipeline.asset.images import image_info, read_image
from pipeline.bake import BakeConfig, bake
from pipeline.bake.samples import grid_mesh
from pipeline.geometry import maps

AMP = 0.05


def wave(x, y):
    """Smooth analytic relief on [-1, 1]^2: 0.05 sin(pi x) cos(pi y / 2)**2 ... 1 period."""
    return AMP * np.sin(np.pi * x) * np.cos(0.5 * np.pi * y) ** 2


def wave_normal(x, y):
    hx = AMP * np.pi * np.cos(np.pi * x) * np.cos(0.5 * np.pi * y) ** 2
    hy = -AMP * np.pi * np.sin(np.pi * x) * np.cos(0.5 * np.pi * y) * np.sin(0.5 * np.pi * y)
    n = np.stack([-hx, -hy, np.ones_like(hx)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def plane_bake(tmp_path_factory):
    """A 201x201 grid displaced by `wave`, baked at 256^2 onto the 2-triangle quad."""
    tmp = tmp_path_factory.mktemp("plane")
    pos, faces = grid_mesh(201, wave)
    high = write_obj(tmp / "wave_high.obj", pos, faces)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    low = write_obj(tmp / "quad.obj", quad, [[0, 1, 2], [0, 2, 3]], uvs=(quad[:, :2] + 1) / 2)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp / "asset"), resolution=256, quiet=True))
    return m


def test_plane_height_depth_normal_against_analytic(plane_bake):
    m = plane_bake
    d = m["_dir"]
    res = 256
    r, c = np.mgrid[0:res, 0:res]
    x = 2 * (c + 0.5) / res - 1
    y = 2 * (1 - (r + 0.5) / res) - 1
    h = read_image(os.path.join(d, "height.exr"))[:, :, 0]
    truth = wave(x, y)
    err = np.abs(h - truth)
    # piecewise-linear high-poly (cell 0.01): |h''| dx^2 / 8 ~ 6e-6; float32 rays ~1e-7
    assert err.mean() < 2e-5 and err.max() < 1e-4, (err.mean(), err.max())
    assert m["height"]["min"] == pytest.approx(truth.min(), abs=1e-4)
    assert m["height"]["max"] == pytest.approx(truth.max(), abs=1e-4)
    depth = read_image(os.path.join(d, "depth.png"))[:, :, 0]
    assert depth.min() == 0.0 and depth.max() == 1.0
    expect = (m["height"]["max"] - h) / (m["height"]["max"] - m["height"]["min"])
    assert np.abs(depth - expect).max() <= 1.0 / 65535 + 1e-6  # 16-bit quantisation
    # parallax scale: depth range (0.1 object units) x 0.5 uv per object unit
    assert m["parallax"]["uv_per_object_unit"] == pytest.approx(0.5)
    assert m["parallax"]["height_scale_uv"] == pytest.approx(0.5 * (truth.max() - truth.min()), rel=2e-3)
    nrm = maps.decode_normals(read_image(os.path.join(d, "normal.png")))
    ang = angle_deg(nrm.reshape(-1, 3), wave_normal(x, y).reshape(-1, 3))
    # interpolated vertex normals of a 200-cell grid vs the smooth surface: ~0.05 deg typical
    assert np.median(ang) < 0.1 and np.percentile(ang, 99) < 0.3, (np.median(ang), np.percentile(ang, 99))
    assert m["stats"]["coverage"] == 1.0 and m["stats"]["miss_rate"] == 0.0


def test_derived_normals_agree_with_baked(plane_bake):
    d = plane_bake["_dir"]
    n = maps.decode_normals(read_image(os.path.join(d, "normal.png"))).reshape(-1, 3)
    nd = maps.decode_normals(read_image(os.path.join(d, "normal_derived.png"))).reshape(-1, 3)
    ang = angle_deg(n, nd)
    # central differences of a 256^2 height map: O(dx^2) slope error, larger on the 1-texel rim
    assert np.median(ang) < 0.2 and np.percentile(ang, 99) < 1.0, (np.median(ang), np.percentile(ang, 99))


def test_outputs_formats_and_glb(plane_bake):
    import trimesh

    from pipeline.asset.gltf import read_glb

    m = plane_bake
    d = m["_dir"]
    expect = {
        "normal.png": (3, 16),
        "normal_derived.png": (3, 16),
        "depth.png": (1, 16),
        "height.exr": (1, 32),
        "normal_depth.png": (4, 16),
        "mask.png": (1, 8),
        "misses.png": (1, 8),
    }
    for name, (ch, bits) in expect.items():
        info = image_info(os.path.join(d, name))
        assert (info.width, info.height, info.channels, info.bits) == (256, 256, ch, bits), name
    for key, entry in m["files"].items():
        path = os.path.join(d, entry["path"])
        assert hashlib.sha256(open(path, "rb").read()).hexdigest() == entry["sha256"], key
    pack = read_image(os.path.join(d, "normal_depth.png"))
    assert np.array_equal(pack[:, :, :3], read_image(os.path.join(d, "normal.png")))
    assert np.array_equal(pack[:, :, 3], read_image(os.path.join(d, "depth.png"))[:, :, 0])
    prim = read_glb(os.path.join(d, m["mesh"]))[0]
    assert prim.tangents is not None and np.allclose(np.abs(prim.tangents[:, 3]), 1)
    assert np.allclose(prim.tangents[:, :3], [1, 0, 0], atol=1e-6)  # u along +x
    assert "normalTexture" in prim.material
    par = prim.material["extras"]["parallax"]
    assert par["height_scale_uv"] == pytest.approx(m["parallax"]["height_scale_uv"])
    tm = trimesh.load(os.path.join(d, m["mesh"]), force="mesh")
    assert len(tm.vertices) == len(prim.positions)
    for key in ("uv_origin", "depth", "tangent_w", "normal_y", "color_space", "image_rows"):
        assert key in m["conventions"]
    assert set(m["stats"]["timings_s"]) >= {
        "load",
        "unwrap",
        "tangents",
        "bvh",
        "probes",
        "raster",
        "rays",
        "shading",
        "padding",
        "export",
    }


def bumped_radius(u):
    return 1.0 + 0.05 * np.sin(8 * u[..., 0]) * np.sin(8 * u[..., 1]) * np.sin(8 * u[..., 2])


def bumped_normal(x):
    """Outward normal of |x| = R(x / |x|)."""
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    u = x / r
    s = np.sin(8 * u)
    c = np.cos(8 * u)
    grad_u = 0.4 * np.stack(
        [c[..., 0] * s[..., 1] * s[..., 2], s[..., 0] * c[..., 1] * s[..., 2], s[..., 0] * s[..., 1] * c[..., 2]], -1
    )
    tangential = grad_u - (grad_u * u).sum(-1, keepdims=True) * u
    n = u - tangential / r
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_bumped_sphere_onto_coarse_sphere(tmp_path):
    """icosphere(6) bumped by 0.05 sin(8x)sin(8y)sin(8z), onto icosphere(2) unwrapped by xatlas."""
    import trimesh

    hi = trimesh.creation.icosphere(6)
    u = hi.vertices / np.linalg.norm(hi.vertices, axis=1, keepdims=True)
    high = write_obj(tmp_path / "bumped.obj", u * bumped_radius(u)[:, None], hi.faces)
    lo = trimesh.creation.icosphere(2)
    low = write_obj(tmp_path / "ico2.obj", lo.vertices, lo.faces)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp_path / "asset"), resolution=256, quiet=True))
    assert m["inputs"]["low"]["uv_source"] == "xatlas" and m["stats"]["charts"] > 1
    assert m["stats"]["miss_rate"] == 0.0
    f = texel_frames(m["_dir"], m)
    n_unit = f["N"] / np.linalg.norm(f["N"], axis=1, keepdims=True)
    # exact height along the ray P + h N on the analytic surface (Newton on |P + hN| = R)
    h = np.zeros(len(n_unit))
    for _ in range(20):
        q = f["P"] + h[:, None] * n_unit
        rq = np.linalg.norm(q, axis=1)
        h += (bumped_radius(q / rq[:, None]) - rq) / (q / rq[:, None] * n_unit).sum(1)
    baked = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0].reshape(-1)[f["index"]]
    err = np.abs(baked - h)
    # 41k-vertex high-poly (edge ~0.019): chordal error of the bumps up to ~2e-4
    assert err.mean() < 1e-4 and np.percentile(err, 99) < 4e-4, (err.mean(), np.percentile(err, 99))
    # normals: analytic normal at the hit into the texel's tangent frame
    q = f["P"] + h[:, None] * n_unit
    truth = maps.world_to_tangent(bumped_normal(q), f["T"], f["N"], f["w"])
    nrm = maps.decode_normals(read_image(os.path.join(m["_dir"], "normal.png"))).reshape(-1, 3)[f["index"]]
    ang = angle_deg(nrm, truth)
    assert np.median(ang) < 0.3 and np.percentile(ang, 99) < 1.5, (np.median(ang), np.percentile(ang, 99))


def test_bake_is_deterministic(tmp_path, scaled_cube):
    high = str(mesh_file("bumpy-cube.obj"))
    low = scaled_cube
    digests = []
    for k in range(2):
        m = bake(BakeConfig(high=high, low=low, out=str(tmp_path / f"a{k}"), resolution=128, quiet=True))
        digests.append({key: e["sha256"] for key, e in m["files"].items()})
    assert digests[0] == digests[1]


def test_real_bumpy_cube_onto_cube(tmp_path, scaled_cube):
    low = scaled_cube
    m = bake(
        BakeConfig(high=str(mesh_file("bumpy-cube.obj")), low=low, out=str(tmp_path / "a"), resolution=256, quiet=True)
    )
    st = m["stats"]
    assert m["inputs"]["low"]["uv_source"] == "file"
    # cross layout: 6 faces of (1/4)^2 each = 37.5 % of the texture
    assert st["coverage"] == pytest.approx(6 / 16, abs=0.01)
    assert st["miss_rate"] < 0.001
    # bumps rise up to 4.34 - 2.08 = 2.26 above the cube's faces (further along the diagonal normals)
    assert 1.5 < m["height"]["max"] < 3.5 and m["height"]["min"] > -0.5


def test_real_spot_onto_control_mesh(tmp_path):
    m = bake(
        BakeConfig(
            high=str(mesh_file("spot/spot_triangulated.obj")),
            low=str(mesh_file("spot/spot_control_mesh.obj")),
            out=str(tmp_path / "a"),
            resolution=256,
            quiet=True,
        )
    )
    st = m["stats"]
    # Spot's UVs reach u = -0.052: outside the texture, so auto re-unwraps and says why
    assert m["inputs"]["low"]["uv_source"] == "xatlas"
    assert "leave [0, 1]" in m["inputs"]["low"]["uv_note"]
    # the coarse cage's smooth normals graze the thin horns and ears: a few rays pass beside them
    assert st["coverage"] > 0.2 and st["miss_rate"] < 0.03
    assert 0.05 < m["stats"]["front"] < 0.5 and 0.05 < m["stats"]["back"] < 0.5
    # the cage lies outside the surface: heights are mostly negative (inward)
    h = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0]
    mask = read_image(os.path.join(m["_dir"], "mask.png"))[:, :, 0] > 0.5
    assert np.median(h[mask]) < 0


# three holes cut out of the teapot's body and spout (radius 0.3 around each centre, object units)
TEAPOT_HOLES = np.array([[0.0, 1.5, 2.0], [0.0, 1.5, -2.0], [2.0, 1.2, 0.0]])
TEAPOT_HOLE_RADIUS = 0.3


def test_real_teapot_unwrap_path(tmp_path):
    """The Utah teapot (6.4 units long) with three holes cut into it, baked onto the intact
    teapot decimated to ~1,500 faces and written without UVs: xatlas unwraps the low-poly, the
    rays over the holes miss (and only there), and the heights stay at the decimation error."""
    from pipeline.bake.lowpoly import decimate
    from pipeline.bake.meshio import load_mesh

    teapot = load_mesh(mesh_file("teapot.obj"))
    low = write_obj(tmp_path / "teapot_low.obj", *decimate(teapot.positions, teapot.faces, 1500))
    tri = teapot.positions[teapot.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    near_hole = np.linalg.norm(tri.mean(1)[:, None] - TEAPOT_HOLES[None], axis=2).min(1) < TEAPOT_HOLE_RADIUS
    cut = area[near_hole].sum() / area.sum()  # 1.8 % of the surface
    high = write_obj(tmp_path / "teapot_holes.obj", teapot.positions, teapot.faces[~near_hole])
    m = bake(BakeConfig(high=high, low=low, out=str(tmp_path / "a"), resolution=256, quiet=True))
    st = m["stats"]
    assert m["inputs"]["low"]["uv_source"] == "xatlas"
    assert st["charts"] > 5 and 0.2 < st["coverage"] < 0.9
    # rays over the holes miss (measured 1.2 % for 1.8 % of the area cut: some pass through a
    # hole and meet the far wall inside the auto ray window)
    assert 0.3 * cut < st["miss_rate"] < cut
    f = texel_frames(m["_dir"], m)
    missed = read_image(os.path.join(m["_dir"], "misses.png"))[:, :, 0].reshape(-1)[f["index"]] > 0.5
    hole_distance = np.linalg.norm(f["P"][:, None] - TEAPOT_HOLES[None], axis=2).min(1)
    # the misses lie over the cut holes (rays from texels a little beyond the cut radius slant in:
    # measured up to 0.42) or at the spout's own open end (x > 2.8, y ~ 2.46: 12 of 200 measured),
    # and a few hits rejected as skimming where the handle and the lid meet the body (3 measured)
    spout_end = (f["P"][:, 0] > 2.8) & (f["P"][:, 1] > 2.3)
    stray = missed & (hole_distance > TEAPOT_HOLE_RADIUS + 0.15) & ~spout_end
    assert missed.sum() > 100 and stray.sum() <= 4, f["P"][stray]
    # away from the holes the low-poly decimates the same surface: heights at the decimation error
    # (99th percentile measured 0.011, 0.2 % of the teapot's size)
    h = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0].reshape(-1)[f["index"]]
    mask = read_image(os.path.join(m["_dir"], "mask.png"))[:, :, 0].reshape(-1)[f["index"]] > 0.5
    far = mask & (hole_distance > TEAPOT_HOLE_RADIUS + 0.5)
    assert far.sum() > 0.8 * mask.sum() and np.percentile(np.abs(h[far]), 99) < 0.03


def test_decimate_path(tmp_path):
    m = bake(
        BakeConfig(
            high=str(mesh_file("bumpy-cube.obj")), target_faces=500, out=str(tmp_path / "a"), resolution=128, quiet=True
        )
    )
    assert m["inputs"]["low"]["source"] == "decimated"
    assert 400 <= m["inputs"]["low"]["faces"] <= 520
    assert m["stats"]["miss_rate"] < 0.01


# ---- CLI ---------------------------------------------------------------------------------------


def test_cli_bake_end_to_end(tmp_path, capsys, scaled_cube):
    import trimesh

    low = scaled_cube
    out = tmp_path / "cli"
    rc = main(
        [
            "bake",
            str(mesh_file("bumpy-cube.obj")),
            "--low",
            low,
            "--out",
            str(out),
            "--resolution",
            "128",
            "--normal-y",
            "dx",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "bumpy-cube.glb" in text and "coverage" in text
    m = __import__("json").load(open(out / "asset.json"))
    assert m["conventions"]["normal_y"] == "dx" and m["config"]["resolution"] == 128
    assert m["inputs"]["high"]["sha256"] == hashlib.sha256(open(mesh_file("bumpy-cube.obj"), "rb").read()).hexdigest()
    scene = trimesh.load(out / "bumpy-cube.glb")
    assert len(scene.geometry) == 1
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]


def test_cli_demo(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "demo"), "--resolution", "128", "--no-compare"])
    assert rc == 0
    assert (tmp_path / "demo" / "brick_wall" / "asset.json").exists()
    assert "brick_wall.glb" in capsys.readouterr().out


def _bad(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    rc = main(argv + ["--out", str(out)])
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("error:")]
    assert rc == 2, err
    assert len(lines) == 1 and needle in lines[0], err
    assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".never")]
    return lines[0]


def test_bad_inputs_fail_cleanly(tmp_path, capsys, scaled_cube):
    cube = scaled_cube
    bumpy = str(mesh_file("bumpy-cube.obj"))
    # missing file
    line = _bad(tmp_path, capsys, ["bake", str(tmp_path / "nope.obj"), "--low", cube], "not found")
    assert "nope.obj" in line
    # unsupported format
    (tmp_path / "mesh.xyz").write_text("1 2 3\n")
    _bad(tmp_path, capsys, ["bake", str(tmp_path / "mesh.xyz"), "--low", cube], "unsupported")
    # unreadable (garbage bytes in a .ply), and a folder given as a file
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x01garbage" * 50)
    _bad(tmp_path, capsys, ["bake", str(tmp_path / "garbage.ply"), "--low", cube], "garbage.ply")
    _bad(tmp_path, capsys, ["bake", str(tmp_path), "--low", cube], "not a readable file")
    # empty mesh
    (tmp_path / "empty.obj").write_text("# nothing\n")
    _bad(tmp_path, capsys, ["bake", str(tmp_path / "empty.obj"), "--low", cube], "empty")
    # NaN vertices
    write_obj(tmp_path / "nan.obj", [[0, 0, 0], [1, 0, float("nan")], [0, 1, 0]], [[0, 1, 2]])
    _bad(tmp_path, capsys, ["bake", str(tmp_path / "nan.obj"), "--low", cube], "NaN")
    # degenerate-only faces
    write_obj(tmp_path / "flat.obj", [[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    _bad(tmp_path, capsys, ["bake", str(tmp_path / "flat.obj"), "--low", cube], "degenerate")
    # a low-poly far from the high-poly: every ray misses
    from pipeline.bake.meshio import load_mesh

    c = load_mesh(cube)
    far = write_obj(tmp_path / "far.obj", c.positions + 100.0, c.faces, uvs=c.uvs)
    line = _bad(
        tmp_path,
        capsys,
        ["bake", bumpy, "--low", far, "--front", "1", "--back", "1", "--resolution", "64"],
        "every ray missed",
    )
    assert "far.obj" in line
    # --unwrap keep with UVs outside [0, 1]
    spot = str(mesh_file("spot/spot_control_mesh.obj"))
    _bad(
        tmp_path,
        capsys,
        ["bake", str(mesh_file("spot/spot_triangulated.obj")), "--low", spot, "--unwrap", "keep"],
        "leave [0, 1]",
    )
    # absurd resolution
    _bad(tmp_path, capsys, ["bake", bumpy, "--low", cube, "--resolution", "100000"], "resolution")
    _bad(tmp_path, capsys, ["bake", bumpy, "--low", cube, "--resolution", "0"], "resolution")


def test_partial_misses_reported(tmp_path):
    """A low-poly larger than the high-poly: the rim's rays miss; the bake succeeds and says so."""
    pos, faces = grid_mesh(41, wave)
    high = write_obj(tmp_path / "h.obj", pos * [0.8, 0.8, 1.0], faces)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    low = write_obj(tmp_path / "q.obj", quad, [[0, 1, 2], [0, 2, 3]], uvs=(quad[:, :2] + 1) / 2)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp_path / "a"), resolution=64, quiet=True))
    assert m["stats"]["miss_rate"] == pytest.approx(1 - 0.8**2, abs=0.03)
    misses = read_image(os.path.join(m["_dir"], "misses.png"))[:, :, 0]
    assert misses[0, 0] == 1.0 and misses[32, 32] == 0.0


def test_cone_map_in_asset(tmp_path, scaled_cube):
    """--cone writes cone.png: the relaxed cone map of the written depth map, listed and checked."""
    from pipeline.asset.cone_png import read_cone_png
    from pipeline.geometry.cone import relaxed_cone_map

    low = scaled_cube
    out = tmp_path / "cone"
    assert (
        main(
            [
                "bake",
                str(mesh_file("bumpy-cube.obj")),
                "--low",
                low,
                "--out",
                str(out),
                "--resolution",
                "64",
                "--cone",
                "--quiet",
            ]
        )
        == 0
    )
    m = __import__("json").load(open(out / "asset.json"))
    assert m["files"]["cone"]["path"] == "cone.png" and m["cone"]["file"] == "cone.png"
    info = image_info(out / "cone.png")
    assert (info.channels, info.bits) == (1, 16)
    depth = read_image(out / "depth.png")[:, :, 0]
    expect = relaxed_cone_map(depth, tile=False)
    got = read_cone_png(out / "cone.png")
    assert np.all(got <= expect + 1e-12) and np.abs(got - expect).max() < 2.0 / 65535 * 2
    assert main(["check", str(out), "-q"]) == 0
