#!/usr/bin/env bash
# Imports every source of the shared recorded traffic (../shared/data/real/,
# or $EOMAP_SHARED_DATA/real/) with `eomap import`, one data set per source
# under OUT (default ./eomap-real/), and prints per source the command's own
# summary (scenarios, scenes, samples, share with unseen vehicles, how much
# of the vehicles the drawn drivable area holds) with wall time and peak
# memory from /usr/bin/time. The files are read where they are: their
# licences (WOMD's terms, CC BY-NC-SA) forbid copying them into the repo.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-eomap-real}"
. scripts/lib/real.sh
mkdir -p "$out"
for source in womd_gpudrive_json womd_nocturne_json scenarionet_pkl/womd scenarionet_pkl/womd_legacy_format \
    scenarionet_pkl/nuscenes_mini av2/sensor_logs av2/motion_forecasting commonroad_recorded; do
    name="${source//\//-}"
    echo "== $source"
    /usr/bin/time -f "   %e s wall, %M KB peak" "$eomap" import --input "$real/$source" --out "$out/$name"
done
