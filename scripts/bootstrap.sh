#!/usr/bin/env bash
# Take a fresh Debian machine (root, no GPU) to a working stirfry install. Idempotent: a second run that
# finds .venv up to date with pyproject.toml and a usable Vulkan device does nothing but check.
#
#   1. Python >= 3.12 (PATH first, then pyenv versions)    -> .venv
#   2. install -e ".[dev]" with uv, or pip where uv cannot (skipped while pyproject.toml is unchanged since the last
#      install); uv fetches the stack's wheels in parallel and compiles their bytecode on every core: about 1 min
#      on 2 cores against pip's 1.8 min
#   3. one owner for cv2: opencv-python-headless (see docs/design.md "Install decisions")
#   4. a Vulkan device SAPIEN accepts; on Debian bookworm as root: Mesa 25 lavapipe from bookworm-backports
#   5. ffmpeg shared libraries, so torchcodec (LeRobot's default video decoder) loads instead of pyav
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
STAMP=$VENV/.stirfry-install-stamp
say() { printf '[bootstrap] %s\n' "$*" >&2; }
die() { printf '[bootstrap] ERROR: %s\n' "$*" >&2; exit 1; }

find_python() {
  local c
  for c in python3.14 python3.13 python3.12 python3 python; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  local root="${PYENV_ROOT:-$HOME/.pyenv}"
  for c in $(ls -d "$root"/versions/3.1[2-9]* 2>/dev/null | sort -V); do
    if [ -x "$c/bin/python" ] && "$c/bin/python" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      echo "$c/bin/python"; return 0
    fi
  done
  return 1
}

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then sudo "$@"; else return 1; fi; }
is_bookworm() { [ -r /etc/os-release ] && . /etc/os-release && [ "${ID:-}" = debian ] && [ "${VERSION_CODENAME:-}" = bookworm ]; }
APT_UPDATED=0
apt_install() {  # apt_install [-t suite] pkg...
  [ "$APT_UPDATED" = 1 ] || { as_root apt-get update -qq || return 1; APT_UPDATED=1; }
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# 1. venv
if [ ! -x "$VENV/bin/python" ]; then
  PY=$(find_python) || die "no Python >= 3.12 found on PATH or in pyenv (~/.pyenv/versions). Install one, e.g. 'pyenv install 3.12', then rerun."
  say "creating $VENV with $PY ($("$PY" --version))"
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
fi

# 2. project install, keyed on pyproject.toml's content
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ "$(cat "$STAMP" 2>/dev/null)" != "$want" ]; then
  say "installing stirfry (editable, dev extras) and its stack: lerobot, mani-skill, sapien, torch ... (first time: several GB, minutes)"
  if "$VENV/bin/python" -m pip install -q uv && "$VENV/bin/uv" --version >/dev/null 2>&1; then
    "$VENV/bin/uv" pip install -q --python "$VENV/bin/python" --compile-bytecode -e ".[dev]" \
      || { say "uv could not install the stack; installing it with pip"; "$VENV/bin/python" -m pip install -q -e ".[dev]"; }
  else
    "$VENV/bin/python" -m pip install -q -e ".[dev]"
  fi
  # 3. sapien depends on opencv-python; both wheels write the same cv2/ folder. Keep headless only.
  if "$VENV/bin/python" -m pip show -q opencv-python >/dev/null 2>&1; then
    "$VENV/bin/python" -m pip uninstall -q -y opencv-python
    "$VENV/bin/python" -m pip install -q --force-reinstall --no-deps \
      "opencv-python-headless==$("$VENV/bin/python" -m pip show opencv-python-headless | sed -n 's/^Version: //p')"
  fi
  echo "$want" > "$STAMP"
else
  say "$VENV is up to date with pyproject.toml"
fi

# 4. Vulkan for SAPIEN (needed even for state-only physics)
# one Python process checks the Vulkan device and the video decoder (each check alone imports the stack, ~5 s)
CHECK=""
vulkan_ok() { CHECK=$("$VENV/bin/python" -m stirfry_tasks.doctor --check-install 2>/dev/null); }
if ! vulkan_ok; then
  if is_bookworm && as_root true 2>/dev/null; then
    say "no Vulkan device SAPIEN accepts; installing Mesa lavapipe from bookworm-backports (bookworm's Mesa 22.3 is rejected)"
    if [ ! -e /etc/apt/sources.list.d/bookworm-backports.sources ] && ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/; then
      as_root tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
    fi
    apt_install -t bookworm-backports mesa-vulkan-drivers libvulkan1 \
      || die "apt-get could not install mesa-vulkan-drivers from bookworm-backports; see the apt output above"
    vulkan_ok || die "Mesa from bookworm-backports is installed but SAPIEN still finds no Vulkan device; run '$VENV/bin/stirfry doctor' for details"
  else
    die "SAPIEN finds no usable Vulkan device and this is not Debian bookworm as root, so I cannot install one.
  Install a Vulkan driver with Mesa >= 25 lavapipe (CPU) or a GPU driver with Vulkan, e.g.
    Debian bookworm: add bookworm-backports, then apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1
    Ubuntu >= 24.04: apt-get install mesa-vulkan-drivers libvulkan1
  then rerun this script; '$VENV/bin/stirfry doctor' shows what SAPIEN sees."
  fi
fi

# 5. ffmpeg shared libs for torchcodec (optional: LeRobot falls back to pyav without them)
if ! grep -q '^video torchcodec' <<<"$CHECK"; then
  if command -v apt-get >/dev/null && as_root true 2>/dev/null; then
    say "installing ffmpeg shared libraries so torchcodec can decode videos"
    apt_install ffmpeg || say "WARNING: could not install ffmpeg; LeRobot will decode videos with pyav (slower)"
  else
    say "WARNING: torchcodec cannot load (no ffmpeg shared libs); LeRobot will decode videos with pyav. Install ffmpeg to fix."
  fi
fi
say "ready; Vulkan device: $(sed -n 's/^vulkan //p' <<<"$CHECK")"
