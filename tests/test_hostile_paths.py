"""Manifests and folders that point outside the asset: absolute paths, ``../`` and symlinks.

check, render, compare and diff refuse them without reading the outside file (its bytes never
appear in a message) and write nothing outside the paths they were given; bake replaces such an
asset without following its links.
"""

import json
import os
import shutil

import pytest

from helpers.hostile import TINY, assert_one_error, asset_is_complete, make_inputs, run, snapshot, stage_leftovers

SECRET = b"SECRETBYTES: this file lies outside every asset folder\n"


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from parallax.cli import main

    root = tmp_path_factory.mktemp("paths")
    high, low = make_inputs(root / "in")
    assert main(["bake", high, "--low", low, "--out", str(root / "asset"), *TINY]) == 0
    return root


def _hostile(baked, tmp_path, how):
    """A copy of the baked asset whose normal map and mesh point at ``tmp_path/outside.bin``."""
    outside = tmp_path / "outside.bin"
    outside.write_bytes(SECRET)
    folder = tmp_path / "sentinel" / f"asset_{how}"
    shutil.copytree(baked / "asset", folder)
    manifest = json.loads((folder / "asset.json").read_text())
    mesh = manifest["files"]["mesh"]["path"]
    if how == "symlink":
        for name in ("normal.png", mesh):
            os.unlink(folder / name)
            os.symlink(outside, folder / name)
    else:
        target = str(outside) if how == "absolute" else "../../outside.bin"
        manifest["files"]["normal"]["path"] = target
        manifest["files"]["mesh"]["path"] = target
        manifest["mesh"] = target
        (folder / "asset.json").write_text(json.dumps(manifest))
    return folder, outside


COMMANDS = {
    "check": lambda a, o: ["check", a, "-q"],
    "render": lambda a, o: ["render", a, "--out", o / "r.png", "--size", "16"],
    "compare": lambda a, o: [
        "compare",
        a,
        "--out",
        o / "cmp",
        "--size",
        "16",
        "--frames",
        "0",
        "--grid",
        "8",
        "--angles",
        "0",
        "--techniques",
        "pom",
        "--quiet",
    ],
    "diff": lambda a, o: ["diff", a.parent.parent / "clean", a, "-q"],
}


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_outside_paths_are_refused_unread(baked, tmp_path, capsys, how, command):
    folder, outside = _hostile(baked, tmp_path, how)
    shutil.copytree(baked / "asset", tmp_path / "clean")
    outputs = tmp_path / "outputs"
    outputs.mkdir()
    before = snapshot(tmp_path / "sentinel")
    code, out, err = run(COMMANDS[command](folder, outputs), capsys)
    text = out + err
    assert b"SECRETBYTES" not in text.encode()
    assert "leaves the asset folder" in text, text
    if command == "check":
        assert code == 1 and all(ln.startswith(("FAIL", "SKIP")) for ln in err.splitlines()), err
    else:
        assert_one_error(code, err, "leaves the asset folder")
    assert outside.read_bytes() == SECRET
    assert snapshot(tmp_path / "sentinel") == before
    assert os.listdir(outputs) == []


def test_bake_over_an_asset_with_outside_links_replaces_only_the_links(baked, tmp_path, capsys):
    folder, outside = _hostile(baked, tmp_path, "symlink")
    (folder / "NOTES.txt").write_text("mine")
    high, low = make_inputs(tmp_path / "in")
    code, _, err = run(["bake", high, "--low", low, "--out", folder, *TINY], capsys)
    assert code == 0, err
    assert outside.read_bytes() == SECRET  # the links were removed, not followed
    assert not (folder / "normal.png").is_symlink() and (folder / "NOTES.txt").read_text() == "mine"
    asset_is_complete(folder)
    assert stage_leftovers(folder.parent) == []


def test_bake_refuses_a_manifest_that_is_a_link(tmp_path, capsys, baked):
    """An ``asset.json`` linking to another asset's manifest does not make a folder ours."""
    folder = tmp_path / "looks_like_an_asset"
    folder.mkdir()
    os.symlink(baked / "asset" / "asset.json", folder / "asset.json")
    (folder / "data.bin").write_bytes(b"user data")
    high, low = make_inputs(tmp_path / "in")
    before = snapshot(tmp_path)
    code, _, err = run(["bake", high, "--low", low, "--out", folder, *TINY], capsys)
    assert_one_error(code, err, "not a parallax asset")
    assert snapshot(tmp_path) == before


def test_bake_through_a_linked_out_writes_where_it_points(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "in")
    real = tmp_path / "real_asset"
    assert run(["bake", high, "--low", low, "--out", real, *TINY], capsys)[0] == 0
    (tmp_path / "link").symlink_to(real)
    code, _, err = run(["bake", high, "--low", low, "--out", tmp_path / "link", "--name", "again", *TINY], capsys)
    assert code == 0, err
    assert (tmp_path / "link").is_symlink() and asset_is_complete(real)["name"] == "again"
    assert stage_leftovers(tmp_path) == []
