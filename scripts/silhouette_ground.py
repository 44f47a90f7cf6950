#!/usr/bin/env python3
"""Counts, per capture of LIST (one capture folder per line), the pixels that the silhouette's
ground give-back (`capture::silhouette`) would take out of the grown silhouette, under three
variants of the test, and how many of them are object pixels (`gt/mask.png`).

The tests are those of src/capture/silhouette.rs, repeated in NumPy (sRGB 8-bit photos; the
3x3 means at the border use the nearest pixel, where umbra clips the window). Needs numpy,
scipy and pillow.
"""
import glob
import sys

import numpy as np
from PIL import Image
from scipy import ndimage as ndi


def lin(p):
    a = np.asarray(Image.open(p).convert("RGB")).astype(np.float32) / 255
    a = np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)
    return a @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def one(cap):
    g = lin(glob.glob(cap + "/ground.*")[0])
    s = lin(glob.glob(cap + "/scene.*")[0])
    dp = glob.glob(cap + "/dark.*")
    d = lin(dp[0]) if dp else 0 * g
    lights = [lin(p) for p in sorted(glob.glob(cap + "/lights/*"))]
    cal = [lin(p) for p in sorted(glob.glob(cap + "/lightcal/*"))]
    gt = np.asarray(Image.open(cap + "/gt/mask.png").convert("L")) > 127
    cand = np.abs(g - s) > 0.15 * np.maximum(np.maximum(g, s), 0.02)
    box = lambda a: ndi.uniform_filter(np.maximum(a, 0), 3, mode="nearest")
    floor = (8 / 255) / 12.92
    q, usable = [], []
    for l, c in zip(lights, cal):
        cc, ll = box(c - d), box(l - d)
        u = cc >= floor
        q.append(np.where(u, ll / np.maximum(cc, 1e-9), 0))
        usable.append(u)
    return g, s, np.array(q), np.array(usable), gt, cand


def main():
    caps = [l.strip() for l in open(sys.argv[1]) if l.strip()]
    for cap in caps:
        g, s, q, u, gt, cand = one(cap)
        bri = (u & (q > 1.25)).any(0)
        lit = (u & (q > 0.85)).sum(0)
        mid = (u & (q <= 0.85) & (q > 0.3)).sum(0)
        ev = cand & ((s > g * 1.15) | bri | ((u.sum(0) > 0) & ((lit == 0) | (mid > 2))))
        obj = ev | (ndi.binary_dilation(ev, np.ones((3, 3))) & cand)
        cross = ndi.generate_binary_structure(2, 1)
        sil = ndi.binary_dilation(ndi.binary_fill_holes(obj), cross, iterations=2)
        variants = [
            ("umbra's test", (~cand) & (mid == 0) & ~bri & (lit > 0)),
            ("one light between", (~cand) & (mid <= 1) & ~bri & (lit > 0)),
            ("without scene", (mid == 0) & ~bri & (lit > 0) & ~(s > g * 1.15)),
        ]
        for name, ground in variants:
            print(
                "%-20s %-18s object %5d px, given back %5d px, of them object %3d px"
                % (cap.rstrip("/").split("/")[-1], name, gt.sum(), (ground & sil & ~gt).sum(), (ground & sil & gt).sum())
            )


if __name__ == "__main__":
    main()
