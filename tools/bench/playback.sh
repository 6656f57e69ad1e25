#!/usr/bin/env bash
# Playback timing on real vcan: hil play against can-utils' canplayer and python-can's player on
# the same log, each recorded by candump. Run it inside the UML guest, from the repository root:
#   ./vcan-setup.sh --uml -- tools/bench/playback.sh CONTROLLER_LOG.mcap
set -euo pipefail
log="$1"
hil="${HIL:-target/release/hil}"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$hil" export "$log" --candump "$tmp/raw.log" 2>/dev/null
# One interface name the players can map onto vcan0.
awk '{ $2 = "can0"; print }' "$tmp/raw.log" > "$tmp/orig.log"
record() {
    candump -L vcan0 > "$tmp/rec-$1.log" &
    local dump=$!
    sleep 0.3
    shift
    "$@" > /dev/null 2>&1
    sleep 0.3
    kill "$dump"
    wait "$dump" 2>/dev/null || true
}
record hil "$hil" play "$tmp/orig.log" --bus socketcan:vcan0
record canplayer canplayer vcan0=can0 -I "$tmp/orig.log"
record python-can python3 -m can.player -i socketcan -c vcan0 "$tmp/orig.log"
for p in hil canplayer python-can; do
    printf '%-11s ' "$p"
    python3 "$(dirname "$0")/interframe.py" "$tmp/orig.log" "$tmp/rec-$p.log"
done
