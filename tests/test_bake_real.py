"""Real meshes bake as well as the plane: heights from the surface itself (stray hits rejected,
misses answered by the closest point), an atlas that uses the texture, warnings with numbers, and
the high-poly stored for compare. Data: tests/data (teapot, fandisk, spot, bumpy cube) and generated meshes.
"""

import json
import os

import numpy as np
import pytest

from helpers.data import mesh_file
from helpers.meshes import write_obj
from parallax.cli import main
from pipeline.asset.images import read_image
from pipeline.bake import BakeConfig, bake
from pipeline.bake.lowpoly import decimate
from pipeline.bake.meshio import load_mesh
from pipeline.bake.samples import grid_mesh
from pipeline.errors import UserError
from pipeline.geometry.normals import smooth_normals

QUAD = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)


def accepted_heights(manifest):
    d = manifest["_dir"]
    h = read_image(os.path.join(d, "height.exr"))[:, :, 0]
    mask = read_image(os.path.join(d, "mask.png"))[:, :, 0] > 0.5
    miss = read_image(os.path.join(d, "misses.png"))[:, :, 0] > 0.5
    return h[mask & ~miss]


@pytest.mark.parametrize("name", ["teapot.obj", "fandisk.obj", "spot/spot_triangulated.obj", "bumpy-cube.obj"])
def test_depth_range_comes_from_the_surface(name, tmp_path):
    """Decimated to 2000 faces and baked at 512²: the range is at most twice the robust range
    (p0.1 .. p99.9) of the accepted heights (the teapot's was 3.5 x before: rays grazing its
    creases), the manifest's range is the accepted one, and the counts are in stats."""
    m = bake(BakeConfig(high=str(mesh_file(name)), out=str(tmp_path / "a"), resolution=512, quiet=True))
    h = accepted_heights(m)
    lo, hi = np.percentile(h, [0.1, 99.9])
    assert (h.max() - h.min()) <= 2.0 * (hi - lo), (h.min(), h.max(), lo, hi)
    assert m["height"]["min"] == pytest.approx(float(h.min())) and m["height"]["max"] == pytest.approx(float(h.max()))
    st = m["stats"]
    for key in ("rejected_strays", "backfacing_samples", "fallback_closest", "ray_miss_rate"):
        assert key in st
    assert st["miss_rate"] < 0.002
    # the atlas: xatlas chose the scale (already > 0.5 at 512², where charts' borders cost most)
    assert st["coverage"] > 0.5 and m["inputs"]["low"]["max_chart_area"] == 0.0


def test_teapot_depth_range_at_1024(tmp_path):
    """At 1024² the teapot's range was 2.69 x its robust range: rays leaving the decimated
    spout's folded rim within 15° of their faces' planes hit its lip 0.03 away. The clearance
    test rejects them (stats.stray_test.skimming); what is left, at most 2.1 x, is the lid knob's
    underside and the lid's rim, real geometry (docs/BAKING.md)."""
    m = bake(BakeConfig(high=str(mesh_file("teapot.obj")), out=str(tmp_path / "a"), resolution=1024, quiet=True))
    h = accepted_heights(m)
    lo, hi = np.percentile(h, [0.1, 99.9])
    assert (h.max() - h.min()) <= 2.1 * (hi - lo), (h.min(), h.max(), lo, hi)
    assert m["stats"]["stray_test"]["skimming"]["rejected"] > 0 and m["stats"]["miss_rate"] < 0.001


@pytest.mark.parametrize("name", ["teapot.obj", "fandisk.obj", "spot/spot_triangulated.obj", "bumpy-cube.obj"])
def test_fast_decimation_with_minimax_normals_keeps_the_range_within_twice_the_robust_range(name, tmp_path):
    """At 1024² the defaults (pymeshlab's closer fit, area-weighted normals) leave the teapot at
    2.01 and fandisk at 2.08: real relief at the knob and rays tilted 45-75° from their faces at
    creases (docs/BAKING.md). fast-simplification's decimation with minimax normals (the least
    largest tilt of a ray against the faces around its vertex): teapot 1.53, fandisk 1.69, spot
    1.40, bumpy cube 1.59 (every shared mesh 1.07-1.80 at 1024² and 2048²)."""
    out = tmp_path / "a"
    args = ["bake", str(mesh_file(name)), "--out", str(out), "--resolution", "1024", "--quiet"]
    assert main([*args, "--decimator", "fast", "--low-normals", "minimax"]) == 0
    m = json.loads((out / "asset.json").read_text())
    m["_dir"] = str(out)
    h = accepted_heights(m)
    lo, hi = np.percentile(h, [0.1, 99.9])
    assert (h.max() - h.min()) <= 2.0 * (hi - lo), (h.min(), h.max(), lo, hi)
    low = m["inputs"]["low"]
    assert low["normals_source"] == "minimax" and low["decimator"] == "fast"
    assert m["stats"]["miss_rate"] < 0.001


@pytest.mark.parametrize(
    "name, faces",
    [
        ("teapot.obj", 2000),
        ("teapot.obj", 3000),
        ("spot/spot_triangulated.obj", 2000),
        ("spot/spot_triangulated.obj", 3000),
        ("bumpy-cube.obj", 2000),
        ("bumpy-cube.obj", 3000),
        ("spot/spot_control_mesh.obj", None),
    ],
)
def test_atlas_covers_most_of_the_texture(name, faces):
    """At 2048², with the default options: >= 60 % of the texel centres covered (35 % with the old
    fixed half-fill scale, 0.59 on the spot cage with one packing); measured 0.684 / 0.659 (teapot),
    0.654 / 0.666 (spot), 0.624 / 0.661 (bumpy cube) at 2000 / 3000 faces, 0.662 on the cage."""
    from pipeline.bake.unwrap import covered_fraction, unwrap

    mesh = load_mesh(mesh_file(name))
    pos, tri = (mesh.positions, mesh.faces) if faces is None else decimate(mesh.positions, mesh.faces, faces)
    vmap, new_faces, uvs, stats = unwrap(pos, tri, smooth_normals(pos, tri), 2048)
    assert covered_fraction(uvs, new_faces, 2048) >= 0.60, stats
    assert uvs.min() >= 0 and uvs.max() <= 1 and np.array_equal(vmap[new_faces], tri)
    assert 0.5 < stats["atlas_utilization"] <= 1.0 and stats["pack_resolution"] <= 1024
    assert stats["pack_padding"] >= 4 and stats["uv_quality"] == "fast"


@pytest.mark.parametrize("name", ["teapot.obj", "spot/spot_triangulated.obj"])
def test_atlas_does_not_depend_on_units(name):
    """The same decimated mesh in units 100 x larger (metres instead of centimetres): xatlas' own
    scale estimate saturates on small meshes and packed spot into a tenth of the atlas (0.10 covered
    before, teapot 0.35); the unwrap scales every mesh to the same surface area first, so the
    coverage is that of the unit-scale mesh (>= 0.60 at 2048²)."""
    from pipeline.bake.unwrap import covered_fraction, unwrap

    mesh = load_mesh(mesh_file(name))
    pos, faces = decimate(mesh.positions, mesh.faces, 2000)
    unit = unwrap(pos, faces, smooth_normals(pos, faces), 2048)
    pos = pos * 0.01
    vmap, new_faces, uvs, stats = unwrap(pos, faces, smooth_normals(pos, faces), 2048)
    covered = covered_fraction(uvs, new_faces, 2048)
    assert covered >= 0.60 and covered == pytest.approx(covered_fraction(unit[2], unit[1], 2048), abs=0.01), stats
    assert stats["position_scale"] == pytest.approx(100 * unit[3]["position_scale"], rel=1e-6)
    assert uvs.min() >= 0 and uvs.max() <= 1 and np.array_equal(vmap[new_faces], faces)
    # texels per unit are reported in the mesh's own units: 100 x those at unit scale
    assert stats["texels_per_unit"] == pytest.approx(100 * unit[3]["texels_per_unit"], rel=0.05)
    extent = np.ptp(pos, axis=0).max()
    assert 0.2 * 2048 / extent < stats["texels_per_unit"] < 5 * 2048 / extent


def spikes(x, y):
    """A gentle wave and three cones 0.02 wide rising 0.3 (6 x the wave): 0.09 % of the area."""
    h = 0.05 * np.sin(np.pi * x) * np.cos(0.5 * np.pi * y) ** 2
    for cx, cy in ((-0.5, -0.3), (0.25, 0.4), (0.6, -0.6)):
        d = np.hypot(x - cx, y - cy)
        h = h + np.where(d < 0.02, 0.3 * (1 - d / 0.02), 0.0)
    return h


def test_real_peaks_are_kept(tmp_path):
    """Tall thin spikes baked onto the quad keep their true maximum (within 1 %): rejection is not
    clipping at percentiles, and the default ray distance reaches them."""
    from pipeline.bake.rays import RayScene

    pos, faces = grid_mesh(401, spikes)  # cell 0.005: cone tips on vertices
    high = write_obj(tmp_path / "spikes.obj", pos, faces)
    low = write_obj(tmp_path / "quad.obj", QUAD, [[0, 1, 2], [0, 2, 3]], uvs=(QUAD[:, :2] + 1) / 2)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp_path / "a"), resolution=512, quiet=True))
    # the truth: the high-poly's own height under every texel centre, from rays cast straight down
    t = (np.arange(512) + 0.5) / 512 * 2 - 1
    x, y = np.meshgrid(t, t)
    origins = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    down = np.tile([0.0, 0.0, -1.0], (x.size, 1))
    truth = 1.0 - float(RayScene(pos, faces).intersect(origins, down, 2.0)[0].min())
    assert truth > 0.29
    assert m["height"]["max"] == pytest.approx(truth, rel=0.01)
    assert m["stats"]["rejected_strays"] == 0 and m["stats"]["miss_rate"] == 0.0
    assert m["stats"]["stray_test"]["candidates"] > 0  # the peaks lie beyond the fences


def test_spot_on_its_control_mesh_misses_under_one_percent(tmp_path):
    """Spot onto its 188-vertex Catmull-Clark cage: 1.6 % of the rays miss the thin parts (ears,
    horns); the closest-point fallback answers them (xNormal's rule), misses <= 1 %."""
    high, low = mesh_file("spot/spot_triangulated.obj"), mesh_file("spot/spot_control_mesh.obj")
    m = bake(BakeConfig(high=str(high), low=str(low), out=str(tmp_path / "a"), resolution=256, quiet=True))
    st = m["stats"]
    assert st["ray_miss_rate"] > 0.01 and st["miss_rate"] <= 0.01 and st["fallback_closest"] > 0
    off = bake(
        BakeConfig(
            high=str(high), low=str(low), out=str(tmp_path / "b"), resolution=256, quiet=True, miss_fallback="none"
        )
    )
    # without the fallback, the misses are the rays' and the rejected hits (near the ears, rays
    # from the head meet the high-poly inside the cage's ears: that part's relief)
    o = off["stats"]
    assert o["fallback_closest"] == 0
    assert o["miss_rate"] == pytest.approx(o["ray_miss_rate"] + o["rejected_strays"] / o["covered"])


@pytest.fixture(scope="module")
def teapot_low(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("teapot")
    mesh = load_mesh(mesh_file("teapot.obj"))
    pos, faces = decimate(mesh.positions, mesh.faces, 1500)
    return str(mesh_file("teapot.obj")), tmp, pos, faces


def codes(manifest):
    return {w["code"]: w for w in manifest["warnings"]}


def test_flat_shaded_soup_warns_and_smooth_welds(teapot_low, capsys):
    """A triangle soup with per-face normals (every vertex split): the bake says so, with the
    numbers; --low-normals smooth welds by position and the warning goes."""
    high, tmp, pos, faces = teapot_low
    soup = pos[faces].reshape(-1, 3)
    tri = pos[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn = np.repeat(fn / np.linalg.norm(fn, axis=1, keepdims=True), 3, axis=0)
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in soup] + [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in fn]
    lines += [f"f {a}//{a} {a + 1}//{a + 1} {a + 2}//{a + 2}" for a in range(1, len(soup) + 1, 3)]
    low = tmp / "soup.obj"
    low.write_text("\n".join(lines) + "\n")
    low = str(low)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp / "flat"), resolution=128))
    w = codes(m)["flat_shaded_low"]
    assert w["values"]["flat_faces"] > 0.99 and w["values"]["split_vertices"] == 1.0
    assert "--low-normals smooth" in w["message"] and "warning: " in capsys.readouterr().out
    s = bake(BakeConfig(high=high, low=low, out=str(tmp / "smooth"), resolution=128, low_normals="smooth", quiet=True))
    assert "flat_shaded_low" not in codes(s)
    from pipeline.asset.gltf import read_glb

    (glb,) = read_glb(os.path.join(s["_dir"], s["mesh"]))
    key = np.round(glb.positions, 5)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    # copies of one position share one normal (welded before smoothing)
    spread = np.zeros(group.max() + 1)
    np.maximum.at(
        spread, group, np.linalg.norm(glb.normals - glb.normals[np.unique(group, return_index=True)[1]][group], axis=1)
    )
    assert spread.max() < 1e-4
    # a flat plane split per face is no problem: its face normals are its smooth normals
    quad = tmp / "quad_soup.obj"
    quad.write_text(
        "".join(f"v {x:g} {y:g} 0\nvt {(x + 1) / 2:g} {(y + 1) / 2:g}\n" for x, y, _ in QUAD[[0, 1, 2, 0, 2, 3]])
        + "vn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 4/4/1 5/5/1 6/6/1\n"
    )
    pos_w, faces_w = grid_mesh(21, lambda x, y: 0.02 * x * y)
    plane = bake(
        BakeConfig(
            high=write_obj(tmp / "wave.obj", pos_w, faces_w),
            low=str(quad),
            out=str(tmp / "plane"),
            resolution=32,
            quiet=True,
        )
    )
    assert plane["inputs"]["low"]["normals_source"] == "file" and "flat_shaded_low" not in codes(plane)


def test_meshes_in_different_frames_warn(teapot_low):
    """The high-poly translated 3.4 units (half the teapot's length): the boxes' offset and the
    miss rate are reported, the bake still finishes."""
    high, tmp, pos, faces = teapot_low
    low = write_obj(tmp / "low.obj", pos + [3.4, 0, 0], faces)
    m = bake(BakeConfig(high=high, low=low, out=str(tmp / "moved"), resolution=128, quiet=True))
    w = codes(m)
    assert w["bounds_mismatch"]["values"]["offset"][0] == pytest.approx(3.4, abs=0.01)
    assert w["bounds_mismatch"]["values"]["scale"] == pytest.approx(1.0, abs=0.02)
    assert "high_miss_rate" in w and w["high_miss_rate"]["values"]["ray_miss_rate"] > 0.05
    ok = bake(
        BakeConfig(
            high=high, low=write_obj(tmp / "same.obj", pos, faces), out=str(tmp / "same"), resolution=128, quiet=True
        )
    )
    assert not {"bounds_mismatch", "high_miss_rate"} & set(codes(ok))


def test_reference_mesh_in_asset(tmp_path):
    """--reference stores the high-poly decimated to the budget as reference.glb, listed with
    its sha256; the viewer's compare finds it without --high."""
    from pipeline.asset.files import file_sha256
    from pipeline.asset.gltf import read_glb

    out = tmp_path / "a"
    assert (
        main(
            [
                "bake",
                str(mesh_file("spot/spot_triangulated.obj")),
                "--out",
                str(out),
                "--resolution",
                "64",
                "--reference",
                "--reference-faces",
                "2000",
                "--quiet",
            ]
        )
        == 0
    )
    m = json.load(open(out / "asset.json"))
    entry = m["files"]["reference"]
    assert entry["path"] == "reference.glb" and entry["sha256"] == file_sha256(out / "reference.glb")
    assert entry["decimated"] and entry["source_faces"] == 5856 and 1800 <= entry["faces"] <= 2000
    (prim,) = read_glb(out / "reference.glb")
    assert len(prim.faces) == entry["faces"]
    assert m["config"]["reference"] and m["config"]["reference_faces"] == 2000
    plain = tmp_path / "b"
    assert (
        main(
            ["bake", str(mesh_file("spot/spot_triangulated.obj")), "--out", str(plain), "--resolution", "64", "--quiet"]
        )
        == 0
    )
    assert "reference" not in json.load(open(plain / "asset.json"))["files"]


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"uv_quality": "great"}, "uv_quality"),
        ({"miss_fallback": "nearest"}, "miss_fallback"),
        ({"reference_faces": 10}, "reference_faces"),
        ({"max_chart_area": 1.5}, "max_chart_area"),
    ],
)
def test_new_options_are_validated(changes, words, tmp_path):
    with pytest.raises(UserError, match=words):
        BakeConfig(high="h.obj", out=str(tmp_path / "o"), **changes)


def test_fallback_and_rejection_do_not_depend_on_tiles_or_threads(tmp_path, monkeypatch):
    """The post-pass (rejection, closest-point fallback) decides each texel from the full grid:
    spot on its cage (fallback texels) and the teapot (rejected texels) bake to the same bytes with
    16-row tiles on one thread as with the defaults."""
    from pipeline.asset.files import file_sha256

    cases = {
        "spot": (mesh_file("spot/spot_triangulated.obj"), ["--low", str(mesh_file("spot/spot_control_mesh.obj"))]),
        "teapot": (mesh_file("teapot.obj"), ["--uv-quality", "best"]),
    }
    for name, (high, extra) in cases.items():
        hashes = []
        for threads, tile in ((None, 512), ("1", 16)):
            if threads:
                monkeypatch.setenv("PARALLAX_THREADS", threads)
            out = tmp_path / f"{name}{tile}"
            assert (
                main(
                    [
                        "bake",
                        str(high),
                        *extra,
                        "--out",
                        str(out),
                        "--resolution",
                        "256",
                        "--tile",
                        str(tile),
                        "--quiet",
                    ]
                )
                == 0
            )
            m = json.load(open(out / "asset.json"))
            hashes.append({k: file_sha256(out / v["path"]) for k, v in m["files"].items() if k != "mesh"})
            st = m["stats"]
        monkeypatch.delenv("PARALLAX_THREADS", raising=False)
        assert st["fallback_closest"] + st["rejected_strays"] > 0, name  # the post-pass did something
        assert hashes[0] == hashes[1], name


def test_mixed_winding_turns_the_facing_test_off(tmp_path, scaled_cube):
    """The bumpy cube with a fifth of its faces flipped: the probes see both windings, the facing
    test is off (it would drop the flipped fifth), and the bake says so; intact, it is on."""
    mesh = load_mesh(mesh_file("bumpy-cube.obj"))
    faces = mesh.faces.copy()
    flip = np.random.default_rng(6).random(len(faces)) < 0.2
    faces[flip] = faces[flip][:, ::-1]
    flipped = write_obj(tmp_path / "flipped.obj", mesh.positions, faces)
    m = bake(BakeConfig(high=flipped, low=scaled_cube, out=str(tmp_path / "a"), resolution=64, quiet=True))
    assert m["stats"]["high_winding"] == "mixed" and "mixed_winding" in codes(m)
    assert m["stats"]["backfacing_samples"] == 0 and m["stats"]["miss_rate"] < 0.01
    ok = bake(
        BakeConfig(
            high=str(mesh_file("bumpy-cube.obj")), low=scaled_cube, out=str(tmp_path / "b"), resolution=64, quiet=True
        )
    )
    assert ok["stats"]["high_winding"] == "outward" and "mixed_winding" not in codes(ok)
