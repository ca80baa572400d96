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
# torch, ultralytics, MuJoCo, scikit-learn, transformers (the OWLv2 oracle) and the test
# tools; pip skips what is installed.
"$VENV/bin/python" -m pip install -q --upgrade-strategy only-if-needed \
  "maturin>=1.9.4,<2" "numpy>=1.24" "scipy>=1.11" "scikit-learn>=1.3" "networkx>=3.2" \
  "opencv-python-headless>=4.8" "mujoco>=3.1" "matplotlib>=3.7" "torch>=2.1" \
  "torchvision>=0.16" "ultralytics>=8.3" "ray>=2.9" "transformers>=4.40" "tqdm>=4.60" "gymnasium>=1.0" "pytest>=8" "hypothesis>=6.100" "ruff>=0.5" "mypy>=1.18"
# The extension, built in release mode and installed editable into the virtualenv.
(. "$VENV/bin/activate" && maturin develop --release -q --manifest-path crates/eal_py/Cargo.toml)
echo "setup: done ($VENV)"
