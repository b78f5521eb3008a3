#!/usr/bin/env bash
# MQTT at load: a release server publishing to a private Mosquitto while
# the load generator runs WEARABLES wearables at RATE_HZ (default 1,000 at
# 15 Hz) for 20 s; mosquitto_sub counts what a subscriber receives over
# 10 s in the middle, beside the fixes the load generator saw answered,
# their p99 latency and the messages the server dropped; then the same run
# against a server without MQTT, for its latency. Needs mosquitto and
# mosquitto_sub (apt-get install mosquitto mosquitto-clients).
# Usage: server/examples/mqtt_load.sh [WEARABLES] [RATE_HZ]
set -euo pipefail
cd "$(dirname "$0")/../.."
wearables=${1:-1000}
rate=${2:-15}
cargo build --release -q -p retroloc-server -p retroloc-tools
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null; rm -rf "$dir"' EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
mq=$(free_port)
printf 'listener %s 127.0.0.1\nallow_anonymous true\npersistence false\n' "$mq" >"$dir/mosquitto.conf"
mosquitto -c "$dir/mosquitto.conf" >"$dir/mosquitto.log" 2>&1 &
target/release/retroloc sim paper "$dir/scene" --frames 1 >/dev/null
run() {
admin=rlt_$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')
port=$(free_port)
mqtt_flag=()
[ "$1" = mqtt ] && mqtt_flag=(--mqtt-url mqtt://127.0.0.1:$mq)
rm -rf "$dir/data"
RETROLOC_ADMIN_TOKEN=$admin target/release/retroloc-server --listen 127.0.0.1:$port \
    --data-dir "$dir/data" --max-connections-per-token $((wearables + 10)) \
    "${mqtt_flag[@]}" >"$dir/server.log" 2>&1 &
server=$!
base=http://127.0.0.1:$port/v1/buildings
until curl -sf http://127.0.0.1:$port/readyz >/dev/null; do sleep 0.2; done
auth=(-H "Authorization: Bearer $admin")
curl -sf "${auth[@]}" -XPOST $base -d '{"id":"paper-lab","name":"Paper lab"}' >/dev/null
curl -sf "${auth[@]}" -XPUT $base/paper-lab/camera --data-binary @"$dir/scene/camera.json"
curl -sf "${auth[@]}" -XPUT $base/paper-lab/map --data-binary @"$dir/scene/map.json" >/dev/null
submit=$(curl -sf "${auth[@]}" -XPOST $base/paper-lab/tokens -d '{"role":"submit","label":"load"}' \
    | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')
target/release/retroloc loadgen --server ws://127.0.0.1:$port --token "$submit" \
    --building paper-lab --wearables "$wearables" --rate "$rate" --seconds 20 --json >"$dir/loadgen.json" 2>"$dir/loadgen.log" &
loadgen=$!
sleep 6
received=$(timeout 10 mosquitto_sub -h 127.0.0.1 -p "$mq" -t 'retroloc/paper-lab/#' -q 0 | wc -l || true)
wait $loadgen
dropped=$(curl -sf http://127.0.0.1:$port/metrics | awk '/retroloc_mqtt_messages_total\{result="dropped"\}/ {print $2}')
queued=$(curl -sf http://127.0.0.1:$port/metrics | awk '/retroloc_mqtt_messages_total\{result="queued"\}/ {print $2}')
kill $server; wait $server 2>/dev/null || true
python3 - "$1" "$dir/loadgen.json" "$received" "$queued" "$dropped" <<'PY'
import json, sys
run = json.load(open(sys.argv[2]))
received, queued, dropped = int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
print(json.dumps({"server": sys.argv[1], "wearables": run["wearables"], "fixes_per_s": run["fixes_per_s"],
                  "p50_ms": run["latency"]["p50_ms"], "p99_ms": run["latency"]["p99_ms"],
                  "mqtt_received_per_s": received / 10.0, "mqtt_queued_total": queued, "mqtt_dropped_total": dropped}))
PY
}

run mqtt
run plain
