#!/usr/bin/env python3
"""How well the photos alone say "no ground here", against a capture's true object mask.

A measurement for docs/recon.md (light groups, what the grouped rig-chair misses), not a
stage of umbra. It repeats the per-pixel tests of `capture::silhouette` (src/capture/
silhouette.rs: the ratio q of each `lights/` photo to its lights' `lightcal/` photos, less
the dark frame, over 3 x 3 pixels) and splits its evidence in two:

- evidence: what the silhouette keeps before it is closed, hole-filled and grown;
- strict: the same without "no light lights it", the one test a pixel dark in every
  photo (ground under the object) passes, so only pixels some photo shows at a ratio no
  ground shows (brighter than the empty view, or between shadow and lit, at no level of
  part of its group lit, for more than two photos).

It prints how much of each lies outside `gt/mask.png`, eroded by 0, 1 and 2 px, and how many
of the pixels a reconstruction missed (no depth in OUT/depth.png inside the true mask) each
covers.

    scripts/object_evidence.py CAPTURE OUT

Needs numpy and OpenCV (python3-opencv). PNG captures only; encoding srgb or linear.
"""

import glob
import itertools
import re
import sys

import cv2
import numpy as np

# The constants of src/capture/silhouette.rs.
SCENE_CHANGE, BRIGHTER, LIT_BAND, SHADOW_BAND, PARTIAL_BAND, MIDDLE_LIGHTS = 0.15, 0.25, 0.15, 0.3, 0.06, 2


def srgb_to_linear(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def photo_tests(cap):
    """The per-pixel counts of `capture::silhouette` for CAPTURE: a dict of arrays `cand`
    (`scene` differs from `ground`), `scene_brighter`, `light_brighter` (q above 1 + BRIGHTER
    for some photo), `lit`, `middle` and `usable` (photos per pixel)."""
    toml = open(f"{cap}/capture.toml").read()
    srgb = re.search(r'^encoding\s*=\s*"srgb"', toml, re.M) is not None

    def load(p):
        x = cv2.imread(p, cv2.IMREAD_UNCHANGED).astype(np.float64)
        x /= 65535.0 if x.dtype == np.uint16 or x.max() > 255 else 255.0
        if srgb:
            x = srgb_to_linear(x)
        return x.mean(axis=2) if x.ndim == 3 else x

    lights = [load(p) for p in sorted(glob.glob(f"{cap}/lights/*.png"))]
    cal = [load(p) for p in sorted(glob.glob(f"{cap}/lightcal/*.png"))]
    m = re.search(r"^groups\s*=\s*(\[\[.*?\]\])", toml, re.M)
    groups = eval(m.group(1)) if m else [[i] for i in range(len(lights))]
    dark, ground, scene = (load(f"{cap}/{n}.png") for n in ("dark", "ground", "scene"))
    box = lambda a: cv2.blur(a, (3, 3), borderType=cv2.BORDER_REPLICATE)
    cand = np.abs(ground - scene) > SCENE_CHANGE * np.maximum(np.maximum(ground, scene), 0.02)
    floor = srgb_to_linear(8.0 / 255.0)
    cal_sig = [np.maximum(c - dark, 0) for c in cal]
    shape = dark.shape
    lit, middle, usable = (np.zeros(shape, int) for _ in range(3))
    scene_brighter = scene > ground * (1 + SCENE_CHANGE)
    light_brighter = np.zeros(shape, bool)
    for photo, group in zip(lights, groups):
        c = box(sum(cal_sig[j] for j in group))
        q = box(np.maximum(photo - dark, 0)) / np.maximum(c, 1e-12)
        ok = c >= floor
        usable += ok
        light_brighter |= ok & (q > 1 + BRIGHTER)
        is_lit = ok & (q > 1 - LIT_BAND)
        between = ok & ~is_lit & (q > SHADOW_BAND)
        partly = np.zeros(shape, bool)
        for k in range(1, len(group)):
            for part in itertools.combinations(group, k):
                level = box(sum(cal_sig[j] for j in part)) / np.maximum(c, 1e-12)
                partly |= np.abs(q - level) <= PARTIAL_BAND
        lit += is_lit | (between & partly)
        middle += between & ~partly
    return dict(
        cand=cand, scene_brighter=scene_brighter, light_brighter=light_brighter, lit=lit, middle=middle, usable=usable
    )


def main(cap, out):
    t = photo_tests(cap)
    cand, lit, middle, usable = t["cand"], t["lit"], t["middle"], t["usable"]
    bright = t["scene_brighter"] | t["light_brighter"]
    evidence = cand & (bright | ((usable > 0) & ((lit == 0) | (middle > MIDDLE_LIGHTS))))
    strict = cand & (bright | ((usable > 0) & (middle > MIDDLE_LIGHTS)))

    gt = cv2.imread(f"{cap}/gt/mask.png", 0) > 127
    depth = cv2.imread(f"{out}/depth.png", cv2.IMREAD_UNCHANGED)[: gt.shape[0]]
    missed = gt & ~(depth.reshape(gt.shape + (-1,)).sum(axis=2) > 0)
    inside = cv2.distanceTransform(gt.astype(np.uint8), cv2.DIST_L2, 3)
    holes = missed & (inside > 2)
    print(f"{cap}: object {gt.sum()} px, missed {missed.sum()} px, {holes.sum()} of them > 2 px inside")
    for name, mask in (("evidence", evidence), ("strict", strict)):
        for k in (0, 1, 2):
            e = cv2.erode(mask.astype(np.uint8), np.ones((2 * k + 1,) * 2, np.uint8)) > 0 if k else mask
            print(
                f"  {name:8s} eroded {k} px: {e.sum():6d} px, outside the object {(e & ~gt).sum():5d}, "
                f"missed covered {(e & missed).sum():5d}, holes covered {(e & holes).sum():5d}"
            )


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
