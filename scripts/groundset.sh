#!/usr/bin/env bash
# The ground-plane validation set (docs/recon.md, "Shading and shadows"): the rig's own
# geometry, a camera at 45 degrees over a board, 256 x 192, 16 lights. Renders the synthetic
# scenes with `umbra synth` into DIR/<scene>; fixtures/chair, fixtures/knot and
# ../shared/data/rig-chair (when present) are used where they are.
#
#   scripts/groundset.sh DIR
#
# Prints one capture path per line, rig-chair last (it needs `--truth-rig`). The two OBJ
# scenes (a box beside a bumpy ball; a bumpy blob) are written by the inline generator below,
# deterministically. About a minute on 2 cores.
set -euo pipefail
dir=${1:?usage: scripts/groundset.sh DIR}
umbra=${UMBRA:-target/release/umbra}
mkdir -p "$dir"
python3 - "$dir" <<'PY'
import math, sys
out = sys.argv[1]

def sphere(cx, cy, cz, r, bump, n=48, m=24):
    """A UV sphere whose radius varies by `bump` (a fraction) with three smooth lobes."""
    v, f = [], []
    for i in range(m + 1):
        th = math.pi * i / m
        for j in range(n):
            ph = 2 * math.pi * j / n
            k = 1 + bump * (math.sin(3 * ph) * math.sin(2 * th) + 0.5 * math.cos(5 * th))
            v.append((cx + r * k * math.sin(th) * math.cos(ph),
                      cy + r * k * math.sin(th) * math.sin(ph),
                      cz + r * k * math.cos(th)))
    for i in range(m):
        for j in range(n):
            a, b = i * n + j, i * n + (j + 1) % n
            c, d = a + n, b + n
            f += [(a, c, b), (b, c, d)]
    return v, f

def box(x0, y0, z0, x1, y1, z1):
    v = [(x, y, z) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    q = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    f = []
    for a, b, c, d in q:
        f += [(a, b, c), (a, c, d)]
    return v, f

def write(path, parts):
    with open(path, "w") as fh:
        base = 0
        for v, f in parts:
            for p in v:
                fh.write("v %.6f %.6f %.6f\n" % p)
            for t in f:
                fh.write("f %d %d %d\n" % tuple(base + k + 1 for k in t))
            base += len(v)

# Board frame, metres, z up, around (0.08, 0.05), where `umbra synth` puts its own objects.
write(out + "/two.obj", [box(0.03, 0.03, 0.0, 0.07, 0.08, 0.06),
                         sphere(0.115, 0.05, 0.032, 0.03, 0.08)])
write(out + "/blob.obj", [sphere(0.08, 0.05, 0.045, 0.045, 0.18)])
PY
r() { "$umbra" synth "$@" --size 256x192 --lights 16 --calib-views 0 --force -q; }
r sphere --seed 3 -o "$dir/sphere_3"
r knot --seed 4 -o "$dir/knot_4"
r "$dir/two.obj" --keep-obj-coords --seed 5 -o "$dir/two_5"
r "$dir/blob.obj" --keep-obj-coords --seed 6 -o "$dir/blob_6"
r chair --seed 7 --texture mottled -o "$dir/chair_mottled_7"
r knot --seed 8 --gloss 0.6 -o "$dir/knot_glossy_8"
echo fixtures/chair
echo fixtures/knot
for s in sphere_3 knot_4 two_5 blob_6 chair_mottled_7 knot_glossy_8; do echo "$dir/$s"; done
[[ -d ../shared/data/rig-chair ]] && echo ../shared/data/rig-chair
exit 0
