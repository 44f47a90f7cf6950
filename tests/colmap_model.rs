//! The COLMAP sparse model and the mrcal corners file written from an intrinsic calibration:
//! read back here with a parser of COLMAP's text format written for the test, not umbra's.
//! (`scripts/crosscheck/run` loads the same files with COLMAP and mrcal themselves.)

use nalgebra::{Quaternion, UnitQuaternion, Vector2, Vector3};
use umbra::calib::colmap::SparseModel;
use umbra::calib::corners_file::{corners_text, parse_corners};
use umbra::calib::intrinsics::board_points;
use umbra::calib::synthetic::synthetic_views;
use umbra::calib::views::views_from_corners;
use umbra::calib::{calibrate_from_corners, CalibOptions};
use umbra::capture::config::BoardSpec;
use umbra::geom::CameraModel;

fn camera() -> CameraModel {
    CameraModel {
        dist: [-0.2, 0.05, 0.001, -0.0005, 0.0],
        ..CameraModel::pinhole(640, 480, 600.0, 602.0, 321.0, 238.5)
    }
}

fn data_lines(text: &str) -> Vec<Vec<&str>> {
    text.lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| l.split_whitespace().collect())
        .collect()
}

fn num(s: &str) -> f64 {
    s.parse().unwrap()
}

#[test]
fn colmap_model_reprojects_to_the_calibrations_rms() {
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let (mut views, _) = synthetic_views(&camera(), &board, 10, (15.0, 45.0), 0.1, 7);
    // One gross outlier, which the solve rejects and the model must not track.
    views[3].pixels[5] += Vector2::new(4.0, -3.0);
    let r = calibrate_from_corners(&views, 640, 480, &CalibOptions::default()).unwrap();
    assert!(r.outliers.iter().any(|o| o.file == views[3].file && o.corner == 5), "{:?}", r.outliers);
    let model = SparseModel::from_intrinsics(&r, &views, board_points(&board)).unwrap();
    // Same residuals summed in another order: equal to rounding (measured 1e-16 relative).
    assert!((model.rms_px() - r.rms_px).abs() < 1e-9 * r.rms_px, "{} vs {}", model.rms_px(), r.rms_px);

    let t = model.text();
    let cam = data_lines(&t.cameras);
    assert_eq!(cam.len(), 1);
    assert_eq!(cam[0][1], "FULL_OPENCV");
    let p: Vec<f64> = cam[0][4..].iter().map(|s| num(s)).collect();
    let points: std::collections::HashMap<i64, (Vector3<f64>, f64, usize)> = data_lines(&t.points3d)
        .iter()
        .map(|f| {
            (
                f[0].parse().unwrap(),
                (Vector3::new(num(f[1]), num(f[2]), num(f[3])), num(f[7]), (f.len() - 8) / 2),
            )
        })
        .collect();
    assert_eq!(points.len(), 54, "every corner is used by some view");
    let images = data_lines(&t.images);
    assert_eq!(images.len(), 2 * views.len());
    let (mut sq, mut n, mut untracked) = (0.0, 0, 0);
    for (head, obs) in images.iter().step_by(2).zip(images.iter().skip(1).step_by(2)) {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            num(head[1]),
            num(head[2]),
            num(head[3]),
            num(head[4]),
        ));
        assert!(num(head[1]) >= 0.0, "QW >= 0 as COLMAP writes it");
        let t = Vector3::new(num(head[5]), num(head[6]), num(head[7]));
        assert_eq!(obs.len(), 3 * 54);
        for o in obs.chunks(3) {
            let id: i64 = o[2].parse().unwrap();
            if id < 0 {
                untracked += 1;
                continue;
            }
            let x = q * points[&id].0 + t;
            let (xn, yn) = (x.x / x.z, x.y / x.z);
            let r2 = xn * xn + yn * yn;
            let radial = 1.0 + r2 * (p[4] + r2 * (p[5] + r2 * p[8]));
            let xd = xn * radial + 2.0 * p[6] * xn * yn + p[7] * (r2 + 2.0 * xn * xn);
            let yd = yn * radial + p[6] * (r2 + 2.0 * yn * yn) + 2.0 * p[7] * xn * yn;
            // COLMAP pixels (centres at +0.5) on both sides.
            let e = Vector2::new(p[0] * xd + p[2] - num(o[0]), p[1] * yd + p[3] - num(o[1]));
            sq += e.norm_squared();
            n += 1;
        }
    }
    assert_eq!(untracked, r.outliers.len());
    let rms = (sq / n as f64).sqrt();
    // The text round trip keeps every digit (shortest repr of each f64): measured 1e-15 relative.
    assert!((rms - r.rms_px).abs() < 1e-9 * r.rms_px, "recomputed {rms} vs {}", r.rms_px);
    let tracks: usize = points.values().map(|p| p.2).sum();
    assert_eq!(tracks, n, "every tracked 2D point is in one track");
    assert!(points.values().all(|p| p.1 >= 0.0 && p.1 < 1.0), "per-point RMS in ERROR");
}

#[test]
fn corners_file_reads_back_the_corners_written() {
    let board = BoardSpec { inner_corners: [9, 6], square: 0.025 };
    let (mut views, _) = synthetic_views(&camera(), &board, 3, (15.0, 45.0), 0.1, 3);
    views[1].pixels.clear();
    views[1].board_pts.clear();
    let text = corners_text(&views);
    assert!(text.contains(&format!("{} - -", views[1].file)));
    let back = views_from_corners(&parse_corners(&text, 54).unwrap(), &board);
    assert_eq!(back.len(), 3);
    for (a, b) in views.iter().zip(&back) {
        assert_eq!(a.file, b.file);
        assert_eq!(a.pixels, b.pixels, "bit for bit");
        assert_eq!(a.board_pts, b.board_pts);
    }
    // A corner marked `-` in the level column is dropped with its board point.
    let one = format!("{}a.png - -\n", "x")
        + &(0..54).map(|i| format!("b.png {i} 1 {}\n", if i == 7 { "-" } else { "0" })).collect::<String>();
    let v = views_from_corners(&parse_corners(&one, 54).unwrap(), &board);
    assert_eq!(v[1].pixels.len(), 53);
    assert_eq!(v[1].board_pts[7], board_points(&board)[8]);
    assert!(parse_corners("a.png 1 2 0\n", 54).is_err(), "a short board is an error");
    assert!(parse_corners("a.png 1 2 0\nb.png - -\na.png 1 2 0\n", 1).is_err(), "split images are an error");
}
