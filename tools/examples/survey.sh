#!/usr/bin/env bash
# The survey figures of docs/ACCURACY.md ("Survey"): renders the survey
# walks and the independent check walk (once), surveys each walk from
# spread and corner anchors with and without the ceiling prior, and locates
# the check walk with each surveyed map, the true map and a 3 mm map.
#
#   tools/examples/survey.sh [OUT_DIR]      (default /tmp/sv; needs python3)
set -euo pipefail
out=${1:-/tmp/sv}
here=$(cd "$(dirname "$0")/../.." && pwd)
cargo build --release -q -p retroloc-tools --manifest-path "$here/Cargo.toml"
R="$here/target/release/retroloc"
mkdir -p "$out"
cd "$out"
[ -f walk/map.json ] || "$R" sim survey walk
[ -f hostile/map.json ] || "$R" sim survey-hostile hostile
[ -f check/map.json ] || "$R" sim survey-check check --seed 7
[ -f check3/map.json ] || "$R" sim survey-check check3 --seed 7 --frames 1 --map-error-mm 3

# A start map: the walk's map with only the anchors.
start() { # WALK NAME IDS
  python3 - "$1/map.json" "$2" "$3" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
keep = {int(i) for i in sys.argv[3].split(",")}
for f in m["floors"]:
    f["markers"] = [x for x in f["markers"] if x["id"] in keep]
json.dump(m, open(sys.argv[2], "w"), indent=1)
PY
}

for walk in walk hostile; do
  for anchors in "spread 0,51,807" "corner 0,3,53"; do
    set -- $anchors
    start "$walk" "start-$walk-$1.json" "$2"
    for prior in none plane; do
      extra=()
      [ "$prior" = plane ] && extra=(--ceiling-plane 1)
      tag="$walk-$1-$prior"
      echo "== survey $tag"
      "$R" survey "$walk" --camera "$walk/camera.json" --map "start-$walk-$1.json" \
        --anchors "$2" -o "surveyed-$tag.json" --truth "$walk/map.json" "${extra[@]}" \
        2>&1 | grep -v "read in two places" | grep -v "^weakly constrained\|^moved" || true
    done
  done
done

for map in check/map.json surveyed-walk-spread-plane.json surveyed-hostile-spread-plane.json \
  surveyed-walk-spread-none.json surveyed-walk-corner-plane.json check3/map.json; do
  echo "== locate check with $map"
  "$R" locate check --camera check/camera.json --map "$map" --eval 2>&1 >/dev/null | tail -n 1
done
