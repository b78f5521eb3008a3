#!/usr/bin/env bash
# Soak: a release retroloc-server with its default limits under K wearables
# (four `retroloc loadgen` processes of K/4 wearables, each on its own
# submit token, since a token holds at most 256 connections) with the
# attacks of examples/attack.rs mixed in, for S seconds; the server's RSS is
# sampled every 10 s. Everything runs on 127.0.0.1.
#
#   cargo build --release -p retroloc-server -p retroloc-tools && cargo build --release -p retroloc-server --example attack
#   server/examples/soak.sh [SECONDS=1800] [WEARABLES=1000] [OUT=/tmp/retroloc-soak]
#
# Prints the RSS at start and end, the loadgen's summary (p99, errors) and
# the attack loop's counts; the samples are in OUT/rss.csv.
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds=${1:-1800}
wearables=${2:-1000}
out=${3:-/tmp/retroloc-soak}
bin=target/release
rm -rf "$out" && mkdir -p "$out/data"
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
admin=soak-admin-$RANDOM$RANDOM
"$bin/retroloc-server" --listen "127.0.0.1:$port" --data-dir "$out/data" --admin-token "$admin" \
    >"$out/server.log" 2>&1 &
pid=$!
trap 'kill $pid 2>/dev/null || true' EXIT
for _ in $(seq 100); do curl -fs "http://127.0.0.1:$port/livez" >/dev/null && break; sleep 0.1; done
"$bin/retroloc" sim paper "$out/paper" --frames 1 >/dev/null
api() { curl -fsS -H "Authorization: Bearer $admin" "$@"; }
api -X POST "http://127.0.0.1:$port/v1/buildings" -d '{"id": "paper-lab", "name": "Paper"}' >/dev/null
api -X PUT "http://127.0.0.1:$port/v1/buildings/paper-lab/map" --data-binary @"$out/paper/map.json" >/dev/null
new_token() {
    api -X POST "http://127.0.0.1:$port/v1/buildings/paper-lab/tokens" -d '{"role": "submit"}' |
        python3 -c 'import json, sys; print(json.load(sys.stdin)["token"])'
}
rss() { awk '/VmRSS/ {print $2}' "/proc/$pid/status"; }
echo "rss_start_kib $(rss)"
(while kill -0 $pid 2>/dev/null; do echo "$(date +%s),$(rss)"; sleep 10; done) >"$out/rss.csv" &
loads=()
for i in 1 2 3 4; do
    "$bin/retroloc" loadgen --server "ws://127.0.0.1:$port" --token "$(new_token)" --wearables $((wearables / 4)) \
        --rate 15 --seconds "$seconds" --json >"$out/loadgen$i.json" 2>"$out/loadgen$i.log" &
    loads+=($!)
done
sleep 10
# Every attack but the two that stop the server.
attacks=not_json,ws_violations,camera_huge,map_absurd,revoked,png_mismatch,http_flood,sessions_per_token
attacks=$attacks,user_bloat,hello_ping,yaml_long,yaml_deep,yaml_deep_put,png_bomb,png_bomb_x2
"$bin/examples/attack" --server "http://127.0.0.1:$port" --admin-token "$admin" --pid "$pid" \
    --only "$attacks" --loop-seconds $((seconds - 20)) >"$out/attack.txt" 2>"$out/attack.log" ||
    echo "attack loop failed: see $out/attack.log"
for l in "${loads[@]}"; do wait "$l" || echo "a loadgen failed: see $out/loadgen*.log"; done
echo "rss_end_kib $(rss)"
echo "rss_max_kib $(cut -d, -f2 "$out/rss.csv" | sort -n | tail -1)"
cat "$out"/loadgen?.json
cat "$out/attack.txt"
