#!/usr/bin/env bash
# The real-data benchmark, rebuilt from the shared recorded traffic
# (../shared/data/real/ or $EOMAP_SHARED_DATA/real/) and the committed splits
# (data/real-splits.toml): per source, the calibration and report splits
# imported, then `eomap frontier --floor --oracle` of the shipped models,
# operating points chosen on the source's calibration split and read on its
# report split, with each method's best case on the report split.
# Output under OUT (default ./eomap-real-benchmark/): SOURCE-calibration/,
# SOURCE-report/ (shards), SOURCE-frontier/ (frontier.json, the picture) and
# the tables on stdout.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-eomap-real-benchmark}"
. scripts/lib/real.sh
mkdir -p "$out"
for source in womd nuscenes av2 commonroad; do
    echo "== $source"
    for role in calibration report; do
        "$eomap" import --input "$real" --splits data/real-splits.toml --role "$role" --source "$source" \
            --out "$out/$source-$role" | sed 's/^/   /'
    done
    "$eomap" frontier --floor --oracle --calib "$out/$source-calibration" --data "$out/$source-report" \
        --float weights/eomap-f32.safetensors --int8 weights/eomap-int8.bin --out "$out/$source-frontier"
done
echo "== the README's table (scripts/real_table.py)"
python3 scripts/real_table.py "$out"
