# Sourced by the scripts that read the shared recorded traffic: sets `real`
# (../shared/data/real/ or $EOMAP_SHARED_DATA/real/) and `eomap` (the release
# binary, built), or exits 2 saying where the data was looked for.
real="${EOMAP_SHARED_DATA:-../shared/data}/real"
if [ ! -d "$real" ]; then
    echo "no recorded traffic at $real (set EOMAP_SHARED_DATA)" >&2
    exit 2
fi
cargo build --quiet --release -p eomap-tools
eomap=target/release/eomap
