#!/usr/bin/env bash
# The hostile-views figures of docs/ACCURACY.md ("Hostile views") and the
# tracker's on the sparse stream ("What the figures rest on", Tracking):
# renders each scene (once), then detects and locates every folder alone
# and with --track, and counts the pairs whose own fix is good (within
# 10 cm of the truth, on its floor) that the track reports elsewhere.
#
#   tools/examples/hostile-views.sh [OUT_DIR]      (default /tmp/hv; needs python3)
set -euo pipefail
out=${1:-/tmp/hv}
here=$(cd "$(dirname "$0")/../.." && pwd)
cargo build --release -q -p retroloc-tools --manifest-path "$here/Cargo.toml"
R="$here/target/release/retroloc"
mkdir -p "$out"
cd "$out"

# Pairs whose own fix is good but whose tracked line is elsewhere.
elsewhere() { # ALONE.jsonl TRACKED.jsonl DIR
  python3 - "$1" "$2" "$3" <<'PY'
import json, math, sys
alone = [json.loads(l) for l in open(sys.argv[1])]
tracked = [json.loads(l) for l in open(sys.argv[2])]
good = off = 0
for a, t in zip(alone, tracked):
    truth = json.load(open(f"{sys.argv[3]}/{a['frame']}.json"))
    if a.get("position_m") is None or a["floor"] != truth["floor"]:
        continue
    if math.dist(a["position_m"], truth["position_m"]) >= 0.1:
        continue
    good += 1
    if t.get("position_m") is None or t["floor"] != truth["floor"] \
            or math.dist(t["position_m"], truth["position_m"]) >= 0.1:
        off += 1
print(f"--track: {off} of the {good} pairs with a good fix of their own reported elsewhere")
PY
}

run() { # SCENE_FILE DIR FRAMES SEED
  [ -f "$2/map.json" ] || "$R" sim "$here/sim/scenes/$1" "$2" --frames "$3" --seed "$4" >/dev/null
  echo "== $2"
  "$R" detect "$2" --camera "$2/camera.json" --map "$2/map.json" --eval 2>&1 >/dev/null | grep '^eval'
  "$R" locate --map "$2/map.json" --camera "$2/camera.json" "$2" --eval >"$2.alone" 2>"$2.alone.eval"
  "$R" locate --map "$2/map.json" --camera "$2/camera.json" "$2" --eval --track >"$2.track" 2>"$2.track.eval"
  tail -n1 "$2.alone.eval"
  tail -n1 "$2.track.eval"
  elsewhere "$2.alone" "$2.track" "$2"
}

for scene in hostile-views hostile-views-brisk; do
  for seed in 1 2; do
    for frames in 100 400; do
      run "$scene.json" "$scene-$frames-s$seed" "$frames" "$seed"
    done
  done
done
run two-floor-sparse.json sparse-300-s3 300 3
