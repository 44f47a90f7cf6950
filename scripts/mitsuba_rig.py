#!/usr/bin/env python3
"""Path-traced rigs for validation: a new object on a path-traced rig's board, with the same
camera, lights and calibration photos, rendered with Mitsuba 3 (interreflection included).

    pip install mitsuba==3.9.1 numpy pillow
    scripts/mitsuba_rig.py ../shared/data/rig-chair OUT --object knot [--material glossy]

Objects (`--object`): chair (the base rig's own mesh: renders the base rig again, the check
of this script), knot (a (2, 3) torus knot tube standing on the board), two (a box beside a
sphere, the box shadowing it), blob (a lump with smooth bumps). Materials (`--material`):
diffuse (albedo `--albedo`, 0.6), mottled (an albedo of 0.15 to 0.75 in spots of 3 to 25
mm), glossy (Mitsuba's roughplastic, GGX alpha 0.08, the diffuse albedo under a dielectric
coat). Meshes are finely tessellated and rendered with face normals, as the truth is.

The base rig's `calib/`, `lightcal/` (pins, no object) and `ground.png` are copied, and its
`capture.toml` with a new `[object]` bound (1.2 times the mesh's extent from its box centre,
the base rig's rule). What shows the object is rendered as the base rig's gt/truth.json
records it was made: `lights/` (one point light of 1 W/sr each, a constant environment of
the recorded ambient radiance, path tracing to depth 3, 64 stratified samples, box filter),
`dark.png` (the environment alone), `scene.png` (an environment of radiance 1), each 8-bit
`clip(round(255 srgb(exposure L) + N(0, 1)))`. Truth in `gt/`: depth.exr (camera z of one
ray through each pixel centre), normal.exr (camera frame, toward the camera), mask.png,
shadow/NNN.png (the seen point unoccluded toward light NNN and facing it), mesh.obj (board
frame), truth.json (the base's, with the new objects and bound).

Checked against the base: `--object chair` on rig-chair reproduces its lights/000.png to a
mean absolute difference of 1.56 (8-bit; two noise draws alone give about 1.1), its
gt/mask.png to 1 pixel, gt/normal.exr exactly, gt/depth.exr exactly on the object; the
base's board lies 0.6 mm nearer the camera than the plane z = 0 drawn here, and its outline
differs by a 1-pixel line. The llvm variants of Mitsuba fail on some CPUs, so scalar_rgb is
used (about 3 minutes a capture on 2 cores).
"""

import argparse
import json
import math
import os
import shutil
import sys

import numpy as np

import mitsuba as mi

mi.set_variant("scalar_rgb")


def srgb(x):
    x = np.clip(x, 0.0, None)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_8bit(radiance, exposure, rng):
    v = 255.0 * srgb(exposure * radiance) + rng.normal(0.0, 1.0, radiance.shape)
    return np.clip(np.round(v), 0, 255).astype(np.uint8)


def write_png(path, a):
    from PIL import Image

    tmp = path + ".tmp.png"
    Image.fromarray(a).save(tmp)
    os.replace(tmp, path)


# ---- meshes (board frame, metres, outward faces) ----

def tube(curve, radius, ring=16):
    """A closed tube around the closed curve (N x 3)."""
    n = len(curve)
    tang = np.roll(curve, -1, 0) - np.roll(curve, 1, 0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # parallel transport of a normal frame
    ref = np.array([0.0, 0.0, 1.0])
    nrm = np.cross(tang[0], ref)
    nrm /= np.linalg.norm(nrm)
    frames = []
    for i in range(n):
        nrm = nrm - tang[i] * nrm.dot(tang[i])
        nrm /= np.linalg.norm(nrm)
        frames.append((nrm.copy(), np.cross(tang[i], nrm)))
    # the transported frame comes back twisted by some angle; spread that twist along the
    # curve so that the last ring meets the first without a seam
    last = nrm - tang[0] * nrm.dot(tang[0])
    last /= np.linalg.norm(last)
    a0, b0 = frames[0]
    twist = math.atan2(last.dot(b0), last.dot(a0))
    for i in range(n):
        a, b = frames[i]
        r = -twist * i / n
        frames[i] = (math.cos(r) * a + math.sin(r) * b, -math.sin(r) * a + math.cos(r) * b)
    verts = []
    for i in range(n):
        a, b = frames[i]
        for k in range(ring):
            t = 2 * math.pi * k / ring
            verts.append(curve[i] + radius * (math.cos(t) * a + math.sin(t) * b))
    faces = []
    for i in range(n):
        j = (i + 1) % n
        for k in range(ring):
            k2 = (k + 1) % ring
            faces.append((i * ring + k, j * ring + k, j * ring + k2))
            faces.append((i * ring + k, j * ring + k2, i * ring + k2))
    v = np.array(verts)
    f = np.array(faces)
    return orient_outward(v, f, curve)


def orient_outward(v, f, centres=None):
    """Flip faces whose normal points toward the centre line (tube) or the centroid."""
    out = []
    c0 = v.mean(0)
    for tri in f:
        p = v[list(tri)]
        nrm = np.cross(p[1] - p[0], p[2] - p[0])
        m = p.mean(0)
        if centres is not None:
            c = centres[np.argmin(np.linalg.norm(centres - m, axis=1))]
        else:
            c = c0
        out.append(tri if nrm.dot(m - c) >= 0 else tri[::-1])
    return v, np.array(out)


def sphere(centre, radius, n=192, bumps=None, rng=None):
    th = np.linspace(0, math.pi, n // 2 + 1)
    ph = np.linspace(0, 2 * math.pi, n, endpoint=False)
    verts = []
    for t in th:
        for p in ph:
            verts.append([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])
    d = np.array(verts)
    r = np.full(len(d), radius)
    if bumps is not None:
        for amp, freq in bumps:
            k = rng.normal(size=3)
            k /= np.linalg.norm(k)
            phase = rng.uniform(0, 2 * math.pi)
            r = r + amp * radius * np.sin(freq * d @ k + phase)
    v = centre + d * r[:, None]
    faces = []
    rows = len(th)
    for i in range(rows - 1):
        for j in range(n):
            a = i * n + j
            b = i * n + (j + 1) % n
            c = (i + 1) * n + j
            e = (i + 1) * n + (j + 1) % n
            faces.append((a, c, e))
            faces.append((a, e, b))
    f = np.array(faces)
    # drop the degenerate faces at the poles
    keep = []
    for tri in f:
        p = v[list(tri)]
        if np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0])) > 1e-14:
            keep.append(tri)
    return orient_outward(v, np.array(keep))


def box(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    q = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    f = []
    for a, b, c, d in q:
        f += [(a, b, c), (a, c, d)]
    return orient_outward(v, np.array(f))


def yaw(v, deg, about):
    a = math.radians(deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    return (v - about) @ rz.T + about


def read_obj(path):
    v, f = [], []
    for line in open(path):
        s = line.split()
        if not s:
            continue
        if s[0] == "v":
            v.append([float(x) for x in s[1:4]])
        elif s[0] == "f":
            idx = [int(x.split("/")[0]) - 1 for x in s[1:]]
            for k in range(1, len(idx) - 1):
                f.append((idx[0], idx[k], idx[k + 1]))
    return np.array(v), np.array(f)


def make_objects(kind, base, rng):
    at = np.array([0.08, 0.05, 0.0])
    if kind == "chair":
        return [read_obj(os.path.join(base, "gt", "mesh.obj"))]
    if kind == "knot":
        t = np.linspace(0, 2 * math.pi, 960, endpoint=False)
        p, q = 2, 3
        r = 0.026 + 0.012 * np.cos(q * t)
        c = np.stack([r * np.cos(p * t), r * np.sin(p * t), 0.012 * np.sin(q * t)], 1)
        # stand it up: the knot's plane tilted 60 deg about x, then its lowest point on the board
        a = math.radians(60)
        rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        c = c @ rx.T
        v, f = tube(c, 0.009, ring=64)
        shift = at + np.array([0, 0, -v[:, 2].min()])
        v = yaw(v + shift, 30, at)
        return [(v, f)]
    if kind == "two":
        b = box(at + np.array([-0.045, -0.02, 0.0]), at + np.array([-0.01, 0.015, 0.07]))
        b = (yaw(b[0], 20, at), b[1])
        s = sphere(at + np.array([0.03, 0.01, 0.028]), 0.028, n=192)
        return [b, s]
    if kind == "blob":
        v, f = sphere(at + np.array([0, 0, 0.04]), 0.042, n=192,
                      bumps=[(0.10, 4.0), (0.05, 8.0), (0.025, 13.0)], rng=rng)
        v[:, 2] -= v[:, 2].min()
        v[:, 2] *= 0.9
        return [(v, f)]
    raise SystemExit(f"unknown object {kind!r}")


def mottle(v, rng):
    """Albedo 0.15..0.75 in spots of 3 to 25 mm (a sum of random plane waves)."""
    s = np.zeros(len(v))
    for freq in (250.0, 500.0, 1000.0):
        for _ in range(3):
            k = rng.normal(size=3)
            k /= np.linalg.norm(k)
            s += np.sin(freq * v @ k + rng.uniform(0, 2 * math.pi)) / freq
    s = (s - s.min()) / (s.max() - s.min())
    return 0.15 + 0.6 * s


def write_ply(path, v, f, colour=None):
    with open(path, "w") as fh:
        fh.write("ply\nformat ascii 1.0\n")
        fh.write(f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n")
        if colour is not None:
            # floats: Mitsuba reads uchar colours without scaling them to [0, 1]
            fh.write("property float red\nproperty float green\nproperty float blue\n")
        fh.write(f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
        for i, p in enumerate(v):
            if colour is None:
                fh.write(f"{p[0]:.8f} {p[1]:.8f} {p[2]:.8f}\n")
            else:
                c = colour[i]
                fh.write(f"{p[0]:.8f} {p[1]:.8f} {p[2]:.8f} {c:.5f} {c:.5f} {c:.5f}\n")
        for tri in f:
            fh.write(f"3 {tri[0]} {tri[1]} {tri[2]}\n")


def board_texture(board, px_per_m=4000):
    s = board["square"]
    m = board["margin"]
    nx, ny = board["inner_corners"]
    x0, x1 = -s - m, nx * s + m
    y0, y1 = -s - m, ny * s + m
    w = int(round((x1 - x0) * px_per_m))
    h = int(round((y1 - y0) * px_per_m))
    xs = x0 + (np.arange(w) + 0.5) / px_per_m
    ys = y0 + (np.arange(h) + 0.5) / px_per_m
    X, Y = np.meshgrid(xs, ys)
    a = np.floor(X / s).astype(int)
    b = np.floor(Y / s).astype(int)
    inside = (a >= -1) & (a <= nx - 1) & (b >= -1) & (b <= ny - 1)
    alb = np.full(X.shape, board["albedo_margin"])
    black = inside & ((a + b) % 2 == 0)
    alb[inside & ~black] = board["albedo_white"]
    alb[black] = board["albedo_black"]
    return (x0, x1, y0, y1), alb


def build_scene(truth, objects_ply, material, env, point=None, spp=64, board_png=None, extent=None):
    x0, x1, y0, y1 = extent
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    sx, sy = (x1 - x0) / 2, (y1 - y0) / 2
    R = np.array(truth["R"])
    t = np.array(truth["t"])
    C = -R.T @ t
    z = R[2]
    ydown = R[1]
    K = np.array(truth["K"])
    W, H = truth["width"], truth["height"]
    fov = math.degrees(2 * math.atan(W / (2 * K[0][0])))
    table = truth["board"]["table_albedo"]
    d = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 3},
        "sensor": {
            "type": "perspective",
            "fov_axis": "x",
            "fov": fov,
            "principal_point_offset_x": -(K[0][2] + 0.5 - W / 2) / W,
            "principal_point_offset_y": -(K[1][2] + 0.5 - H / 2) / H,
            "near_clip": 0.01,
            "far_clip": 100.0,
            "to_world": mi.ScalarTransform4f().look_at(
                origin=C.tolist(), target=(C + z).tolist(), up=(-ydown).tolist()),
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "stratified", "sample_count": spp},
        },
        "board": {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().translate([cx, cy, 0.0]).scale([sx, sy, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {
                "type": "bitmap", "filename": board_png, "filter_type": "nearest",
                "raw": True, "wrap_mode": "clamp"}},
        },
        "table": {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().translate([0, 0, -0.0005]).scale(
                [truth["scene_config"]["board"]["table_half_size"]] * 2 + [1.0]),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": table}},
        },
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": env}},
    }
    for i, (path, albedo, has_colour) in enumerate(objects_ply):
        if has_colour:
            refl = {"type": "mesh_attribute", "name": "vertex_color"}
        else:
            refl = {"type": "rgb", "value": albedo}
        if material == "glossy":
            bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.08,
                    "int_ior": 1.49, "diffuse_reflectance": refl}
        else:
            bsdf = {"type": "diffuse", "reflectance": refl}
        d[f"obj{i}"] = {"type": "ply", "filename": path, "face_normals": True,
                        "bsdf": {"type": "twosided", "bsdf": bsdf}}
    if point is not None:
        d["light"] = {"type": "point", "position": list(point),
                      "intensity": {"type": "rgb", "value": 1.0}}
    return mi.load_dict(d)


def render(scene, spp):
    img = np.array(mi.render(scene, spp=spp))
    return img[..., :3].mean(-1)


def truth_maps(truth, scene_objects, lights_board):
    """Depth, normal, mask and shadow masks by casting one ray through each pixel centre."""
    R = np.array(truth["R"])
    t = np.array(truth["t"])
    K = np.array(truth["K"])
    W, H = truth["width"], truth["height"]
    C = -R.T @ t
    depth = np.zeros((H, W), np.float32)
    normal = np.zeros((H, W, 3), np.float32)
    mask = np.zeros((H, W), np.uint8)
    shadow = np.zeros((len(lights_board), H, W), np.uint8)
    Kinv = np.linalg.inv(K)
    lights = [np.array(p) for p in lights_board]
    for y in range(H):
        for x in range(W):
            dc = Kinv @ np.array([x, y, 1.0])
            db = R.T @ dc
            ray = mi.Ray3f(C.tolist(), (db / np.linalg.norm(db)).tolist())
            si = scene_objects.ray_intersect(ray)
            if not si.is_valid():
                continue
            p = np.array(si.p)
            n = np.array(si.n)
            if n.dot(db) > 0:
                n = -n
            depth[y, x] = (R @ p + t)[2]
            normal[y, x] = R @ n
            # objects with equal materials are merged into one shape whose id is empty
            mask[y, x] = 0 if si.shape.id() in ("board", "table") else 255
            for j, lp in enumerate(lights):
                to = lp - p
                dist = np.linalg.norm(to)
                to /= dist
                if n.dot(to) <= 0:
                    continue
                o = p + n * 1e-6
                if not scene_objects.ray_test(mi.Ray3f(o.tolist(), to.tolist(), dist * (1 - 1e-6))):
                    shadow[j, y, x] = 255
    return depth, normal, mask, shadow


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("base")
    ap.add_argument("out")
    ap.add_argument("--object", default="knot")
    ap.add_argument("--material", default="diffuse", choices=["diffuse", "mottled", "glossy"])
    ap.add_argument("--albedo", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--lights", type=int, default=None, help="render only the first N lights")
    a = ap.parse_args()
    truth = json.load(open(os.path.join(a.base, "gt", "truth.json")))
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out, exist_ok=False)
    for sub in ("calib", "lightcal"):
        shutil.copytree(os.path.join(a.base, sub), os.path.join(a.out, sub))
    shutil.copy(os.path.join(a.base, "ground.png"), a.out)
    gt = os.path.join(a.out, "gt")
    os.makedirs(os.path.join(gt, "shadow"))
    os.makedirs(os.path.join(a.out, "lights"))
    tmp = os.path.join(a.out, ".mitsuba")
    os.makedirs(tmp)

    objs = make_objects(a.object, a.base, rng)
    plys = []
    allv, allf, off = [], [], 0
    for i, (v, f) in enumerate(objs):
        colour = mottle(v, rng) if a.material == "mottled" else None
        path = os.path.join(tmp, f"obj{i}.ply")
        write_ply(path, v, f, colour)
        plys.append((path, a.albedo, colour is not None))
        allv.append(v)
        allf.append(f + off)
        off += len(v)
    V = np.concatenate(allv)
    F = np.concatenate(allf)
    with open(os.path.join(gt, "mesh.obj"), "w") as fh:
        fh.write(f"# {a.object} ({a.material}), board frame, metres, outward faces\n")
        for p in V:
            fh.write(f"v {p[0]:.7f} {p[1]:.7f} {p[2]:.7f}\n")
        for tri in F:
            fh.write(f"f {tri[0] + 1} {tri[1] + 1} {tri[2] + 1}\n")
    centre = (V.min(0) + V.max(0)) / 2
    radius = 1.2 * np.linalg.norm(V - centre, axis=1).max()

    extent, alb = board_texture(truth["board"])
    board_png = os.path.join(tmp, "board.exr")
    mi.Bitmap(np.repeat(alb[:, :, None], 3, 2).astype(np.float32)).write(board_png)

    rad = truth["radiometry"]
    expo = rad["exposure_lights"]
    amb = rad["ambient_radiance"]
    lights_board = truth["lights_board"][: a.lights] if a.lights else truth["lights_board"]
    for j, lp in enumerate(lights_board):
        s = build_scene(truth, plys, a.material, amb, point=lp, spp=a.spp, board_png=board_png,
                        extent=extent)
        img = render(s, a.spp)
        write_png(os.path.join(a.out, "lights", f"{j:03d}.png"), to_8bit(img, expo, rng))
        print(f"light {j} done", flush=True)
    s = build_scene(truth, plys, a.material, amb, spp=2 * a.spp, board_png=board_png, extent=extent)
    write_png(os.path.join(a.out, "dark.png"), to_8bit(render(s, 2 * a.spp), expo, rng))
    s = build_scene(truth, plys, a.material, 1.0, spp=2 * a.spp, board_png=board_png, extent=extent)
    write_png(os.path.join(a.out, "scene.png"),
              to_8bit(render(s, 2 * a.spp), rad["exposure_ground_calib"], rng))

    depth, normal, mask, shadow = truth_maps(truth, s, lights_board)
    mi.Bitmap(depth[:, :, None]).write(os.path.join(gt, "depth.exr"))
    mi.Bitmap(normal, pixel_format=mi.Bitmap.PixelFormat.RGB).write(os.path.join(gt, "normal.exr"))
    write_png(os.path.join(gt, "mask.png"), mask)
    for j in range(len(lights_board)):
        write_png(os.path.join(gt, "shadow", f"{j:03d}.png"), shadow[j])

    toml = open(os.path.join(a.base, "capture.toml")).read()
    head, sep, _ = toml.partition("[object]")
    toml = head + (f"[object]\ncenter = [{centre[0]:.6f}, {centre[1]:.6f}, {centre[2]:.6f}]\n"
                   f"radius = {radius:.6f}\n")
    open(os.path.join(a.out, "capture.toml"), "w").write(toml)
    t2 = dict(truth)
    t2["objects"] = [{"type": a.object, "material": a.material, "albedo": a.albedo}]
    t2["object_bound"] = {"center": centre.tolist(), "radius": float(radius)}
    t2["scene_config"] = dict(truth["scene_config"], name=f"mitsuba_rig {a.object} {a.material}")
    json.dump(t2, open(os.path.join(gt, "truth.json"), "w"), indent=1)
    with open(os.path.join(gt, "SOURCE.md"), "w") as fh:
        fh.write(f"Rendered by umbra's scripts/mitsuba_rig.py {' '.join(sys.argv[1:])}\n"
                 f"(Mitsuba {mi.__version__}, scalar_rgb) on the rig of {a.base}.\n")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
