#!/usr/bin/env bash
# Every figure of docs/ACCURACY.md's Detection and Localization tables
# (row 9, the live demo, excepted): renders each folder once, then prints
# one labelled line per table row, the `--eval` summary it comes from.
#
#   tools/examples/accuracy.sh [OUT_DIR]      (default /tmp/acc)
set -euo pipefail
out=${1:-/tmp/acc}
here=$(cd "$(dirname "$0")/../.." && pwd)
cargo build --release -q -p retroloc-tools --manifest-path "$here/Cargo.toml"
R="$here/target/release/retroloc"
mkdir -p "$out"
cd "$out"

render() { # SCENE DIR FRAMES SEED [sim flags]
  local scene=$1 dir=$2 frames=$3 seed=$4
  shift 4
  [ -f "$dir/map.json" ] || "$R" sim "$scene" "$dir" --frames "$frames" --seed "$seed" "$@" >/dev/null
}
detect() { # LABEL DIR [flags]
  local label=$1 d=$2
  shift 2
  echo "$label: $("$R" detect "$d" --camera "$d/camera.json" --map "$d/map.json" --eval "$@" 2>&1 >/dev/null | grep '^eval' | tr '\n' ' ')"
}
locate() { # LABEL DIR MAP CAMERA [flags]
  local label=$1 d=$2 map=$3 camera=$4
  shift 4
  echo "$label: $("$R" locate --map "$map" --camera "$camera" "$d" --eval "$@" 2>&1 >/dev/null | grep '^eval' | tail -n1)"
}

render paper paper 100 1
render two-floor two-floor 100 1
render hostile hostile 100 1
render "$here/sim/scenes/hostile-brisk.json" brisk 100 1
for s in paper two-floor hostile; do
  render "$s" "$s-7" 60 7
  render "$s" "${s}400" 400 11
done
render paper paper-err 1 1 --map-error-mm 3 --focal-error-pct 1
render two-floor two-floor-err 1 1 --map-error-mm 3 --focal-error-pct 1
render paper m3 1 1 --map-error-mm 3
render paper f1 1 1 --focal-error-pct 1

echo "== Detection"
for s in paper two-floor hostile brisk paper-7 two-floor-7 hostile-7; do
  detect "$s" "$s"
done
detect "paper --gamma 1.0" paper --gamma 1.0
detect "paper --gamma 3.0" paper --gamma 3.0

echo "== Localization"
own() { locate "$1" "$2" "$2/map.json" "$2/camera.json" "${@:3}"; }
own 1 paper
own 2 paper --track
own 2s paper --smooth
own 3 two-floor
own 3a two-floor --track
own "3 --no-guided" two-floor --no-guided
own 4 hostile
own 5 hostile --track
own 5s hostile --smooth
locate 6 paper paper-err/map.json paper-err/camera.json
locate 7 paper paper-err/map.json paper-err/camera.json --track
locate 7s paper paper-err/map.json paper-err/camera.json --smooth
locate "6 declared" paper paper-err/map.json paper-err/camera.json --placement-sigma-mm 3 --focal-sigma-pct 1
locate 6a paper m3/map.json paper/camera.json
locate 6b paper paper/map.json f1/camera.json
locate 8 two-floor two-floor-err/map.json two-floor-err/camera.json
locate "8 declared" two-floor two-floor-err/map.json two-floor-err/camera.json --placement-sigma-mm 3 --focal-sigma-pct 1
own 1L paper400
own 1Ls paper400 --smooth
own 3L two-floor400
own 4L hostile400
own 4Ls hostile400 --smooth
own B brisk
own Bt brisk --track
own Bs brisk --smooth
