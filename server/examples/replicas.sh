#!/usr/bin/env bash
# Two release replicas on a private PostgreSQL and NATS (temporary
# directories, free loopback ports), loaded by `retroloc loadgen` with the
# wearables split over both and a feed subscriber on each; prints the
# loadgen's summary and the CPU time each process spent per fix.
#
#   cargo build --release -p retroloc-server -p retroloc-tools
#   server/examples/replicas.sh [WEARABLES=1000] [SECONDS=10] [REPLICAS=2] [OUT=/tmp/retroloc-replicas]
#
# RETROLOC_BIN_DIR names the folder of the two binaries (default
# target/release), to set two builds side by side.
#
# REPLICAS=1 runs one replica without NATS (on the same PostgreSQL), the
# baseline the per-fix cost of NATS is read against. Needs initdb/pg_ctl
# (Debian's postgresql), nats-server, curl and python3.
set -euo pipefail
cd "$(dirname "$0")/../.."
wearables=${1:-1000}
seconds=${2:-10}
replicas=${3:-2}
out=${4:-/tmp/retroloc-replicas}
bin=${RETROLOC_BIN_DIR:-target/release}
rm -rf "$out" && mkdir -p "$out"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
pgbin=$(dirname "$(command -v initdb 2>/dev/null || ls /usr/lib/postgresql/*/bin/initdb | sort -V | tail -1)")
as_pg=()
if [ "$(id -u)" = 0 ]; then as_pg=(runuser -u postgres --); chown postgres "$out"; fi
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    "${as_pg[@]}" "$pgbin/pg_ctl" -D "$out/pg" -m immediate stop >/dev/null 2>&1 || true
}
trap cleanup EXIT

pg_port=$(free_port)
"${as_pg[@]}" "$pgbin/initdb" -D "$out/pg" -U postgres --auth=trust -E UTF8 --no-sync --no-instructions >/dev/null
"${as_pg[@]}" "$pgbin/pg_ctl" -D "$out/pg" -l "$out/pg.log" -w \
    -o "-p $pg_port -c listen_addresses=127.0.0.1 -c unix_socket_directories=$out" start >/dev/null
database="postgres://postgres@127.0.0.1:$pg_port/postgres"

nats_args=()
if [ "$replicas" -gt 1 ]; then
    nats_port=$(free_port)
    nats_monitor=$(free_port)
    nats-server -a 127.0.0.1 -p "$nats_port" -m "$nats_monitor" >"$out/nats.log" 2>&1 &
    nats_pid=$!
    pids+=("$nats_pid")
    nats_args=(--nats-url "nats://127.0.0.1:$nats_port")
    sleep 0.3
fi

admin=replicas-admin-$RANDOM$RANDOM
urls=()
server_pids=()
for i in $(seq "$replicas"); do
    port=$(free_port)
    "$bin/retroloc-server" --listen "127.0.0.1:$port" --admin-token "$admin" --database-url "$database" \
        "${nats_args[@]}" --max-connections-per-token $((wearables + 16)) >"$out/server$i.log" 2>&1 &
    server_pids+=($!)
    pids+=($!)
    for _ in $(seq 200); do curl -fs "http://127.0.0.1:$port/readyz" >/dev/null && break; sleep 0.05; done
    urls+=("127.0.0.1:$port")
done
first="http://${urls[0]}"
"$bin/retroloc" sim paper "$out/paper" --frames 1 >/dev/null
api() { curl -fsS -H "Authorization: Bearer $admin" "$@"; }
api -X POST "$first/v1/buildings" -d '{"id": "paper-lab", "name": "Paper"}' >/dev/null
api -X PUT "$first/v1/buildings/paper-lab/map" --data-binary @"$out/paper/map.json" >/dev/null
token_of() { python3 -c 'import json, sys; print(json.load(sys.stdin)["token"])'; }
submit=$(api -X POST "$first/v1/buildings/paper-lab/tokens" -d '{"role": "submit"}' | token_of)
read=$(api -X POST "$first/v1/buildings/paper-lab/tokens" -d '{"role": "read"}' | token_of)

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
# Fixes answered by every replica so far (their /metrics).
answered() {
    local n=0
    for u in "${urls[@]}"; do
        n=$((n + $(curl -fs "http://$u/metrics" | awk '/^retroloc_fixes_total/ {s += $2} END {printf "%d", s}')))
    done
    echo "$n"
}
# PostgreSQL transactions so far (the replicas' and this query's).
pg_xacts() { psql -qtA -h 127.0.0.1 -p "$pg_port" -U postgres -c \
    "SELECT xact_commit + xact_rollback FROM pg_stat_database WHERE datname = 'postgres'"; }
declare -A before
for p in "${pids[@]}"; do before[$p]=$(cpu_ticks "$p"); done
answered_before=$(answered)
xacts_before=$(pg_xacts)
if [ "${LOADGEN_SPLIT:-0}" = 1 ]; then
    # One loadgen process per replica, each with its share of the wearables.
    loads=()
    for i in "${!urls[@]}"; do
        "$bin/retroloc" loadgen --server "ws://${urls[$i]}" --token "$submit" \
            --wearables $((wearables / replicas)) --rate 15 --seconds "$seconds" --json >"$out/loadgen$i.json" &
        loads+=($!)
    done
    for l in "${loads[@]}"; do wait "$l"; done
    cat "$out"/loadgen?.json >"$out/loadgen.json"
else
    server_flags=()
    for u in "${urls[@]}"; do server_flags+=(--server "ws://$u"); done
    timed=()
    [ -x /usr/bin/time ] && timed=(/usr/bin/time -f "%U %S" -o "$out/loadgen.cpu")
    "${timed[@]}" "$bin/retroloc" loadgen "${server_flags[@]}" --token "$submit" \
        --subscribe --read-token "$read" --wearables "$wearables" --rate 15 --seconds "$seconds" --json >"$out/loadgen.json"
fi
hz=$(getconf CLK_TCK)
fixes=$(($(answered) - answered_before))
sleep 1 # PostgreSQL publishes its counters within a second
xacts=$(($(pg_xacts) - xacts_before))
echo "fixes answered by the replicas over the whole run: $fixes; PostgreSQL transactions meanwhile: $xacts"
cat "$out/loadgen.json"
echo
for i in "${!server_pids[@]}"; do
    p=${server_pids[$i]}
    echo "replica $((i + 1)): $(python3 -c "print(round(($(cpu_ticks "$p") - ${before[$p]}) / $hz * 1e6 / max($fixes, 1), 1))") µs CPU per fix of the whole load"
done
if [ -f "$out/loadgen.cpu" ]; then
    echo "loadgen: $(python3 -c "u, s = map(float, open('$out/loadgen.cpu').read().split()[-2:]); print(round((u + s) * 1e6 / max($fixes, 1), 1))") µs CPU per fix"
fi
if [ -n "${nats_pid:-}" ]; then
    echo "nats-server: $(python3 -c "print(round(($(cpu_ticks "$nats_pid") - ${before[$nats_pid]}) / $hz * 1e6 / max($fixes, 1), 1))") µs CPU per fix"
    curl -fs "http://127.0.0.1:$nats_monitor/varz" | python3 -c "
import json, sys
v = json.load(sys.stdin)
fixes = max($fixes, 1)
print(f'nats messages in {v[\"in_msgs\"]} ({v[\"in_msgs\"] / fixes:.3f} a fix), out {v[\"out_msgs\"]}, bytes in {v[\"in_bytes\"] / fixes:.0f} a fix')"
fi
