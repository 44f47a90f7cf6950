//! `cargo bench --bench calib`: detection and calibration time and accuracy on the real
//! OpenCV photos, the rendered rig-chair views, boards from `umbra synth` (k1 -0.25), and
//! synthetic corners (noise sweep).

use std::time::Instant;

use umbra::calib::intrinsics::projection_differences;
use umbra::calib::synthetic::synthetic_views;
use umbra::calib::{calibrate, calibrate_from_corners, detect_chessboard, CalibOptions};
use umbra::capture::config::{BoardSpec, Encoding};
use umbra::capture::image_io::load_linear;
use umbra::geom::CameraModel;

fn main() {
    println!(
        "{:<28} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        "data", "found", "rms_px", "fx", "fy", "cx", "cy", "det_s", "solve_s"
    );
    for (dir, sq) in [
        ("fixtures/opencv-left", 0.025),
        ("fixtures/rig-chair-calib/calib", 0.02),
        ("fixtures/synth-calib/calib", 0.02),
    ] {
        let board = BoardSpec { inner_corners: [9, 6], square: sq };
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .expect("run from the crate root")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "jpg" || e == "png"))
            .collect();
        files.sort();
        let imgs: Vec<_> = files
            .iter()
            .map(|f| {
                (
                    f.file_name().unwrap().to_string_lossy().into_owned(),
                    load_linear(f, Encoding::Srgb).unwrap().to_grey(),
                )
            })
            .collect();
        let t = Instant::now();
        for (_, im) in &imgs {
            let _ = detect_chessboard(im, &board, &Default::default());
        }
        let serial = t.elapsed().as_secs_f64();
        let r = calibrate(&imgs, &board, &CalibOptions::default()).unwrap();
        let found = r.views.iter().filter(|v| v.detected).count();
        let c = &r.camera;
        println!(
            "{:<28} {:>5}/{:<2} {:>9.4} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>8.3} {:>8.3}   (serial detection {:.1} ms/image)",
            dir.trim_start_matches("fixtures/"),
            found,
            imgs.len(),
            r.rms_px,
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            r.detect_s,
            r.solve_s,
            1e3 * serial / imgs.len() as f64
        );
    }
    println!();
    println!("synthetic: 640 x 480, fx 600 fy 602, k1 -0.25 k2 0.08, 24 views, tilts 10-45 deg");
    println!(
        "{:>9} {:>10} {:>10} {:>10} {:>12} {:>8}",
        "noise_px", "fx_err_%", "cx_err_px", "cy_err_px", "model_px_max", "solve_s"
    );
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
    for noise in [0.0, 0.02, 0.05, 0.1, 0.2, 0.5] {
        let (views, _) = synthetic_views(&cam, &board, 24, (10.0, 45.0), noise, 7);
        let r = calibrate_from_corners(&views, 640, 480, &CalibOptions::default()).unwrap();
        let all: Vec<_> = views.iter().flat_map(|v| v.pixels.clone()).collect();
        let d = projection_differences(&r.camera, &cam, &all, &all).into_iter().fold(0.0, f64::max);
        println!(
            "{:>9.2} {:>10.4} {:>10.3} {:>10.3} {:>12.4} {:>8.3}",
            noise,
            100.0 * (r.camera.fx / cam.fx - 1.0),
            r.camera.cx - cam.cx,
            r.camera.cy - cam.cy,
            d,
            r.solve_s
        );
    }
}
