#!/usr/bin/env python3
"""Whether a bumpy ground shadows itself where the pins' tip shadows end.

A measurement for docs/recon.md (bumpy ground, seed 2), not a stage of umbra. For a capture
rendered by `umbra synth ... --ground-bumps MM` it reads the true lights and pins
(`gt/truth.json`, board frame) and the ground mesh (`ground.obj`), follows each pin's top away
from its light to where the ray meets the ground (the true tip of its shadow), and marches from
each ground point of the next 29 mm along the shadow line towards the light: a point whose
march dips under the ground lies in the bumps' own shadow, which the pin calibration does not
model and which would move the end of the dark line it finds.

Usage: scripts/tip_self_shadow.py CAPTURE
Prints, per light and pin: the tip's height above the board, how many of the 29 mm past the
tip are in the ground's own shadow, and TIP-IN-SELF when the tip itself is.
Needs numpy (Debian: python3-numpy).
"""
import json
import sys

import numpy as np

STEP_M = 0.0005  # march step along the pin-top ray, metres
BEYOND_M = np.arange(0.001, 0.030, 0.001)  # distances past the tip that are tested, metres


def load_heightfield(capture):
    """The bump lattice of ground.obj as a grid of heights (the flat skirt is z = 0)."""
    verts = []
    with open(capture + "/ground.obj") as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(a) for a in line.split()[1:4]])
    verts = np.array(verts)
    # The skirt's corners lie metres away; the lattice is the patch within 1 m.
    inner = verts[(np.abs(verts[:, 0]) < 1) & (np.abs(verts[:, 1]) < 1)]
    xs = np.unique(np.round(inner[:, 0], 6))
    ys = np.unique(np.round(inner[:, 1], 6))
    x0, y0 = xs.min(), ys.min()
    sx = (xs.max() - x0) / (len(xs) - 1)
    sy = (ys.max() - y0) / (len(ys) - 1)
    grid = np.zeros((len(ys), len(xs)))
    ix = np.round((inner[:, 0] - x0) / sx).astype(int)
    iy = np.round((inner[:, 1] - y0) / sy).astype(int)
    grid[iy, ix] = inner[:, 2]

    def height(x, y):
        fx, fy = (x - x0) / sx, (y - y0) / sy
        if fx < 0 or fy < 0 or fx >= len(xs) - 1 or fy >= len(ys) - 1:
            return 0.0
        i, j = int(fx), int(fy)
        a, b = fx - i, fy - j
        return (grid[j, i] * (1 - a) * (1 - b) + grid[j, i + 1] * a * (1 - b)
                + grid[j + 1, i] * (1 - a) * b + grid[j + 1, i + 1] * a * b)

    return height, grid.max()


def in_own_shadow(height, top_m, point, light):
    """Whether the ray from a ground point to the light passes under the ground."""
    d = light - point
    n = int(np.linalg.norm(d[:2]) / 0.001) + 1
    for k in range(3, n):
        q = point + d * (k / n)
        if q[2] > top_m:
            return False
        if height(q[0], q[1]) > q[2] + 1e-4:
            return True
    return False


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    capture = sys.argv[1]
    truth = json.load(open(capture + "/gt/truth.json"))
    height, top_m = load_heightfield(capture)
    for li, light in enumerate(truth["lights_board"]):
        light = np.array(light)
        out = []
        for pin in truth["pins"]:
            top = np.array([pin["at"][0], pin["at"][1], pin["height"]])
            d = (top - light) / np.linalg.norm(top - light)
            tip = None
            s = 0.0
            while s < 1.0:
                s += STEP_M
                q = top + d * s
                if q[2] <= height(q[0], q[1]):
                    tip = q
                    break
            if tip is None:
                out.append("no tip within 1 m")
                continue
            u = (tip[:2] - top[:2]) / np.linalg.norm(tip[:2] - top[:2])
            beyond = 0
            for e in BEYOND_M:
                xy = tip[:2] + u * e
                beyond += in_own_shadow(height, top_m, np.array([*xy, height(*xy)]), light)
            at_tip = in_own_shadow(height, top_m, np.array([tip[0], tip[1], height(tip[0], tip[1])]), light)
            out.append("tip z %4.1f mm, past it in own shadow %2d/%d mm%s"
                       % (1e3 * tip[2], beyond, len(BEYOND_M), " TIP-IN-SELF" if at_tip else ""))
        print("%03d  " % li + " | ".join(out))


if __name__ == "__main__":
    main()
