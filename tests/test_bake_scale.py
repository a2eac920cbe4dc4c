"""The bake at scale: tiling invariance, supersampling, the cage, the ray backends, fast mesh readers.

Each test checks a property the speed and memory work must not break: tiles and thread counts
must not show in the maps (byte-identical files), N x N supersampling must approximate the
texel-area average better than one sample, a cage must straighten rays that skewed smooth normals
bend, and the fast paths (direct Embree packets, our OBJ/PLY readers, our PNG encoder) must give
what the reference paths give.
"""

import hashlib
import os

import numpy as np
import pytest

from helpers.data import mesh_file
from helpers.meshes import write_obj
from parallax.cli import main
from pipeline.asset.images import image_info, read_image
from pipeline.bake import BakeConfig, atlas, bake, rays, sampling
from pipeline.bake.samples import grid_mesh
from pipeline.errors import UserError

QUAD = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
QUAD_FACES = [[0, 1, 2], [0, 2, 3]]


def _digests(manifest):
    out = {}
    for key, entry in manifest["files"].items():
        with open(os.path.join(manifest["_dir"], entry["path"]), "rb") as f:
            out[key] = hashlib.sha256(f.read()).hexdigest()
    return out


@pytest.mark.parametrize("supersample", [1, 2])
def test_tiles_and_threads_do_not_show_in_the_maps(tmp_path, monkeypatch, supersample, scaled_cube):
    """Bumpy cube at 96²: one tile per texel row band of 5 vs one tile for the whole atlas, odd
    post-processing bands, 1 vs 2 threads: every file byte-identical (maps and GLB)."""
    high, low = str(mesh_file("bumpy-cube.obj")), scaled_cube
    cfg = dict(high=high, low=low, resolution=96, padding=4, supersample=supersample, quiet=True)
    whole = bake(BakeConfig(out=str(tmp_path / "whole"), tile=4096, **cfg))
    monkeypatch.setattr(sampling, "POST_ROWS", 7)
    monkeypatch.setattr(rays, "available_cpus", lambda: 1)
    tiled = bake(BakeConfig(out=str(tmp_path / "tiled"), tile=16, **cfg))
    monkeypatch.setattr(atlas, "SAMPLES_PER_TILE", 96 * 5 * supersample**2)
    banded = bake(BakeConfig(out=str(tmp_path / "banded"), tile=16, **cfg))
    assert whole["stats"]["covered"] > 0.3 * 96 * 96
    assert _digests(whole) == _digests(tiled) == _digests(banded)
    assert whole["stats"]["rays"] == tiled["stats"]["rays"] == 2 * whole["stats"]["covered"] * supersample**2


def _ripple(x, y):
    """Relief of 3 x 2 periods over [-1, 1]^2: fine enough for texel averaging to matter at 48²."""
    return 0.05 * np.sin(3 * np.pi * x) * np.sin(2 * np.pi * y)


def _box_average(fn, res, n=16):
    """Mean of fn over each texel's square (n x n midpoint rule), row 0 = top."""
    k = (np.arange(res * n) + 0.5) / (res * n)
    x, v = np.meshgrid(2 * k - 1, 2 * (1 - k) - 1)
    return fn(x, v).reshape(res, n, res, n).mean(axis=(1, 3))


def test_supersampling_approximates_the_texel_average(tmp_path):
    """On the analytic plane, 2 x 2 samples per texel are closer to the texel-area mean of the
    relief than one centre sample (aliasing error ~ h'' dx^2 / 24 shrinks 4x), and a 4 x 4 bake
    closer still."""
    res = 48
    pos, faces = grid_mesh(241, _ripple)
    high = write_obj(tmp_path / "ripple.obj", pos, faces)
    low = write_obj(tmp_path / "quad.obj", QUAD, QUAD_FACES, uvs=(QUAD[:, :2] + 1) / 2)
    truth = _box_average(_ripple, res)
    err = {}
    for n in (1, 2, 4):
        m = bake(
            BakeConfig(
                high=high,
                low=low,
                out=str(tmp_path / f"ss{n}"),
                resolution=res,
                supersample=n,
                front=0.1,
                back=0.1,
                quiet=True,
            )
        )
        assert m["stats"]["samples_per_texel"] == n * n and m["stats"]["rays"] == 2 * res * res * n * n
        h = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0]
        err[n] = float(np.abs(h - truth).mean())
    # one sample: the point value misses the curvature term (~2e-4 here); the 241² grid itself is ~1e-5
    assert err[1] > 1e-4, err
    assert err[2] < 0.4 * err[1] and err[4] < err[2], err


def _skewed_quad(tmp_path, lift=0.2):
    """The quad with smooth normals fanned out along x (as on a curved low-poly), and its cage:
    the same vertices lifted straight up by ``lift``."""
    normals = np.array([[-0.6, 0, 1], [0.6, 0, 1], [0.6, 0, 1], [-0.6, 0, 1]], float)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    uvs = (QUAD[:, :2] + 1) / 2
    low = write_obj(tmp_path / "fan.obj", QUAD, QUAD_FACES, uvs=uvs, normals=normals)
    cage = write_obj(tmp_path / "fan_cage.obj", QUAD + [0, 0, lift], QUAD_FACES, uvs=uvs, normals=normals)
    return low, cage


def _wave(x, y):
    return 0.05 * np.sin(np.pi * x) * np.cos(0.5 * np.pi * y) ** 2


def test_cage_straightens_rays_that_skewed_normals_bend(tmp_path):
    """Fanned smooth normals tilt the rays by up to 31 degrees: without a cage the bake reads the
    relief beside the texel; with a cage lifted straight up the rays are vertical, so the hit is
    the relief right above the texel and its height, projected on N, is wave(x, y) * N_z."""
    res = 64
    pos, faces = grid_mesh(201, _wave)
    high = write_obj(tmp_path / "wave.obj", pos, faces)
    low, cage = _skewed_quad(tmp_path)
    r, c = np.mgrid[0:res, 0:res]
    x = 2 * (c + 0.5) / res - 1
    y = 2 * (1 - (r + 0.5) / res) - 1
    n_z = 1.0 / np.sqrt(1.0 + (0.6 * x) ** 2)  # the interpolated normal is along (0.6 x, 0, 1)
    expect = _wave(x, y) * n_z
    errs = {}
    for name, extra in (("plain", {}), ("cage", {"cage": cage})):
        m = bake(
            BakeConfig(
                high=high, low=low, out=str(tmp_path / name), resolution=res, front=0.2, back=0.1, quiet=True, **extra
            )
        )
        assert m["stats"]["miss_rate"] == 0.0
        h = read_image(os.path.join(m["_dir"], "height.exr"))[:, :, 0]
        errs[name] = float(np.abs(h - expect).max())
    assert m["inputs"]["cage"]["sha256"] == hashlib.sha256(open(cage, "rb").read()).hexdigest()
    # cage: the 201² grid's chordal error (~1e-5); no cage: the relief read up to 0.03 to the side (~8e-3)
    assert errs["cage"] < 1e-4 and errs["plain"] > 30 * errs["cage"], errs


def test_cage_must_match_the_low_poly(tmp_path, capsys):
    pos, faces = grid_mesh(21, _wave)
    high = write_obj(tmp_path / "wave.obj", pos, faces)
    low, _ = _skewed_quad(tmp_path)
    uvs = (QUAD[:, :2] + 1) / 2
    same = write_obj(tmp_path / "same.obj", QUAD, QUAD_FACES, uvs=uvs)
    tri = write_obj(tmp_path / "tri.obj", QUAD[:3] + [0, 0, 0.2], [[0, 1, 2]], uvs=uvs[:3])
    with pytest.raises(UserError, match="same vertices"):
        bake(BakeConfig(high=high, low=low, cage=tri, out=str(tmp_path / "a"), resolution=32, quiet=True))
    with pytest.raises(UserError, match="coincides"):
        bake(BakeConfig(high=high, low=low, cage=same, out=str(tmp_path / "b"), resolution=32, quiet=True))
    assert main(["bake", high, "--cage", same, "--out", str(tmp_path / "c")]) == 2
    assert "--cage needs --low" in capsys.readouterr().err


def test_quiet_bake_prints_nothing_and_times_every_stage(tmp_path, capsys, scaled_cube):
    out = tmp_path / "q"
    assert (
        main(
            [
                "bake",
                str(mesh_file("bumpy-cube.obj")),
                "--low",
                scaled_cube,
                "--out",
                str(out),
                "--resolution",
                "64",
                "--tile",
                "16",
                "--quiet",
                "--cone",
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    m = __import__("json").load(open(out / "asset.json"))
    timings = m["stats"]["timings_s"]
    # the cone map is its own stage, not also part of the export's (the sum is at most the wall)
    assert set(timings) >= {"load", "unwrap", "tangents", "raster", "rays", "shading", "padding", "export", "cone"}
    assert all(v >= 0 for v in timings.values())
    assert sum(timings.values()) <= m["stats"]["total_s"] + 1e-3


def test_direct_embree_packets_agree_with_embreex():
    """The same nearest hits from 16-ray packets (ctypes) as from embreex's one-ray calls, and
    the same from any grouping of the rays into packets."""
    import trimesh

    from pipeline.bake.rays import RayScene, packet_lanes

    sphere = trimesh.creation.icosphere(4)
    rng = np.random.default_rng(7)
    k = 5000
    origins = rng.normal(size=(k, 3)) * 0.3
    dirs = rng.normal(size=(k, 3))
    direct = RayScene(sphere.vertices, sphere.faces, threads=2, batch=1024)
    assert direct.backend == "direct"
    reference = RayScene(sphere.vertices, sphere.faces, backend="embreex")
    tfar = np.where(np.arange(k) % 7 == 0, 0.2, 10.0)  # some too short to reach the sphere
    t0, f0, uv0 = reference.intersect(origins, dirs, tfar)
    groups = np.sort(rng.integers(0, 300, k))
    for kwargs in ({}, {"groups": groups}, {"groups": groups, "threads": 1}):
        t, f, uv = direct.intersect(origins, dirs, tfar, **kwargs)
        assert np.array_equal(f, f0)
        hit = f0 >= 0
        assert 0.5 < hit.mean() < 0.95
        assert np.allclose(t[hit], t0[hit], rtol=1e-5, atol=1e-6) and np.isinf(t[~hit]).all()
        assert np.allclose(uv[hit], uv0[hit], atol=1e-5) and (uv[~hit] == 0).all()
    lanes = packet_lanes(groups, k)
    starts = np.r_[0, np.flatnonzero(np.diff(groups)) + 1]
    assert (lanes[starts] % 16 == 0).all() and (np.diff(lanes) >= 1).all()


def test_fast_mesh_readers_match_trimesh(tmp_path):
    """Our OBJ and PLY readers give trimesh's faces, corner positions, UVs and normals."""
    from pipeline.bake import meshio
    from pipeline.bake.samples import write_ply

    files = [
        mesh_file("bumpy-cube.obj"),
        mesh_file("cube.obj"),
        mesh_file("spot/spot_triangulated.obj"),
        mesh_file("teapot.obj"),
    ]
    pos, faces = grid_mesh(30, _wave)
    files.append(
        write_obj(
            tmp_path / "vtn.obj",
            pos,
            faces,
            uvs=pos[:, :2] * 0.5 + 0.5,
            normals=np.tile([0.0, 0.0, 1.0], (len(pos), 1)),
        )
    )
    write_ply(tmp_path / "grid.ply", pos, faces)
    files.append(tmp_path / "grid.ply")
    for path in files:
        path = str(path)
        fast = meshio._read_obj(path) if path.endswith(".obj") else meshio._read_ply(path)
        assert fast is not None, path
        ours = meshio.load_mesh(path)
        ref = meshio._load_trimesh(path)
        ref_pos, ref_faces = np.asarray(ref.vertices), np.asarray(ref.faces)
        keep = ours.info["degenerate_faces_dropped"] == 0
        assert len(ours.positions) == len(ref_pos), path
        if keep:
            assert np.array_equal(ours.positions[ours.faces], ref_pos[ref_faces]), path
        ref_uv = getattr(ref.visual, "uv", None)
        assert (ours.uvs is None) == (ref_uv is None), path
        if ours.uvs is not None and keep:
            assert np.array_equal(ours.uvs[ours.faces], np.asarray(ref_uv)[ref_faces]), path
        has_n = "vertex_normals" in ref._cache.cache
        assert (ours.normals is not None) == has_n, path
    # anything unusual goes to trimesh: quads, materials, negative indices
    (tmp_path / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    (tmp_path / "neg.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\n")
    (tmp_path / "mtl.obj").write_text("mtllib x.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nusemtl a\nf 1 2 3\n")
    for name in ("quad.obj", "neg.obj", "mtl.obj"):
        assert meshio._read_obj(str(tmp_path / name)) is None
    assert len(meshio.load_mesh(tmp_path / "quad.obj").faces) == 2


def test_png_encoder_round_trips_every_layout(tmp_path):
    from pipeline.asset.images import write_png_rows

    rng = np.random.default_rng(3)
    for channels, bits in ((1, 8), (1, 16), (2, 8), (3, 16), (4, 16)):
        top = (1 << bits) - 1
        q = rng.integers(0, top + 1, size=(33, 21, channels)).astype(np.uint16 if bits == 16 else np.uint8)
        path = tmp_path / f"x{channels}_{bits}.png"
        sha, size = write_png_rows(path, 33, 21, channels, bits, lambda a, b, q=q: q[a:b], chunk_rows=4)
        data = path.read_bytes()
        assert hashlib.sha256(data).hexdigest() == sha and len(data) == size
        info = image_info(path)
        assert (info.width, info.height, info.channels, info.bits) == (21, 33, channels, bits)
        assert np.array_equal(np.rint(read_image(path) * top).astype(np.int64), q.astype(np.int64))


def test_tool_versions_are_those_importlib_metadata_reads(tmp_path, monkeypatch):
    """The manifest's ``tools`` come from the dist-info folders' names (no importlib.metadata on
    the export's path): the same versions, the first along sys.path winning as it does there."""
    from importlib import metadata

    from pipeline.asset import manifest

    got = manifest.tool_versions()
    for dist in manifest.TOOL_DISTRIBUTIONS:
        try:
            want = metadata.version(dist)
        except metadata.PackageNotFoundError:
            want = None
        assert got[dist] == want, dist
    assert got["numpy"] == np.__version__
    # a distribution earlier on sys.path shadows the installed one (its name escaped: scikit_image)
    shadow = tmp_path / "scikit_image-99.1.dist-info"
    shadow.mkdir()
    (shadow / "METADATA").write_text("Metadata-Version: 2.1\nName: scikit-image\nVersion: 99.1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert manifest.tool_versions()["scikit-image"] == "99.1" == metadata.version("scikit-image")


def test_bake_memory_settings_are_switched_and_restored(tmp_path, monkeypatch):
    """During a bake numpy's madvise(MADV_HUGEPAGE) is off and glibc keeps freed memory (first
    touches of fresh memory cost the 4096² bake as much again on a VM: docs/PERFORMANCE.md),
    whatever nests; the caller's settings are back afterwards."""
    import importlib

    memory = importlib.import_module("pipeline.bake.memory")
    bake_module = importlib.import_module("pipeline.bake.bake")  # the module, not the function
    switch = np._core.multiarray._set_madvise_hugepage

    def current():
        value = switch(True)
        switch(value)
        return value

    import platform

    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert memory._glibc() is not None  # the real switch is found where it exists
    calls = []

    class FakeLibc:  # records mallopt calls (the real one is process-wide and unreadable)
        def mallopt(self, param, value):
            calls.append((param, value))
            return 1

        def malloc_trim(self, pad):
            calls.append(("trim", pad))
            return 1

    monkeypatch.setattr(memory, "_glibc", lambda: FakeLibc())
    seen = []
    real = bake_module._bake
    monkeypatch.setattr(
        bake_module, "_bake", lambda cfg, log=None: seen.append((current(), len(calls))) or real(cfg, log)
    )
    before = switch(True)
    try:
        with memory.bake_memory():
            assert current() is False and calls == list(memory.KEEP.items())
            with memory.bake_memory():  # a second bake on another thread
                assert current() is False
            assert current() is False and len(calls) == 3  # the inner one leaving restores nothing yet
        assert current() is True
        assert calls[3:] == [*memory.GLIBC_DEFAULTS.items(), ("trim", 0)]
        calls.clear()
        m = bake_module.bake(
            BakeConfig(high=str(mesh_file("bumpy-cube.obj")), out=str(tmp_path / "a"), resolution=64, quiet=True)
        )
        assert seen == [(False, 3)] and current() is True and len(calls) == 7 and m["stats"]["coverage"] > 0
    finally:
        switch(before)
    assert memory.KEEP[memory.M_MMAP_MAX] == 0  # no block is mapped afresh during a bake
