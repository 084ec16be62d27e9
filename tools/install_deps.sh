#!/usr/bin/env bash
# Installs everything vdt's build, tests, examples and benchmarks need, from Debian 12's
# registry, quietly and idempotently. Runs apt-get directly as root, through sudo otherwise.
set -euo pipefail

packages=(
  cmake ninja-build g++ libeigen3-dev        # build and the only library dependency
  doctest-dev catch2                         # tests (doctest) and benchmarks (Catch2 v2)
  python3-numpy python3-scipy python3-statsmodels python3-torch  # reference generators
  libtorch-dev libopenblas0-pthread          # the LibTorch peer; OpenBLAS instead of reference BLAS
  clang-14 libclang-rt-14-dev                # libFuzzer targets and clang checks
  nlohmann-json3-dev                         # test-only: the JSON oracle for the vlm parser
  python3-skimage python3-opencv python3-shapely  # test-only: the planning metrics' rasterisers, polygon oracle
  gcc-arm-none-eabi libstdc++-arm-none-eabi-newlib  # the Cortex-M7 firmware image (firmware-m7 preset)
  g++-aarch64-linux-gnu qemu-user-static     # the aarch64 cross build, run by qemu (aarch64 preset)
)

if [ "$(id -u)" -eq 0 ]; then sudo=(); else sudo=(sudo); fi

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install_deps: all ${#packages[@]} packages already installed"
  exit 0
fi
echo "install_deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${sudo[@]}" apt-get update -qq
"${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install_deps: done"
