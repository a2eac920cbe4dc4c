"""Helpers of the hostile-input tests (tests/test_hostile_*.py): tiny generated meshes, a CLI
runner that asserts the one-line-error contract, and snapshots of folder trees to prove that
nothing outside the paths a command was given was written, read into a message, or deleted."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from parallax.cli import main

ROOT = Path(__file__).resolve().parents[2]  # the repository: tests/helpers/hostile.py
TINY = ["--resolution", "32", "--quiet"]


def write_obj(path, positions, faces, uvs=None):
    lines = [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in positions]
    if uvs is not None:
        lines += [f"vt {u:.6g} {v:.6g}" for u, v in uvs]
        lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in face) for face in faces]
    else:
        lines += ["f " + " ".join(str(i + 1) for i in face) for face in faces]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)


def plane():
    """The 4-vertex unit plane z = 0 over [-1, 1]², UVs (x + 1) / 2: (positions, faces, uvs)."""
    p = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    return p, np.array([[0, 1, 2], [0, 2, 3]]), (p[:, :2] + 1) / 2


def bumps(n=12):
    """A wavy grid slightly larger than :func:`plane`: z = 0.05 sin 3x cos 3y."""
    x, y = np.meshgrid(np.linspace(-1.2, 1.2, n), np.linspace(-1.2, 1.2, n))
    pos = np.column_stack([x.ravel(), y.ravel(), (0.05 * np.sin(3 * x) * np.cos(3 * y)).ravel()])
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return pos, np.array(faces)


def make_inputs(folder, high_name="high.obj", low_name="low.obj"):
    """Write the bumpy high-poly and the plane low-poly into ``folder``; returns their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    high = write_obj(folder / high_name, *bumps())
    low = write_obj(folder / low_name, *plane())
    return high, low


def run(argv, capsys):
    """``main(argv)`` in-process: (exit code, stdout, stderr), asserting no traceback reached stderr."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out, err
    return code, out, err


def assert_one_error(code, err, *needles, exit_code=2):
    """Exit ``exit_code`` and exactly one ``error:`` line containing every needle (case-insensitive)."""
    assert code == exit_code, (code, err)
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert "unexpected" not in lines[0], lines[0]
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, lines[0])
    return lines[0]


def snapshot(folder):
    """Every entry under ``folder``: relative path -> (kind, size, sha256 of a file's bytes)."""
    folder = Path(folder)
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(folder))
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p), "")
            elif p.is_dir():
                out[rel] = ("dir", 0, "")
            else:
                out[rel] = ("file", p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def asset_is_complete(folder):
    """Every file the manifest lists is there with its hash: one whole asset."""
    import json

    folder = Path(folder)
    manifest = json.loads((folder / "asset.json").read_text())
    for entry in manifest["files"].values():
        data = (folder / entry["path"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == entry["sha256"], entry["path"]
    return manifest


def stage_leftovers(parent):
    return [n for n in os.listdir(parent) if ".parallax-stage-" in n or ".tmp-" in n]


def cli_process(argv, cwd=None, prelude="", env=None):
    """Start ``parallax ARGV`` in a subprocess; ``prelude`` is Python run first (e.g. a patch)."""
    code = (
        f"import sys\nsys.path.insert(0, {str(ROOT)!r})\n{prelude}\n"
        "from parallax.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    )
    full_env = dict(os.environ, **(env or {}))
    return subprocess.Popen(
        [sys.executable, "-c", code, *map(str, argv)],
        cwd=cwd,
        env=full_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def mount_tmpfs(target, options):
    """``mount -t tmpfs -o OPTIONS tmpfs TARGET``; False when this machine does not allow it."""
    Path(target).mkdir(parents=True, exist_ok=True)
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True, timeout=20
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def umount(target):
    subprocess.run(["umount", "-l", str(target)], capture_output=True, timeout=20)
