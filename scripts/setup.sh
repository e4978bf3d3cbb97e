#!/usr/bin/env bash
# Set up DreamSAC in ./.venv on a fresh machine: Python packages pinned by constraints.txt,
# the CPU build of torch (unless a torch is already installed there, e.g. a CUDA one), and on
# Debian/Ubuntu the Mesa libraries MuJoCo needs to render headless (EGL, OSMesa as fallback).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
. .venv/bin/activate
export PIP_DISABLE_PIP_VERSION_CHECK=1

if ! python -c "import torch" 2>/dev/null; then
  pip install -q torch==2.13.0
fi
pip install -q -c constraints.txt -e ".[dev]"

# Headless OpenGL for MuJoCo: libEGL + Mesa's software drivers.
if ! ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so.0"; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing Mesa EGL/OSMesa for headless rendering (apt-get)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 >/dev/null
  else
    echo "setup: no Mesa EGL found; install it (Debian/Ubuntu: sudo apt-get install libegl1" \
         "libegl-mesa0 libgl1-mesa-dri libosmesa6) or set MUJOCO_GL to a working backend" >&2
  fi
fi
# A headless browser for the report-page test (tests/test_evaluation.py); optional otherwise.
if ! command -v chromedriver >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing chromium and chromium-driver for the report-page test (apt-get)"
    (DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null 2>&1 ||
     (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null)) ||
      echo "setup: could not install chromium; the report-page test will be skipped" >&2
  else
    echo "setup: no chromedriver; the report-page test will be skipped (apt-get install chromium chromium-driver)" >&2
  fi
fi
python -c "import dreamsac, torch, mujoco, dm_control; print('setup: ok, torch', torch.__version__)"
