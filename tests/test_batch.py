"""``parallax batch``: a generated library baked on a 2-worker LocalCluster, incrementally.

The library is five displaced planes (analytic relief: height range = the amplitude), one bumped
icosphere decimated by the bake and one broken mesh (a NaN vertex). One module-scoped sequence of
runs (each a ``parallax batch`` CLI call) feeds the tests: the first with one worker killed
mid-bake and leftovers of a dead run in the output folder, a rerun with nothing changed, one
after an input changed, and one where an asset's worker dies on every attempt.
"""

import base64
import json
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from helpers.meshes import write_obj
from parallax.batch import incremental, parse_library
from parallax.batch.library import OPTION_TYPES
from parallax.batch.worker import CRASH_ENV
from parallax.cli import main
from pipeline.bake.samples import grid_mesh
from pipeline.errors import UserError

PLANES = {"wave0": (0.04, 1), "wave1": (0.06, 2), "wave2": (0.08, 2), "wave3": (0.05, 3), "wave4": (0.07, 1)}
GOOD = sorted(PLANES) + ["ball"]
NAMES = GOOD + ["broken"]


def _plane(path, amp, freq):
    pos, faces = grid_mesh(33, lambda x, y: amp * np.sin(freq * np.pi * x) * np.cos(freq * np.pi * y))
    return write_obj(path, pos, faces)


def _library(folder):
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    write_obj(folder / "meshes" / "quad.obj", quad, [[0, 1, 2], [0, 2, 3]], uvs=(quad[:, :2] + 1) / 2)
    lines = [
        "[defaults]",
        "resolution = 64",
        "padding = 4",
        "",
    ]
    for name, (amp, freq) in PLANES.items():
        _plane(folder / "meshes" / f"{name}.obj", amp, freq)
        lines += ["[[asset]]", f'name = "{name}"', f'high = "meshes/{name}.obj"', 'low = "meshes/quad.obj"', ""]
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(ball.vertices)
    bumped = v * (1.0 + 0.04 * np.sin(6 * v[:, :1]) * np.sin(6 * v[:, 1:2]))
    write_obj(folder / "meshes" / "ball.obj", bumped, ball.faces)
    lines += [
        "[[asset]]",
        'name = "ball"',
        'high = "meshes/ball.obj"',
        "target_faces = 200",
        "resolution = 96",
        "max_chart_area = 0.0",
        "",
    ]
    (folder / "meshes" / "broken.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    lines += ["[[asset]]", 'name = "broken"', 'high = "meshes/broken.obj"', ""]
    path = folder / "library.toml"
    path.write_text("\n".join(lines))
    return path


def _batch(library, out, *extra):
    return main(["batch", str(library), "--out", str(out), "--workers", "2", "--quiet", *extra])


def _doc(out):
    doc = json.loads((out / "library.json").read_text())
    return doc, {a["name"]: a for a in doc["assets"]}


def _mtime(out, name):
    return (out / name / "asset.json").stat().st_mtime_ns


@pytest.fixture(scope="module")
def runs(tmp_path_factory, gl_session_ctx):
    """Four CLI runs over one library; thumbnails on the session's GL context."""
    import parallax.batch.thumbnails as thumbnails

    root = tmp_path_factory.mktemp("batch")
    (root / "meshes").mkdir()
    library = _library(root)
    out = root / "out"
    out.mkdir()
    # leftovers of dead runs: a half-written staging folder (its lock file unlocked: the owner is
    # gone), one of the older naming, and one that is not the library's
    stage = out / ".wave3.parallax-stage-dead"
    stage.mkdir()
    (stage / ".parallax-lock").write_text("")
    (stage / "normal.png").write_bytes(b"half")
    (out / ".ball.tmp-dead").mkdir()
    (out / ".unrelated.parallax-stage-keep").mkdir()
    marker = root / "killed-once"
    result = {"root": root, "library": library, "out": out, "marker": marker}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(thumbnails, "gl_context", lambda: gl_session_ctx)
        mp.setenv(CRASH_ENV, f"wave1={marker}")  # the worker baking wave1 dies once, mid-bake
        result["rc1"] = _batch(library, out)
        result["doc1"] = _doc(out)
        result["mtimes1"] = {n: _mtime(out, n) for n in GOOD}
        shutil.copy(out / "junit.xml", root / "junit1.xml")
        result["manifests1"] = {n: json.loads((out / n / "asset.json").read_text()) for n in GOOD}
        mp.delenv(CRASH_ENV)

        result["rc2"] = _batch(library, out)
        result["doc2"] = _doc(out)
        result["mtimes2"] = {n: _mtime(out, n) for n in GOOD}
        shutil.copy(out / "report.html", root / "report2.html")

        _plane(root / "meshes" / "wave2.obj", 0.03, 2)  # new content, same path
        result["rc3"] = _batch(library, out)
        result["doc3"] = _doc(out)
        result["mtimes3"] = {n: _mtime(out, n) for n in GOOD}

        _plane(root / "meshes" / "wave4.obj", 0.02, 1)
        mp.setenv(CRASH_ENV, "wave4=")  # no marker: its worker dies on every attempt
        result["rc4"] = _batch(library, out)
        result["doc4"] = _doc(out)
    return result


def test_first_run_statuses_folders_and_numbers(runs):
    doc, assets = runs["doc1"]
    assert runs["rc1"] == 1  # the broken asset failed
    assert [a["name"] for a in doc["assets"]] == NAMES
    assert {n: assets[n]["status"] for n in NAMES} == {**{n: "baked" for n in GOOD}, "broken": "failed"}
    assert doc["engine"] == "dask" and doc["workers"] == 2 and doc["scheduler"] == "local"
    assert doc["totals"] == {"assets": 7, "baked": 6, "up-to-date": 0, "failed": 1, "check_failed": 0, "exit_code": 1}
    msg = assets["broken"]["message"]
    assert "broken.obj" in msg and "NaN" in msg and "\n" not in msg
    assert not (runs["out"] / "broken").exists()
    for name in GOOD:
        a = assets[name]
        manifest = runs["manifests1"][name]
        assert manifest["name"] == name and manifest["files"]["mesh"]["path"] == f"{name}.glb"
        assert a["check"]["exit_code"] == 0 and a["check"]["counts"].get("fail", 0) == 0
        assert a["stats"]["coverage"] == manifest["stats"]["coverage"]
        assert a["inputs"]["high"]["sha256"] == manifest["inputs"]["high"]["sha256"]
    # the planes' relief: z = amp sin(f pi x) cos(f pi y) peaks at +-amp; texel centres sample near it
    for name, (amp, _) in PLANES.items():
        st = assets[name]["stats"]
        assert st["coverage"] == 1.0 and st["miss_rate"] == 0.0 and st["resolution"] == 64
        assert 0.85 * amp < st["height_max"] <= amp * 1.001 and -amp * 1.001 <= st["height_min"] < -0.85 * amp
    assert assets["ball"]["stats"]["resolution"] == 96 and assets["ball"]["stats"]["coverage"] > 0.3


def test_killed_worker_loses_nothing(runs):
    _, assets = runs["doc1"]
    assert runs["marker"].exists()  # the worker baking wave1 did die
    assert assets["wave1"]["status"] == "baked" and assets["wave1"]["check"]["exit_code"] == 0
    out = runs["out"]
    left = sorted(os.listdir(out))
    assert not [e for e in left if re.match(r"\.(wave|ball|broken).*\.(parallax-stage|tmp|old)-", e)], left
    assert ".unrelated.parallax-stage-keep" in left  # not a library name: not ours to delete
    assert any("parallax-stage-dead" in line for line in runs["doc1"][0]["cleaned"])


def test_junit_has_a_case_per_asset_and_check(runs):
    root = ET.parse(runs["root"] / "junit1.xml").getroot()
    suites = {s.get("name"): s for s in root.iter("testsuite")}
    assert sorted(suites) == sorted(NAMES)
    _, assets = runs["doc1"]
    broken = suites["broken"].findall("testcase")
    assert [c.get("name") for c in broken] == ["bake"]
    assert "NaN" in broken[0].find("failure").get("message")
    for name in GOOD:
        cases = suites[name].findall("testcase")
        assert cases[0].get("name") == "bake" and cases[0].find("failure") is None
        assert len(cases) == 1 + sum(assets[name]["check"]["counts"].values())
        assert not suites[name].findall(".//failure") and not suites[name].findall(".//error")
    assert int(root.get("failures")) == 1


def test_rerun_skips_everything_unchanged(runs):
    doc, assets = runs["doc2"]
    assert runs["rc2"] == 1
    assert {n: assets[n]["status"] for n in GOOD} == {n: "up-to-date" for n in GOOD}
    assert assets["broken"]["status"] == "failed"  # failures are tried again
    assert runs["mtimes2"] == runs["mtimes1"]
    for name in GOOD:
        assert incremental.folder_problem(str(runs["out"] / name)) is None
    assert assets["wave0"]["check"] == runs["doc1"][1]["wave0"]["check"]


def test_changed_input_rebakes_only_that_asset(runs):
    _, assets = runs["doc3"]
    assert assets["wave2"]["status"] == "baked"
    assert {n: assets[n]["status"] for n in GOOD if n != "wave2"} == {n: "up-to-date" for n in GOOD if n != "wave2"}
    changed = {n for n in GOOD if runs["mtimes3"][n] != runs["mtimes2"][n]}
    assert changed == {"wave2"}
    assert 0.85 * 0.03 < assets["wave2"]["stats"]["height_max"] <= 0.03 * 1.001
    assert assets["wave2"]["inputs"]["high"]["sha256"] != runs["doc2"][1]["wave2"]["inputs"]["high"]["sha256"]


def test_worker_dying_every_time_fails_only_its_asset(runs):
    _, assets = runs["doc4"]
    assert runs["rc4"] == 1
    a = assets["wave4"]
    assert a["status"] == "failed" and "died" in a["message"]
    # the previous bake is intact: the dead attempts wrote only temporary folders, now removed
    folder = runs["out"] / "wave4"
    assert incremental.folder_problem(str(folder)) is None
    assert not [e for e in os.listdir(runs["out"]) if e.startswith(".wave4.")]
    assert {n: assets[n]["status"] for n in GOOD if n != "wave4"} == {n: "up-to-date" for n in GOOD if n != "wave4"}


def test_thumbnails_are_renders_of_the_assets(runs):
    from pipeline.asset.images import read_image

    record = incremental.read_record(str(runs["out"] / "wave3"))
    images = record["thumbnails"]["images"]
    assert sorted(images) == ["normal", "pom"]
    pictures = {}
    for label, data in images.items():
        path = runs["root"] / f"thumb-{label}.png"
        path.write_bytes(base64.b64decode(data))
        pictures[label] = read_image(path)[..., :3]
        assert pictures[label].shape == (128, 128, 3)
        assert pictures[label].std() > 0.02  # shaded relief, not a flat fill
    # parallax shifts the relief: the two techniques differ, but they show the same surface
    diff = np.abs(pictures["pom"] - pictures["normal"]).mean()
    assert 1e-3 < diff < 0.2


# --------------------------------------------------------------------------------------------
# the library file is refused before anything is baked
# --------------------------------------------------------------------------------------------

BAD = {
    "duplicate": (
        '[[asset]]\nname = "a"\nhigh = "m.obj"\n[[asset]]\nname = "A"\nhigh = "m.obj"\n',
        "[[asset]] 2 ('A'): duplicate name",
    ),
    "slash": ('[[asset]]\nname = "x/y"\nhigh = "m.obj"\n', ": name must be a plain file name"),
    "dotdot": ('[[asset]]\nname = ".."\nhigh = "m.obj"\n', ": name must not start with '.'"),
    "absolute": ('[[asset]]\nname = "/tmp/x"\nhigh = "m.obj"\n', ": name must be a plain file name"),
    "unknown": ('[[asset]]\nname = "a"\nhigh = "m.obj"\nresolutoin = 64\n', "('a'): unknown option 'resolutoin'"),
    "unknown_default": (
        '[defaults]\ncolor = 1\n[[asset]]\nname = "a"\nhigh = "m.obj"\n',
        "[defaults]: unknown option 'color'",
    ),
    "type": ('[[asset]]\nname = "a"\nhigh = "m.obj"\nresolution = "64"\n', "resolution must be an integer"),
    "range": (
        '[defaults]\nresolution = 8\n[[asset]]\nname = "a"\nhigh = "m.obj"\n',
        "('first'): resolution 8 is out of range",
    ),
    "both": (
        '[[asset]]\nname = "a"\nhigh = "m.obj"\nlow = "l.obj"\ntarget_faces = 9\n',
        "give low or target_faces, not both",
    ),
    "cage": ('[[asset]]\nname = "a"\nhigh = "m.obj"\ncage = "c.obj"\n', "cage needs low"),
    "no_high": ('[[asset]]\nname = "a"\n', "('a'): needs high"),
    "toml": ('[[asset]]\nname = "a\nhigh = "m.obj"\n', "not valid TOML"),
    "reserved": ('[[asset]]\nname = "report.html"\nhigh = "m.obj"\n', "is a file the batch writes"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_library_is_refused_before_baking(tmp_path, capsys, case):
    text, needle = BAD[case]
    # a valid first asset: nothing of it may be baked when a later entry is bad
    good = '[[asset]]\nname = "first"\nhigh = "m.obj"\n'
    write_obj(tmp_path / "m.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    path = tmp_path / "lib.toml"
    path.write_text(good + text if case != "duplicate" else text)
    out = tmp_path / "out"
    assert main(["batch", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {path}: ") and needle in err and "\n" not in err, err
    assert not out.exists()


def test_library_resolves_paths_defaults_and_overrides(tmp_path):
    doc = {
        "defaults": {"resolution": 256, "target_faces": 500, "front": 1},
        "asset": [
            {"name": "a", "high": "m/a.obj"},
            {"name": "b", "high": "/abs/b.obj", "low": "low.obj", "resolution": 128},
        ],
    }
    lib = parse_library(doc, tmp_path / "lib.toml")
    a, b = lib.assets
    assert a.high == str(tmp_path / "m" / "a.obj") and b.high == "/abs/b.obj"
    oa, ob = a.option_dict(), b.option_dict()
    assert set(oa) == set(OPTION_TYPES) and oa["resolution"] == 256 and oa["target_faces"] == 500
    assert oa["front"] == 1.0 and isinstance(oa["front"], float)
    assert ob["resolution"] == 128 and ob["low"] == str(tmp_path / "low.obj")
    assert b.inputs() == {"high": "/abs/b.obj", "low": str(tmp_path / "low.obj")}
    cfg = b.bake_config(tmp_path / "out" / "b")
    assert cfg.name == "b" and cfg.resolution == 128 and cfg.low == ob["low"]


def test_key_follows_content_options_and_versions(tmp_path):
    one = tmp_path / "one.obj"
    two = tmp_path / "two.obj"
    write_obj(one, [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    shutil.copy(one, two)
    lib = parse_library(
        {
            "asset": [
                {"name": "a", "high": str(one)},
                {"name": "b", "high": str(two)},
                {"name": "c", "high": str(one), "padding": 3},
            ]
        },
        tmp_path / "l.toml",
    )
    hashes = incremental.hash_files([str(one), str(two)])
    keys = [incremental.asset_key(e, hashes, versions={"numpy": "1"}) for e in lib.assets]
    assert keys[0]["inputs"] == keys[1]["inputs"]  # same bytes, other path: same inputs
    assert keys[0]["options"] == dict(keys[1]["options"], name="a")
    assert incremental.key_digest(keys[0]) != incremental.key_digest(keys[2])
    newer = incremental.asset_key(lib.assets[0], hashes, versions={"numpy": "2"})
    assert incremental.key_digest(newer) != incremental.key_digest(keys[0])
    assert incremental.key_digest(keys[0]) == incremental.key_digest(json.loads(json.dumps(keys[0])))


def test_name_rules():
    from parallax.batch.library import check_name

    for ok in ("cow", "Cow 2", "a.b", "ünï"):
        assert check_name(ok) is None, ok
    for bad in ("", " a", "a/b", "a\\b", ".", "..", ".hidden", "/abs", "a\x00", "library.json"):
        assert check_name(bad), bad
    with pytest.raises(UserError):
        parse_library({"asset": [{"name": "a", "high": "x.obj"}], "extra": 1}, "/tmp/l.toml")


# --------------------------------------------------------------------------------------------
# report.html in a headless browser
# --------------------------------------------------------------------------------------------


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("chromium not found: install Debian's `chromium` (tools/setup.sh does) to test report.html")


def _dump_dom(page, profile, fragment=""):
    proc = subprocess.run(
        [
            _chromium(),
            "--headless=new",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--allow-file-access-from-files",
            "--enable-logging=stderr",
            "--v=0",
            f"--user-data-dir={profile}",
            "--dump-dom",
            page.as_uri() + fragment,
        ],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    return proc.stdout, console


def test_report_html_in_chromium(runs, tmp_path):
    # the harness sees console errors: a page with a script error shows one
    broken = tmp_path / "broken.html"
    broken.write_text("<!DOCTYPE html><html><body><script>undefinedFunction();</script></body></html>")
    _, console = _dump_dom(broken, tmp_path / "profile")
    assert any("undefinedFunction" in line for line in console), console

    page = runs["root"] / "report2.html"  # after the rerun: 6 up to date, 1 failed
    dom, console = _dump_dom(page, tmp_path / "profile", "#sort=name:desc")
    assert console == []
    rows = re.findall(r'<tr id="asset-([^"]+)" data-status="([^"]+)"', dom)
    # sorted by the page's script (descending names), every asset present
    assert [name for name, _ in rows] == sorted(NAMES, reverse=True)
    assert dict(rows) == {**{n: "up-to-date" for n in GOOD}, "broken": "failed"}
    assert len(re.findall(r'<img src="data:image/png;base64,', dom)) == 2 * len(GOOD)
    assert 'aria-sort="descending"' in dom
    assert not re.search(r'(src|href)="(https?:)?//', dom)  # self-contained: nothing fetched
    assert 'href="wave0/"' in dom


def test_existing_scheduler_and_thread_cap(tmp_path, monkeypatch):
    from dask.distributed import LocalCluster

    from pipeline.bake import rays

    for name, (amp, freq) in list(PLANES.items())[:2]:
        _plane(tmp_path / f"{name}.obj", amp, freq)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    write_obj(tmp_path / "quad.obj", quad, [[0, 1, 2], [0, 2, 3]], uvs=(quad[:, :2] + 1) / 2)
    library = tmp_path / "lib.toml"
    library.write_text(
        '[defaults]\nresolution = 32\nlow = "quad.obj"\n'
        + "".join(f'[[asset]]\nname = "{n}"\nhigh = "{n}.obj"\n' for n in list(PLANES)[:2])
    )
    out = tmp_path / "out"
    with LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": ":0"},
    ) as cluster:
        address = cluster.scheduler_address
        assert main(["batch", str(library), "--out", str(out), "--workers", "2", "--scheduler", address]) == 2
        assert (
            main(["batch", str(library), "--out", str(out), "--scheduler", address, "--quiet", "--no-thumbnails"]) == 0
        )
    doc, assets = _doc(out)
    assert doc["scheduler"] == address and doc["workers"] == 1 and doc["engine"] == "dask"
    assert [a["status"] for a in doc["assets"]] == ["baked", "baked"]
    assert len({a["worker"] for a in doc["assets"]}) == 1  # the cluster's one worker baked both
    # the bake's thread count: the cores, capped by $PARALLAX_THREADS when that is a positive integer
    monkeypatch.delenv(rays.THREADS_ENV, raising=False)
    cores = rays.available_cpus()
    monkeypatch.setenv(rays.THREADS_ENV, "1")
    assert rays.available_cpus() == 1
    for ignored in ("0", "-2", "many", ""):
        monkeypatch.setenv(rays.THREADS_ENV, ignored)
        assert rays.available_cpus() == cores
