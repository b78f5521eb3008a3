#!/usr/bin/env bash
# A survey from a session recording (docs/ACCURACY.md, "Survey"): a local
# server holds a start map of the anchors only; `retroloc run --pairs`
# streams the survey walk to it as a wearable would (`--mode`, default
# pairs: thin frame pairs), with `--record`; the recording is downloaded and surveyed, and the
# same walk is surveyed from its folder beside it.
#
#   cargo build --release -p retroloc-server -p retroloc-tools
#   tools/examples/survey-recording.sh [WALK=/tmp/sv/walk] [MODE=pairs] [FPS=60] [OUT=/tmp/sv-rec]
#
# The walk is `retroloc sim survey WALK`; FPS/2 pairs a second are sent.
# Needs curl and python3.
set -euo pipefail
cd "$(dirname "$0")/../.."
walk=${1:-/tmp/sv/walk}
mode=${2:-pairs}
fps=${3:-60}
out=${4:-/tmp/sv-rec}
anchors=${ANCHORS:-0,51,807}
R=target/release/retroloc
rm -rf "$out" && mkdir -p "$out"
[ -f "$walk/map.json" ] || "$R" sim survey "$walk"
python3 - "$walk/map.json" "$out/start.json" "$anchors" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
keep = {int(i) for i in sys.argv[3].split(",")}
for f in m["floors"]:
    f["markers"] = [x for x in f["markers"] if x["id"] in keep]
json.dump(m, open(sys.argv[2], "w"), indent=1)
PY
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
admin=survey-admin-$RANDOM$RANDOM
target/release/retroloc-server --listen "127.0.0.1:$port" --admin-token "$admin" \
    --data-dir "$out/data" >"$out/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
url="http://127.0.0.1:$port"
for _ in $(seq 200); do curl -fs "$url/readyz" >/dev/null && break; sleep 0.05; done
api() { curl -fsS -H "Authorization: Bearer $admin" "$@"; }
api -X POST "$url/v1/buildings" -d '{"id": "survey-hall", "name": "Survey"}' >/dev/null
python3 - "$out/start.json" "$out/start-push.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
m["building"] = "survey-hall"
json.dump(m, open(sys.argv[2], "w"))
PY
api -X PUT "$url/v1/buildings/survey-hall/map" --data-binary @"$out/start-push.json" >/dev/null
submit=$(api -X POST "$url/v1/buildings/survey-hall/tokens" -d '{"role": "submit"}' |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["token"])')

echo "== streaming $walk ($mode, $((fps / 2)) pairs/s) with --record"
/usr/bin/time -f "%e s" "$R" run --pairs "$walk" --server "$url" --token "$submit" \
    --building survey-hall --user surveyor --mode "$mode" --fps "$fps" --record --json \
    >"$out/fixes.jsonl" 2>"$out/run.log"
tail -n 2 "$out/run.log"
id=$(api "$url/v1/buildings/survey-hall/recordings" |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["recordings"][-1]["id"])')
for _ in $(seq 100); do
    api "$url/v1/buildings/survey-hall/recordings" | grep -q '"ended":true' && break
    sleep 0.1
done
api -D "$out/recording.headers" "$url/v1/buildings/survey-hall/recordings/$id" >"$out/recording.ndjson"
grep -i '^x-recording' "$out/recording.headers"
echo "recording $id: $(wc -l <"$out/recording.ndjson") lines, $(wc -c <"$out/recording.ndjson") bytes"

for source in recording folder; do
    input="$out/recording.ndjson"
    [ "$source" = folder ] && input="$walk"
    echo "== survey from the $source, --ceiling-plane 1"
    "$R" survey "$input" --camera "$walk/camera.json" --map "$out/start.json" --anchors "$anchors" \
        -o "$out/surveyed-$source.json" --truth "$walk/map.json" --ceiling-plane 1 --json \
        >"$out/survey-$source.json" 2>/dev/null
    python3 - "$out/survey-$source.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
t = r["truth"]
print(f"pairs {r['pairs']}, markers {t['markers']}: position mean {t['position_mean_mm']} mm, "
      f"max {t['position_max_mm']} mm; orientation mean {t['rotation_mean_deg']}°, max {t['rotation_max_deg']}°")
PY
done
