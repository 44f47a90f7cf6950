//! Calibration on real photos, rendered photos and synthetic corners; camera file round trips.

mod common;

use common::grey_photos;
use nalgebra::{Point3, Vector2};
use umbra::calib::export::{
    parse_colmap, parse_mrcal, read_colmap, read_mrcal, write_colmap, write_mrcal, CameraJson,
};
use umbra::calib::intrinsics::projection_differences;
use umbra::calib::synthetic::synthetic_views;
use umbra::calib::{calibrate, calibrate_from_corners, CalibOptions, IntrinsicsReport, K3Mode};
use umbra::capture::config::BoardSpec;
use umbra::capture::truth::GroundTruth;
use umbra::geom::{pose_from_rt, CameraModel};

/// Pixels of the image cells (16 x 16) that the used corners of the report cover.
fn covered_pixels(r: &IntrinsicsReport, views: &[Vec<Vector2<f64>>]) -> Vec<Vector2<f64>> {
    let (w, h) = (r.camera.width as f64, r.camera.height as f64);
    let mut cov = vec![false; 256];
    for v in views {
        for p in v {
            cov[((p.y / h * 16.0) as usize).min(15) * 16 + ((p.x / w * 16.0) as usize).min(15)] = true;
        }
    }
    (0..256)
        .filter(|&k| cov[k])
        .map(|k| Vector2::new(((k % 16) as f64 + 0.5) * w / 16.0, ((k / 16) as f64 + 0.5) * h / 16.0))
        .collect()
}

#[test]
fn opencv_left_photos_match_opencv_and_mrcal() {
    let images = grey_photos("fixtures/opencv-left");
    assert_eq!(images.len(), 13);
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let r = calibrate(&images, &board, &CalibOptions::default()).unwrap();
    let c = &r.camera;
    println!(
        "opencv-left: rms {:.4} px, fx {:.3} fy {:.3} cx {:.3} cy {:.3}, dist {:?}, {} outliers, {}; detect {:.3} s, solve {:.3} s",
        r.rms_px,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.dist,
        r.outliers.len(),
        r.model.reason,
        r.detect_s,
        r.solve_s
    );
    assert!(r.views.iter().all(|v| v.detected), "every board is found");
    // OpenCV 5.1's best (findChessboardCorners + 5 x 5 cornerSubPix) is 0.1954 px; we measure
    // 0.188 (0.166 when corners were refined on sRGB values, which shifts them with the edges'
    // sub-pixel phase: smaller residuals, a camera 0.2 px farther from mrcal's cy, fx).
    assert!(r.rms_px <= 0.195, "rms {}", r.rms_px);
    // mrcal 2.2 with outlier rejection: fx fy 533.86 533.96, cx cy 342.20 233.83 (reference.json).
    assert!((c.fx - 533.86).abs() < 1.5 && (c.fy - 533.96).abs() < 1.5, "focal {} {}", c.fx, c.fy);
    assert!((c.cx - 342.2).abs() < 2.0 && (c.cy - 233.8).abs() < 2.0, "centre {} {}", c.cx, c.cy);
    let cv = r.cross_validation.as_ref().expect("13 views are enough to cross-validate");
    assert!(cv.median_px < 0.5, "halves disagree: {cv:?}");
    // Wall time on a 2-core machine shared with other builds varies by 3x; the issue's target
    // is 0.3 s for detection plus solving on 2 idle cores. This bound only catches a
    // pathological slowdown.
    assert!(r.detect_s + r.solve_s < 5.0);
}

#[test]
fn rig_chair_renders_recover_the_true_camera() {
    let images = grey_photos("fixtures/rig-chair-calib/calib");
    assert_eq!(images.len(), 12);
    let truth: GroundTruth = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/fixtures/rig-chair-calib/gt/truth.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let true_cam = CameraModel {
        width: truth.width,
        height: truth.height,
        fx: truth.k[0][0],
        fy: truth.k[1][1],
        cx: truth.k[0][2],
        cy: truth.k[1][2],
        dist: truth.dist,
    };
    let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
    let r = calibrate(&images, &board, &CalibOptions::default()).unwrap();
    let c = &r.camera;
    println!(
        "rig-chair: rms {:.4} px, fx {:.3} fy {:.3} cx {:.3} cy {:.3}, dist {:?}; {}",
        r.rms_px, c.fx, c.fy, c.cx, c.cy, c.dist, r.model.reason
    );
    assert!(r.views.iter().all(|v| v.detected));
    assert!((c.fx / true_cam.fx - 1.0).abs() < 0.003 && (c.fy / true_cam.fy - 1.0).abs() < 0.003);
    assert!((c.cx - true_cam.cx).abs() < 2.0 && (c.cy - true_cam.cy).abs() < 2.0);
    assert!(c.dist[0].abs() < 0.05 && c.dist[1].abs() < 0.05, "dist {:?}", c.dist);
    // Corner order follows the board-frame rule: every recovered pose matches the renderer's.
    let poses = truth.calib_poses.as_ref().expect("truth has calib poses");
    let mut corner_px = Vec::new();
    for (v, t) in r.views.iter().zip(poses) {
        let p = v.pose.as_ref().unwrap();
        let est = pose_from_rt(&p.r, &p.t);
        let tru = pose_from_rt(&t.r, &t.t);
        let ang = (est.rotation.inverse() * tru.rotation).angle().to_degrees();
        let dt = (est.translation.vector - tru.translation.vector).norm();
        assert!(ang < 0.5 && dt < 0.005, "{}: pose off by {ang} deg, {dt} m", v.file);
        let px: Vec<Vector2<f64>> = umbra::calib::intrinsics::board_points(&board)
            .iter()
            .filter_map(|x| true_cam.project(&(tru * Point3::from(*x))))
            .collect();
        corner_px.push(px);
    }
    let cells = covered_pixels(&r, &corner_px);
    let at_cells = projection_differences(c, &true_cam, &cells, &cells).iter().cloned().fold(0.0, f64::max);
    let all = corner_px.concat();
    let d = projection_differences(c, &true_cam, &all, &all);
    let worst = d.iter().cloned().fold(0.0, f64::max);
    println!("rig-chair: model vs truth: worst {worst:.4} px at the corners, {at_cells:.4} px over the covered cells");
    // The issue asks 0.15 px; measured 0.012 px (0.099 px with sRGB-value refinement).
    assert!(worst < 0.05, "worst {worst}");
}

#[test]
fn synthetic_corners_recover_a_distorted_camera() {
    let cam = CameraModel {
        width: 640,
        height: 480,
        fx: 600.0,
        fy: 602.0,
        cx: 322.3,
        cy: 241.7,
        dist: [-0.25, 0.08, 0.001, -0.0005, 0.0],
    };
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    // 30 views, tilts 10-45 deg, 0.05 px noise per coordinate (corners of rendered boards are
    // 0.014 px per coordinate from the truth; at 0.1 px noise the worst cell is 0.17 px off,
    // see `cargo bench --bench calib`).
    let (views, _) = synthetic_views(&cam, &board, 30, (10.0, 45.0), 0.05, 7);
    assert_eq!(views.len(), 30);
    let r = calibrate_from_corners(
        &views,
        cam.width,
        cam.height,
        &CalibOptions { k3: K3Mode::Auto, ..Default::default() },
    )
    .unwrap();
    let c = &r.camera;
    println!(
        "synthetic: fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist {:?} rms {:.4}; {}",
        c.fx, c.fy, c.cx, c.cy, c.dist, r.rms_px, r.model.reason
    );
    assert!((c.fx / cam.fx - 1.0).abs() < 0.001 && (c.fy / cam.fy - 1.0).abs() < 0.001);
    assert!((c.cx - cam.cx).abs() < 0.5 && (c.cy - cam.cy).abs() < 0.5);
    let px: Vec<Vec<Vector2<f64>>> = views.iter().map(|v| v.pixels.clone()).collect();
    let cells = covered_pixels(&r, &px);
    let at_cells = projection_differences(c, &cam, &cells, &cells).iter().cloned().fold(0.0, f64::max);
    // "Where the corners are": at every observed corner.
    let all = px.concat();
    let d = projection_differences(c, &cam, &all, &all);
    let worst = d.iter().cloned().fold(0.0, f64::max);
    println!("synthetic: model vs truth: worst {worst:.4} px at the corners, {at_cells:.4} px over the covered 16 x 16 cells");
    // Pure Gaussian noise of 0.05 px per coordinate, so this is the solver's noise floor, not
    // the issue's 0.05 px check (that one runs on rendered boards, in
    // `rig_renderer_boards_recover_a_distorted_camera`): over seeds 1-20 of this setup the
    // worst corner is 0.080 px off (median; 10th-90th percentile 0.024-0.177 px), and 0.042 px
    // at 0.030 px noise. Measured 0.093 px at seed 7.
    assert!(worst < 0.15, "worst {worst}");
    // Noise-free corners: the solver itself is exact.
    let (exact, _) = synthetic_views(&cam, &board, 20, (10.0, 45.0), 0.0, 3);
    let r0 = calibrate_from_corners(
        &exact,
        cam.width,
        cam.height,
        &CalibOptions { k3: K3Mode::Free, ..Default::default() },
    )
    .unwrap();
    assert!((r0.camera.fx - cam.fx).abs() < 1e-6 && (r0.camera.cx - cam.cx).abs() < 1e-6, "{:?}", r0.camera);
    assert!(r0.rms_px < 1e-6);
}

/// The true camera of a fixture's `gt/truth.json`.
fn truth_camera(dir: &str) -> (CameraModel, GroundTruth) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir).join("gt/truth.json");
    let truth = GroundTruth::read(&path).unwrap();
    (truth.camera(), truth)
}

#[test]
fn rig_renderer_boards_recover_a_distorted_camera() {
    // 24 calib/ photos from `umbra synth` (fixtures/README.md): 640 x 480, fx 881.25,
    // k1 -0.25 k2 0.08 p1 0.001 p2 -0.0005, 64 samples per pixel, sensor noise 1/255.
    let images = grey_photos("fixtures/synth-calib/calib");
    assert_eq!(images.len(), 24);
    let (cam, truth) = truth_camera("fixtures/synth-calib");
    let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
    let pts = umbra::calib::intrinsics::board_points(&board);
    let poses = truth.calib_poses.as_ref().expect("truth has calib poses");
    // Corners against the renderer's true projections, per view: mean (bias) and RMS.
    let (mut sum, mut sq, mut n, mut worst_view_bias) = (Vector2::zeros(), 0.0, 0, 0.0f64);
    let mut true_px = Vec::new();
    for ((name, img), p) in images.iter().zip(poses) {
        let pose = pose_from_rt(&p.r, &p.t);
        let tru: Vec<Vector2<f64>> =
            pts.iter().map(|x| cam.project(&(pose * Point3::from(*x))).unwrap()).collect();
        let det = umbra::calib::detect_chessboard(img, &board, &Default::default()).unwrap().expect(name);
        let e: Vec<Vector2<f64>> = det.corners_px.iter().zip(&tru).map(|(d, t)| d - t).collect();
        let mean = e.iter().sum::<Vector2<f64>>() / e.len() as f64;
        worst_view_bias = worst_view_bias.max(mean.norm());
        sum += e.iter().sum::<Vector2<f64>>();
        sq += e.iter().map(|r| r.norm_squared()).sum::<f64>();
        n += e.len();
        true_px.push(tru);
    }
    let (bias, rms) = (sum / n as f64, (sq / n as f64).sqrt());
    println!(
        "synth-calib corners vs truth: bias ({:+.4}, {:+.4}) px, worst view bias {worst_view_bias:.4} px, RMS {rms:.4} px (2D)",
        bias.x, bias.y
    );
    // Measured: bias (-0.0002, +0.0008), worst view 0.006, RMS 0.020 px with linear-light
    // gradients (RMS 0.042 px and 18 corners rejected as outliers with sRGB gradients).
    assert!(bias.norm() < 0.003 && worst_view_bias < 0.012 && rms < 0.03, "corner error {bias:?} {rms}");
    let r = calibrate(&images, &board, &CalibOptions::default()).unwrap();
    let c = &r.camera;
    println!(
        "synth-calib: rms {:.4} px, fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist {:?}, {} outliers; {}",
        r.rms_px,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.dist,
        r.outliers.len(),
        r.model.reason
    );
    assert!(r.views.iter().all(|v| v.detected));
    // The issue's checks: focal within 0.1 %, principal point within 0.5 px.
    assert!((c.fx / cam.fx - 1.0).abs() < 0.001 && (c.fy / cam.fy - 1.0).abs() < 0.001);
    assert!((c.cx - cam.cx).abs() < 0.5 && (c.cy - cam.cy).abs() < 0.5, "centre {} {}", c.cx, c.cy);
    // ... and the model within 0.05 px of the true one at every corner (measured 0.011 px;
    // 0.068 px with sRGB gradients).
    let all = true_px.concat();
    let worst = projection_differences(c, &cam, &all, &all).iter().cloned().fold(0.0, f64::max);
    println!("synth-calib: model vs truth: worst {worst:.4} px at the corners");
    assert!(worst < 0.05, "worst {worst}");
}

#[test]
fn fronto_parallel_views_are_flagged() {
    let cam = CameraModel::pinhole(640, 480, 600.0, 600.0, 320.0, 240.0);
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let (views, _) = synthetic_views(&cam, &board, 6, (0.0, 3.0), 0.1, 11);
    let r = calibrate_from_corners(&views, 640, 480, &CalibOptions::default()).unwrap();
    assert!(r.warnings.iter().any(|w| w.contains("fronto-parallel")), "{:?}", r.warnings);
    assert!(calibrate_from_corners(&views[..1], 640, 480, &CalibOptions::default()).is_err());
}

#[test]
fn colmap_and_mrcal_files_read_back_to_the_same_projection() {
    let cam = CameraModel {
        width: 640,
        height: 480,
        fx: 533.2,
        fy: 533.3,
        cx: 341.8,
        cy: 234.1,
        dist: [-0.289, 0.097, 0.0011, -6e-5, 0.01],
    };
    let dir = tempfile::tempdir().unwrap();
    let (pc, pm) = (dir.path().join("cameras.txt"), dir.path().join("cam.cameramodel"));
    write_colmap(&pc, &cam).unwrap();
    write_mrcal(&pm, &cam).unwrap();
    let text = std::fs::read_to_string(&pc).unwrap();
    let line = text.lines().find(|l| !l.starts_with('#')).unwrap();
    let f: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(f[1], "FULL_OPENCV");
    assert!((f[6].parse::<f64>().unwrap() - (cam.cx + 0.5)).abs() < 1e-12, "COLMAP cx is ours + 0.5");
    for back in [read_colmap(&pc).unwrap(), read_mrcal(&pm).unwrap()] {
        assert_eq!((back.width, back.height), (640, 480));
        for y in [-0.4, 0.0, 0.3] {
            for x in [-0.5, 0.1, 0.6] {
                let p = Point3::new(x, y, 1.0);
                assert!((back.project(&p).unwrap() - cam.project(&p).unwrap()).norm() < 1e-9);
            }
        }
    }
    assert!(parse_colmap("1 SIMPLE_RADIAL 10 10 1 2 3 4").is_err());
    assert!(parse_mrcal("{'lensmodel': 'LENSMODEL_CAHVOR'}").is_err());
}

#[test]
fn camera_json_has_the_issue_fields() {
    let cam = CameraModel::pinhole(640, 480, 600.0, 600.0, 320.0, 240.0);
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let (views, _) = synthetic_views(&cam, &board, 8, (15.0, 40.0), 0.1, 5);
    let r = calibrate_from_corners(&views, 640, 480, &CalibOptions::default()).unwrap();
    let v: serde_json::Value = serde_json::to_value(CameraJson::from_report(&r)).unwrap();
    for key in [
        "width",
        "height",
        "model",
        "fx",
        "fy",
        "cx",
        "cy",
        "dist",
        "rms_px",
        "stddev",
        "views",
        "outliers",
        "model_choice",
    ] {
        assert!(v.get(key).is_some(), "{key}");
    }
    assert_eq!(v["model"], "opencv5");
    assert_eq!(v["dist"].as_array().unwrap().len(), 5);
    let view = &v["views"][0];
    for key in ["file", "detected", "used", "rms_px", "pose"] {
        assert!(view.get(key).is_some(), "view {key}");
    }
}
