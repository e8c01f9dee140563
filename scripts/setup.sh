#!/usr/bin/env bash
# Sets up what is missing for dcur-ros, and nothing more on a second run:
#   1. a virtual environment in .venv (Python 3.11)
#   2. the pinned wheels (ROS 2 Jazzy from PyPI, torch CPU, gymnasium, rosbags, onnxruntime, imageio, ...)
#   3. the interface package msg_defs/dcur_interfaces, built into the venv prefix.
# Steps 2 and 3 are cached by a hash of their inputs, so a re-run skips them.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${DCUR_VENV:-$ROOT/.venv}"
PYTHON_BIN="${PYTHON:-python3.11}"
command -v "$PYTHON_BIN" >/dev/null 2>&1 || PYTHON_BIN=python3
log() { printf '[setup] %s\n' "$*"; }

hash_of() { cat "$@" | sha256sum | cut -c1-16; }

if [[ ! -x "$VENV/bin/python" ]]; then
  log "creating virtual environment in $VENV"
  "$PYTHON_BIN" -m venv "$VENV"
fi
PY="$VENV/bin/python"

deps_hash="$(hash_of "$ROOT/pyproject.toml")"
deps_stamp="$VENV/.dcur-deps-$deps_hash"
if [[ ! -f "$deps_stamp" ]]; then
  log "installing wheels (ROS 2 Jazzy, torch CPU, gymnasium, rosbags, mcap, onnxruntime, imageio)"
  "$PY" -m pip install --quiet --disable-pip-version-check --upgrade pip
  "$PY" -m pip install --quiet --disable-pip-version-check -e "$ROOT[interfaces,dev,ray,deploy,video]"
  rm -f "$VENV"/.dcur-deps-*
  touch "$deps_stamp"
else
  log "wheels up to date"
fi

iface_dir="$ROOT/msg_defs/dcur_interfaces"
iface_hash="$(cd "$iface_dir" && hash_of $(find . -type f | sort))"
iface_stamp="$VENV/.dcur-interfaces-$iface_hash"
if [[ ! -f "$iface_stamp" ]]; then
  log "building interfaces msg_defs/dcur_interfaces into the venv"
  # The wheels' exported cmake files name their build machine's Python paths.
  py_include="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
  np_include="$("$PY" -c 'import numpy; print(numpy.get_include())')"
  site_pkgs="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  { grep -rl --include='*.cmake' '/opt/python/cp311-cp311' "$VENV/share" 2>/dev/null || true; } | while read -r f; do
    sed -i \
      -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$np_include#g" \
      -e "s#/opt/python/cp311-cp311/include/python3.11#$py_include#g" \
      -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages#$site_pkgs#g" "$f"
  done
  build="$ROOT/build/msg_defs"
  rm -rf "$build"
  mkdir -p "$build"
  (
    cd "$build"
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
    export LD_LIBRARY_PATH="$VENV/lib:${LD_LIBRARY_PATH:-}"
    cmake "$iface_dir" -DCMAKE_INSTALL_PREFIX="$VENV" -DPython3_EXECUTABLE="$PY" \
      -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >"$build/cmake.log" 2>&1 \
      || { tail -30 "$build/cmake.log"; log "interface configure failed; see $build/cmake.log"; exit 1; }
    make -j2 install >"$build/make.log" 2>&1 \
      || { tail -30 "$build/make.log"; log "interface build failed; see $build/make.log"; exit 1; }
  )
  # Installed into the venv prefix; the generated Python package lands in site-packages.
  if ! "$PY" -c 'from dcur_interfaces.msg import Transition; from dcur_interfaces.srv import StepEnv' 2>/dev/null; then
    gen_dir="$(find "$VENV" -path '*site-packages/dcur_interfaces' -type d | head -1)"
    log "dcur_interfaces did not import (found: ${gen_dir:-nothing})"; exit 1
  fi
  rm -f "$VENV"/.dcur-interfaces-*
  touch "$iface_stamp"
else
  log "interfaces up to date (hash $iface_hash)"
fi
log "ready: $VENV"
