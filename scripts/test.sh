#!/usr/bin/env bash
# The test command of the README, and what .ci/run calls.
# Sets up what it needs on a fresh machine, says what it skipped and why.
set -euo pipefail
cd "$(dirname "$0")/.."

TARGET=thumbv7em-none-eabihf
if ! rustup target list --installed 2>/dev/null | grep -qx "$TARGET"; then
    echo "== installing the $TARGET target"
    rustup target add "$TARGET"
fi
if ! command -v qemu-system-arm >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "== installing qemu-system-arm"
        (apt-get install -y qemu-system-arm || { apt-get update && apt-get install -y qemu-system-arm; }) >/dev/null
    else
        echo "== SKIP installing qemu-system-arm: not root or no apt-get; firmware tests will skip"
    fi
fi

if ! command -v arm-none-eabi-gcc >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "== installing gcc-arm-none-eabi (the C firmware)"
        (apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi || { apt-get update && apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi; }) >/dev/null
    else
        echo "== SKIP installing gcc-arm-none-eabi: not root or no apt-get; the C firmware will skip"
    fi
fi

if ! python3 -c "import onnxruntime, numpy" >/dev/null 2>&1; then
    if command -v python3 >/dev/null 2>&1 && python3 -m pip --version >/dev/null 2>&1; then
        echo "== installing onnxruntime and numpy (the ONNX export's test)"
        python3 -m pip install --quiet onnxruntime numpy
    else
        echo "== SKIP installing onnxruntime: no python3 with pip; the ONNX test will skip"
    fi
fi

# A clean build of every test binary takes several GB; a full disk shows up
# as a linker "Bus error", which says nothing about the cause. Say it first.
free_kib=$(df -Pk . | awk 'NR == 2 { print $4 }')
if [ -n "$free_kib" ] && [ "$free_kib" -lt $((6 * 1024 * 1024)) ]; then
    echo "== WARNING only $((free_kib / 1024)) MiB free here; a clean build needs about 6 GiB (a linker 'Bus error' below means the disk ran out)"
fi

echo "== format and lints"
cargo fmt --all --check
cargo clippy --workspace --all-targets --quiet -- -D warnings

echo "== the kernel for the Cortex-M7 (no_std, no alloc), plain and with defmt"
cargo build --quiet --release --target "$TARGET" -p eomap
cargo build --quiet --release --target "$TARGET" -p eomap --features defmt
echo "== the blob verifier for the Cortex-M7 (no_std, no alloc)"
cargo build --quiet --release --target "$TARGET" -p eomap-verify

echo "== tests (release: the numerics are heavy)"
cargo test --release --workspace --no-fail-fast

echo "== with overflow checks on: every blob that parses computes exactly, the ops against their references"
cargo test --quiet --profile checked -p eomap --test model --test ops

echo "== fuzz smoke: every target, overflow checks on (scripts/fuzz.sh N runs the long campaigns)"
bash scripts/fuzz.sh 3000
