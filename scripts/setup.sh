#!/usr/bin/env bash
# Set up flowvla-bench on a fresh Debian/Ubuntu machine, then run the main job on a small
# default: the scripted experts on LiberoSpatial from 5 fixed initial states per task.
#   bash scripts/setup.sh            # set up + run
#   bash scripts/setup.sh --no-run   # set up only
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless OpenGL for MuJoCo: EGL (preferred) and OSMesa (fallback).
missing=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing system packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${missing[@]}"
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
[ -d .venv ] || "$PY" -m venv .venv
.venv/bin/pip install -q --upgrade pip
# torch first, pinned: a CPU build of 2.13.0 is on disk here; unpinned, pip fetches CUDA.
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[test]"

if [ "${1:-}" != "--no-run" ]; then
  .venv/bin/flowvla-bench expert --suite libero_spatial --trials 5
fi
