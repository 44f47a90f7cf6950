//! Ground plane from a partially occluded board (no `ground.<ext>`): the board corners that
//! stay visible around the object in the per-pixel maximum of `lights/`.

use std::path::Path;

use nalgebra::Vector3;
use umbra::calib::ground::{ground_from_partial_board, GroundPose};
use umbra::calib::rig::GroundSource;
use umbra::calib::{calibrate_rig, DetectOptions, RigOptions};
use umbra::capture::config::Encoding;
use umbra::capture::image_io::load_linear;
use umbra::capture::{Capture, GroundTruth};
use umbra::synth::scenes::SceneKind;
use umbra::synth::{synthesize, SynthOptions};

mod common;

/// Normal angle (degrees) and offset error (mm) against the true board pose.
fn plane_error(g: &GroundPose, truth: &GroundTruth) -> (f64, f64) {
    let tp = truth.cam_from_board().unwrap();
    let nt = tp.rotation * Vector3::z();
    let angle_deg = g.normal_cam.dot(&nt).clamp(-1.0, 1.0).acos().to_degrees();
    let offset_mm = (g.d_m + nt.dot(&tp.translation.vector)).abs() * 1e3;
    (angle_deg, offset_mm)
}

fn synth_chair(dir: &Path) {
    let opts = SynthOptions {
        scene: SceneKind::Chair,
        width: 480,
        height: 360,
        lights: 4,
        calib_views: 1,
        spp: 4,
        spp_ambient: 4,
        given_camera: true,
        given_lights: true,
        ..SynthOptions::default()
    };
    synthesize(&opts, dir).unwrap();
}

#[test]
fn synthetic_chair_without_ground_image() {
    let tmp = tempfile::tempdir().unwrap();
    synth_chair(tmp.path());
    std::fs::remove_file(tmp.path().join("ground.png")).unwrap();
    let cap = Capture::load(tmp.path()).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    assert_eq!(cal.ground_source, Some(GroundSource::LightsImages));
    let g = cal.ground.as_ref().unwrap();
    let (angle_deg, offset_mm) = plane_error(g, &truth);
    eprintln!(
        "synthetic chair, no ground image: {} corners, {angle_deg:.4} deg ({:.4} sigma), {offset_mm:.3} mm",
        g.corners_px.len(),
        g.sigma_normal_deg
    );
    // The chair hides 11-13 of the 54 corners (seeds 1-4 measured 41-43 kept).
    assert!((27..54).contains(&g.corners_px.len()), "{} corners", g.corners_px.len());
    // Measured (seeds 1-4): 0.010-0.063 deg, 0.06-0.36 mm, reported sigma 0.038-0.052 deg;
    // the full board in ground.png gives 0.018-0.075 deg at this size. Targets 0.1 deg, 0.5 mm.
    assert!(angle_deg < 0.1, "normal {angle_deg} deg");
    assert!(offset_mm < 0.5, "offset {offset_mm} mm");
    assert!(angle_deg < 3.0 * g.sigma_normal_deg, "{angle_deg} deg vs sigma {}", g.sigma_normal_deg);
    assert!(cal.notes.iter().any(|n| n.contains("board partly hidden")));
}

/// A ground image with a grey blot over 40 % of the board: the pose from the rest.
#[test]
fn blotted_board_keeps_the_visible_corners() {
    let tmp = tempfile::tempdir().unwrap();
    synth_chair(tmp.path());
    let cap = Capture::load(tmp.path()).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cam = truth.camera();
    let board = cap.config.board.clone().unwrap();
    let mut img = load_linear(&tmp.path().join("ground.png"), Encoding::Srgb).unwrap().to_grey();
    // Blot: a disc around the projection of board corner (3, 2) reaching past 2 squares.
    let tp = truth.cam_from_board().unwrap();
    let s = board.square;
    let proj = |x: f64, y: f64| cam.project(&(tp * nalgebra::Point3::new(x * s, y * s, 0.0))).unwrap();
    let c = proj(2.0, 2.5);
    let r = (proj(4.6, 2.5) - c).norm();
    let w = img.width as usize;
    for (k, v) in img.data.iter_mut().enumerate() {
        let p = nalgebra::Vector2::new((k % w) as f64, (k / w) as f64);
        if (p - c).norm() < r {
            *v = 0.4;
        }
    }
    let part = ground_from_partial_board(&cam, &img, &board, &DetectOptions::default()).unwrap().unwrap();
    let (angle_deg, offset_mm) = plane_error(&part.ground, &truth);
    let visible = (0..6)
        .flat_map(|y| (0..9).map(move |x| (x, y)))
        .filter(|&(x, y)| (proj(x as f64, y as f64) - c).norm() > r + 3.0)
        .count();
    eprintln!(
        "blotted board: {} of {} corners kept ({visible} clear of the blot), \
         {angle_deg:.4} deg, {offset_mm:.3} mm",
        part.indices.len(),
        part.total
    );
    // Measured: 26 of 54 kept, all 26 clear of the blot; 0.053 deg, 0.17 mm.
    assert!(part.indices.len() + 2 >= visible, "{} of {visible} corners", part.indices.len());
    assert!(part.indices.len() <= visible, "a corner under the blot was kept");
    // Every kept corner's index matches the true projection.
    for (&(x, y), u) in part.indices.iter().zip(&part.ground.corners_px) {
        assert!((proj(x as f64, y as f64) - u).norm() < 1.0, "corner ({x}, {y}) at {u:?}");
    }
    assert!(angle_deg < 0.1 && offset_mm < 0.5, "{angle_deg} deg {offset_mm} mm");
}

/// fixtures/rig-chair-lights (independent Mitsuba render, pins on the board) with lightcal/
/// standing in for lights/ and no ground image.
#[test]
fn rig_chair_fixture_without_ground_image() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    common::rig_chair_pins(root, false);
    let cap = Capture::load(root).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    assert_eq!(cal.ground_source, Some(GroundSource::LightsImages));
    let g = cal.ground.as_ref().unwrap();
    let (angle_deg, offset_mm) = plane_error(g, &truth);
    eprintln!(
        "rig-chair fixture, no ground image: {} corners, {angle_deg:.4} deg, {offset_mm:.3} mm",
        g.corners_px.len()
    );
    // Measured: 49 of 54 corners, 0.0107 deg, 0.050 mm (targets 0.1 deg, 0.5 mm).
    assert!(g.corners_px.len() >= 27);
    assert!(angle_deg < 0.1 && offset_mm < 0.5, "{angle_deg} deg {offset_mm} mm");
}
