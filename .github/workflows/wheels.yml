# Builds abi3 wheels (one per platform serves CPython 3.10+) and the sdist with maturin-action,
# then installs each wheel in a fresh environment and imports it.
name: wheels

on:
  push:
    branches: [main]
    tags: ["v*"]
  pull_request:
  workflow_dispatch:

permissions:
  contents: read

jobs:
  wheels:
    name: wheel ${{ matrix.os }} ${{ matrix.target }}
    runs-on: ${{ matrix.os }}
    strategy:
      fail-fast: false
      matrix:
        include:
          - { os: ubuntu-latest, target: x86_64, manylinux: auto }
          - { os: ubuntu-latest, target: aarch64, manylinux: auto }
          - { os: macos-14, target: aarch64 }
          # macos-13 is retired; macos-15-intel is GitHub's x86_64 macOS runner.
          - { os: macos-15-intel, target: x86_64 }
          - { os: windows-latest, target: x64 }
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: PyO3/maturin-action@v1
        with:
          target: ${{ matrix.target }}
          manylinux: ${{ matrix.manylinux || 'auto' }}
          args: --release --out dist
      - uses: actions/upload-artifact@v4
        with:
          name: wheel-${{ matrix.os }}-${{ matrix.target }}
          path: dist/*.whl

  sdist:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: PyO3/maturin-action@v1
        with:
          command: sdist
          args: --out dist
      - uses: actions/upload-artifact@v4
        with:
          name: sdist
          path: dist/*.tar.gz

  smoke:
    name: smoke ${{ matrix.os }} py${{ matrix.python }}
    needs: wheels
    runs-on: ${{ matrix.os }}
    strategy:
      fail-fast: false
      matrix:
        os: [ubuntu-latest, macos-14, macos-15-intel, windows-latest]
        python: ["3.10", "3.13"]
    steps:
      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python }}
      - uses: actions/download-artifact@v4
        with:
          pattern: wheel-${{ matrix.os }}-*
          merge-multiple: true
          path: dist
      - name: install the wheel just built (never one from the index) and use it
        shell: bash
        run: |
          python -m venv smoke
          if [ -d smoke/Scripts ]; then BIN=smoke/Scripts; else BIN=smoke/bin; fi
          # The dependencies from the index first, then eal itself from dist/ only.
          "$BIN/python" -m pip install "numpy>=1.24" "tomli>=1.1; python_version < '3.11'"
          "$BIN/python" -m pip install --no-index --no-deps --find-links dist eal
          "$BIN/python" -c "import eal, pathlib; assert 'site-packages' in eal.__file__, eal.__file__"
          "$BIN/python" -c "import numpy as np, eal; l = eal.Lattice(np.ones((3, 3), bool), 8, 1); p = eal.plan(l, np.zeros(l.shape), np.zeros((3, 3), bool), 0, candidates='all'); print(eal.__version__, p)"

  sdist-smoke:
    name: the sdist builds and installs
    needs: sdist
    runs-on: ubuntu-latest
    steps:
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: dtolnay/rust-toolchain@stable
      - uses: actions/download-artifact@v4
        with:
          name: sdist
          path: dist
      - name: build the sdist offline against preinstalled build tools and import it
        shell: bash
        run: |
          python -m venv smoke
          smoke/bin/python -m pip install "maturin>=1.9.4,<2" "numpy>=1.24"
          smoke/bin/python -m pip install --no-index --no-build-isolation --no-deps dist/*.tar.gz
          cd /tmp && "$GITHUB_WORKSPACE/smoke/bin/python" -c "import numpy as np, eal; print(eal.__version__, eal.Lattice(np.ones((2, 2), bool), 8, 1).n_states)"

  tests:
    name: tests py${{ matrix.python }}
    runs-on: ubuntu-latest
    strategy:
      fail-fast: false
      matrix:
        python: ["3.10", "3.13"]  # the oldest and the newest eal supports
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python }}
      - uses: dtolnay/rust-toolchain@stable
        with:
          components: clippy, rustfmt
      - name: set up and run the tests (the README's commands)
        env:
          CI: "true"
        run: bash scripts/setup.sh && bash scripts/test.sh
