#!/usr/bin/env bash
# The host's one-map speed in one command: the int8 kernel and candle's float
# model (criterion, `cargo bench -p eomap-tools --bench int8_vs_float`) and
# onnxruntime on the exported float graph (`eomap export-onnx`,
# scripts/host_speed.py), one thread each, run back to back so the ratios are
# read on one machine in one state. Needs python3 with onnxruntime and numpy
# (`python3 -m pip install onnxruntime numpy`).
#
# Usage: bash scripts/host_speed.sh [OUT]   (OUT: working folder, default ./eomap-speed/)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-eomap-speed}"
mkdir -p "$out"
if ! python3 -c "import onnxruntime, numpy" 2>/dev/null; then
    echo "python3 has no onnxruntime or numpy: python3 -m pip install onnxruntime numpy" >&2
    exit 2
fi
cargo build --quiet --release -p eomap-tools
target/release/eomap export-onnx --weights weights/eomap-f32.safetensors --out "$out/eomap.onnx"
cargo bench --quiet -p eomap-tools --bench int8_vs_float -- --noplot
python3 scripts/host_speed.py "$out/eomap.onnx" target/criterion
