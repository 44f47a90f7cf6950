//! A known non-planar ground (`[ground] kind = "mesh"` / `"depth"`, `umbra::ground`): the
//! map it becomes, and a clear error naming the file for each bad input.

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use umbra::capture::config::{CaptureConfig, GroundKind};
use umbra::geom::{CameraModel, Pose};
use umbra::ground::{load, GroundSurface};
use umbra::mesh::Mesh;

const W: u32 = 64;
const H: u32 = 48;

/// A camera 0.5 m above the board origin looking straight down (board z toward the camera).
fn view() -> (CameraModel, Pose) {
    let camera = CameraModel::pinhole(W, H, 60.0, 60.0, 31.5, 23.5);
    // Camera z = -board z, camera x = board x: a turn of 180 degrees about x.
    let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let cam_from_board = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), rot);
    (camera, cam_from_board)
}

/// A square of side `2 s` at board height `z`, two triangles.
fn square(s: f64, z: f64) -> Mesh {
    Mesh {
        positions: vec![[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]],
        normals: Vec::new(),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
}

fn message(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s += &format!(": {c}");
        src = c.source();
    }
    s
}

fn write_depth(path: &Path, w: u32, h: u32, v: &[f32]) {
    umbra::capture::image_io::write_exr(path, w, h, &["Z"], &[v]).unwrap();
}

#[test]
fn a_flat_mesh_and_its_depth_map_give_the_same_ground() {
    let (camera, pose) = view();
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("ground.obj");
    square(1.0, 0.01).write_obj(&obj).unwrap();
    let from_mesh = load(GroundKind::Mesh, &obj, &camera, &pose).unwrap();
    // A plane 1 cm above the board, 0.49 m from the camera, fills the view.
    assert!(from_mesh.depth_m.iter().all(|&z| (z - 0.49).abs() < 1e-6));
    // Heights from the f32 depths: round-off of a few 1e-8 m at 0.49 m.
    let [lo, hi] = from_mesh.z_range_world;
    assert!((lo - 0.01).abs() < 1e-6 && (hi - 0.01).abs() < 1e-6, "{lo} {hi}");
    let exr = dir.path().join("ground_depth.exr");
    write_depth(&exr, W, H, &from_mesh.depth_m);
    let from_depth = load(GroundKind::Depth, &exr, &camera, &pose).unwrap();
    // Same depths; normals (finite differences of the back-projected depth) toward the
    // camera, camera -z, to f32 round-off (measured 2e-7).
    assert_eq!(from_depth.depth_m, from_mesh.depth_m);
    for (a, b) in from_depth.normal_cam.iter().zip(&from_mesh.normal_cam) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        assert!((b[2] + 1.0).abs() < 1e-6);
    }
    // The queries: a point 1 cm under the ground is behind it, one above is not, and the
    // first point behind it on a line down through it is the ground.
    let s: &GroundSurface = &from_mesh;
    let below = (pose * Point3::new(0.02, 0.01, 0.0)).coords;
    let above = (pose * Point3::new(0.02, 0.01, 0.02)).coords;
    assert!((s.behind_m(&below).unwrap() - 0.01).abs() < 1e-6);
    assert!(s.behind_m(&above).unwrap() < 0.0);
    let g = s.first_behind(&above, &below, 4).unwrap();
    assert!((g.z - 0.49).abs() < 1e-4, "{g:?}");
}

#[test]
fn a_missing_or_unreadable_ground_file_is_named() {
    let (camera, pose) = view();
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("nothere.obj");
    let e = message(&load(GroundKind::Mesh, &obj, &camera, &pose).unwrap_err());
    assert!(e.contains("nothere.obj"), "{e}");
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 1 2\nf 1 2 3\n").unwrap();
    let e = message(&load(GroundKind::Mesh, &bad, &camera, &pose).unwrap_err());
    assert!(e.contains("bad.obj"), "{e}");
    let exr = dir.path().join("ground_depth.exr");
    std::fs::write(&exr, "not an exr").unwrap();
    let e = message(&load(GroundKind::Depth, &exr, &camera, &pose).unwrap_err());
    assert!(e.contains("ground_depth.exr"), "{e}");
}

#[test]
fn a_ground_mesh_behind_the_camera_is_refused() {
    let (camera, pose) = view();
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("ground.obj");
    // 1 m above the board: behind a camera 0.5 m above it (a mesh in millimetres, or in the
    // camera frame, misses the view the same way).
    square(0.3, 1.0).write_obj(&obj).unwrap();
    let e = message(&load(GroundKind::Mesh, &obj, &camera, &pose).unwrap_err());
    assert!(e.contains("ground.obj") && e.contains("not in front of the camera"), "{e}");
    assert!(e.contains("every vertex is behind the camera"), "{e}");
}

#[test]
fn a_depth_map_of_the_wrong_size_or_with_bad_depths_is_refused() {
    let (camera, pose) = view();
    let dir = tempfile::tempdir().unwrap();
    let exr = dir.path().join("ground_depth.exr");
    write_depth(&exr, W / 2, H / 2, &vec![0.5; (W * H / 4) as usize]);
    let e = message(&load(GroundKind::Depth, &exr, &camera, &pose).unwrap_err());
    assert!(e.contains("ground_depth.exr") && e.contains("32x24") && e.contains("64x48"), "{e}");
    for (bad, what) in [(f32::NAN, "NaN"), (-0.1, "negative")] {
        let mut v = vec![0.5f32; (W * H) as usize];
        v[(3 * W + 5) as usize] = bad;
        write_depth(&exr, W, H, &v);
        let e = message(&load(GroundKind::Depth, &exr, &camera, &pose).unwrap_err());
        assert!(e.contains("ground_depth.exr") && e.contains("x 5, y 3"), "{what}: {e}");
    }
    write_depth(&exr, W, H, &vec![0.0; (W * H) as usize]);
    let e = message(&load(GroundKind::Depth, &exr, &camera, &pose).unwrap_err());
    assert!(e.contains("no ground is seen"), "{e}");
}

#[test]
fn capture_toml_needs_a_file_for_a_surface_and_none_for_a_plane() {
    let base = "[board]\ninner_corners = [9, 6]\nsquare = 0.02\n";
    let p = Path::new("capture.toml");
    let e = CaptureConfig::parse(&format!("{base}[ground]\nkind = \"mesh\"\n"), p).unwrap_err().to_string();
    assert!(e.contains("capture.toml") && e.contains("needs `file`"), "{e}");
    let e =
        CaptureConfig::parse(&format!("{base}[ground]\nfile = \"ground.obj\"\n"), p).unwrap_err().to_string();
    assert!(e.contains("only read with kind"), "{e}");
    let ok =
        CaptureConfig::parse(&format!("{base}[ground]\nkind = \"depth\"\nfile = \"g.exr\"\n"), p).unwrap();
    assert_eq!(ok.ground.kind, GroundKind::Depth);
    assert_eq!(ok.ground.file.as_deref(), Some(Path::new("g.exr")));
}

/// A small bumpy render through `umbra run` (draft preset, shadow cue): with the known
/// ground mesh the masks agree with the true shadows as on a flat board, and the result is
/// closer to the truth than with the same photos taken for a flat board.
#[test]
fn a_bumpy_render_is_reconstructed_with_its_ground_mesh() {
    use std::sync::atomic::AtomicBool;
    use umbra::pipeline::{self, Quality, RunOptions, Settings, Silent};
    use umbra::synth::{scenes::SceneKind, synthesize, SynthOptions};

    let tmp = tempfile::tempdir().unwrap();
    let mesh_cap = tmp.path().join("mesh");
    let opts = SynthOptions {
        scene: SceneKind::Chair,
        width: 160,
        height: 120,
        lights: 8,
        calib_views: 1,
        spp: 4,
        spp_ambient: 4,
        given_camera: true,
        given_lights: true,
        ground_bumps_mm: 10.0,
        ..SynthOptions::default()
    };
    synthesize(&opts, &mesh_cap).unwrap();
    // The same photos, the ground taken for the flat board.
    let board_cap = tmp.path().join("board");
    copy_tree(&mesh_cap, &board_cap);
    let toml_path = board_cap.join("capture.toml");
    let mut cfg: CaptureConfig = toml::from_str(&std::fs::read_to_string(&toml_path).unwrap()).unwrap();
    assert_eq!(cfg.ground.kind, GroundKind::Mesh);
    cfg.ground.kind = GroundKind::Board;
    cfg.ground.file = None;
    std::fs::write(&toml_path, toml::to_string(&cfg).unwrap()).unwrap();

    let settings =
        Settings { quality: Quality::Draft, cues: umbra::recon::Cues::Shadows, ..Settings::default() };
    let cancel = AtomicBool::new(false);
    let run = |cap: &Path| {
        let out = cap.with_extension("out");
        let o = RunOptions { settings: settings.clone(), force: None, cancel: &cancel };
        let s =
            pipeline::run(cap, &out, &o, &mut Silent).unwrap_or_else(|e| panic!("{}: {e}", cap.display()));
        // The board is found in ground.png: nothing comes from the truth.
        assert!(s.warnings.iter().all(|w| !w.contains("ground truth")), "{:?}", s.warnings);
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
        let shadow = m["shadow"]["agreement"].as_f64().unwrap();
        let depth_mm = m["depth"]["l1"]["l1_m"].as_f64().unwrap() * 1e3;
        let normal_deg = m["normal"]["mae_deg"].as_f64().unwrap();
        (shadow, depth_mm, normal_deg)
    };
    // Measured (release, this render): mesh shadow agreement 0.986, depth L1 4.72 mm, normal
    // MAE 35.0 deg; as board 0.938, 6.89 mm, 40.9 deg (draft: coarse, so the errors are large;
    // what is checked is the ground's part). Bounds with margin: the mesh's agreement within
    // 0.011 of its measure, the board's at least 0.02 below it (0.048 measured), the mesh's
    // depth at most 85 % of the board's (68 % measured) and its normal error below the board's.
    let (m_shadow, m_depth_mm, m_normal_deg) = run(&mesh_cap);
    let (b_shadow, b_depth_mm, b_normal_deg) = run(&board_cap);
    assert!(m_shadow > 0.975, "masks with the ground mesh: agreement {m_shadow}");
    assert!(b_shadow < m_shadow - 0.02, "masks as a flat board {b_shadow} vs with the mesh {m_shadow}");
    assert!(
        m_depth_mm < 0.85 * b_depth_mm,
        "depth L1 {m_depth_mm} mm with the mesh, {b_depth_mm} mm as board"
    );
    assert!(
        m_normal_deg < b_normal_deg,
        "normal MAE {m_normal_deg} deg with the mesh, {b_normal_deg} as board"
    );
}

/// A tilted plane's height under a board point: the fixed point through the camera's view.
#[test]
fn the_height_under_a_board_point_is_the_grounds() {
    let (camera, pose) = view();
    // z = 0.01 + 0.2 x - 0.1 y over the view (an 11-degree slope), as one big square tilted.
    let plane = |x: f64, y: f64| 0.01 + 0.2 * x - 0.1 * y;
    let mut m = square(1.0, 0.0);
    for p in &mut m.positions {
        p[2] = plane(p[0], p[1]);
    }
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("ground.obj");
    m.write_obj(&obj).unwrap();
    let s = load(GroundKind::Mesh, &obj, &camera, &pose).unwrap();
    // Depths are bilinear between pixel centres 8 mm apart on this coarse view, where a
    // tilted plane's depth is not linear: errors measured 0.9e-6 to 1.7e-6 m at these points
    // (f32 round-off is 3e-8 m at 0.5 m): bound 3e-6 m.
    for &(x, y) in &[(0.0, 0.0), (0.05, -0.08), (-0.11, 0.07), (0.15, 0.1)] {
        let z = s.height_at(&pose, x, y).unwrap();
        assert!((z - plane(x, y)).abs() < 3e-6, "({x}, {y}): {z} vs {}", plane(x, y));
    }
    // Outside the view there is no height.
    assert!(s.height_at(&pose, 2.0, 0.0).is_none());
}

/// Light errors of a rig against the truth, as % of each true light's distance to the
/// object's centre (`docs/calib.md`'s measure), sorted.
fn light_errors_pct(rig: &umbra::rig::Rig, gt: &umbra::capture::GroundTruth) -> Vec<f64> {
    let pose = gt.cam_from_board().unwrap();
    let centre = pose * Point3::from(gt.object_bound.as_ref().unwrap().center);
    let mut e: Vec<f64> = rig
        .lights
        .iter()
        .zip(&gt.lights_camera)
        .map(|(l, t)| {
            let umbra::rig::Light::Point { position } = l else { panic!("a point light: {l:?}") };
            let t = Vector3::from(*t);
            100.0 * (Vector3::from(*position) - t).norm() / (t - centre.coords).norm()
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e
}

/// A 256 x 192 chair with 16 lights on 10 mm bumps (the mesh ground), a given camera and one
/// calibration view.
fn bumpy_chair() -> umbra::synth::SynthOptions {
    umbra::synth::SynthOptions {
        scene: umbra::synth::scenes::SceneKind::Chair,
        width: 256,
        height: 192,
        lights: 16,
        calib_views: 1,
        given_camera: true,
        ground_bumps_mm: 10.0,
        ..umbra::synth::SynthOptions::default()
    }
}

/// The pin lights of a bumpy render, fitted with the tips' shadows on the known ground, are
/// as good as on a flat board; read as on the board plane they are not.
#[test]
fn pin_lights_are_fitted_on_the_known_ground() {
    use umbra::calib::{build_rig, RigFrom, RigOptions};
    use umbra::capture::Capture;
    use umbra::synth::synthesize;

    let tmp = tempfile::tempdir().unwrap();
    let mesh_cap = tmp.path().join("mesh");
    synthesize(&bumpy_chair(), &mesh_cap).unwrap();
    // The truth names the ground rendered.
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(mesh_cap.join("gt/truth.json")).unwrap()).unwrap();
    assert_eq!(truth["ground"]["kind"], "mesh");
    assert_eq!(truth["ground"]["file"], "ground.obj");
    assert!(
        (truth["ground"]["bump_height_m"].as_f64().unwrap() - 0.010).abs() < 1e-12,
        "{}",
        truth["ground"]
    );
    let board_cap = tmp.path().join("board");
    copy_tree(&mesh_cap, &board_cap);
    let toml_path = board_cap.join("capture.toml");
    let mut cfg: CaptureConfig = toml::from_str(&std::fs::read_to_string(&toml_path).unwrap()).unwrap();
    cfg.ground.kind = GroundKind::Board;
    cfg.ground.file = None;
    std::fs::write(&toml_path, toml::to_string(&cfg).unwrap()).unwrap();
    let errors = |root: &Path| {
        let cap = Capture::load(root).unwrap();
        let c = build_rig(&cap, RigFrom::Capture, &RigOptions::default()).unwrap();
        assert!(c.warnings.iter().all(|w| !w.contains("ground truth")), "{:?}", c.warnings);
        light_errors_pct(&c.rig, &cap.ground_truth().unwrap().unwrap())
    };
    let mesh = errors(&mesh_cap);
    let board = errors(&board_cap);

    // rig.json holds the ground by its file: small, and read back as the rig written (the
    // map rebuilt bit for bit). As the per-pixel map it was 5.3 MB at this size (measured).
    let cap = Capture::load(&mesh_cap).unwrap();
    let c = build_rig(&cap, RigFrom::Capture, &RigOptions::default()).unwrap();
    assert!(c.rig.ground.surface().is_some());
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    umbra::pipeline::write_calibration(&c, &out).unwrap();
    let size = std::fs::metadata(out.join("rig.json")).unwrap().len();
    assert!(size < 64 * 1024, "rig.json is {size} bytes");
    let back = umbra::pipeline::read_calibration(&out).unwrap();
    assert!(back.rig == c.rig, "rig.json read back differs");

    let (m_med, m_worst) = (mesh[mesh.len() / 2], mesh[mesh.len() - 1]);
    eprintln!("mesh {mesh:.2?} board {board:.2?}");
    let (b_med, b_worst) = (board[board.len() / 2], board[board.len() - 1]);
    // Measured (release; a given camera and one calibration view, so not the figures of
    // docs/recon.md, whose renders calibrate the camera): on the mesh median 0.41 %, worst
    // 2.46 % (0.51 % and 2.42 % with the ground's own shading left in the ratio); as board
    // median 0.99 %,
    // worst 17.3 % (three lights whose tips fall on the bumps); on the flat render of the same
    // lights `umbra calibrate` gives 0.60 % / 2.67 %. Bounds: the mesh's median under 0.8 % and
    // worst under 3.5 %, the board's worst at least 3 times the mesh's.
    assert!(m_med < 0.8 && m_worst < 3.5, "with the mesh: {mesh:?}");
    assert!(b_worst > 3.0 * m_worst, "as board: {board:?} vs with the mesh {mesh:?}");
    assert!(b_med > m_med, "as board: {board:?} vs with the mesh {mesh:?}");

    // A ground file that cannot be read is an error naming it, even with gt/ to fall back on.
    std::fs::write(mesh_cap.join("ground.obj"), "v 1 2\nf 1 2 3\n").unwrap();
    let cap = Capture::load(&mesh_cap).unwrap();
    let e = build_rig(&cap, RigFrom::Capture, &RigOptions::default()).map(|_| ()).unwrap_err();
    let msg = message(&e);
    assert!(msg.contains("ground.obj"), "{msg}");
}

/// Where pin tips fall on bumps turned from the lamp, the ground's own shading reads as
/// shadow past the tip; divided out by the first light's shading of the known ground
/// (`calib::lights`, second pass), the tips land where they are.
#[test]
fn the_grounds_own_shading_is_not_taken_for_shadow() {
    use umbra::calib::{build_rig, RigFrom, RigOptions};
    use umbra::capture::Capture;
    use umbra::synth::{synthesize, SynthOptions};

    let tmp = tempfile::tempdir().unwrap();
    let cap_dir = tmp.path().join("mesh");
    synthesize(&SynthOptions { seed: 5, ..bumpy_chair() }, &cap_dir).unwrap();
    let cap = Capture::load(&cap_dir).unwrap();
    let c = build_rig(&cap, RigFrom::Capture, &RigOptions::default()).unwrap();
    let e = light_errors_pct(&c.rig, &cap.ground_truth().unwrap().unwrap());
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    eprintln!("seed 5 bumpy: mean {mean:.3} %, lights {e:.2?}");
    // Measured (release): mean 0.93 %, worst 2.53 %; with the first pass alone (the shading
    // left in) mean 1.47 %, worst 6.21 % (one light whose tip falls on a bump turned from it).
    // Bounds between the two, nearer the first: mean under 1.2 %, worst under 3.5 %.
    assert!(mean < 1.2 && e[e.len() - 1] < 3.5, "{e:?}");
}

/// `rig.json` names the ground file; reading it rebuilds the surface, and a missing file is
/// an error naming both.
#[test]
fn rig_json_holds_the_ground_file_and_rebuilds_the_surface() {
    use umbra::rig::{Ground, Rig};
    let (camera, pose) = view();
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("ground.obj");
    let mut m = square(1.0, 0.0);
    m.positions[2][2] = 0.02;
    m.write_obj(&obj).unwrap();
    let s = load(GroundKind::Mesh, &obj, &camera, &pose).unwrap();
    assert_eq!(s.source.file, Path::new("ground.obj"));
    let rig = Rig {
        camera,
        cam_from_world: pose,
        has_board: true,
        ground: Ground::Surface(std::sync::Arc::new(s)),
        lights: vec![umbra::rig::Light::Point { position: [0.1, 0.2, 0.3] }],
        bound: None,
    };
    let path = dir.path().join("rig.json");
    rig.write_json(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    // The map (3072 pixels of depth and normal) is not in it, its file is.
    assert!(text.len() < 4096 && text.contains("ground.obj") && !text.contains("depth_m"), "{text}");
    assert!(Rig::read_json(&path).unwrap() == rig);
    std::fs::remove_file(&obj).unwrap();
    let e = message(&Rig::read_json(&path).unwrap_err());
    assert!(e.contains("rig.json") && e.contains("ground.obj"), "{e}");
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type().unwrap().is_dir() {
            copy_tree(&src, &dst);
        } else {
            std::fs::copy(&src, &dst).unwrap();
        }
    }
}
