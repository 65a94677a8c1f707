#!/usr/bin/env bash
# The host's one-map speed in one command: the int8 kernel and candle's float
# model (`host-tools/examples/one_map.rs`) against onnxruntime on the exported
# float graph (`eomap export-onnx`), one thread each, in alternating rounds so
# that each ratio is read on one machine state (scripts/host_speed.py). Needs
# python3 with onnxruntime and numpy (`python3 -m pip install onnxruntime numpy`).
# For criterion's own statistics on the two Rust sides:
# `cargo bench -p eomap-tools --bench int8_vs_float`.
#
# Usage: bash scripts/host_speed.sh [OUT] [ROUNDS]   (OUT: working folder, default ./eomap-speed/; ROUNDS: default 5)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-eomap-speed}"
mkdir -p "$out"
if ! python3 -c "import onnxruntime, numpy" 2>/dev/null; then
    echo "python3 has no onnxruntime or numpy: python3 -m pip install onnxruntime numpy" >&2
    exit 2
fi
rounds="${2:-5}"
cargo build --quiet --release -p eomap-tools --bin eomap --example one_map
target/release/eomap export-onnx --weights weights/eomap-f32.safetensors --out "$out/eomap.onnx"
python3 scripts/host_speed.py "$out/eomap.onnx" target/release/examples/one_map --rounds "$rounds"
