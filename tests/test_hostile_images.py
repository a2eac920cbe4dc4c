"""Hostile images and manifests: sizes checked against a limit before any pixel is read, damaged
files refused with one message, a check that runs out of memory reported as exit 2; plus a
property-based fuzz of the image and manifest readers."""

import json
import struct
import time
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.hostile import TINY, assert_one_error, make_inputs, run, snapshot
from pipeline.asset import images
from pipeline.errors import UserError


def png_header(width, height, channels=3, bits=8, idat=b""):
    """A PNG whose IHDR claims ``width`` x ``height`` (valid CRCs), with ``idat`` as its only data."""
    color = {1: 0, 2: 4, 3: 2, 4: 6}[channels]

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, color, 0, 0, 0))
        + chunk(b"IDAT", idat)
        + chunk(b"IEND", b"")
    )


@pytest.fixture()
def good_png(tmp_path):
    path = tmp_path / "good.png"
    images.write_png(path, np.linspace(0, 1, 16 * 16 * 3, dtype=np.float32).reshape(16, 16, 3), bits=16)
    return path


@pytest.mark.parametrize("reader", [images.read_image, images.image_info])
@pytest.mark.parametrize("side", [100_000, 20_000])
def test_a_huge_header_is_refused_before_reading(tmp_path, reader, side):
    """Refused by OpenImageIO's own guards (a header claiming more than the file can hold) or by
    ours (PARALLAX_MAX_TEXELS), in one line and at once."""
    path = tmp_path / "huge.png"
    path.write_bytes(png_header(side, side, idat=zlib.compress(b"\0" * 100)))
    start = time.perf_counter()
    with pytest.raises(UserError) as info:
        reader(path)
    text = str(info.value)
    assert text.startswith(str(path)) and "\n" not in text
    assert "more than the limit" in text or "corrupt" in text or "exceeds" in text, text
    assert time.perf_counter() - start < 1.0


def test_our_limit_applies_where_the_file_could_hold_the_pixels(tmp_path, monkeypatch):
    """A real 64 x 64 RGB file under a limit of 64 x 64 x 2 values: refused by our check."""
    path = tmp_path / "ok.png"
    images.write_png(path, np.zeros((64, 64, 3), np.float32), bits=8)
    monkeypatch.setenv("PARALLAX_MAX_TEXELS", str(64 * 64 * 2))
    for reader in (images.read_image, images.image_info):
        with pytest.raises(UserError, match="64 x 64 x 3 channels = 12288 values, more than the limit 8192"):
            reader(path)


def test_the_limit_is_configurable(good_png, monkeypatch):
    assert images.read_image(good_png).shape == (16, 16, 3)
    monkeypatch.setenv("PARALLAX_MAX_TEXELS", str(16 * 16 * 3 - 1))
    with pytest.raises(UserError, match="16 x 16 x 3 channels = 768 values, more than the limit 767"):
        images.read_image(good_png)
    monkeypatch.setenv("PARALLAX_MAX_TEXELS", "lots")
    with pytest.raises(UserError, match="PARALLAX_MAX_TEXELS='lots' is not a number"):
        images.image_info(good_png)
    monkeypatch.setenv("PARALLAX_MAX_TEXELS", "0")
    with pytest.raises(UserError, match="at least 1"):
        images.image_info(good_png)


@pytest.mark.parametrize("damage", ["truncated", "garbage", "no pixels", "empty"])
def test_damaged_images_are_one_user_error(good_png, tmp_path, damage):
    data = good_png.read_bytes()
    path = tmp_path / "bad.png"
    path.write_bytes(
        {
            "truncated": data[: len(data) // 2],
            "garbage": b"\x89PNG\r\n\x1a\n" + bytes(range(200)),
            "no pixels": png_header(16, 16),
            "empty": b"",
        }[damage]
    )
    with pytest.raises(UserError) as info:
        images.read_image(path)
    assert str(info.value).startswith(str(path))


def test_writing_an_image_over_a_folder_or_into_a_read_only_place(tmp_path):
    with pytest.raises(UserError, match="is a folder"):
        images.write_png(tmp_path, np.zeros((4, 4, 3), np.float32))
    with pytest.raises(UserError, match="cannot write image"):
        images.write_png(tmp_path / "missing" / "x.png", np.zeros((4, 4, 3), np.float32))


def test_render_with_a_huge_map_is_one_error(tmp_path, capsys):
    huge = tmp_path / "huge.png"
    huge.write_bytes(png_header(70_000, 70_000, idat=zlib.compress(b"\0" * 10)))
    before = snapshot(tmp_path)
    code, _, err = run(["render", "--normal", huge, "--out", tmp_path / "r.png", "--size", "32"], capsys)
    line = assert_one_error(code, err, str(huge))
    assert "more than the limit" in line or "corrupt" in line, line
    assert snapshot(tmp_path) == before


def test_texture_channel_suffix_that_is_no_channel(good_png, tmp_path, capsys):
    code, _, err = run(["render", "--normal", f"{good_png}:q", "--out", tmp_path / "r.png", "--size", "32"], capsys)
    assert_one_error(code, err, "unknown channel 'q'", "FILE:a")


def test_check_that_runs_out_of_memory_exits_2(tmp_path, capsys, monkeypatch):
    """docs/CHECKS.md: an ERROR row (a check crashed, e.g. MemoryError on a 16384² map) means exit 2."""
    high, low = make_inputs(tmp_path / "in")
    assert run(["bake", high, "--low", low, "--out", tmp_path / "asset", *TINY], capsys)[0] == 0

    def no_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(images, "read_image", no_memory)
    monkeypatch.setattr(images, "read_image_rows", no_memory)  # the checks stream maps in bands
    code, out, err = run(["check", tmp_path / "asset", "-q"], capsys)
    assert code == 2, (out, err)
    assert "ERROR" in err and "MemoryError" in err


def test_report_exit_codes_put_errors_first():
    from pipeline.check.report import overall_exit_code
    from pipeline.check.results import AssetReport, CheckResult

    def report(*statuses):
        return AssetReport("x", tuple(CheckResult("c", s, "m") for s in statuses))

    assert report("pass", "fail", "error").exit_code == 2
    assert report("pass", "fail").exit_code == 1
    assert report("pass", "warn").exit_code == 0
    assert overall_exit_code([report("fail"), report("error")]) == 2
    assert overall_exit_code([report("fail"), report("pass")]) == 1


# --- manifests ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, words",
    [
        ("{", "does not parse as JSON"),
        ("[]", "not a JSON object"),
        ('{"schema": "other"}', "schema is 'other'"),
        ('{"schema": "parallax-asset", "version": 99}', "version 99"),
        ("\udcff", "does not parse as JSON"),
    ],
)
def test_damaged_manifest_is_one_error_for_every_reader(tmp_path, capsys, text, words):
    folder = tmp_path / "asset"
    folder.mkdir()
    (folder / "asset.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    code, _, err = run(["check", folder, "-q"], capsys)  # a broken manifest is a failed check
    assert code == 1 and err.startswith("FAIL manifest") and words in err, err
    code, _, err = run(["render", folder, "--out", tmp_path / "r.png", "--size", "16"], capsys)
    assert_one_error(code, err, "asset.json")


# --- property-based fuzz -----------------------------------------------------------------------------


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(
    edits=st.lists(st.tuples(st.integers(0, 4096), st.integers(0, 255)), min_size=1, max_size=6),
    cut=st.floats(0.05, 1.0),
    ext=st.sampled_from([".png", ".exr"]),
)
def test_fuzz_image_reader(tmp_path_factory, edits, cut, ext):
    folder = tmp_path_factory.mktemp("img")
    seed = folder / f"seed{ext}"
    pixels = np.linspace(0, 1, 8 * 8 * 3, dtype=np.float32).reshape(8, 8, 3)
    (images.write_png if ext == ".png" else images.write_exr)(seed, pixels)
    buf = bytearray(seed.read_bytes())
    for pos, value in edits:
        buf[pos % len(buf)] = value
    path = folder / f"m{ext}"
    path.write_bytes(bytes(buf[: max(1, int(len(buf) * cut))]))
    try:
        out = images.read_image(path)
    except UserError:
        return
    assert out.ndim == 3 and out.dtype == np.float32


@FUZZ
@given(
    doc=st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
        max_leaves=12,
    ),
    keys=st.dictionaries(
        st.sampled_from(["schema", "version", "files", "mesh", "resolution", "parallax"]),
        st.none()
        | st.integers()
        | st.text(max_size=6)
        | st.just("parallax-asset")
        | st.just("../x")
        | st.just({"normal": {"path": "/etc/passwd"}}),
        max_size=6,
    ),
)
def test_fuzz_manifest_readers(tmp_path_factory, doc, keys):
    from pipeline.asset import output
    from pipeline.asset.manifest import load_manifest

    folder = tmp_path_factory.mktemp("man")
    body = dict(keys, extra=doc) if keys else doc
    (folder / "asset.json").write_text(json.dumps(body))
    try:
        load_manifest(folder)
    except UserError:
        pass
    owned = output.asset_owned_files(str(folder))
    assert owned is None or all("/" not in n and n not in ("..", ".") for n in owned)
