#!/usr/bin/env bash
# Sets up a fresh machine: system packages (Mesa EGL for MuJoCo's offscreen renderer, a TTF
# font for ultralytics), the Rust toolchain check, a virtualenv outside the clone, and eal
# with what the main job and the tests need. Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${EAL_VENV:-$HOME/.cache/eal/venv}"

need_apt=()
for pkg in libegl1 libgl1 libegl-mesa0 libgles2 libosmesa6 fonts-dejavu-core; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
# Debian's and Ubuntu's python3 comes without venv's pip bootstrap (ensurepip): python3-venv.
if [ ! -x "$VENV/bin/python" ] && ! python3 -c "import ensurepip" >/dev/null 2>&1; then
  need_apt+=(python3-venv)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: installing ${need_apt[*]}"
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install Rust (https://rustup.rs) first" >&2
  exit 1
fi
rustup component list --installed 2>/dev/null | grep -q clippy || rustup component add clippy rustfmt 2>/dev/null || true

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating the virtualenv $VENV"
  mkdir -p "$(dirname "$VENV")"
  python3 -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
fi
# What eal's extras declare in pyproject.toml (the one list: everything `eal run`, `sweep`,
# `report`, the Gymnasium environment, the OWLv2 oracle, Ray and the test tools need),
# pinned by constraints.txt to the versions CI passed with; pip skips what is installed.
"$VENV/bin/python" -c "import tomllib" 2>/dev/null || "$VENV/bin/python" -m pip install -q "tomli>=1.1"
listed="$("$VENV/bin/python" scripts/requirements.py all dev)"
mapfile -t requirements <<< "$listed"
"$VENV/bin/python" -m pip install -q --upgrade-strategy only-if-needed -c constraints.txt \
  "${requirements[@]}"
# The extension, built in release mode and installed editable into the virtualenv.
(. "$VENV/bin/activate" && maturin develop --release -q --manifest-path crates/eal_py/Cargo.toml)
echo "setup: done ($VENV)"
