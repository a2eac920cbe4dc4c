"""Signals and kills at every step of writing an asset: the old asset or the new one, never neither.

The bake runs in a subprocess whose export is slowed at one point by a patch (a sleep after a
marker file is written); the test waits for the marker and sends the signal there. A later bake
(or :func:`pipeline.asset.output.recover_stale`) must then restore or clean what was left.
"""

import os
import signal
import time
from pathlib import Path

import pytest

from helpers.hostile import TINY, asset_is_complete, cli_process, make_inputs, run, snapshot, stage_leftovers
from pipeline.asset import output

SLOW_WRITE = """
import os, time, pipeline.asset.manifest as _m
_orig = _m.write_manifest
def _slow(folder, manifest):
    path = _orig(folder, manifest)
    open(os.environ["MARK"], "w").write(folder)
    time.sleep(60)
    return path
_m.write_manifest = _slow
"""

SLOW_SWAP_BEFORE = """
import os, time, pipeline.asset.output as _o
_orig = _o._exchange
def _slow(a, b):
    open(os.environ["MARK"], "w").write(a)
    time.sleep(60)
    return _orig(a, b)
_o._exchange = _slow
"""

SLOW_SWAP_AFTER = """
import os, time, pipeline.asset.output as _o
_orig = _o._exchange
def _slow(a, b):
    done = _orig(a, b)
    open(os.environ["MARK"], "w").write(a)
    time.sleep(60)
    return done
_o._exchange = _slow
"""

SIGNAL_DURING_SWAP = """
import os, signal, pipeline.asset.output as _o
_orig = _o._exchange
def _signalled(a, b):
    os.kill(os.getpid(), signal.SIGTERM)  # arrives mid-swap: must be held back until it is done
    return _orig(a, b)
_o._exchange = _signalled
"""


@pytest.fixture()
def project(tmp_path, capsys):
    """Inputs plus an existing asset with a user's file and folder in it."""
    high, low = make_inputs(tmp_path / "in")
    out = tmp_path / "work" / "asset"
    code, _, err = run(["bake", high, "--low", low, "--out", out, "--name", "old", *TINY], capsys)
    assert code == 0, err
    (out / "NOTES.txt").write_text("mine")
    (out / "refs").mkdir()
    (out / "refs" / "ref.txt").write_text("also mine")
    return high, low, out


def _start(project, prelude, tmp_path):
    high, low, out = project
    mark = tmp_path / "mark"
    proc = cli_process(
        ["bake", high, "--low", low, "--out", out, "--name", "new", *TINY], prelude=prelude, env={"MARK": str(mark)}
    )
    deadline = time.monotonic() + 60
    while not mark.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the bake never reached the patched step"
        time.sleep(0.05)
    return proc


def _old_intact(out, before):
    assert snapshot(out) == before
    assert asset_is_complete(out)["name"] == "old"


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_signal_mid_export_keeps_the_old_asset(project, tmp_path, sig, code):
    out = project[2]
    before = snapshot(out)
    proc = _start(project, SLOW_WRITE, tmp_path)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"interrupted by {signal.Signals(sig).name}"), err
    _old_intact(out, before)
    assert stage_leftovers(out.parent) == []


def test_sigkill_while_writing_leaves_a_stage_the_next_bake_removes(project, tmp_path, capsys):
    high, low, out = project
    before = snapshot(out)
    proc = _start(project, SLOW_WRITE, tmp_path)
    proc.kill()
    proc.communicate(timeout=60)
    _old_intact(out, before)
    left = stage_leftovers(out.parent)
    assert len(left) == 1 and os.path.exists(out.parent / left[0] / output.LOCK_NAME)
    code, printed, err = run(
        ["bake", high, "--low", low, "--out", out, "--name", "again", "--resolution", "32"], capsys
    )
    assert code == 0, err
    assert "removed the unfinished bake" in printed
    assert stage_leftovers(out.parent) == []
    assert asset_is_complete(out)["name"] == "again"
    assert (out / "NOTES.txt").read_text() == "mine" and (out / "refs" / "ref.txt").read_text() == "also mine"


def test_sigkill_just_before_the_exchange_keeps_the_old_asset(project, tmp_path, capsys):
    high, low, out = project
    before = snapshot(out)
    proc = _start(project, SLOW_SWAP_BEFORE, tmp_path)
    proc.kill()
    proc.communicate(timeout=60)
    _old_intact(out, before)
    done = output.recover_stale(str(out))
    assert len(done) == 1 and "removed the leftover" in done[0]
    _old_intact(out, before)
    assert stage_leftovers(out.parent) == []


def test_sigkill_just_after_the_exchange_restores_the_users_folder(project, tmp_path, capsys):
    high, low, out = project
    proc = _start(project, SLOW_SWAP_AFTER, tmp_path)
    proc.kill()
    proc.communicate(timeout=60)
    assert asset_is_complete(out)["name"] == "new"  # the new asset is whole
    assert (out / "NOTES.txt").read_text() == "mine"  # files were linked across before the exchange
    code, _, err = run(["bake", high, "--low", low, "--out", out, "--name", "third", *TINY], capsys)
    assert code == 0, err
    assert (out / "refs" / "ref.txt").read_text() == "also mine"  # moved back by the clean-up
    assert asset_is_complete(out)["name"] == "third"
    assert stage_leftovers(out.parent) == []


def test_a_signal_during_the_swap_waits_until_it_is_done(project, tmp_path):
    high, low, out = project
    proc = cli_process(["bake", high, "--low", low, "--out", out, "--name", "new", *TINY], prelude=SIGNAL_DURING_SWAP)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert asset_is_complete(out)["name"] == "new"
    assert (out / "NOTES.txt").read_text() == "mine" and (out / "refs" / "ref.txt").exists()
    assert stage_leftovers(out.parent) == []


# --- the clean-up on crafted leftovers ---------------------------------------------------------------


def _fake_asset(folder, name="x"):
    import json

    folder.mkdir(parents=True)
    (folder / f"{name}.glb").write_bytes(b"glb")
    (folder / "asset.json").write_text(
        json.dumps({"schema": "parallax-asset", "mesh": f"{name}.glb", "files": {"mesh": {"path": f"{name}.glb"}}})
    )
    return folder


def test_recover_restores_a_complete_stage_when_the_output_is_missing(tmp_path):
    out = tmp_path / "asset"
    stage = _fake_asset(tmp_path / f".asset{output.STAGE_TAG}1-dead")
    (stage / "NOTES.txt").write_text("mine")
    done = output.recover_stale(str(out))
    assert done and "restored" in done[0]
    assert (out / "x.glb").read_bytes() == b"glb" and (out / "NOTES.txt").read_text() == "mine"
    assert stage_leftovers(tmp_path) == []


def test_recover_moves_a_users_entries_back(tmp_path):
    out = _fake_asset(tmp_path / "asset", "new")
    stage = _fake_asset(tmp_path / f".asset{output.STAGE_TAG}1-dead", "old")
    (stage / "mine").mkdir()
    (stage / "mine" / "a.txt").write_text("a")
    output.recover_stale(str(out))
    assert (out / "mine" / "a.txt").read_text() == "a"
    assert not (out / "old.glb").exists()  # the dead asset's own files go with it
    assert stage_leftovers(tmp_path) == []


def test_recover_leaves_a_live_stage_alone(tmp_path):
    import fcntl

    stage = tmp_path / f".asset{output.STAGE_TAG}1-live"
    stage.mkdir()
    fd = os.open(stage / output.LOCK_NAME, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert output.recover_stale(str(tmp_path / "asset")) == []
        assert stage.is_dir()
    finally:
        os.close(fd)
    assert "unfinished" in output.recover_stale(str(tmp_path / "asset"))[0]  # now its owner is gone
    assert not stage.exists()


def test_recover_ignores_other_outputs_and_files(tmp_path):
    other = _fake_asset(tmp_path / f".other{output.STAGE_TAG}1-dead")
    (tmp_path / f".asset{output.STAGE_TAG}file").write_text("not a folder")
    assert output.recover_stale(str(tmp_path / "asset")) == []
    assert other.is_dir() and (tmp_path / f".asset{output.STAGE_TAG}file").is_file()


def test_two_renames_where_the_exchange_is_missing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(output, "_exchange", lambda a, b: False)
    high, low = make_inputs(tmp_path / "in")
    out = tmp_path / "asset"
    for name in ("one", "two"):
        code, _, err = run(["bake", high, "--low", low, "--out", out, "--name", name, *TINY], capsys)
        assert code == 0, err
        (out / "NOTES.txt").write_text(name)
    assert asset_is_complete(out)["name"] == "two" and Path(out / "NOTES.txt").read_text() == "two"
    assert stage_leftovers(tmp_path) == []


def test_recover_handles_an_earlier_versions_leftovers(tmp_path):
    """``.asset.old-*/x`` (the replaced asset) restored when the output is missing; a fresh
    ``.asset.tmp-*`` (maybe still written by an older parallax) left alone; an old one removed."""
    out = tmp_path / "asset"
    _fake_asset(tmp_path / ".asset.old-abc" / "x", "prev")
    fresh = tmp_path / ".asset.tmp-new"
    fresh.mkdir()
    stale = tmp_path / ".asset.tmp-old"
    stale.mkdir()
    (stale / "normal.png").write_bytes(b"half")
    hour_ago = time.time() - 2 * output.LEGACY_AGE_S
    for path in (tmp_path / ".asset.old-abc", stale):
        os.utime(path, (hour_ago, hour_ago))
    done = output.recover_stale(str(out))
    assert sorted(d.split()[0] for d in done) == ["removed", "restored"], done
    assert (out / "prev.glb").read_bytes() == b"glb"
    assert fresh.is_dir() and not stale.exists() and not (tmp_path / ".asset.old-abc").exists()
