#!/usr/bin/env bash
# Install everything the project and its tests need on a fresh Debian machine (run as root).
# System packages: C compilers (+ clang sanitizer runtimes), valgrind, the ARM cross toolchain and QEMU (PIL), user-mode-linux,
# kmod and can-utils (vcan scenarios), cppcheck (MISRA C:2012 addon) and clang-tidy (static analysis tests). Python packages: the project with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."
APT_PKGS="gcc g++ clang libclang-rt-dev make cmake valgrind gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm user-mode-linux kmod can-utils iproute2 cppcheck clang-tidy"
missing=""
for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi
python3 -m pip install -q --disable-pip-version-check -e ".[test]"
