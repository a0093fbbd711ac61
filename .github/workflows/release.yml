# Wheels and sdist for PyPI: the layout `maturin generate-ci github --platform linux macos
# windows --pytest` writes (maturin 1.16), adapted:
# - one abi3 wheel per platform (pyo3 feature abi3-py310: CPython >= 3.10), so no per-version
#   or free-threaded builds; Linux x86_64 / aarch64 (manylinux2014), macOS x86_64 / arm64,
#   Windows x64;
# - each wheel is installed into a fresh venv without a Rust toolchain and checked by
#   .ci/smoke_adapters.py (both framework adapters) and the adapter tests, as .ci/run does
#   locally; the emulated aarch64 job checks elasticwarp alone (numpy only: torch under QEMU
#   would take hours);
# - publishing on a version tag, with PyPI's trusted publishing.
# Not runnable in this project's sandbox (no network); .ci/run builds and checks the Linux
# x86_64 wheel the same way.
name: release

on:
  push:
    tags:
      - "v*"
  pull_request:
    paths:
      - ".github/workflows/release.yml"
      - "Cargo.toml"
      - "pyproject.toml"
  workflow_dispatch:

permissions:
  contents: read

env:
  ADAPTER_TESTS: tests/test_ew_torchvision.py tests/test_ew_albumentations.py tests/test_ew_extras.py

jobs:
  linux:
    runs-on: ${{ matrix.platform.runner }}
    strategy:
      matrix:
        platform:
          - runner: ubuntu-22.04
            target: x86_64
          - runner: ubuntu-22.04
            target: aarch64
    steps:
      - uses: actions/checkout@v6
      - uses: actions/setup-python@v6
        with:
          python-version: "3.10"
      - name: Build wheel
        uses: PyO3/maturin-action@v1
        with:
          target: ${{ matrix.platform.target }}
          args: --release --out dist
          sccache: ${{ !startsWith(github.ref, 'refs/tags/') }}
          manylinux: "2014"
      - name: Upload wheel
        uses: actions/upload-artifact@v6
        with:
          name: wheels-linux-${{ matrix.platform.target }}
          path: dist
      - uses: astral-sh/setup-uv@v7
        if: ${{ matrix.platform.target == 'x86_64' }}
      - name: Adapter tests from the wheel
        if: ${{ matrix.platform.target == 'x86_64' }}
        shell: bash
        run: |
          set -e
          uv venv .venv-wheel
          source .venv-wheel/bin/activate
          wheel=$(ls dist/*.whl)
          uv pip install "elasticwarp[torchvision,albumentations] @ file://$PWD/$wheel" pytest \
            --extra-index-url https://download.pytorch.org/whl/cpu
          python .ci/smoke_adapters.py
          python -m pytest -q -p no:cacheprovider $ADAPTER_TESTS
      - name: elasticwarp from the wheel (emulated aarch64)
        if: ${{ matrix.platform.target == 'aarch64' }}
        uses: uraimo/run-on-arch-action@v3
        with:
          arch: aarch64
          distro: ubuntu22.04
          githubToken: ${{ github.token }}
          install: |
            apt-get update
            apt-get install -y --no-install-recommends python3 python3-venv python3-pip
          run: |
            set -e
            python3 -m venv .venv-wheel
            . .venv-wheel/bin/activate
            pip install dist/*.whl
            cd /tmp && python -c "import numpy as np, elasticwarp as ew; print(ew.warp(np.zeros((64, 64, 3), np.uint8), seed=1).image.shape)"

  windows:
    runs-on: windows-latest
    steps:
      - uses: actions/checkout@v6
      - uses: actions/setup-python@v6
        with:
          python-version: "3.10"
          architecture: x64
      - name: Build wheel
        uses: PyO3/maturin-action@v1
        with:
          target: x64
          args: --release --out dist
          sccache: ${{ !startsWith(github.ref, 'refs/tags/') }}
      - name: Upload wheel
        uses: actions/upload-artifact@v6
        with:
          name: wheels-windows-x64
          path: dist
      - uses: astral-sh/setup-uv@v7
      - name: Adapter tests from the wheel
        shell: bash
        run: |
          set -e
          uv venv .venv-wheel
          source .venv-wheel/Scripts/activate
          wheel=$(ls dist/*.whl)
          uv pip install "elasticwarp[torchvision,albumentations] @ file:///$(cygpath -m "$PWD/$wheel")" pytest \
            --extra-index-url https://download.pytorch.org/whl/cpu
          python .ci/smoke_adapters.py
          python -m pytest -q -p no:cacheprovider $ADAPTER_TESTS

  macos:
    runs-on: ${{ matrix.platform.runner }}
    strategy:
      matrix:
        platform:
          - runner: macos-15-intel
            target: x86_64
          - runner: macos-latest
            target: aarch64
    steps:
      - uses: actions/checkout@v6
      - uses: actions/setup-python@v6
        with:
          python-version: "3.10"
      - name: Build wheel
        uses: PyO3/maturin-action@v1
        with:
          target: ${{ matrix.platform.target }}
          args: --release --out dist
          sccache: ${{ !startsWith(github.ref, 'refs/tags/') }}
      - name: Upload wheel
        uses: actions/upload-artifact@v6
        with:
          name: wheels-macos-${{ matrix.platform.target }}
          path: dist
      - uses: astral-sh/setup-uv@v7
      - name: Adapter tests from the wheel
        run: |
          set -e
          uv venv .venv-wheel
          source .venv-wheel/bin/activate
          wheel=$(ls dist/*.whl)
          uv pip install "elasticwarp[torchvision,albumentations] @ file://$PWD/$wheel" pytest
          python .ci/smoke_adapters.py
          python -m pytest -q -p no:cacheprovider $ADAPTER_TESTS

  sdist:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v6
      - name: Build sdist
        uses: PyO3/maturin-action@v1
        with:
          command: sdist
          args: --out dist
      - name: Upload sdist
        uses: actions/upload-artifact@v6
        with:
          name: wheels-sdist
          path: dist

  release:
    name: Release
    runs-on: ubuntu-latest
    if: ${{ startsWith(github.ref, 'refs/tags/') }}
    needs: [linux, windows, macos, sdist]
    environment: pypi
    permissions:
      # trusted publishing to PyPI and the artifact attestation
      id-token: write
      contents: write
      attestations: write
    steps:
      - uses: actions/download-artifact@v7
      - name: Generate artifact attestation
        uses: actions/attest@v4
        with:
          subject-path: "wheels-*/*"
      - uses: astral-sh/setup-uv@v7
      - name: Publish to PyPI
        run: uv publish --trusted-publishing always 'wheels-*/*'
