#!/usr/bin/env bash
# Mutation fuzzing of eomap's readers: scripts/fuzz.sh N [TARGET...]
# Runs N executions of each target (default: all of blob, wire, tfrecord,
# shard) with overflow checks on (the `checked` profile: an intermediate
# that leaves its integer type panics, and a panic is a crash), and prints
# executions per second and the count of every outcome. Crashing inputs
# are saved under fuzz/crashes/TARGET/; the exit status is 1 if any.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:?usage: scripts/fuzz.sh N [TARGET...]}"
shift
cargo build --quiet --profile checked -p eomap-fuzz
exec target/checked/eomap-fuzz --runs "$runs" --seed "${EOMAP_FUZZ_SEED:-1}" "$@"
