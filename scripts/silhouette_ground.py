#!/usr/bin/env python3
"""Counts, per capture of LIST (one capture folder per line), the pixels that the silhouette's
ground give-back (`capture::silhouette`) takes out of the grown silhouette, under umbra's test
and two looser ones, and how many of them are object pixels (`gt/mask.png`).

A measurement for docs/masks.md ("Silhouette"), not a stage of umbra. The per-pixel tests are
`photo_tests` of scripts/object_evidence.py; the closing, hole filling and 2-px growth are
repeated here with SciPy (a cross for the growth). Needs numpy, scipy and OpenCV.

    scripts/silhouette_ground.py LIST
"""
import os
import sys

import cv2
import numpy as np
from scipy import ndimage as ndi

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from object_evidence import MIDDLE_LIGHTS, photo_tests  # noqa: E402


def main(list_path):
    caps = [l.strip() for l in open(list_path) if l.strip()]
    for cap in caps:
        t = photo_tests(cap)
        cand, lit, mid, usable = t["cand"], t["lit"], t["middle"], t["usable"]
        bri, scene_bri = t["light_brighter"], t["scene_brighter"]
        gt = cv2.imread(f"{cap}/gt/mask.png", 0) > 127
        ev = cand & (scene_bri | bri | ((usable > 0) & ((lit == 0) | (mid > MIDDLE_LIGHTS))))
        obj = ev | (ndi.binary_dilation(ev, np.ones((3, 3))) & cand)
        cross = ndi.generate_binary_structure(2, 1)
        sil = ndi.binary_dilation(ndi.binary_fill_holes(obj), cross, iterations=2)
        variants = [
            ("umbra's test", (~cand) & (mid == 0) & ~bri & (lit > 0)),
            ("one light between", (~cand) & (mid <= 1) & ~bri & (lit > 0)),
            ("without scene", (mid == 0) & ~bri & (lit > 0) & ~scene_bri),
        ]
        for name, ground in variants:
            print(
                "%-20s %-18s object %5d px, given back %5d px, of them object %3d px"
                % (os.path.basename(cap.rstrip("/")), name, gt.sum(), (ground & sil & ~gt).sum(), (ground & sil & gt).sum())
            )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
