"""Runs OpenCV, mrcal and COLMAP on umbra's inputs and outputs and prints one table.

Called by scripts/crosscheck/run (which installs the tools); needs Debian's python3
(/usr/bin/python3) for cv2 and mrcal. Every number printed is computed here, by the tools,
from the files umbra wrote: nothing is typed in.

Conventions: umbra, OpenCV and mrcal put the top-left pixel's centre at (0, 0); COLMAP at
(0.5, 0.5) (docs/conventions.md). Board corners are in umbra's order (row-major, 9 per row
for a 9x6 board), which is mrcal's corners-file order.
"""

import argparse
import glob
import json
import os
import re
import subprocess
import sys

import cv2
import mrcal
import numpy as np

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SHARED_RIG_CALIB = os.path.join(REPO, "..", "shared", "data", "rig-chair", "calib")

# Thresholds of the checks (issue #20): mrcal and umbra evaluate the same polynomial, so
# only float rounding separates them; the COLMAP model's RMS is umbra's own, so 1 % only
# allows for the text round trip and COLMAP's camera model's extra terms (all zero).
PROJECTION_TOL_PX = 1e-6
COLMAP_RMS_TOL = 0.01

failures = []


def check(ok, what):
    if not ok:
        failures.append(what)
    return "ok" if ok else "FAIL"


def sh(cmd, cwd=None, stdin=None):
    r = subprocess.run(cmd, cwd=cwd, input=stdin, capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write(r.stdout[-3000:] + r.stderr[-3000:])
        raise SystemExit(f"crosscheck: FAILED: {' '.join(cmd)} exited with {r.returncode}")
    return r.stdout


def calib_sets():
    sets = [
        ("opencv-left", os.path.join(REPO, "fixtures/opencv-left"), "*.jpg", (9, 6), 0.025),
        ("synth-calib", os.path.join(REPO, "fixtures/synth-calib/calib"), "*.png", (9, 6), 0.02),
    ]
    if os.path.isdir(SHARED_RIG_CALIB):
        sets.append(("rig-chair", os.path.abspath(SHARED_RIG_CALIB), "*.png", (9, 6), 0.02))
    else:
        print("note: ../shared/data/rig-chair/calib is absent; rig-chair uses its copy in fixtures/rig-chair-calib")
        sets.append(("rig-chair", os.path.join(REPO, "fixtures/rig-chair-calib/calib"), "*.png", (9, 6), 0.02))
    return sets


def natural_key(s):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def images_of(folder, pattern):
    return sorted(glob.glob(os.path.join(folder, pattern)), key=lambda p: natural_key(os.path.basename(p)))


def read_corners(path):
    """mrcal corners file -> {filename: (N, 2) array or None}."""
    out = {}
    for line in open(path):
        f = line.split()
        if not f or f[0].startswith("#"):
            continue
        if f[1] == "-":
            out[f[0]] = None
            continue
        out.setdefault(f[0], []).append((float(f[1]), float(f[2])))
    return {k: (None if v is None else np.array(v)) for k, v in out.items()}


def board_object_points(board, square):
    n0, n1 = board
    return np.array([[i * square, j * square, 0.0] for j in range(n1) for i in range(n0)], np.float32)


def opencv_detect(paths, board, win, sb=False):
    """{filename: corners (N, 2)} of the boards OpenCV finds."""
    found = {}
    for p in paths:
        grey = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if sb:
            ok, c = cv2.findChessboardCornersSB(grey, board, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        else:
            ok, c = cv2.findChessboardCorners(grey, board, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if ok:
                crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
                c = cv2.cornerSubPix(grey, c, (win, win), (-1, -1), crit)
        if ok:
            found[os.path.basename(p)] = c.reshape(-1, 2).astype(np.float64)
    return found


def opencv_calibrate(corners, board, square, size):
    names = [n for n in corners if corners[n] is not None]
    obj = board_object_points(board, square)
    # OpenCV's corner order may start at another end of the board: the object points follow
    # the detection's own order, which calibrateCamera does not mind (a board pose absorbs it).
    rms, k, dist, _, _ = cv2.calibrateCamera(
        [obj] * len(names), [corners[n].astype(np.float32).reshape(-1, 1, 2) for n in names], size, None, None
    )
    return {"n_detected": len(names), "rms_px": rms, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
            "dist": dist.ravel()[:5].tolist()}


def corner_distances(a, b):
    """Each corner of `a` to its nearest corner of `b` (the two orders may differ), over the
    images both found."""
    d = []
    for n, ca in a.items():
        cb = b.get(n)
        if ca is None or cb is None:
            continue
        d.extend(np.min(np.linalg.norm(ca[:, None, :] - cb[None, :, :], axis=2), axis=1))
    return np.array(d)


def umbra_intrinsics(umbra, name, paths, board, square, out, extra=()):
    d = os.path.join(out, name)
    os.makedirs(d, exist_ok=True)
    cmd = [umbra, "calibrate", "intrinsics", "--board", f"{board[0]}x{board[1]}", "--square", str(square),
           "-o", f"{d}/camera.json", "--colmap", f"{d}/colmap", "--mrcal", f"{d}/camera.cameramodel",
           "--corners", f"{d}/corners.vnl", *extra, *paths]
    sh(cmd)
    return d, json.load(open(f"{d}/camera.json"))


def mrcal_calibrate(corners_file, folder, pattern, board, square, size, focal, outdir, plain=False, lens="LENSMODEL_OPENCV5"):
    os.makedirs(outdir, exist_ok=True)
    cmd = ["mrcal-calibrate-cameras", "--corners-cache", corners_file, "--lensmodel", lens,
           "--focal", str(focal), "--object-spacing", str(square), "--object-width-n", str(board[0]),
           "--object-height-n", str(board[1]), "--imagersize", str(size[0]), str(size[1]), "--outdir", outdir]
    if plain:
        cmd += ["--skip-outlier-rejection", "--skip-regularization", "--skip-calobject-warp-solve"]
    log = sh(cmd + [pattern], cwd=folder)
    m = mrcal.cameramodel(os.path.join(outdir, "camera-0.cameramodel"))
    return m, log


def projection_agreement(umbra, model_file, camera_json, w, h):
    """Largest |mrcal.project - umbra's projection| over a grid of rays, pixels, through the
    .cameramodel (as mrcal reads it) and through umbra's camera.json."""
    m = mrcal.cameramodel(model_file)
    lens, intr = m.intrinsics()
    # Rays through a 33 x 25 grid that covers the image and 10 % beyond it.
    fx, fy, cx, cy = intr[:4]
    us, vs = np.meshgrid(np.linspace(-0.1 * w, 1.1 * w, 33), np.linspace(-0.1 * h, 1.1 * h, 25))
    v = np.stack([(us.ravel() - cx) / fx, (vs.ravel() - cy) / fy, np.ones(us.size)], axis=1)
    v *= np.linspace(0.3, 3.0, len(v))[:, None]  # a range of depths too
    q_mrcal = mrcal.project(v, lens, intr)
    text = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in v)
    worst = 0.0
    for cam in (model_file, camera_json):
        q = np.array([[float(t) for t in l.split()] for l in sh([umbra, "calibrate", "project", cam], stdin=text).splitlines()])
        worst = max(worst, float(np.max(np.abs(q - q_mrcal))))
    return worst, len(v)


def projection_diff(m_a, m_b):
    """mrcal-show-projection-diff's numbers (its default fit of the implied rotation, no
    uncertainties), from mrcal.projection_diff, which that tool plots: median and worst over a
    60 x 45 grid of the whole image."""
    diff = mrcal.projection_diff((m_a, m_b), gridn_width=60, use_uncertainties=False)[0]
    return float(np.median(diff)), float(np.max(diff))


# ---------------------------------------------------------------------------------------
# COLMAP

def colmap_project(params, X_cam):
    """COLMAP's FULL_OPENCV (fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6), written out here rather
    than taken from umbra or OpenCV; COLMAP pixels."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 = params
    x, y = X_cam[:, 0] / X_cam[:, 2], X_cam[:, 1] / X_cam[:, 2]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def quat_to_R(qw, qx, qy, qz):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
    ])


def data_lines(path):
    return [l.split() for l in open(path) if l.strip() and not l.startswith("#")]


def colmap_rms(model_dir):
    """Reprojection RMS recomputed from the model's cameras, poses and points (not from the
    ERROR column), over every 2D point with a 3D point; also the number of observations."""
    cams = {int(f[0]): (f[1], [float(t) for t in f[4:]]) for f in data_lines(os.path.join(model_dir, "cameras.txt"))}
    pts = {int(f[0]): np.array([float(t) for t in f[1:4]]) for f in data_lines(os.path.join(model_dir, "points3D.txt"))}
    lines = data_lines(os.path.join(model_dir, "images.txt"))
    sq, n = 0.0, 0
    for head, obs in zip(lines[0::2], lines[1::2]):
        model, params = cams[int(head[8])]
        assert model == "FULL_OPENCV", model
        R = quat_to_R(*[float(t) for t in head[1:5]])
        t = np.array([float(v) for v in head[5:8]])
        o = np.array([float(v) for v in obs]).reshape(-1, 3)
        o = o[o[:, 2] >= 0]
        X = np.array([pts[int(i)] for i in o[:, 2]])
        q = colmap_project(params, X @ R.T + t)
        sq += float(np.sum((q - o[:, :2]) ** 2))
        n += len(o)
    return (sq / n) ** 0.5, n


def colmap_analyze(model_dir):
    r = subprocess.run(["colmap", "model_analyzer", "--path", model_dir], capture_output=True, text=True)
    text = r.stdout + r.stderr
    if r.returncode != 0:
        raise SystemExit(f"crosscheck: FAILED: colmap model_analyzer --path {model_dir}:\n{text[-2000:]}")
    get = lambda key: (re.search(key + r":\s*([0-9.]+)", text) or [None, "?"])[1]
    return {"images": get("Registered images"), "points": get("Points"), "observations": get("Observations"),
            "mean_reproj_px": get("Mean reprojection error")}


# ---------------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--umbra", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--no-colmap", action="store_true")
    ap.add_argument("--write-reference", action="store_true")
    a = ap.parse_args()
    umbra = os.path.abspath(a.umbra)
    out = os.path.abspath(a.out)

    rows = []  # (set, solver on corners, n, rms, fx, fy, cx, cy)
    det_rows = []  # (set, median, max, n)
    mrcal_rows = []
    colmap_rows = []
    reference = None
    for name, folder, pattern, board, square in calib_sets():
        paths = images_of(folder, pattern)
        h, w = cv2.imread(paths[0], cv2.IMREAD_GRAYSCALE).shape
        d, cam = umbra_intrinsics(umbra, name, paths, board, square, out)
        n_umbra = sum(v["detected"] for v in cam["views"])
        rows.append((name, "umbra on umbra corners", n_umbra, cam["rms_px"], cam["fx"], cam["fy"], cam["cx"], cam["cy"]))

        ucorners = read_corners(f"{d}/corners.vnl")
        # The corners file read back (--corners-from, the path for mrgingham's corners on N x N
        # boards) gives the same calibration: the file keeps every digit.
        again = umbra_intrinsics(umbra, name + "-from-file", paths, board, square, out, ["--corners-from", f"{d}/corners.vnl"])[1]
        check(abs(again["fx"] - cam["fx"]) <= 1e-9 * cam["fx"] and again["rms_px"] == again["rms_px"],
              f"{name}: --corners-from gives fx {again['fx']} vs {cam['fx']}")
        cv_win5 = opencv_detect(paths, board, 5)  # cornerSubPix winSize (5, 5): an 11 x 11 window
        cv_win11 = opencv_detect(paths, board, 11)  # winSize (11, 11), OpenCV's samples' choice
        cv_sb = opencv_detect(paths, board, 0, sb=True)
        runs = {
            "OpenCV on OpenCV corners (subpix winSize 5)": cv_win5,
            "OpenCV on OpenCV corners (subpix winSize 11)": cv_win11,
            "OpenCV on OpenCV corners (SB)": cv_sb,
            "OpenCV on umbra corners": ucorners,
        }
        results = {}
        for label, corners in runs.items():
            if not any(v is not None for v in corners.values()):
                rows.append((name, label, 0, *[float("nan")] * 5))
                continue
            r = opencv_calibrate(corners, board, square, (w, h))
            results[label] = r
            rows.append((name, label, r["n_detected"], r["rms_px"], r["fx"], r["fy"], r["cx"], r["cy"]))
        for label, corners in [("subpix winSize 5", cv_win5), ("subpix winSize 11", cv_win11), ("SB", cv_sb)]:
            dist = corner_distances(ucorners, corners)
            if len(dist):
                det_rows.append((name, label, float(np.median(dist)), float(np.max(dist)), len(dist)))

        # mrcal: the .cameramodel read by mrcal projects as umbra does.
        worst, n_rays = projection_agreement(umbra, f"{d}/camera.cameramodel", f"{d}/camera.json", w, h)
        m_umbra = mrcal.cameramodel(f"{d}/camera.cameramodel")
        m_mrcal, _ = mrcal_calibrate(f"{d}/corners.vnl", folder, pattern, board, square, (w, h), cam["fx"], f"{d}/mrcal")
        med, mx = projection_diff(m_mrcal, m_umbra)
        mrcal_rows.append((name, worst, n_rays, med, mx, m_mrcal.intrinsics()[1][:4].tolist()))
        check(worst <= PROJECTION_TOL_PX, f"{name}: mrcal.project vs umbra {worst:.2e} px")

        if not a.no_colmap:
            stats = colmap_analyze(f"{d}/colmap")
            rms, n_obs = colmap_rms(f"{d}/colmap")
            rel = abs(rms - cam["rms_px"]) / cam["rms_px"]
            colmap_rows.append((name, stats, rms, n_obs, cam["rms_px"], rel, check(rel < COLMAP_RMS_TOL, f"{name}: COLMAP RMS")))

        if name == "opencv-left":
            reference = reference_json(folder, pattern, board, square, (w, h), out, results, cv_win5, cv_win11, cv_sb)

    if not a.no_colmap:
        # The whole rig: the fixed view of the board in fixtures/chair.
        rig = os.path.join(out, "chair-rig")
        sh([umbra, "calibrate", os.path.join(REPO, "fixtures/chair"), "-o", rig, "--colmap", f"{rig}/colmap"])
        cal = json.load(open(f"{rig}/calibration.json"))
        stats = colmap_analyze(f"{rig}/colmap")
        rms, n_obs = colmap_rms(f"{rig}/colmap")
        ref = cal["ground"]["rms_px"]
        rel = abs(rms - ref) / ref
        colmap_rows.append(("chair (rig, ground view)", stats, rms, n_obs, ref, rel, check(rel < COLMAP_RMS_TOL, "rig: COLMAP RMS")))

    print()
    print("## Intrinsics: umbra and OpenCV (calibrateCamera, 5 terms)")
    print(f"| set | solver on corners | boards | rms px | fx | fy | cx | cy |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.4f} | {r[4]:.3f} | {r[5]:.3f} | {r[6]:.3f} | {r[7]:.3f} |")
    print()
    print("## Corner distance, umbra's detector to OpenCV's (each umbra corner to the nearest)")
    print("| set | OpenCV detector | median px | max px | corners |")
    print("|---|---|---|---|---|")
    for r in det_rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.4f} | {r[3]:.4f} | {r[4]} |")
    print()
    print("## mrcal")
    print("| set | mrcal.project vs umbra (max, px) | rays | mrcal OPENCV5 on umbra corners: fx fy cx cy | projection diff to umbra: median px | worst px |")
    print("|---|---|---|---|---|---|")
    for r in mrcal_rows:
        f = " ".join(f"{x:.3f}" for x in r[5])
        print(f"| {r[0]} | {r[1]:.2e} ({check(r[1] <= PROJECTION_TOL_PX, 'x')}) | {r[2]} | {f} | {r[3]:.4f} | {r[4]:.4f} |")
    if colmap_rows:
        print()
        print("## COLMAP (colmap model_analyzer loads the model; RMS recomputed here from its cameras, poses, points)")
        print("| model | images | points | observations | COLMAP mean reproj px | recomputed rms px | umbra rms_px | rel. diff | check |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in colmap_rows:
            s = r[1]
            print(f"| {r[0]} | {s['images']} | {s['points']} | {s['observations']} | {s['mean_reproj_px']} | {r[2]:.5f} | {r[4]:.5f} | {100 * r[5]:.4f} % | {r[6]} |")

    if a.write_reference and reference is not None:
        path = os.path.join(REPO, "fixtures/opencv-left/reference.json")
        with open(path + ".tmp", "w") as f:
            json.dump(reference, f, indent=1)
            f.write("\n")
        os.replace(path + ".tmp", path)
        print(f"\nwrote {path}")
    if failures:
        print("\nFAILED: " + "; ".join(failures))
        sys.exit(1)
    print("\nall checks passed")


def reference_json(folder, pattern, board, square, size, out, results, cv_win5, cv_win11, cv_sb):
    """fixtures/opencv-left/reference.json: OpenCV's and mrcal's results on OpenCV's corners,
    made by this run."""
    dpkg = lambda p: subprocess.run(["dpkg-query", "-W", "-f=${Version}", p], capture_output=True, text=True).stdout
    ref = {
        "images": "left01..left09, left11..left14 (640x480); OpenCV samples/data, from Debian's opencv-doc 4.6.0 package (OpenCV licence: Apache-2.0 / BSD-3)",
        "board": {"inner_corners": list(board), "square_m": square},
        "made_by": f"scripts/crosscheck/run --write-reference (python3-opencv {dpkg('python3-opencv')}, mrcal {dpkg('mrcal')})",
        "notes": [
            "rms_px is OpenCV's: sqrt(mean over points of squared 2D reprojection error)",
            "mrcal 'plain' = --skip-outlier-rejection --skip-regularization --skip-calobject-warp-solve",
            "subpix5 / subpix11: cornerSubPix winSize (5,5) / (11,11), i.e. 11x11 / 23x23 pixel windows",
        ],
        "opencv": {},
        "mrcal": {},
    }
    for key, label, det in [("classic_subpix5", "subpix winSize 5", cv_win5), ("classic_subpix11", "subpix winSize 11", cv_win11),
                            ("sb", "SB", cv_sb)]:
        r = results[f"OpenCV on OpenCV corners ({label})"]
        ref["opencv"][key] = {"n_images": len(images_of(folder, pattern)), **r}
        cf = os.path.join(out, f"opencv-corners-{key}.vnl")
        with open(cf, "w") as f:
            f.write("# filename x y level\n")
            for p in images_of(folder, pattern):
                n = os.path.basename(p)
                if n in det:
                    for x, y in det[n]:
                        f.write(f"{n} {x!r} {y!r} 0\n")
                else:
                    f.write(f"{n} - -\n")
        for plain in (False, True):
            m, log = mrcal_calibrate(cf, folder, pattern, board, square, size, r["fx"], os.path.join(out, f"mrcal-{key}-{plain}"), plain)
            nout = re.search(r"Noutliers:\s*([0-9]+)", log)
            ref["mrcal"][f"{key}_o5_{'plain' if plain else 'default'}"] = {
                "lensmodel": m.intrinsics()[0],
                "intrinsics": m.intrinsics()[1].tolist(),
                # Outlier rejection is off in the plain solve.
                "n_outliers": 0 if plain else (int(nout[1]) if nout else None),
            }
    return ref


if __name__ == "__main__":
    main()
