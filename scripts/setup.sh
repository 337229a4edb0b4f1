#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian 12 machine: system packages (the Mesa Vulkan
# driver from bookworm-backports, which SAPIEN needs even for CPU-only work), a virtual
# environment in .venv, PyTorch (CPU build pinned on machines without an NVIDIA GPU),
# and this project in editable mode. A second run is instant: it compares a stamp.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="${SIMSUCTION_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
CPU_TORCH="torch==2.13.0"   # the CPU build these machines carry; GPU users get CUDA from the range in pyproject

APT_PKGS=(libvulkan1 libegl1 libgl1 libglib2.0-0 libusb-1.0-0 libgomp1 libx11-6 libxext6 libsm6 ffmpeg)
stamp_src=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
STAMP="$VENV/.setup-$stamp_src"
if [ -f "$STAMP" ]; then exit 0; fi

need_system() {
  # Vulkan ICD for llvmpipe must come from backports (Mesa >= 25); Debian 12's 22.3 lacks
  # descriptorBindingPartiallyBound and SAPIEN then finds no device.
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  case "$v" in 2[5-9].*|[3-9][0-9].*) ;; *) return 0 ;; esac
  for p in "${APT_PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || return 0
  done
  return 1
}

if need_system; then
  if [ "$(id -u)" != 0 ]; then
    cat >&2 <<MSG
sim-suction set-up: system packages are missing and this is not root.
Ask an administrator to run (Debian 12):
  echo 'Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg' > /etc/apt/sources.list.d/backports.sources
  apt-get update
  apt-get install -y ${APT_PKGS[*]} python3-venv
  apt-get install -y -t bookworm-backports mesa-vulkan-drivers
then run this script again.
MSG
    exit 1
  fi
  echo "sim-suction set-up: installing system packages (Mesa Vulkan from bookworm-backports)" >&2
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    cat > /etc/apt/sources.list.d/backports.sources <<SRC
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${APT_PKGS[@]}"
  apt-get install -y -q --no-install-recommends -t bookworm-backports mesa-vulkan-drivers
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "sim-suction set-up: creating $VENV" >&2
  "$PY" -m venv "$VENV"
fi
VPY="$VENV/bin/python"
"$VPY" -m pip install -q --upgrade pip
if ! "$VPY" -c "import torch" 2>/dev/null; then
  if command -v nvidia-smi >/dev/null 2>&1; then
    "$VPY" -m pip install -q "torch>=2.3"
  else
    "$VPY" -m pip install -q "$CPU_TORCH"
  fi
fi
echo "sim-suction set-up: installing the project (editable) and its dependencies" >&2
"$VPY" -m pip install -q -e ".[dev,ray]"
rm -f "$VENV"/.setup-*
touch "$STAMP"
echo "sim-suction set-up: done ($VENV)" >&2
