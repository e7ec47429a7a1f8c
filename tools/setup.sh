#!/usr/bin/env bash
# Installs everything synchmr needs on a fresh Debian 12 machine; safe to run again (each step
# checks what is already there). Used by the README, the Makefile and .ci/run.
#
#   system packages (apt): compilers, clang (bindgen), ffmpeg dev libraries, Xvfb + lavapipe, zenity
#   ONNX Runtime 1.31.1: libonnxruntime.so.1.31.1 out of the PyPI wheel into $SYNCHMR_CACHE/onnxruntime
#   checkers for the tests: evo + usd-core (+ numpy) in a venv, npm gltf-validator, and Blender's
#   Python module (bpy 4.5.17, 0.9 GB installed) in a venv of its own (it pins numpy 1.26)
#
# `--run` installs only what running synchmr needs (system packages, ONNX Runtime; `make demo`),
# not the tests' checkers. SYNCHMR_CACHE defaults to ~/.cache/synchmr; the program looks there for
# the runtime by itself.
set -euo pipefail

RUN_ONLY=0
case "${1:-}" in
  "") ;;
  --run) RUN_ONLY=1 ;;
  *) echo "usage: tools/setup.sh [--run]" >&2; exit 2 ;;
esac

CACHE="${SYNCHMR_CACHE:-$HOME/.cache/synchmr}"
ORT_VERSION=1.31.1
mkdir -p "$CACHE"

log() { printf '\033[1msetup:\033[0m %s\n' "$*"; }

# --- system packages ---------------------------------------------------------------------------
APT_PACKAGES=(
  build-essential pkg-config clang libclang-dev
  ffmpeg libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libavfilter-dev libavdevice-dev
  xvfb xauth mesa-vulkan-drivers libvulkan1 libxkbcommon-x11-0 libegl1 zenity
  unzip curl ca-certificates
)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  log "apt: installing ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  log "apt: all ${#APT_PACKAGES[@]} packages present"
fi

# --- a venv: its pip fetches the ONNX Runtime wheel below; the checkers live in it --------------
VENV="$CACHE/venv"
if [ ! -x "$VENV/bin/python" ]; then
  log "python: creating $VENV"
  python3 -m venv "$VENV"
fi

if [ "$RUN_ONLY" = 0 ]; then
  # --- Python checkers (evo, usd-core) ------------------------------------------------------------
  PY_PACKAGES=(numpy==2.2.6 evo==1.38.1 usd-core==25.11)
  if ! "$VENV/bin/python" -c 'import evo, pxr, numpy' 2>/dev/null; then
    log "python: installing ${PY_PACKAGES[*]}"
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "${PY_PACKAGES[@]}"
  else
    log "python: evo, usd-core, numpy present"
  fi

  # --- Blender as a Python module, for the DCC checks (tools/check_dcc.py, `make check-dcc`) -------
  # Its own venv: bpy 4.5 needs numpy 1.x, the checkers above numpy 2. bpy 4.5 is built for 3.11.
  BPY_VENV="$CACHE/bpy-venv"
  BPY_VERSION=4.5.17
  if [ ! -x "$BPY_VENV/bin/python" ]; then
    PY311=$(command -v python3.11 || command -v python3)
    if ! "$PY311" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      echo "setup: bpy==$BPY_VERSION needs Python 3.11 (found $("$PY311" --version)); install python3.11" >&2
      exit 1
    fi
    log "python: creating $BPY_VENV"
    "$PY311" -m venv "$BPY_VENV"
  fi
  if ! "$BPY_VENV/bin/python" -c "import bpy, sys; sys.exit(bpy.app.version_string.split()[0] != '$BPY_VERSION')" 2>/dev/null; then
    log "python: installing bpy==$BPY_VERSION (Blender $BPY_VERSION as a module, a 373 MB wheel)"
    "$BPY_VENV/bin/python" -m pip install -q --disable-pip-version-check "bpy==$BPY_VERSION"
  else
    log "python: bpy $BPY_VERSION present"
  fi

  # The depth networks' stand-ins (tools/build_depth_standin.py, `make bench-depth-speed`) need the
  # onnx and onnxruntime Python packages (about 100 MB installed): only when asked.
  if [ "${SYNCHMR_STANDIN:-0}" = 1 ]; then
    if ! "$VENV/bin/python" -c 'import onnx, onnxruntime' 2>/dev/null; then
      log "python: installing onnx==1.23.2 onnxruntime==$ORT_VERSION (depth stand-ins)"
      "$VENV/bin/python" -m pip install -q --disable-pip-version-check onnx==1.23.2 "onnxruntime==$ORT_VERSION"
    else
      log "python: onnx and onnxruntime present"
    fi
  fi

  # The SLAM peer (tools/open3d_peer.py, `make peers`) needs Open3D (312 MB): only when asked.
  if [ "${SYNCHMR_PEERS:-0}" = 1 ]; then
    if ! "$VENV/bin/python" -c 'import open3d' 2>/dev/null; then
      log "python: installing open3d-cpu==0.20.0 (SLAM peer)"
      "$VENV/bin/python" -m pip install -q --disable-pip-version-check open3d-cpu==0.20.0
    else
      log "python: open3d present"
    fi
  fi
fi

# --- ONNX Runtime shared library from the PyPI wheel -------------------------------------------
ORT_DIR="$CACHE/onnxruntime"
if [ ! -f "$ORT_DIR/libonnxruntime.so.$ORT_VERSION" ]; then
  log "onnxruntime: fetching the onnxruntime==$ORT_VERSION wheel"
  tmp=$(mktemp -d)
  "$VENV/bin/python" -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
    -d "$tmp" "onnxruntime==$ORT_VERSION"
  mkdir -p "$ORT_DIR"
  unzip -q -o -j "$tmp"/onnxruntime-*.whl "onnxruntime/capi/libonnxruntime.so.$ORT_VERSION" -d "$tmp/lib"
  mv "$tmp/lib/libonnxruntime.so.$ORT_VERSION" "$ORT_DIR/"
  rm -rf "$tmp"
else
  log "onnxruntime: $ORT_DIR/libonnxruntime.so.$ORT_VERSION present"
fi

if [ "$RUN_ONLY" = 0 ]; then
  # --- Khronos glTF-Validator (npm library) -------------------------------------------------------
  NODE_DIR="$CACHE/node"
  if [ ! -d "$NODE_DIR/node_modules/gltf-validator" ]; then
    log "npm: installing gltf-validator into $NODE_DIR"
    mkdir -p "$NODE_DIR"
    npm install --silent --no-audit --no-fund --prefix "$NODE_DIR" gltf-validator@2.0.0-dev.3.10 >/dev/null
  else
    log "npm: gltf-validator present"
  fi
fi

log "done (cache: $CACHE)"
