//! The OpenCV detector (cargo feature `opencv`) against the built-in one and against the
//! renderer's truth: same boards, same corner order, same pixel-centre convention.
//!
//! Runs only in a build with the feature: `cargo test --release --features opencv --test
//! opencv_detector`.
#![cfg(feature = "opencv")]

mod common;

use common::grey_photos;
use nalgebra::{Point3, Vector2};
use umbra::calib::corners::opencv::detect_chessboard_opencv;
use umbra::calib::{calibrate, detect_chessboard, CalibOptions, Detector};
use umbra::capture::config::BoardSpec;
use umbra::capture::truth::GroundTruth;
use umbra::geom::pose_from_rt;

#[test]
fn both_detectors_agree_on_the_opencv_photos() {
    let images = grey_photos("fixtures/opencv-left");
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let (mut dist, mut square_ratio) = (Vec::new(), 0.0f64);
    for (name, img) in &images {
        let ours = detect_chessboard(img, &board, &Default::default()).unwrap().expect(name);
        let cv = detect_chessboard_opencv(img, &board).unwrap().expect(name);
        assert_eq!(cv.corners_px.len(), 54);
        square_ratio = square_ratio.max((cv.square_px / ours.square_px - 1.0).abs());
        // Same order: a flipped or transposed board would put corners squares apart.
        dist.extend(ours.corners_px.iter().zip(&cv.corners_px).map(|(a, b)| (a - b).norm()));
    }
    dist.sort_by(f64::total_cmp);
    let (median, worst) = (dist[dist.len() / 2], dist[dist.len() - 1]);
    println!(
        "opencv-left: built-in vs OpenCV SB corners: median {median:.4} px, worst {worst:.4} px; square size within {:.2} %",
        100.0 * square_ratio
    );
    // Measured 1.1 %: the two detectors' corners differ by 0.14 px on squares of 20-40 px.
    assert!(square_ratio < 0.02, "square size {square_ratio}");
    // Measured: median 0.137 px, worst 1.52 px over 702 corners (scripts/crosscheck/run's
    // python SB on 11 of these boards: 0.114 / 1.45); a board flipped or transposed by one
    // detector would put corners a square (20 px or more) apart.
    assert!(median < 0.2 && worst < 2.0, "median {median} worst {worst}");

    let builtin = calibrate(&images, &board, &CalibOptions::default()).unwrap();
    let opts = CalibOptions { detector: Detector::OpenCv, ..CalibOptions::default() };
    let cv = calibrate(&images, &board, &opts).unwrap();
    println!(
        "opencv-left: fx built-in {:.3}, OpenCV {:.3}; rms {:.4} / {:.4} px",
        builtin.camera.fx, cv.camera.fx, builtin.rms_px, cv.rms_px
    );
    assert!(cv.views.iter().all(|v| v.detected));
    // Issue #20's check: the focal lengths within 0.5 px of each other.
    assert!((builtin.camera.fx - cv.camera.fx).abs() < 0.5);
}

#[test]
fn opencv_corners_sit_on_the_true_projections() {
    // fixtures/synth-calib: 24 rendered boards, 640 x 480, k1 -0.25 (fixtures/README.md).
    let images = grey_photos("fixtures/synth-calib/calib");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/synth-calib/gt/truth.json");
    let truth = GroundTruth::read(&path).unwrap();
    let cam = truth.camera();
    let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
    let pts = umbra::calib::intrinsics::board_points(&board);
    let poses = truth.calib_poses.as_ref().expect("truth has calib poses");
    let (mut sum, mut sq, mut n) = (Vector2::zeros(), 0.0, 0usize);
    for ((name, img), p) in images.iter().zip(poses) {
        let pose = pose_from_rt(&p.r, &p.t);
        let det = detect_chessboard_opencv(img, &board).unwrap().expect(name);
        for (d, x) in det.corners_px.iter().zip(&pts) {
            let e = d - cam.project(&(pose * Point3::from(*x))).unwrap();
            sum += e;
            sq += e.norm_squared();
            n += 1;
        }
    }
    let (bias, rms) = (sum / n as f64, (sq / n as f64).sqrt());
    println!(
        "synth-calib: OpenCV SB corners vs truth: bias ({:+.4}, {:+.4}) px, RMS {rms:.4} px",
        bias.x, bias.y
    );
    // Measured: bias (-0.006, +0.001) px, RMS 0.107 px (the built-in detector's: 0.020 px,
    // tests/calib_intrinsics.rs). A half-pixel convention slip would show as a bias near
    // (0.5, 0.5).
    assert!(bias.norm() < 0.02 && rms < 0.15, "bias {bias:?} rms {rms}");
}
