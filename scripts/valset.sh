#!/usr/bin/env bash
# The DeepShadow-geometry validation set (docs/recon.md, "Validation set"): renders twelve
# scenes in DeepShadow's folder format with `umbra synth --layout deepshadow`, imports each
# with `umbra import deepshadow`, and with `--bench` scores them with `umbra bench` (one row per
# capture and cue; pass e.g. `--cues shadows`).
#
#   scripts/valset.sh DIR [--bench] [umbra bench options...]
#
# DIR/ds/<scene>: DeepShadow folders; DIR/cap/<scene>: imported captures. About a minute to
# render on 2 cores. Deterministic: the seeds are part of the list below.
set -euo pipefail
dir=${1:?usage: scripts/valset.sh DIR [--bench] [bench options...]}
shift
umbra=${UMBRA:-target/release/umbra}
# scene, lights, elevation range (degrees above the floor); the seed is the row number.
specs=(
  "relief 18 -3,14" "relief 16 10,56" "terrain 20 10,56" "terrain 16 -3,14"
  "sine 17 10,56" "objects 18 10,56" "stems 20 10,56" "blob 16 10,56"
  "loaves 19 10,56" "petals 18 10,56" "arches 17 10,56" "figures 20 10,56"
)
caps=()
i=0
for spec in "${specs[@]}"; do
  read -r scene lights elev <<<"$spec"
  i=$((i + 1))
  name="${scene}_$i"
  "$umbra" synth "$scene" --layout deepshadow -o "$dir/ds/$name" --size 128x128 --lights "$lights" \
    --seed "$i" --elevation="$elev" --force >/dev/null
  rm -rf "$dir/cap/$name"
  "$umbra" import deepshadow "$dir/ds/$name" -o "$dir/cap/$name" >/dev/null
  caps+=("$dir/cap/$name")
done
echo "validation set: ${#caps[@]} captures in $dir/cap"
if [[ "${1:-}" == "--bench" ]]; then
  shift
  "$umbra" bench "${caps[@]}" -o "$dir/bench" "$@"
fi
