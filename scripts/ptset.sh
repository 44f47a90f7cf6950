#!/usr/bin/env bash
# The path-traced validation set (docs/recon.md, "Path-traced rigs"): four objects rendered
# with Mitsuba 3 on the rig of ../shared/data/rig-chair (its camera, board, 16 lights and
# calibration photos), with interreflection, as the path-traced rigs of the issues are.
#
#   pip install mitsuba==3.9.1 numpy pillow
#   scripts/ptset.sh DIR [BASE]      # BASE defaults to ../shared/data/rig-chair
#
# Prints one capture path per line, BASE last. About 15 minutes on 2 cores (scalar_rgb).
set -euo pipefail
dir=${1:?usage: scripts/ptset.sh DIR [BASE]}
base=${2:-../shared/data/rig-chair}
here=$(dirname "$0")
mkdir -p "$dir"
for spec in "knot diffuse 1" "two diffuse 2" "blob mottled 3" "knot glossy 4"; do
  set -- $spec
  out="$dir/$1_$2"
  if [ ! -d "$out" ]; then
    python3 "$here/mitsuba_rig.py" "$base" "$out" --object "$1" --material "$2" --seed "$3" >&2
  fi
  echo "$out"
done
echo "$base"
