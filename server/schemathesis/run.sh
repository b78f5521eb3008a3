#!/usr/bin/env bash
# The OpenAPI document against a live server: schemathesis (pinned in
# requirements.txt, installed in a virtualenv) runs every check over every
# HTTP operation, twice: once with the building IDs it draws (unknown
# buildings, malformed IDs) and once pinned to a building that has a map,
# a camera and zones (the two-floor scene), so that requests reach the
# handlers' own logic. Exit status non-zero on any failure.
#
#   server/schemathesis/run.sh [SERVER_BIN=target/debug/retroloc-server] [RETROLOC_BIN=target/debug/retroloc] [MAX_EXAMPLES=30]
#
# Needs python3 with venv and pip (PyPI), curl; RETROLOC_VENV names the
# virtualenv (default target/schemathesis-venv); ST_SEED=N draws random
# requests from seed N instead of CI's fixed ones; extra arguments for
# schemathesis go in ST_ARGS.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here/../.."
server_bin=${1:-target/debug/retroloc-server}
retroloc_bin=${2:-target/debug/retroloc}
max_examples=${3:-30}
venv=${RETROLOC_VENV:-target/schemathesis-venv}

if [ ! -x "$venv/bin/schemathesis" ] || ! "$venv/bin/pip" freeze 2>/dev/null | grep -qxF -f <(grep -v '^#' "$here/requirements.txt"); then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$here/requirements.txt"
fi

work=$(mktemp -d -t retroloc-schemathesis.XXXXXX)
server_pid=
cleanup() {
    [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null || true
    rm -rf "$work"
}
trap cleanup EXIT
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
admin=schemathesis-admin-$RANDOM$RANDOM
base="http://127.0.0.1:$port"
# No request limit: schemathesis sends as fast as it can.
"$server_bin" --listen "127.0.0.1:$port" --data-dir "$work/data" --admin-token "$admin" \
    --max-requests-per-s 0 >"$work/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 200); do curl -fs "$base/livez" >/dev/null && break; sleep 0.05; done
curl -fs "$base/livez" >/dev/null || { echo "the server did not start:"; cat "$work/server.log"; exit 1; }

# The pinned building: the two-floor scene's map and camera.
"$retroloc_bin" sim two-floor "$work/scene" --frames 1 >/dev/null
auth=(-H "Authorization: Bearer $admin")
building=two-floor
curl -fs "${auth[@]}" -H 'Content-Type: application/json' -d "{\"id\":\"$building\",\"name\":\"Two floors\"}" "$base/v1/buildings" >/dev/null
curl -fs "${auth[@]}" -X PUT -H 'Content-Type: application/json' --data-binary @"$work/scene/map.json" "$base/v1/buildings/$building/map" >/dev/null
curl -fs "${auth[@]}" -X PUT -H 'Content-Type: application/json' --data-binary @"$work/scene/camera.json" "$base/v1/buildings/$building/camera" >/dev/null

# ST_SEED=N draws other requests than CI's fixed ones: random generation
# from that seed instead of the deterministic mode.
seed_args=()
if [ -n "${ST_SEED:-}" ]; then
    grep -v '^deterministic = true$' "$here/schemathesis.toml" >"$work/drawn.toml"
    seed_args=(--seed "$ST_SEED")
else
    cp "$here/schemathesis.toml" "$work/drawn.toml"
fi
# The second pass: the same settings, the building, floor and zone
# parameters pinned to ones that exist.
cp "$work/drawn.toml" "$work/pinned.toml"
printf '\n[parameters]\n"path.building" = "%s"\n"query.building" = "%s"\n"path.floor" = "1F"\n"path.zone" = "lobby"\n' \
    "$building" "$building" >>"$work/pinned.toml"
st() {
    local config=$1
    shift
    "$venv/bin/schemathesis" --config-file "$config" run "$base/openapi.json" \
        --checks all --max-examples "$max_examples" -H "Authorization: Bearer $admin" --no-color \
        "${seed_args[@]}" "$@" ${ST_ARGS:-}
}
status=0
echo "== schemathesis: drawn building IDs"
st "$work/drawn.toml" || status=1
echo "== schemathesis: pinned to building $building, floor 1F, zone lobby (the building's deletion excluded)"
st "$work/pinned.toml" --exclude-name "DELETE /v1/buildings/{building}" || status=1
if [ "$status" != 0 ]; then
    echo "schemathesis found failures; the server's log:"
    tail -50 "$work/server.log"
fi
exit "$status"
