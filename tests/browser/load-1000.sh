#!/usr/bin/env bash
# The web map with 1,000 wearers at 15 Hz: a release server and the load
# generator on CPU 0, headless Chromium on CPU 1 (as a browser on another
# machine would be), frames per second over 10 s. Needs chromium and
# `npm ci` here. Usage: tests/browser/load-1000.sh [WEARABLES] [RATE_HZ]
set -euo pipefail
cd "$(dirname "$0")/../.."
wearables=${1:-1000}
rate=${2:-15}
cargo build --release -q -p retroloc-server -p retroloc-tools
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null; rm -rf "$dir"' EXIT
target/release/retroloc sim paper "$dir/scene" --frames 1 >/dev/null
admin=rlt_$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
RETROLOC_ADMIN_TOKEN=$admin taskset -c 0 target/release/retroloc-server --listen 127.0.0.1:$port \
    --data-dir "$dir/data" --max-connections-per-token $((wearables + 10)) >"$dir/server.log" 2>&1 &
base=http://127.0.0.1:$port/v1/buildings
until curl -sf http://127.0.0.1:$port/readyz >/dev/null; do sleep 0.2; done
auth=(-H "Authorization: Bearer $admin")
curl -sf "${auth[@]}" -XPOST $base -d '{"id":"paper-lab","name":"Paper lab"}' >/dev/null
curl -sf "${auth[@]}" -XPUT $base/paper-lab/camera --data-binary @"$dir/scene/camera.json"
curl -sf "${auth[@]}" -XPUT $base/paper-lab/map --data-binary @"$dir/scene/map.json" >/dev/null
token() { curl -sf "${auth[@]}" -XPOST $base/paper-lab/tokens -d "{\"role\":\"$1\",\"label\":\"load\"}" \
    | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])'; }
submit=$(token submit)
read=$(token read)
taskset -c 0 target/release/retroloc loadgen --server ws://127.0.0.1:$port --token "$submit" \
    --building paper-lab --wearables "$wearables" --rate "$rate" --seconds 30 >"$dir/loadgen.log" 2>&1 &
sleep 6
(cd tests/browser && taskset -c 1 node fps.mjs "http://127.0.0.1:$port/?building=paper-lab#token=$read" 10)
