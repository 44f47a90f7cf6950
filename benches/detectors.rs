//! `cargo bench --bench detectors --features opencv`: the built-in and OpenCV chessboard
//! detectors side by side, on the three calibration sets of `fixtures/` and on boards from
//! `umbra synth` made harder (blur, noise, strong distortion, a hidden part): boards found,
//! corner error against the renderer's true projections (where there is truth), detection
//! time and the calibrated fx. The table is in docs/calib.md, "Which detector when".

use std::path::Path;
use std::time::Instant;

use nalgebra::{Point3, Vector2};
use umbra::calib::corners::opencv::detect_chessboard_opencv;
use umbra::calib::{calibrate, detect_chessboard, CalibOptions, Detector};
use umbra::capture::config::{BoardSpec, Encoding};
use umbra::capture::image_io::{load_linear, ImageF32};
use umbra::capture::truth::GroundTruth;
use umbra::geom::pose_from_rt;
use umbra::synth::{synthesize, SynthOptions};

fn load_dir(dir: &Path) -> Vec<(String, ImageF32)> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .expect("run from the crate root")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "jpg" || e == "png"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            (name, load_linear(f, Encoding::Srgb).unwrap().to_grey())
        })
        .collect()
}

/// One set through both detectors: one table row per detector.
fn row(name: &str, images: &[(String, ImageF32)], board: &BoardSpec, truth: Option<&GroundTruth>) {
    let pts = umbra::calib::intrinsics::board_points(board);
    for detector in [Detector::Builtin, Detector::OpenCv] {
        let t = Instant::now();
        let found: Vec<Option<Vec<Vector2<f64>>>> = images
            .iter()
            .map(|(_, im)| {
                let det = match detector {
                    Detector::Builtin => detect_chessboard(im, board, &Default::default()).unwrap(),
                    Detector::OpenCv => detect_chessboard_opencv(im, board).unwrap(),
                };
                det.map(|d| d.corners_px)
            })
            .collect();
        let det_s = t.elapsed().as_secs_f64();
        let n_found = found.iter().filter(|f| f.is_some()).count();
        // Corner error against the true projections, over the boards this detector found.
        let (mut sq, mut n, mut worst) = (0.0, 0usize, 0.0f64);
        if let Some(tr) = truth {
            let cam = tr.camera();
            let poses = tr.calib_poses.as_ref().expect("truth has calib poses");
            for (f, p) in found.iter().zip(poses) {
                let Some(c) = f else { continue };
                let pose = pose_from_rt(&p.r, &p.t);
                for (d, x) in c.iter().zip(&pts) {
                    let e = (d - cam.project(&(pose * Point3::from(*x))).unwrap()).norm();
                    sq += e * e;
                    worst = worst.max(e);
                    n += 1;
                }
            }
        }
        let err = if n > 0 {
            format!("{:>9.4} {:>9.4}", (sq / n as f64).sqrt(), worst)
        } else {
            format!("{:>9} {:>9}", "-", "-")
        };
        let opts = CalibOptions { detector, cross_validate: false, ..CalibOptions::default() };
        let fx = match calibrate(images, board, &opts) {
            Ok(r) => match truth {
                Some(tr) => format!("{:>9.3} {:>+9.3}", r.camera.fx, r.camera.fx - tr.camera().fx),
                None => format!("{:>9.3} {:>9}", r.camera.fx, "-"),
            },
            Err(_) => format!("{:>9} {:>9}", "failed", "-"),
        };
        let which = match detector {
            Detector::Builtin => "builtin",
            Detector::OpenCv => "opencv",
        };
        println!("{name:<26} {which:<8} {:>5}/{:<3} {err} {fx} {:>7.3}", n_found, images.len(), det_s);
    }
}

fn main() {
    println!(
        "{:<26} {:<8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "set", "detector", "found", "rms_px", "worst_px", "fx", "fx-true", "det_s"
    );
    let fixture = |d: &str| Path::new(env!("CARGO_MANIFEST_DIR")).join(d);
    for (dir, sq, truth) in [
        ("fixtures/opencv-left", 0.025, None),
        ("fixtures/rig-chair-calib/calib", 0.02, Some("fixtures/rig-chair-calib/gt/truth.json")),
        ("fixtures/synth-calib/calib", 0.02, Some("fixtures/synth-calib/gt/truth.json")),
    ] {
        let board = BoardSpec { inner_corners: [9, 6], square: sq };
        let truth = truth.map(|t| GroundTruth::read(&fixture(t)).unwrap());
        let name = dir.trim_start_matches("fixtures/").trim_end_matches("/calib");
        row(name, &load_dir(&fixture(dir)), &board, truth.as_ref());
    }
    // synth-calib's camera and lens (fixtures/README.md), 12 views, then one difficulty each.
    let base = SynthOptions {
        scene: umbra::synth::scenes::SceneKind::Sphere,
        width: 640,
        height: 480,
        lights: 1,
        spp: 1,
        spp_ambient: 16,
        calib_views: 12,
        distortion: [-0.25, 0.08, 0.001, -0.0005, 0.0],
        ..SynthOptions::default()
    };
    let variants: Vec<(&str, SynthOptions)> = vec![
        ("synth sharp", base.clone()),
        ("synth blur 1.5 px", SynthOptions { calib_blur_px: 1.5, ..base.clone() }),
        ("synth blur 3 px", SynthOptions { calib_blur_px: 3.0, ..base.clone() }),
        ("synth blur 5 px", SynthOptions { calib_blur_px: 5.0, ..base.clone() }),
        ("synth noise 8/255", SynthOptions { noise_sigma: 8.0, ..base.clone() }),
        ("synth blur 3 + noise 4", SynthOptions { calib_blur_px: 3.0, noise_sigma: 4.0, ..base.clone() }),
        ("synth k1 -0.6 k2 0.3", SynthOptions { distortion: [-0.6, 0.3, 0.0, 0.0, 0.0], ..base.clone() }),
        ("synth occluder 6 px", SynthOptions { calib_occluder_px: 6.0, ..base.clone() }),
        ("synth occluder 20 px", SynthOptions { calib_occluder_px: 20.0, ..base.clone() }),
    ];
    let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
    for (name, opts) in variants {
        let dir = tempfile::tempdir().unwrap();
        synthesize(&opts, dir.path()).unwrap();
        let truth = GroundTruth::read(&dir.path().join("gt/truth.json")).unwrap();
        row(name, &load_dir(&dir.path().join("calib")), &board, Some(&truth));
    }
}
