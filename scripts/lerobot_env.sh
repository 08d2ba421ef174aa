#!/usr/bin/env bash
# A side environment with the real LeRobot (lerobot 0.6.1 needs Python >= 3.12 and torch < 2.12, so it
# cannot share dsdyn's): .lerobot-env/ (ignored by git), for benchmarks/lerobot_roundtrip.py.
#   scripts/lerobot_env.sh [ENV=.lerobot-env]   (PYTHON312=<a python3.12> from the environment)
# It downloads lerobot's own torch (a CUDA build from PyPI: about 5 GB in the environment).
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=${1:-.lerobot-env}
PY=${PYTHON312:-$(command -v python3.12 || ls -d "$HOME"/.pyenv/versions/3.12*/bin/python 2>/dev/null | tail -1)}
[ -x "$PY" ] || { echo "lerobot_env.sh: no Python 3.12 found; set PYTHON312" >&2; exit 2; }
[ -x "$ENV/bin/python" ] || "$PY" -m venv "$ENV"
"$ENV/bin/python" -c 'import lerobot' 2>/dev/null || "$ENV/bin/pip" install -q "lerobot[dataset]==0.6.1"
"$ENV/bin/python" -c 'import lerobot, torch; print("lerobot", lerobot.__version__, "torch", torch.__version__)'
