#!/usr/bin/env bash
# Set up parallax on a fresh Debian/Ubuntu machine with Python 3.11:
#   - Mesa's EGL + llvmpipe (headless OpenGL for the viewer and its tests), Chromium (headless, to test
#     parallax batch's report.html), GL/GLU/OpenMP runtimes
#     that the pymeshlab and OpenImageIO wheels load, Node.js (for the Khronos glTF-Validator), a C
#     compiler and Python's headers (the install builds the bake's Cython kernels, setup.py);
#   - a virtual environment .venv with the package (editable) and its extras: test (pytest, ruff,
#     import-linter, hypothesis), viewer (moderngl, scikit-image, matplotlib), bench;
#   - the Khronos glTF-Validator (npm) under tools/node, used by `parallax check`; three.js (inlined
#     into the page of `parallax export --engine three`) and @gltf-transform/cli (tests: the GLB
#     keeps its depth through glTF tooling), both npm devDependencies in tools/package.json.
# Idempotent; runs as root (CI) or with sudo.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  pkgs="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglu1-mesa libgomp1 libopengl0 python3-venv chromium"
  pkgs="$pkgs gcc libc6-dev python3-dev"  # the compiled kernels (setup.py)
  command -v node >/dev/null 2>&1 || pkgs="$pkgs nodejs npm"
  missing=""
  for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  if [ -n "$missing" ]; then
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing
  fi
fi

PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if command -v python3.11 >/dev/null 2>&1; then PY=python3.11; else PY=python3; fi
fi
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "parallax needs Python 3.11+"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test,viewer,bench]'  # everything: the README's two commands

# Blender as a Python module, for the test that runs `parallax export --engine blender`'s script in
# Blender itself: bpy pins numpy < 2 (the project needs >= 2), so it gets a venv of its own.
# PARALLAX_NO_BLENDER=1 skips it (about 1 GB; the test then skips, saying so).
if [ "${PARALLAX_NO_BLENDER:-0}" != "1" ] && [ "$("$PY" -c 'import sys; print(sys.version_info[:2] == (3, 11))')" = "True" ]; then
  [ -x .venv-bpy/bin/python ] || "$PY" -m venv .venv-bpy
  .venv-bpy/bin/python -m pip install -q bpy==5.0.1 || echo "warning: pip install bpy failed; the Blender export test will skip" >&2
fi

if command -v npm >/dev/null 2>&1 && [ -f tools/package.json ]; then
  (cd tools && npm install --silent --no-audit --no-fund >/dev/null) || echo "warning: npm install in tools/ failed; parallax check skips gltf-validator, export --engine three needs three" >&2
fi
echo "parallax is set up: .venv/bin/parallax --help"
