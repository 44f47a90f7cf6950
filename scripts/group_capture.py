#!/usr/bin/env python3
"""Turns a one-light capture into a grouped one (issue 22): each new lights/ photo is the
linear sum of K one-light photos, `[lights] groups` is added to capture.toml.

    scripts/group_capture.py SRC DST [--k 2]

Photo i of DST holds the lights i, i + N/K, ... of SRC (as `umbra synth --groups K`). In
linear light, with D the dark frame (room light, in every photo; 0 without dark.<ext>):
P_i = D + sum_j (L_j - D), encoded back as 8-bit sRGB PNG (clipped at white: the script says
how many samples). Only 8-bit sRGB PNG captures are handled (what rig captures hold). lightcal/,
calib/, gt/ and the other files are copied unchanged: calibration stays per light.
"""
import argparse
import re
import shutil
from pathlib import Path

import numpy as np
from PIL import Image


def to_linear(u8):
    v = u8.astype(np.float64) / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def to_srgb_u8(lin):
    v = np.clip(lin, 0.0, 1.0)
    s = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def natural_key(p):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--k", type=int, default=2, help="lights per photo")
    a = ap.parse_args()
    toml = (a.src / "capture.toml").read_text()
    if 'encoding = "linear"' in toml:
        raise SystemExit(f"{a.src}/capture.toml: linear captures are not handled")
    if re.search(r"^\s*groups\s*=", toml, re.M):
        raise SystemExit(f"{a.src}/capture.toml: already has groups")
    photos = sorted((a.src / "lights").glob("*.png"), key=natural_key)
    n = len(photos)
    if a.k < 1 or n % a.k:
        raise SystemExit(f"{a.src}/lights: {n} photos do not split into groups of {a.k}")
    g = n // a.k
    groups = [[i + m * g for m in range(a.k)] for i in range(g)]
    if a.dst.exists():
        raise SystemExit(f"{a.dst}: exists")
    shutil.copytree(a.src, a.dst, ignore=shutil.ignore_patterns("lights"))
    (a.dst / "lights").mkdir()
    dark_path = a.src / "dark.png"
    dark = to_linear(np.array(Image.open(dark_path))) if dark_path.exists() else None
    clipped = 0
    for i, grp in enumerate(groups):
        lin = [to_linear(np.array(Image.open(photos[j]))) for j in grp]
        total = dark.copy() if dark is not None else np.zeros_like(lin[0])
        for im in lin:
            total += im - (dark if dark is not None else 0.0)
        clipped += int((total > 1.0).sum())
        Image.fromarray(to_srgb_u8(total)).save(a.dst / "lights" / f"g{i:03d}.png")
    line = "groups = [" + ", ".join("[" + ", ".join(map(str, grp)) + "]" for grp in groups) + "]\n"
    # The key goes at the end of the [lights] table, before the next table.
    out, in_lights, done = [], False, False
    for ln in toml.splitlines(keepends=True):
        starts_table = ln.lstrip().startswith("[")
        if in_lights and starts_table and not done:
            out.append(line)
            done = True
        if starts_table:
            in_lights = ln.strip() == "[lights]"
        out.append(ln)
    if not done:
        out.append(("\n[lights]\n" if "[lights]" not in toml else "") + line)
    (a.dst / "capture.toml").write_text("".join(out))
    print(f"{a.dst}: {g} photos of {a.k} lights, {clipped} samples clipped at white")


if __name__ == "__main__":
    main()
