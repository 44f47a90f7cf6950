//! Rig calibration (ground plane, pin lights) against known truth.

use nalgebra::{Point3, Vector3};
use umbra::calib::{calibrate_rig, RigOptions};
use umbra::capture::{Capture, GroundTruth};
use umbra::rig::Light;

mod common;
use common::{copy_dir, fixture};

/// fixtures/rig-chair-lights (independent Mitsuba render) with lightcal/ standing in for lights/.
fn rig_chair() -> (tempfile::TempDir, Capture, GroundTruth) {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    common::rig_chair_pins(root, true);
    let cap = Capture::load(root).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    (tmp, cap, truth)
}

#[test]
fn rig_chair_ground_and_pin_lights() {
    let (_tmp, cap, truth) = rig_chair();
    let t0 = std::time::Instant::now();
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let tp = truth.cam_from_board().unwrap();
    let g = cal.ground.as_ref().unwrap();
    let nt = tp.rotation * Vector3::z();
    let angle_deg = g.normal_cam.dot(&nt).clamp(-1.0, 1.0).acos().to_degrees();
    let offset_mm = (g.d_m + nt.dot(&tp.translation.vector)).abs() * 1e3;
    // Measured: 0.0054 deg, 0.039 mm (targets 0.1 deg, 0.5 mm).
    assert!(angle_deg < 0.1 && offset_mm < 0.5, "plane {angle_deg} deg {offset_mm} mm");
    let (median, worst, within) = light_errors("rig-chair", &cal, &truth);
    eprintln!("rig-chair: plane {angle_deg:.4} deg {offset_mm:.4} mm; {wall:.3} s");
    // Measured: median 0.45 %, worst 1.86 % (light 011, whose short shadow beside its pin
    // was hidden by too wide a pin mask before), 16/16 within 3 sigma (errors up to 1.05
    // sigma), with the linear-light corner refinement and the cross-sections cut by a pin's
    // image located from their seen edge (0.39 % / 1.69 % before: the lines are closer to
    // the truth now, the tips of lights 010 and 012 0.3 sigma shorter); targets 1 %, 3 %, 14.
    // This is the default, which combines the weak pin lights with their shading fits; see
    // `pins_alone` below for the pins by themselves.
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 3.0, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
    let alone = calibrate_rig(&cap, &pins_alone()).unwrap();
    let (median, worst, within) = light_errors("rig-chair, pins alone", &alone, &truth);
    // Measured (pins alone): median 0.45 %, worst 1.86 %, 16/16 (default: 0.45 % / 2.05 %;
    // this fixture has no dark.png or scene.png, so its shading fits keep the room light).
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 3.0, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
}

/// Options with the pin lights left uncombined with shading.
fn pins_alone() -> RigOptions {
    RigOptions { combine_shading: umbra::calib::CombineShading::Off, ..Default::default() }
}

/// Per-light errors in % of the light's distance to the board centre (median, worst) and
/// how many lights are within 3 reported sigmas; prints each light and each pin shadow's
/// whitened errors (direction, tip) against the truth.
fn light_errors(what: &str, cal: &umbra::calib::RigCalibration, truth: &GroundTruth) -> (f64, f64, usize) {
    let tp = truth.cam_from_board().unwrap();
    let centre = (tp * Point3::new(0.08, 0.05, 0.0)).coords;
    let lights_board = truth.lights_board.as_ref().unwrap();
    let mut errs = Vec::new();
    let mut within = 0;
    for ((l, t), lb) in cal.lights.iter().zip(&truth.lights_camera).zip(lights_board) {
        let Light::Point { position } = l.light else { panic!("point light expected") };
        let e = (Vector3::from(position) - Vector3::from(*t)).norm();
        let pct = 100.0 * e / (Vector3::from(*t) - centre).norm();
        errs.push(pct);
        within += usize::from(e <= 3.0 * l.sigma);
        let mut pins = String::new();
        for s in &l.shadows {
            let p = truth.pins[s.pin].at;
            let h = truth.pins[s.pin].height;
            let (dx, dy) = (p[0] - lb[0], p[1] - lb[1]);
            let dphi = (s.phi - dy.atan2(dx) + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let s_true = h * dx.hypot(dy) / (lb[2] - h);
            let tip =
                s.s_tip_m.map_or(String::from("-"), |st| format!("{:+.2}", (st - s_true) / s.sigma_s_m));
            pins.push_str(&format!(" pin{} phi {:+.2} tip {tip};", s.pin, dphi / s.sigma_phi));
        }
        eprintln!(
            "{what} light {}: {:.2} mm {pct:.3} % sigma {:.2} mm ({:.2} sigma);{pins}",
            l.name,
            e * 1e3,
            l.sigma * 1e3,
            e / l.sigma
        );
    }
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    let worst = errs[errs.len() - 1];
    eprintln!(
        "{what}: lights median {median:.3} % worst {worst:.3} %; {within}/{} within 3 sigma",
        errs.len()
    );
    (median, worst, within)
}

/// rig-chair's lights by the `shading` method: lightcal/ and lights/ as recorded, with the
/// dark frame that has the chair in it (fixtures/masks/rig-chair), so the object's pixels
/// must be left out of the lightcal fit.
#[test]
fn rig_chair_shading_lights() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    common::rig_chair_with_object(root);
    let toml = std::fs::read_to_string(root.join("capture.toml")).unwrap();
    assert!(toml.contains("method = \"pins\""));
    std::fs::write(root.join("capture.toml"), toml.replace("method = \"pins\"", "method = \"shading\""))
        .unwrap();
    let cap = Capture::load(root).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    let (median, worst, within) = light_errors("rig-chair shading", &cal, &truth);
    // Measured: median 1.05 %, worst 1.18 %, 16/16 within 3 sigma with the true intrinsics
    // of this fixture (`umbra calibrate` on the whole rig-chair: 1.04 % / 1.18 %). With the
    // chair's halo taken out of the dark frame but the board around the pins kept (their
    // bounce light): 5.82 % / 6.27 % / 0 of 16; with neither, the two cancelled (0.61 %).
    // Issue 4 asks a median of 3 %.
    assert!(median <= 1.5, "median {median} %");
    assert!(worst <= 2.0, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
}

/// fixtures/chair (the rig renderer at 256x192, pin shadows one to two pixels wide):
/// intrinsics from calib/, board pose from ground.png, lights from lightcal/ pins.
#[test]
fn chair_fixture_pin_lights() {
    let root = fixture("chair");
    let cap = Capture::load(&root).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cal = calibrate_rig(&cap, &pins_alone()).unwrap();
    assert_eq!(cal.lights.len(), 16);
    let (median, worst, within) = light_errors("chair", &cal, &truth);
    // Measured: median 0.71 %, worst 7.4 % (light 009, pin 0's shadow not found, 2 pins
    // left; light 011, high, whose shadows lie beside their pins' images: 1.1 %, 7.2 %
    // before they were located from their seen edge), 16/16 within 3 sigma (errors up to
    // 1.22 sigma). A quarter of rig-chair's resolution, so looser bounds than the issue's
    // 1 % / 3 % (which are for rig-chair).
    assert!(median <= 2.0, "median {median} %");
    assert!(worst <= 9.0, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
    // The default combines the weak pin lights with their shading fits: lights 002, 009 and
    // 011 are weak here (a shadow missing, or sigmas of 3-7 % of the distance).
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    let combined: Vec<&str> = cal.lights.iter().filter(|l| l.with_shading).map(|l| l.name.as_str()).collect();
    let (median, worst, within) = light_errors("chair, combined", &cal, &truth);
    // Measured: median 0.58 %, worst 2.46 %, 16/16 within 3 sigma.
    assert!(combined.contains(&"009"), "combined: {combined:?}");
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 3.5, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
}

/// fixtures/calib-pins512 with `lightcal/` copied to `lights/`, the lights found by `method`.
fn pins512(method: &str) -> (tempfile::TempDir, Capture, GroundTruth) {
    let src = fixture("calib-pins512");
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    copy_dir(&src, root);
    copy_dir(&src.join("lightcal"), &root.join("lights"));
    let toml = std::fs::read_to_string(root.join("capture.toml")).unwrap();
    assert!(toml.contains("method = \"pins\""));
    let toml = toml.replace("method = \"pins\"", &format!("method = \"{method}\""));
    std::fs::write(root.join("capture.toml"), toml).unwrap();
    let cap = Capture::load(root).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    (tmp, cap, truth)
}

/// fixtures/calib-pins512 (the rig renderer at 512x512, the true intrinsics given, the
/// `lightcal/` images standing in for `lights/`): issue 4's bars on a synthetic capture.
/// Light 011 is high (70 degrees) on the camera's side: all three shadows lie beside or
/// behind their pins' images, and pin 0's under its own.
#[test]
fn synthetic_512_pin_lights() {
    let (_tmp, cap, truth) = pins512("pins");
    let t0 = std::time::Instant::now();
    let cal = calibrate_rig(&cap, &pins_alone()).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(cal.lights.len(), 16);
    let (median, worst, within) = light_errors("synthetic 512", &cal, &truth);
    eprintln!("synthetic 512: {wall:.3} s");
    // Measured: median 0.31 %, worst 2.81 % (light 011, from pins 1 and 2: pin 0's shadow
    // is all under its own image; its sigma is 3.7 % of its distance, so the 3 % bar holds
    // with a thin margin), 16/16 within 3 sigma (errors up to 0.77 sigma); `umbra
    // calibrate` on it 0.94 s, as main's binary, under the other agents' load (4 on 2
    // cores; 0.55 s at a load of 3). Before the cross-sections
    // cut by a pin's image were located from their seen edge: worst 9.6 % (light 011, pin
    // 0's line 9.5 sigma off, its tip 5.7). Issue 4 asks 1 %, 3 %, 14 of 16.
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 3.0, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
    let comb = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    let (median, worst, within) = light_errors("synthetic 512, combined", &comb, &truth);
    // Measured (default, weak pin lights combined with shading): median 0.26 %, worst
    // 0.75 % (light 011 2.81 % alone), 16/16 within 3 sigma.
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 1.5, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
}

/// fixtures/calib-pins512 by the `shading` method: its dark frame has the chair in it and
/// `lightcal/` has not, so the chair's halo in the room light (`ground` against `scene`) and
/// the board around the pins (their bounce light) must be left out.
#[test]
fn synthetic_512_shading_lights() {
    let (_tmp, cap, truth) = pins512("shading");
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    assert_eq!(cal.lights.len(), 16);
    let (median, worst, within) = light_errors("synthetic 512 shading", &cal, &truth);
    // Measured: median 0.23 %, worst 0.41 %, 16/16 within 3 sigma (`umbra calibrate` on the
    // whole capture, intrinsics from its photos: 0.28 % / 0.68 %). With the dark frame
    // subtracted as recorded: 4.34 % / 4.46 % / 0 of 16 (every light nearer the board's
    // centre). Issue 4 asks a median of 3 %.
    assert!(median <= 1.0, "median {median} %");
    assert!(worst <= 1.5, "worst {worst} %");
    assert!(within >= 14, "{within} of 16 within 3 sigma");
}

/// A light whose lightcal/ image shows no pin shadow is named in the error, with the reason,
/// after every other light was tried.
#[test]
fn a_light_without_pin_shadows_is_named() {
    let src = fixture("chair");
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for f in ["capture.toml", "ground.png"] {
        std::fs::copy(src.join(f), root.join(f)).unwrap();
    }
    for d in ["calib", "lightcal", "lights"] {
        copy_dir(&src.join(d), &root.join(d));
    }
    // Lit by the room only: no shadow anywhere.
    std::fs::copy(src.join("ground.png"), root.join("lightcal/005.png")).unwrap();
    let cap = Capture::load(root).unwrap();
    let err = calibrate_rig(&cap, &RigOptions::default()).unwrap_err().to_string();
    assert!(err.contains("1 of 16 pin lights"), "{err}");
    assert!(err.contains("005.png"), "{err}");
    // The board's shading of a photo without the lamp fits no light well enough to stand in.
    assert!(err.contains("cannot stand in"), "{err}");
}

/// A light whose pins fail (a seed-3 render of the rig chair at 256 x 192: light 011 shows one
/// pin shadow) is taken from the board's shading, with a warning naming its photo, and the
/// calibration goes on. Measured: 1.47 % of its distance to the board centre (its sigma 10.2
/// mm, 1.6 %). The bound, 3 %, is the bar for a light.
#[test]
fn a_light_whose_pins_fail_is_taken_from_the_shading() {
    use umbra::synth::{synthesize, SynthOptions};
    let tmp = tempfile::tempdir().unwrap();
    let opts = SynthOptions { width: 256, height: 192, seed: 3, ..SynthOptions::default() };
    synthesize(&opts, tmp.path()).unwrap();
    let cap = Capture::load(tmp.path()).unwrap();
    let truth = cap.ground_truth().unwrap().unwrap();
    let cal = calibrate_rig(&cap, &RigOptions::default()).unwrap();
    let stand_in: Vec<&str> = cal
        .lights
        .iter()
        .filter(|l| l.method == umbra::capture::config::LightMethod::Shading)
        .map(|l| l.name.as_str())
        .collect();
    assert_eq!(stand_in, ["011"]);
    assert!(
        cal.notes.iter().any(|n| n.contains("011.png") && n.contains("shading alone")),
        "{:?}",
        cal.notes
    );
    let tp = truth.cam_from_board().unwrap();
    let centre = (tp * Point3::new(0.08, 0.05, 0.0)).coords;
    let l = &cal.lights[11];
    let Light::Point { position } = l.light else { panic!("point light expected") };
    let t = Vector3::from(truth.lights_camera[11]);
    let pct = 100.0 * (Vector3::from(position) - t).norm() / (t - centre).norm();
    eprintln!("light 011 from shading: {pct:.2} %, sigma {:.2} mm", l.sigma * 1e3);
    assert!(pct < 3.0, "light 011 {pct:.2} %");
}
