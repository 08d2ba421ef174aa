#!/usr/bin/env bash
# Make .venv ready: Debian's headless OpenGL (when root and missing), then torch first, then dsdyn.
set -euo pipefail
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing headless OpenGL (EGL + Mesa) for MuJoCo rendering"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1-mesa-dri libegl-mesa0 >/dev/null
  else
    echo "setup: MuJoCo renders with EGL; install libegl1 libgl1-mesa-dri libegl-mesa0 (or set MUJOCO_GL=osmesa)" >&2
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/pip" install -q --upgrade pip
# torch first and pinned: the CPU build on this machine; an unpinned torch pulls a multi-GB CUDA build.
"$VENV/bin/python" -c 'import torch' 2>/dev/null || "$VENV/bin/pip" install -q "torch==2.13.0"
"$VENV/bin/pip" install -q -e '.[dev]'
# openpi's client and server, for the protocol tests (tests/test_openpi.py). openpi-client 0.1.2 pins
# numpy<2, which its code does not need (msgpack-numpy on plain arrays); installing it without its pins
# keeps numpy 2, and its real needs go in beside it (it imports typing_extensions without declaring it).
if ! "$VENV/bin/python" -c 'import openpi_client, openpi_server, tree' 2>/dev/null; then
  "$VENV/bin/pip" install -q --no-deps openpi-client==0.1.2 openpi-server==0.1.0
  "$VENV/bin/pip" install -q "dm-tree>=0.1.8" typing_extensions pillow 2>&1 | grep -v "numpy<2\|dependency resolver" || true
fi
