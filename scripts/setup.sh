#!/usr/bin/env bash
# Sets up rmdata on a fresh Debian 12/13 machine: a software Vulkan new enough for SAPIEN (ManiSkill3), an EGL/OSMesa
# stack for MuJoCo, a Python 3.12 virtual environment in .venv with rmdata and its pinned dependencies, then checks that
# the renderer works. Safe to run again: every step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=${RMDATA_VENV:-$ROOT/.venv}
EXTRAS=${RMDATA_EXTRAS:-dev}
say() { printf '[setup] %s\n' "$*" >&2; }
trap 'say "failed (exit $?) at line $LINENO: $BASH_COMMAND"' ERR

# --- system packages -------------------------------------------------------------------------------------------------
# Debian 12's Mesa 22.3 lavapipe lacks a feature SAPIEN needs ("Failed to find a supported physical device");
# Mesa >= 24 works. Debian 12 gets it from bookworm-backports, Debian 13 has it in its stock archive.
lavapipe_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true; }
need_mesa() {
  local v; v=$(lavapipe_version)
  [ -z "$v" ] && return 0
  dpkg --compare-versions "$v" lt 24 && return 0
  return 1
}
apt_install() {
  if [ "$(id -u)" != 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo env DEBIAN_FRONTEND=noninteractive apt-get "$@"; return; fi
    say "cannot install system packages without root: run 'sudo apt-get $*' yourself, then run this script again"
    exit 3
  fi
  DEBIAN_FRONTEND=noninteractive apt-get "$@"
}
if command -v apt-get >/dev/null 2>&1; then
  pkgs=()
  # EGL on llvmpipe (MuJoCo, MetaWorld) needs libegl-mesa0 + libgl1-mesa-dri beside libegl1; OSMesa is the fallback.
  # Debian's chromium and its driver: the viewer's end-to-end test drives them (no browser can be downloaded).
  browser=""
  case ",$EXTRAS," in *,dev,*) browser="chromium chromium-driver" ;; esac
  for p in libegl1 libgl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libosmesa6 libvulkan1 vulkan-tools $browser; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || pkgs+=("$p")
  done
  if need_mesa || [ ${#pkgs[@]} -gt 0 ]; then
    codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
    if need_mesa && [ "$codename" = bookworm ]; then
      # Reuse the Debian mirror this machine already uses, so that no new host is needed.
      # Only real entries ("URIs:" in deb822 files, "deb ..." lines), never comments, and not the security archive.
      mirror=$(grep -hE '^[[:space:]]*(URIs:|deb[[:space:]])' /etc/apt/sources.list /etc/apt/sources.list.d/*.sources \
                 /etc/apt/sources.list.d/*.list 2>/dev/null | grep -v -e security -e backports \
               | grep -oE 'https?://[^ ]+' | head -n1 || true)
      mirror=${mirror:-http://deb.debian.org/debian}
      if ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/; then
        say "adding bookworm-backports ($mirror) for Mesa >= 24 lavapipe"
        echo "deb $mirror bookworm-backports main" > /tmp/rmdata-backports.list
        if [ "$(id -u)" = 0 ]; then mv /tmp/rmdata-backports.list /etc/apt/sources.list.d/rmdata-backports.list
        else sudo mv /tmp/rmdata-backports.list /etc/apt/sources.list.d/rmdata-backports.list; fi
      fi
      apt_install update -qq
      apt_install install -y -qq -t bookworm-backports mesa-vulkan-drivers "${pkgs[@]}"
    else
      apt_install update -qq
      apt_install install -y -qq mesa-vulkan-drivers "${pkgs[@]}"
    fi
  fi
else
  say "no apt-get here: make sure a Vulkan driver (an NVIDIA driver, or Mesa >= 24 lavapipe) and libEGL are installed"
fi

# --- Python -----------------------------------------------------------------------------------------------------------
find_python() {
  for c in "${RMDATA_PYTHON:-}" python3.12; do
    [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null && { echo "$c"; return; }
  done
  if command -v pyenv >/dev/null 2>&1; then
    v=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.|$)' | tail -n1)
    [ -n "$v" ] && { echo "$(pyenv root)/versions/$v/bin/python3.12"; return; }
  fi
  return 1
}
if [ ! -x "$VENV/bin/python" ]; then
  PY=$(find_python) || { say "Python 3.12 is needed (lerobot 0.6.1 requires it): install python3.12 or set RMDATA_PYTHON"; exit 3; }
  say "creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
stamp="$VENV/.rmdata-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  say "installing rmdata[$EXTRAS] and its pinned dependencies (a few minutes the first time)"
  "$VENV/bin/pip" install -q --disable-pip-version-check -e ".[$EXTRAS]"
  touch "$stamp"
fi

# --- renderer check ---------------------------------------------------------------------------------------------------
"$VENV/bin/rmdata" doctor
