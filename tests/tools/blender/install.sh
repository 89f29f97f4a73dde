#!/usr/bin/env bash
# Blender as a Python module (bpy 5.0.1) for the Blender tests, in its OWN virtual environment:
# bpy needs numpy < 2, the project needs numpy 2, so they can never share one.
#   tests/tools/blender/install.sh VENV_DIR [BASE_PYTHON]   -> prints VENV_DIR/bin/python
# Idempotent; as root on apt systems it also installs the X/GL client libraries bpy links against.
set -euo pipefail
venv="$1"
base="${2:-python3.11}"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import bpy" >/dev/null 2>&1; then
    echo "$venv/bin/python"; exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    libs="libxi6 libxxf86vm1 libxfixes3 libxrender1 libxkbcommon0 libsm6 libgl1 libegl1"
    dpkg -s $libs >/dev/null 2>&1 || { apt-get update -qq >/dev/null && apt-get install -y -qq $libs >/dev/null; } || true
fi
command -v "$base" >/dev/null 2>&1 || base=python3
"$base" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { echo "bpy 5.0.1 needs Python 3.11" >&2; exit 3; }
"$base" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null
"$venv/bin/python" -m pip install -q "bpy==5.0.1" "numpy<2" >&2
"$venv/bin/python" -c "import bpy" >/dev/null
echo "$venv/bin/python"
