"""Every option's range, checked before any work with one message in one style (render and compare
agree), and the CLI's last line of defence: no traceback ever, an exit code that means something."""

import os

import pytest

import parallax.cli as cli
from helpers.hostile import TINY, assert_one_error, make_inputs, mount_tmpfs, run, snapshot, umount


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    from parallax.cli import main

    root = tmp_path_factory.mktemp("opt")
    high, low = make_inputs(root / "in")
    assert main(["bake", high, "--low", low, "--out", str(root / "asset"), *TINY]) == 0
    return root / "asset"


POLAR = "0 <= angle < 90"

RENDER = [
    (["--angle", "200"], ["--angle 200", POLAR]),
    (["--angle", "90"], ["--angle 90", POLAR]),
    (["--angle", "-1"], ["--angle -1", POLAR]),
    (["--angle", "nan"], ["--angle nan", POLAR]),
    (["--angle", "inf"], ["--angle inf", POLAR]),
    (["--azimuth", "nan"], ["--azimuth nan", "finite"]),
    (["--size", "0"], ["--size 0", "8 .. 8192"]),
    (["--size", "100000"], ["--size 100000", "8 .. 8192"]),
]


@pytest.mark.parametrize("extra, words", RENDER, ids=[" ".join(e) for e, _ in RENDER])
def test_render_ranges(asset, tmp_path, capsys, extra, words):
    before = snapshot(tmp_path)
    code, _, err = run(["render", asset, "--out", tmp_path / "r.png", *extra], capsys)
    assert_one_error(code, err, *words)
    assert snapshot(tmp_path) == before


COMPARE = [
    (["--angles", "90"], ["--angles: angle 90", POLAR]),
    (["--angles", "0,-5"], ["angle -5", POLAR]),
    (["--angles", "0,200"], ["angle 200", POLAR]),
    (["--angles", "a,b"], ["comma-separated degrees"]),
    (["--angles", ","], ["--angles is empty"]),
    (["--frames", "-1"], ["--frames -1", "0 .. 1000"]),
    (["--grid", "0"], ["--grid 0", "1 .. 2048"]),
    (["--grid", "100000"], ["--grid 100000", "1 .. 2048"]),
    (["--size", "8"], ["--size 8", "16 .. 4096"]),
    (["--azimuth", "inf"], ["--azimuth inf"]),
]


@pytest.mark.parametrize("extra, words", COMPARE, ids=[" ".join(e) for e, _ in COMPARE])
def test_compare_ranges(asset, tmp_path, capsys, extra, words):
    before = snapshot(tmp_path)
    code, _, err = run(["compare", asset, "--out", tmp_path / "cmp", *extra], capsys)
    assert_one_error(code, err, *words)
    assert snapshot(tmp_path) == before


def test_render_and_compare_share_the_angle_rule(asset, tmp_path, capsys):
    _, _, render_err = run(["render", asset, "--out", tmp_path / "r.png", "--angle", "90"], capsys)
    _, _, compare_err = run(["compare", asset, "--out", tmp_path / "c", "--angles", "90"], capsys)
    tail = lambda text: text.split("out of range:", 1)[1].strip()  # noqa: E731
    assert tail(render_err) == tail(compare_err)


@pytest.mark.parametrize("case", ["folder", "empty", "missing folder", "under a file"])
def test_render_out_paths(asset, tmp_path, capsys, case):
    (tmp_path / "file.txt").write_text("x")
    target = {
        "folder": tmp_path,
        "empty": "",
        "missing folder": tmp_path / "nope" / "r.png",
        "under a file": tmp_path / "file.txt" / "r.png",
    }[case]
    words = {
        "folder": ["is a folder", "render.png"],
        "empty": ["--out is empty"],
        "missing folder": ["output folder does not exist"],
        "under a file": ["does not exist"],
    }[case]
    before = snapshot(tmp_path)
    code, _, err = run(["render", asset, "--out", target, "--size", "16"], capsys)
    assert_one_error(code, err, *words)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("case", ["existing file", "under a file", "empty"])
def test_compare_out_paths(asset, tmp_path, capsys, case):
    (tmp_path / "file.txt").write_text("x")
    target = {"existing file": tmp_path / "file.txt", "under a file": tmp_path / "file.txt" / "c", "empty": ""}[case]
    words = {
        "existing file": ["exists and is not a folder"],
        "under a file": ["which is a file"],
        "empty": ["--out is empty"],
    }[case]
    before = snapshot(tmp_path)
    code, _, err = run(["compare", asset, "--out", target], capsys)
    assert_one_error(code, err, *words)
    assert snapshot(tmp_path) == before


def test_render_on_a_read_only_filesystem(asset, tmp_path, capsys):
    ro = tmp_path / "ro"
    if not mount_tmpfs(ro, "ro,size=1m"):
        pytest.skip("cannot mount a read-only tmpfs here (needs root and mount rights)")
    try:
        code, _, err = run(["render", asset, "--out", ro / "r.png", "--size", "16"], capsys)
        assert_one_error(code, err, "read-only")
        code, _, err = run(["compare", asset, "--out", ro / "c"], capsys)
        assert_one_error(code, err, "read-only")
    finally:
        umount(ro)


BAKE = [
    (["--max-chart-area", "-1"], ["max_chart_area -1", "(0, 1]"]),
    (["--max-chart-area", "2"], ["max_chart_area 2", "(0, 1]"]),
    (["--max-chart-area", "nan"], ["max_chart_area nan"]),
    (["--resolution", "8"], ["resolution 8", "16 .."]),
    (["--resolution", "16", "--padding", "16"], ["padding 16", "resolution 16", "0 .. 8"]),
    (["--padding", "-1"], ["padding -1"]),
    (["--supersample", "0"], ["supersample 0", "1 .. 8"]),
    (["--target-faces", "1"], ["target_faces 1"]),
    (["--front", "-1"], ["--front", "finite distance"]),
    (["--back", "nan"], ["--back", "finite distance"]),
    (["--tile", "1"], ["tile 1"]),
]


@pytest.mark.parametrize("extra, words", BAKE, ids=[" ".join(e) for e, _ in BAKE])
def test_bake_ranges(tmp_path, capsys, extra, words):
    high, low = make_inputs(tmp_path / "in")
    before = snapshot(tmp_path)
    argv = ["bake", high, "--out", tmp_path / "out", "--quiet", *extra]
    if "--target-faces" not in extra:
        argv[2:2] = ["--low", low]
    code, _, err = run(argv, capsys)
    assert_one_error(code, err, *words)
    assert snapshot(tmp_path) == before


def test_resolution_16_works_with_the_default_padding(tmp_path, capsys):
    import json

    high, low = make_inputs(tmp_path / "in")
    code, _, err = run(["bake", high, "--low", low, "--out", tmp_path / "out", "--resolution", "16", "--quiet"], capsys)
    assert code == 0, err
    manifest = json.loads((tmp_path / "out" / "asset.json").read_text())
    assert manifest["padding"] == 8 and manifest["config"]["padding"] == 8 and manifest["resolution"] == [16, 16]


# --- view ----------------------------------------------------------------------------------------------


def test_view_headless_is_not_offered(asset, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["view", str(asset), "--window", "headless"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'headless'" in err and "Traceback" not in err


def test_view_help_lists_only_working_windows(capsys):
    with pytest.raises(SystemExit):
        cli.main(["view", "--help"])
    text = capsys.readouterr().out
    assert "headless" not in text.split("--window", 1)[1].split("--", 1)[0].replace("no display", "")


def test_view_tk_without_its_toolkit(asset, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pyopengltk" else real(name, *a))
    code, _, err = run(["view", asset, "--window", "tk"], capsys)
    assert_one_error(code, err, "pip install pyopengltk")


@pytest.mark.parametrize(
    "display, words", [(None, ["no display", "parallax render"]), (":77", ["DISPLAY=':77'", "no X server"])]
)
def test_view_without_a_reachable_display(asset, capsys, monkeypatch, display, words):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if display is None:
        monkeypatch.delenv("DISPLAY", raising=False)
    else:
        if os.path.exists("/tmp/.X11-unix/X77"):
            pytest.skip("an X server listens on :77 here")
        monkeypatch.setenv("DISPLAY", display)
    code, _, err = run(["view", asset], capsys)
    assert_one_error(code, err, *words)


@pytest.mark.parametrize("size, words", [("10x10", ["--size width 10"]), ("abc", ["use WxH"])])
def test_view_size(asset, capsys, size, words):
    code, _, err = run(["view", asset, "--size", size], capsys)
    assert_one_error(code, err, *words)


# --- the top-level handler ---------------------------------------------------------------------------


def _failing_command(monkeypatch, exc):
    import parallax.check_commands as cc

    def boom(args):
        raise exc

    monkeypatch.setattr(cc, "run_diff_command", boom)


@pytest.mark.parametrize("debug", ["", "flag", "env"])
def test_an_unexpected_error_is_one_line_and_a_traceback_only_on_request(tmp_path, capsys, monkeypatch, debug):
    _failing_command(monkeypatch, RuntimeError("boom\nsecond line"))
    argv = ["diff", str(tmp_path), str(tmp_path)]
    if debug == "flag":
        argv.append("--debug")  # accepted anywhere on the line
    if debug == "env":
        monkeypatch.setenv("PARALLAX_DEBUG", "1")
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines()[-1] == (
        "error: unexpected RuntimeError: boom second line (rerun with --debug for the traceback)"
    )
    assert ("Traceback" in err) == bool(debug)


def test_out_of_memory_is_a_clear_message(tmp_path, capsys, monkeypatch):
    _failing_command(monkeypatch, MemoryError())
    code, _, err = run(["diff", tmp_path, tmp_path], capsys)
    assert_one_error(code, err, "out of memory", "smaller")


def test_an_os_error_is_not_a_traceback(tmp_path, capsys, monkeypatch):
    _failing_command(monkeypatch, PermissionError(13, "Permission denied", "/x/y"))
    code, _, err = run(["diff", tmp_path, tmp_path], capsys)
    assert code == 2 and err.startswith("error: unexpected PermissionError") and "Permission denied" in err


def test_a_missing_dependency_names_it(tmp_path, capsys, monkeypatch):
    _failing_command(monkeypatch, ModuleNotFoundError("No module named 'moderngl'", name="moderngl"))
    code, _, err = run(["diff", tmp_path, tmp_path], capsys)
    assert_one_error(code, err, "missing dependency", "install moderngl")


def test_a_closed_pipe_is_quiet(tmp_path):
    """``parallax ... | head``: the reader leaves; no traceback, the SIGPIPE exit status."""
    from helpers.hostile import cli_process

    prelude = (
        "import parallax.check_commands as cc\n"
        "def _talk(args):\n    import sys\n    for i in range(100000):\n        print('row', i)\n"
        "cc.run_diff_command = _talk\n"
    )
    proc = cli_process(["diff", tmp_path, tmp_path], prelude=prelude)
    proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(timeout=60)
    assert proc.returncode == 141 and "Traceback" not in err and "Exception ignored" not in err, err


def test_keyboard_interrupt_is_130(tmp_path, capsys, monkeypatch):
    _failing_command(monkeypatch, KeyboardInterrupt())
    code, _, err = run(["diff", tmp_path, tmp_path], capsys)
    assert code == 130 and err.startswith("interrupted by SIGINT")


def test_signal_handlers_are_restored_after_main(tmp_path, capsys):
    import signal

    before = signal.getsignal(signal.SIGTERM)
    run(["diff", tmp_path / "a", tmp_path / "b"], capsys)
    assert signal.getsignal(signal.SIGTERM) is before


def test_debug_after_double_dash_is_an_argument():
    assert cli._split_debug(["x", "--debug", "--", "--debug"]) == (["x", "--", "--debug"], True)
    assert cli._split_debug(["x", "--", "--debug"]) == (["x", "--", "--debug"], False)
