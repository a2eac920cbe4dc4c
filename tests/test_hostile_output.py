"""Hostile and careless --out / --name values: a bake never deletes or overwrites what is not its own.

Every case asserts the exit code, one clear ``error:`` line, no traceback, and (via a snapshot of
the parent folder) that nothing else was written or deleted.
"""

import json
import os
import stat
import subprocess

import pytest

from helpers.hostile import (
    TINY,
    assert_one_error,
    asset_is_complete,
    cli_process,
    make_inputs,
    mount_tmpfs,
    run,
    snapshot,
    stage_leftovers,
    umount,
)
from pipeline.asset import output
from pipeline.errors import UserError


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """One tiny baked asset (copied by the tests that change it)."""
    from parallax.cli import main

    root = tmp_path_factory.mktemp("baked")
    high, low = make_inputs(root / "in")
    assert main(["bake", high, "--low", low, "--out", str(root / "asset"), *TINY]) == 0
    return root


def _copy_asset(baked, dest):
    import shutil

    shutil.copytree(baked / "asset", dest)
    return dest


def _bake(high, low, out, *extra):
    return ["bake", high, "--low", low, "--out", out, *TINY, *extra]


# --- refused outright --------------------------------------------------------------------------


def test_empty_out_is_refused_and_the_current_folder_is_untouched(tmp_path, monkeypatch, capsys):
    high, low = make_inputs(tmp_path)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, ""), capsys)
    assert_one_error(code, err, "--out is empty")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("force", [False, True])
def test_out_dot_in_a_project_folder_keeps_the_project(tmp_path, monkeypatch, capsys, force):
    high, low = make_inputs(tmp_path)
    (tmp_path / "README.md").write_text("my project\n")
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code, _, err = run(_bake("high.obj", "low.obj", ".", *(["--force"] if force else [])), capsys)
    line = assert_one_error(code, err, "current folder" if force else "not a parallax asset")
    if not force:
        assert "--force" in line and "README.md" in line  # says what --force would delete
    assert snapshot(tmp_path) == before


def test_folder_of_sources_is_refused(tmp_path, capsys):
    src = tmp_path / "sources"
    high, low = make_inputs(src)
    (src / "notes.txt").write_text("keep me")
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, src), capsys)
    assert_one_error(code, err, "not a parallax asset", "3 entries", "--force")
    assert snapshot(tmp_path) == before


def test_force_never_deletes_a_folder_holding_an_input(tmp_path, capsys):
    src = tmp_path / "sources"
    high, low = make_inputs(src)
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, src, "--force"), capsys)
    assert_one_error(code, err, "--force refused", "input")
    assert snapshot(tmp_path) == before


def test_force_replaces_a_foreign_folder_and_says_what_it_deleted(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "in")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "old.txt").write_text("x")
    code, _, err = run(_bake(high, low, foreign, "--force"), capsys)
    assert code == 0
    assert "deleting the 1 entries" in err and "old.txt" in err
    assert not (foreign / "old.txt").exists()
    asset_is_complete(foreign)


@pytest.mark.parametrize("name", ["../../evil", "/abs/path/victim", "..", ".", "a/b", "a\\b", "", "  "])
def test_name_must_be_a_plain_file_name(tmp_path, capsys, name):
    high, low = make_inputs(tmp_path / "in")
    victim = tmp_path / "abs" / "path"
    victim.mkdir(parents=True)
    (victim / "victim.glb").write_text("precious")
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, tmp_path / "deep" / "er" / "out", "--name", name), capsys)
    assert_one_error(code, err, "--name")
    assert snapshot(tmp_path) == before


def test_name_checked_in_the_library_too():
    with pytest.raises(UserError, match="plain file name"):
        output.validate_name("../x")
    assert output.validate_name("brick wall ü") == "brick wall ü"


def test_out_is_an_existing_file(tmp_path, capsys):
    high, low = make_inputs(tmp_path)
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, tmp_path / "low.obj"), capsys)
    assert_one_error(code, err, "not a folder")
    assert snapshot(tmp_path) == before


def test_out_under_an_existing_file(tmp_path, capsys):
    high, low = make_inputs(tmp_path)
    before = snapshot(tmp_path)
    code, _, err = run(_bake(high, low, tmp_path / "low.obj" / "asset"), capsys)
    assert_one_error(code, err, "which is a file")
    assert snapshot(tmp_path) == before


# --- replacing an asset keeps what is not its own ------------------------------------------------


def test_rebake_keeps_the_users_files_and_drops_only_listed_ones(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "in")
    out = tmp_path / "asset"
    assert run(_bake(high, low, out, "--name", "first"), capsys)[0] == 0
    (out / "NOTES.txt").write_text("my notes")
    (out / "refs").mkdir()
    (out / "refs" / "photo.jpg").write_bytes(b"\xff\xd8\xff jpeg")
    code, _, err = run(_bake(high, low, out, "--name", "second"), capsys)
    assert code == 0, err
    assert (out / "NOTES.txt").read_text() == "my notes"
    assert (out / "refs" / "photo.jpg").read_bytes() == b"\xff\xd8\xff jpeg"
    assert not (out / "first.glb").exists()  # the old manifest listed it: it was ours
    assert asset_is_complete(out)["name"] == "second"
    assert stage_leftovers(tmp_path) == []


def test_a_manifest_listing_an_outside_path_never_makes_it_ours(tmp_path, capsys, baked):
    high, low = make_inputs(tmp_path / "in")
    out = _copy_asset(baked, tmp_path / "asset")
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    doc = json.loads((out / "asset.json").read_text())
    doc["files"]["evil"] = {"path": "../victim.txt"}
    (out / "asset.json").write_text(json.dumps(doc))
    assert output.asset_owned_files(str(out)) >= {"asset.json"}
    assert "../victim.txt" not in output.asset_owned_files(str(out))
    assert run(_bake(high, low, out), capsys)[0] == 0
    assert victim.read_text() == "precious"


def test_unicode_and_spaces_in_every_path(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "entrée dir", "höhe poly.obj", "niedrig ü.obj")
    out = tmp_path / "sortie ü" / "mon asset é"
    code, out_text, err = run(_bake(high, low, out, "--name", "wall ü é"), capsys)
    assert code == 0, err
    assert (out / "wall ü é.glb").is_file()
    asset_is_complete(out)


@pytest.mark.parametrize("mask, dir_mode, file_mode", [(0o022, 0o755, 0o644), (0o077, 0o700, 0o600)])
def test_outputs_follow_the_umask(tmp_path, capsys, mask, dir_mode, file_mode):
    high, low = make_inputs(tmp_path / "in")
    out = tmp_path / "asset"
    old = os.umask(mask)
    try:
        assert run(_bake(high, low, out), capsys)[0] == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == dir_mode
    modes = {stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert modes == {file_mode}


# --- two bakes into one folder ------------------------------------------------------------------


def test_two_bakes_into_one_out_at_once(tmp_path):
    high, low = make_inputs(tmp_path / "in")
    out = tmp_path / "asset"
    procs = [cli_process(_bake(high, low, out, "--name", f"run{i}")) for i in range(2)]
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    for _, err in results:
        assert "Traceback" not in err
    manifest = asset_is_complete(out)
    assert manifest["name"] in ("run0", "run1")
    names = sorted(os.listdir(out))
    assert names == sorted(
        ["asset.json", f"{manifest['name']}.glb"] + [e["path"] for k, e in manifest["files"].items() if k != "mesh"]
    )
    assert stage_leftovers(tmp_path) == []


# --- filesystems that refuse ---------------------------------------------------------------------


def test_read_only_filesystem_is_refused_before_the_bake(tmp_path, capsys):
    high, low = make_inputs(tmp_path / "in")
    ro = tmp_path / "ro"
    if not mount_tmpfs(ro, "ro,size=1m"):
        pytest.skip("cannot mount a read-only tmpfs here (needs root and mount rights)")
    try:
        code, _, err = run(_bake(high, low, ro / "asset"), capsys)
        assert_one_error(code, err, "read-only")
        assert os.listdir(ro) == []
    finally:
        umount(ro)


def test_full_disk_keeps_the_old_asset(tmp_path, capsys, baked):
    high, low = make_inputs(tmp_path / "in")
    disk = tmp_path / "disk"
    if not mount_tmpfs(disk, "size=1m"):
        pytest.skip("cannot mount a small tmpfs here (needs root and mount rights)")
    try:
        out = _copy_asset(baked, disk / "asset")
        before = snapshot(disk)
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        with open(disk / "filler", "wb") as f:  # leave a few KB: the new maps cannot fit
            f.write(b"\0" * max(0, free - 8192))
        code, _, err = run(_bake(high, low, out, "--resolution", "64"), capsys)
        assert_one_error(code, err, "cannot write the asset", "disk is full")
        os.unlink(disk / "filler")
        assert snapshot(disk) == before
    finally:
        umount(disk)


def test_check_output_in_the_library():
    with pytest.raises(UserError, match="empty"):
        output.check_output("   ")
    with pytest.raises(UserError, match="--force refused"):
        output._refuse_unless_owned("/", True, ())  # the current folder is under it, and it is a root


def test_unwritable_parent_message_names_the_folder(tmp_path):
    if os.geteuid() == 0:
        # root ignores permission bits: a read-only bind mount is what refuses root
        target = tmp_path / "locked"
        target.mkdir()
        done = subprocess.run(["mount", "--bind", "-o", "ro", str(target), str(target)], capture_output=True)
        if done.returncode:
            pytest.skip("cannot bind-mount read-only here")
        try:
            subprocess.run(["mount", "-o", "remount,bind,ro", str(target)], capture_output=True)
            if os.access(target, os.W_OK):
                pytest.skip("the bind mount stayed writable")
            with pytest.raises(UserError, match="read-only") as info:
                output.check_output(str(target / "asset"))
            assert str(target) in str(info.value)
        finally:
            umount(target)
    else:
        target = tmp_path / "locked"
        target.mkdir(mode=0o500)
        with pytest.raises(UserError, match="read-only"):
            output.check_output(str(target / "asset"))
