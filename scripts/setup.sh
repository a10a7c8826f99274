#!/usr/bin/env bash
# Set up everything triplet-at needs on a fresh machine: the system libraries Qt and
# VTK load (OpenGL/EGL, fontconfig, xkbcommon, dbus), a virtual environment in .venv
# and the project with its test dependencies in it. Safe to run again: it does only
# what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

need_libs=(libEGL.so.1 libGL.so.1 libxkbcommon.so.0 libfontconfig.so.1 libdbus-1.so.3 libglib-2.0.so.0)
missing=()
for lib in "${need_libs[@]}"; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || missing+=("$lib")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: system libraries missing: ${missing[*]}" >&2
  pkgs="libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libxkbcommon0 libfontconfig1 libdbus-1-3 libglib2.0-0"
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq $pkgs >/dev/null
  elif command -v apt-get >/dev/null 2>&1 && command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq && sudo apt-get install -y -qq $pkgs >/dev/null
  else
    echo "setup: install them with your package manager (Debian: $pkgs)" >&2
    exit 1
  fi
fi

# strace: the test that Qt opens no file named in an id (tests/app/test_qt_file_access.py) traces the GUI
# with it, and skips without it; not needed to run the program.
if ! command -v strace >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    { apt-get update -qq && apt-get install -y -qq strace >/dev/null; } || echo "setup: strace not installed (a test will skip)" >&2
  elif command -v sudo >/dev/null 2>&1; then
    { sudo apt-get update -qq && sudo apt-get install -y -qq strace >/dev/null; } || echo "setup: strace not installed (a test will skip)" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.triplet-at-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  .venv/bin/python -m pip install -q -e '.[test]'
  touch "$stamp"
fi
