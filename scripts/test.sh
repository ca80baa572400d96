#!/usr/bin/env bash
# Every test and lint: Rust (fmt, clippy, cargo test) and Python (ruff, stubtest, pytest).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${EAL_VENV:-$HOME/.cache/eal/venv}"
. "$VENV/bin/activate"
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -q -- -D warnings
cargo test -q
(. "$VENV/bin/activate" && maturin develop --release -q --manifest-path crates/eal_py/Cargo.toml)
ruff check python tests benches
# The stubs of the native module agree with what it exports (names, signatures, finality).
python -m mypy.stubtest eal._eal
# pytest's exit code 5 (no tests collected) is a failure too: set -e sees it.
MUJOCO_GL="${MUJOCO_GL:-egl}" python -m pytest -q tests
