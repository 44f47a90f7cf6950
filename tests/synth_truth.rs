//! Ground-truth consistency of synthetic captures: what `gt/` says must agree with the scene
//! and with the rendered photos, checked by code independent of the renderer (brute-force
//! geometry over `gt/mesh.obj`, the camera model from `gt/truth.json`).

use std::path::Path;

use nalgebra::{Point3, Vector2, Vector3};
use umbra::capture::config::Encoding;
use umbra::capture::image_io::{load_exr, load_linear, ImageF32};
use umbra::capture::truth::GroundTruth;
use umbra::geom::{CameraModel, Pose};
use umbra::mesh::Mesh;
use umbra::synth::scenes::SceneKind;
use umbra::synth::{synthesize, SynthOptions, Texture};

type V3 = Vector3<f64>;

/// Scene size used for tolerances: the board paper's width, metres.
const SCENE_SIZE_M: f64 = 0.24;

/// A small, fast capture: few lights, few samples, a real lens distortion.
fn small(scene: SceneKind, w: u32, h: u32) -> SynthOptions {
    SynthOptions {
        scene,
        width: w,
        height: h,
        lights: 4,
        calib_views: 1,
        spp: 4,
        spp_ambient: 16,
        distortion: [-0.12, 0.03, 0.0008, -0.0005, 0.0],
        ..SynthOptions::default()
    }
}

struct Loaded {
    truth: GroundTruth,
    camera: CameraModel,
    cam_from_board: Pose,
    depth: ImageF32,
    normal: ImageF32,
    mask: ImageF32,
    mesh: Mesh,
}

fn load(dir: &Path) -> Loaded {
    let truth = GroundTruth::read(&dir.join("gt/truth.json")).unwrap();
    let camera = truth.camera();
    let cam_from_board = truth.cam_from_board().unwrap();
    Loaded {
        camera,
        cam_from_board,
        depth: load_exr(&dir.join("gt/depth.exr")).unwrap(),
        normal: load_exr(&dir.join("gt/normal.exr")).unwrap(),
        mask: load_linear(&dir.join("gt/mask.png"), Encoding::Linear).unwrap(),
        mesh: Mesh::read_obj(&dir.join("gt/mesh.obj")).unwrap(),
        truth,
    }
}

/// The board-frame point seen at pixel (u, v) according to `gt/depth.exr`.
fn backproject(l: &Loaded, u: u32, v: u32) -> V3 {
    let ray = l.camera.pixel_ray(u as f64, v as f64).unwrap();
    let z = l.depth.get(u, v, 0) as f64;
    let p_cam = Point3::from(ray * (z / ray.z));
    (l.cam_from_board.inverse() * p_cam).coords
}

/// Distance from `p` to triangle abc (Ericson, Real-Time Collision Detection 5.1.5).
fn point_triangle_distance(p: &V3, a: &V3, b: &V3, c: &V3) -> f64 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.norm();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return bp.norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return (p - (a + ab * (d1 / (d1 - d3)))).norm();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return cp.norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return (p - (a + ac * (d2 / (d2 - d6)))).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return (p - (b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6))))).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    (p - (a + ab * (vb * denom) + ac * (vc * denom))).norm()
}

fn triangles(m: &Mesh) -> Vec<[V3; 3]> {
    m.triangles.iter().map(|t| t.map(|i| V3::from(m.positions[i as usize]))).collect()
}

/// True when segment `o + t d`, `0 < t < t_max`, crosses a triangle (plain Moller-Trumbore).
fn segment_blocked(tris: &[[V3; 3]], o: &V3, d: &V3, t_max: f64) -> bool {
    tris.iter().any(|[a, b, c]| {
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-18 {
            return false;
        }
        let s = o - a;
        let u = s.dot(&p) / det;
        let q = s.cross(&e1);
        let v = d.dot(&q) / det;
        let t = e2.dot(&q) / det;
        u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0 && t < t_max
    })
}

#[test]
fn depth_lands_on_the_board_or_the_mesh() {
    for scene in [SceneKind::Chair, SceneKind::Knot] {
        let dir = tempfile::tempdir().unwrap();
        synthesize(&small(scene.clone(), 96, 72), dir.path()).unwrap();
        let l = load(dir.path());
        let tris = triangles(&l.mesh);
        // The bound. Measured: 2e-8 m on the board, 6e-8 m on the mesh (f32 depth
        // round-off at 0.45 m is 3e-8 m).
        let tol = 1e-4 * SCENE_SIZE_M;
        let (mut worst_board, mut worst_mesh, mut object_px) = (0.0f64, 0.0f64, 0);
        for v in 0..l.camera.height {
            for u in 0..l.camera.width {
                let z = l.depth.get(u, v, 0);
                assert!(z.is_finite() && z > 0.0, "{scene:?}: depth at ({u}, {v}) is {z}");
                let p = backproject(&l, u, v);
                if l.mask.get(u, v, 0) > 0.5 {
                    object_px += 1;
                    let d = tris
                        .iter()
                        .map(|[a, b, c]| point_triangle_distance(&p, a, b, c))
                        .fold(f64::INFINITY, f64::min);
                    worst_mesh = worst_mesh.max(d);
                } else {
                    worst_board = worst_board.max(p.z.abs());
                }
                // Normals are unit and face the camera.
                let n = V3::new(
                    l.normal.get(u, v, 0) as f64,
                    l.normal.get(u, v, 1) as f64,
                    l.normal.get(u, v, 2) as f64,
                );
                let ray = l.camera.pixel_ray(u as f64, v as f64).unwrap();
                assert!(
                    (n.norm() - 1.0).abs() < 1e-5 && n.dot(&ray) < 0.0,
                    "{scene:?}: normal at ({u}, {v})"
                );
            }
        }
        eprintln!("{scene:?}: worst board |z| {worst_board:e} m, worst mesh distance {worst_mesh:e} m");
        assert!(object_px > 200, "{scene:?}: the object should fill part of the view ({object_px} px)");
        assert!(
            worst_board < tol && worst_mesh < tol,
            "{scene:?}: board {worst_board:e} m, mesh {worst_mesh:e} m"
        );
    }
}

#[test]
fn shadow_masks_match_a_direct_visibility_query() {
    let dir = tempfile::tempdir().unwrap();
    synthesize(&small(SceneKind::Chair, 96, 72), dir.path()).unwrap();
    let l = load(dir.path());
    let tris = triangles(&l.mesh);
    let board_from_cam = l.cam_from_board.inverse();
    let lights = l.truth.lights_board.clone().unwrap();
    let (mut disagree, mut lit, mut total) = (0, 0, 0);
    for (i, pos) in lights.iter().enumerate() {
        let mask = load_linear(&dir.path().join(format!("gt/shadow/{i:03}.png")), Encoding::Linear).unwrap();
        for v in 0..l.camera.height {
            for u in 0..l.camera.width {
                let p = backproject(&l, u, v);
                let n_cam = V3::new(
                    l.normal.get(u, v, 0) as f64,
                    l.normal.get(u, v, 1) as f64,
                    l.normal.get(u, v, 2) as f64,
                );
                let n = board_from_cam.rotation * n_cam;
                let to_light = V3::from(*pos) - p;
                let dist = to_light.norm();
                let dir_l = to_light / dist;
                // 1e-6 m off the surface: 30 times the f32 depth round-off at 0.5 m (3e-8 m).
                let o = p + n * 1e-6;
                let visible = n.dot(&dir_l) > 0.0 && !segment_blocked(&tris, &o, &dir_l, dist);
                let gt = mask.get(u, v, 0) > 0.5;
                disagree += usize::from(visible != gt);
                lit += usize::from(gt);
                total += 1;
            }
        }
    }
    // Measured: 0 disagreements over 4 lights x 96 x 72 px; a few could differ where a shadow
    // ray grazes an edge within the 1e-6 m offset, hence the small allowance.
    eprintln!("shadow masks: {disagree} of {total} pixels disagree, {lit} lit");
    assert!(disagree * 1000 <= total, "{disagree} of {total} pixels disagree");
    assert!(lit > total / 4 && lit < total, "lit {lit} of {total}");
}

/// Bilinear sample of a one-channel image.
fn bilinear(img: &ImageF32, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let g = |dx: u32, dy: u32| img.get(x0 + dx, y0 + dy, 0) as f64;
    (g(0, 0) * (1.0 - fx) + g(1, 0) * fx) * (1.0 - fy) + (g(0, 1) * (1.0 - fx) + g(1, 1) * fx) * fy
}

#[test]
fn board_corners_fall_on_rendered_junctions() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SynthOptions { noise_sigma: 0.0, spp_ambient: 64, ..small(SceneKind::Sphere, 192, 144) };
    synthesize(&opts, dir.path()).unwrap();
    let l = load(dir.path());
    let img = load_linear(&dir.path().join("ground.png"), Encoding::Srgb).unwrap();
    let s = 0.02;
    let px = |x: f64, y: f64| -> Vector2<f64> {
        l.camera.project(&(l.cam_from_board * Point3::new(x, y, 0.0))).unwrap()
    };
    let (mut worst_edge_px, mut edges) = (0.0f64, 0);
    for j in 0..6u32 {
        for i in 0..9u32 {
            let (x, y) = (i as f64 * s, j as f64 * s);
            // The four squares around the corner: (i-1, j-1) is black iff i + j is even.
            let q = 0.3 * s;
            let val = |dx: f64, dy: f64| {
                let p = px(x + dx, y + dy);
                img.get(p.x.round() as u32, p.y.round() as u32, 0)
            };
            let (mm, pp, pm, mp) = (val(-q, -q), val(q, q), val(q, -q), val(-q, q));
            let black_first = (i + j) % 2 == 0;
            let (dark, light) = if black_first { ((mm, pp), (pm, mp)) } else { ((pm, mp), (mm, pp)) };
            assert!(
                dark.0 < 0.1 && dark.1 < 0.1 && light.0 > 0.4 && light.1 > 0.4,
                "corner ({i}, {j}): squares {mm} {pp} {pm} {mp}"
            );
            // Sub-pixel: along board x at y + 0.3 s the intensity crosses mid-grey at x = i s.
            let mid = 0.5 * (dark.0 + light.0) as f64;
            let a = px(x - q, y + q);
            let b = px(x + q, y + q);
            let n = 400;
            let samples: Vec<f64> = (0..=n)
                .map(|k| {
                    let t = k as f64 / n as f64;
                    let p = a + (b - a) * t;
                    bilinear(&img, p.x, p.y)
                })
                .collect();
            let k = (0..n).find(|&k| (samples[k] - mid) * (samples[k + 1] - mid) <= 0.0).unwrap();
            let t = (k as f64 + (mid - samples[k]) / (samples[k + 1] - samples[k])) / n as f64;
            let crossing = a + (b - a) * t;
            let edge = px(x, y + q);
            worst_edge_px = worst_edge_px.max((crossing - edge).norm());
            edges += 1;
        }
    }
    // Measured worst crossing error ~0.1 px with 64 stratified samples (box filter) and a
    // bilinear read-out; 0.25 px still fails for any pose or lens error of a quarter pixel.
    eprintln!("board edges: worst crossing error {worst_edge_px} px over {edges} corners");
    assert!(edges == 54 && worst_edge_px < 0.25, "worst edge crossing {worst_edge_px} px");
}

#[test]
fn distortion_round_trips_on_every_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let mut opts = small(SceneKind::Sphere, 64, 48);
    opts.distortion = [-0.25, 0.08, 0.001, -0.001, 0.01];
    synthesize(&opts, dir.path()).unwrap();
    let l = load(dir.path());
    assert_eq!(l.camera.dist, opts.distortion);
    let mut worst = 0.0f64;
    for v in 0..l.camera.height {
        for u in 0..l.camera.width {
            let ray = l.camera.pixel_ray(u as f64, v as f64).unwrap();
            let p = l.camera.project(&Point3::from(ray)).unwrap();
            worst = worst.max((p - Vector2::new(u as f64, v as f64)).norm());
        }
    }
    eprintln!("lens round trip: worst {worst:e} px");
    assert!(worst < 1e-3, "round trip {worst} px");
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    let opts =
        SynthOptions { light_radius: 0.01, directional: true, lights: 3, ..small(SceneKind::Knot, 64, 48) };
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    synthesize(&opts, a.path()).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| synthesize(&opts, b.path())).unwrap();
    let files = list(a.path());
    assert_eq!(files, list(b.path()));
    assert!(files.len() > 15);
    for f in &files {
        assert!(
            std::fs::read(a.path().join(f)).unwrap() == std::fs::read(b.path().join(f)).unwrap(),
            "{f} differs"
        );
    }
    let c = tempfile::tempdir().unwrap();
    synthesize(&SynthOptions { seed: 2, ..opts }, c.path()).unwrap();
    assert!(
        std::fs::read(a.path().join("lights/000.png")).unwrap()
            != std::fs::read(c.path().join("lights/000.png")).unwrap()
    );
}

#[test]
fn texture_and_gloss_change_the_object_shading_only() {
    let base = SynthOptions { noise_sigma: 0.0, lights: 3, calib_views: 0, ..small(SceneKind::Knot, 96, 72) };
    let dirs: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let variants = [
        base.clone(),
        SynthOptions { texture: Texture::Mottled, ..base.clone() },
        SynthOptions { gloss: 0.6, ..base.clone() },
    ];
    for (o, d) in variants.iter().zip(&dirs) {
        synthesize(o, d.path()).unwrap();
    }
    let [plain, tex, gloss] = [0, 1, 2].map(|k| dirs[k].path());
    // The geometry and the board are untouched.
    let mut same = vec!["ground.png".to_string(), "gt/depth.exr".into(), "gt/normal.exr".into()];
    same.extend(["gt/mask.png".into(), "gt/mesh.obj".into()]);
    same.extend(list(&plain.join("gt/shadow")).iter().map(|f| format!("gt/shadow/{f}")));
    for f in &same {
        for other in [tex, gloss] {
            assert!(std::fs::read(plain.join(f)).unwrap() == std::fs::read(other.join(f)).unwrap(), "{f}");
        }
    }
    let json = |d: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("gt/truth.json")).unwrap()).unwrap()
    };
    let (jp, jt, jg) = (json(plain), json(tex), json(gloss));
    assert!(jp.get("object_material").is_none());
    assert_eq!(jt["object_material"]["texture"]["kind"], "mottled");
    assert_eq!(jt["object_material"]["gloss"], 0.0);
    assert_eq!(jg["object_material"]["texture"]["kind"], "none");
    assert_eq!(jg["object_material"]["gloss"], 0.6);
    let toml = std::fs::read_to_string(tex.join("capture.toml")).unwrap();
    assert!(toml.lines().next().unwrap().contains("texture mottled"), "{toml}");

    let img = |d: &Path, f: &str| load_linear(&d.join(f), Encoding::Srgb).unwrap().data;
    let mask = img(plain, "gt/mask.png");
    let on_object: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] > 0.5).collect();
    assert!(on_object.len() > 200, "{} object pixels", on_object.len());

    // Texture: the sky-lit scene (same exposure in both) is the plain one times m in [0.35, 1].
    let (sp, st) = (img(plain, "scene.png"), img(tex, "scene.png"));
    let ratios: Vec<f64> =
        on_object.iter().filter(|&&i| sp[i] > 0.1).map(|&i| (st[i] / sp[i]) as f64).collect();
    assert!(ratios.len() > 100);
    let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ratios.iter().copied().fold(0.0, f64::max);
    assert!(lo > 0.35 - 0.04 && hi < 1.0 + 0.04, "ratios {lo}..{hi}");
    assert!(hi - lo > 0.3, "texture barely varies: {lo}..{hi}");

    // Gloss: lamp-lit radiance on the object never drops, and highlights appear.
    let exposure = |j: &serde_json::Value| j["radiometry"]["exposure_lights"].as_f64().unwrap();
    let (ep, eg) = (exposure(&jp), exposure(&jg));
    let mut brightest = 0.0f64;
    for f in list(&plain.join("lights")) {
        let (lp, lg) = (img(plain, &format!("lights/{f}")), img(gloss, &format!("lights/{f}")));
        for &i in &on_object {
            if lp[i] > 0.02 && lp[i] < 0.97 && lg[i] < 0.97 {
                let (rp, rg) = (lp[i] as f64 / ep, lg[i] as f64 / eg);
                assert!(rg > rp * 0.97 - 0.01 / ep, "lights/{f} pixel {i}: {rg} < {rp}");
                brightest = brightest.max(rg / rp);
            }
        }
    }
    assert!(brightest > 1.5, "no highlight: at most {brightest} x the Lambertian radiance");
}

/// Every file under `root`, relative, sorted.
pub fn list(root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    out.sort();
    out
}
