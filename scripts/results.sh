#!/usr/bin/env bash
# Every published figure, measured anew: each `record NAME FILE ARGS...`
# line runs `eomap ARGS...` (OUT standing for the output folder) and keeps
# FILE as results/NAME.json with that command and the SHA-256 of the shipped
# weights (`eomap report --record`). Then `eomap report --write` renders the
# tables of README.md, weights/MODEL.md and docs/*.md from results/, and the
# tests fail when a table or a result no longer matches (host-tools/tests/results.rs).
# The picture docs/frontier.svg is drawn from results/simulated-frontier.json the same way.
#
# Usage: bash scripts/results.sh [OUT] [PART...]
#   OUT   working folder (default ./eomap-results/: data sets, frontiers, pictures)
#   PART  simulated, real, firmware (default: all three). `real` reads the shared
#         recorded traffic (../shared/data/real/ or $EOMAP_SHARED_DATA/real/),
#         `firmware` needs qemu-system-arm (and arm-none-eabi-gcc for the C firmware).
# On this 2-core machine: simulated about 4 min, real about 3 min, firmware about 5 min.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-eomap-results}"
shift || true
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(simulated real firmware)
cargo build --quiet --release -p eomap-tools
eomap=target/release/eomap
mkdir -p "$out"

# record NAME FILE ARGS...: runs `eomap ARGS...` with OUT read as "$out", then
# keeps FILE as results/NAME.json beside the command as written here.
record() {
    local name=$1 file=${2//OUT/$out}
    shift 2
    local args=("${@//OUT/$out}")
    echo "== $name: eomap $*"
    # `check` exits 1 outside its tolerances, its JSON written: the table says "fail".
    local status=0
    "$eomap" "${args[@]}" || status=$?
    if [ "$status" -ne 0 ] && ! { [ "$status" -eq 1 ] && [ "${args[0]}" = check ]; }; then
        return "$status"
    fi
    "$eomap" report --record "$name" --from "$file" --command "eomap $*"
}

wants() { [[ " ${parts[*]} " == *" $1 "* ]]; }

if wants simulated; then
    # Operating points are chosen on tune60 (seed 2) and read on report (seed 7):
    # neither set trained the model (its scenes are seeds 1 and 11, weights/MODEL.md).
    "$eomap" simulate --scenes 60 --seed 2 --out "$out/tune60"
    "$eomap" simulate --scenes 40 --seed 7 --out "$out/report"
    record simulated-frontier OUT/simulated-frontier/frontier.json frontier --floor --oracle --calib OUT/tune60 --data OUT/report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out OUT/simulated-frontier
    record agreement-simulated OUT/agreement-simulated.json check --data OUT/report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --json OUT/agreement-simulated.json
fi

if wants real; then
    . scripts/lib/real.sh
    for source in womd nuscenes av2 commonroad; do
        for role in calibration report; do
            "$eomap" import --input "$real" --splits data/real-splits.toml --role "$role" --source "$source" \
                --out "$out/$source-$role" | sed 's/^/   /'
        done
    done
    record real-womd OUT/womd-frontier/frontier.json frontier --floor --oracle --calib OUT/womd-calibration --data OUT/womd-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out OUT/womd-frontier
    record real-nuscenes OUT/nuscenes-frontier/frontier.json frontier --floor --oracle --calib OUT/nuscenes-calibration --data OUT/nuscenes-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out OUT/nuscenes-frontier
    record real-av2 OUT/av2-frontier/frontier.json frontier --floor --oracle --calib OUT/av2-calibration --data OUT/av2-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out OUT/av2-frontier
    record real-commonroad OUT/commonroad-frontier/frontier.json frontier --floor --oracle --calib OUT/commonroad-calibration --data OUT/commonroad-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out OUT/commonroad-frontier
    record agreement-womd OUT/agreement-womd.json check --data OUT/womd-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --json OUT/agreement-womd.json
    record agreement-nuscenes OUT/agreement-nuscenes.json check --data OUT/nuscenes-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --json OUT/agreement-nuscenes.json
    record agreement-av2 OUT/agreement-av2.json check --data OUT/av2-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --json OUT/agreement-av2.json
    record agreement-commonroad OUT/agreement-commonroad.json check --data OUT/commonroad-report --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --json OUT/agreement-commonroad.json
fi

if wants firmware; then
    record firmware OUT/firmware.json firmware --scenes 8 --json OUT/firmware.json
fi

"$eomap" report --write
