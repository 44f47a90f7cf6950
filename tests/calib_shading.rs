//! Shading light calibration on an analytically rendered board (exact Lambertian falloff,
//! black squares, a cast shadow, 8-bit-like noise), through the public API.

use nalgebra::{Point3, Vector3};
use umbra::calib::shading::{fit_point_light, white_samples, ShadingOptions};
use umbra::capture::config::BoardSpec;
use umbra::geom::{pose_from_rt, CameraModel};

#[test]
fn shading_recovers_a_point_light_on_a_rendered_board() {
    let cam = CameraModel::pinhole(320, 320, 440.0, 440.0, 160.0, 158.0);
    let cam_from_board =
        pose_from_rt(&[[1.0, 0.0, 0.0], [0.0, -0.8, -0.6], [0.0, 0.6, -0.8]], &[-0.08, 0.04, 0.4]);
    let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
    let light = Vector3::new(0.25, 0.12, 0.3);
    let scale = 0.08;
    let board_from_cam = cam_from_board.inverse();
    let (w, h) = (320usize, 320usize);
    let mut img = vec![0f32; w * h];
    let mut state = 12345u64;
    for v in 0..h {
        for u in 0..w {
            let ray = cam.pixel_ray(u as f64, v as f64).unwrap();
            let o = board_from_cam * Point3::origin();
            let d = board_from_cam.rotation * ray;
            if d.z >= 0.0 {
                continue;
            }
            let t = -o.z / d.z;
            let (x, y) = (o.x + t * d.x, o.y + t * d.y);
            let (a, b) = ((x / 0.02).floor() as i64, (y / 0.02).floor() as i64);
            let albedo = if (-1..=8).contains(&a) && (-1..=5).contains(&b) && (a + b).rem_euclid(2) == 0 {
                0.05
            } else {
                1.0
            };
            let r2 = (light.x - x).powi(2) + (light.y - y).powi(2) + light.z.powi(2);
            let mut val = scale * albedo * light.z / r2.powf(1.5);
            // A cast shadow (the object's) over part of the board.
            if (x - 0.08).powi(2) + (y - 0.05).powi(2) < 0.03f64.powi(2) {
                val *= 0.05;
            }
            // ~1 % multiplicative noise (an 8-bit photo's at mid grey), deterministic.
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let n = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.035;
            img[v * w + u] = (val * (1.0 + n)) as f32;
        }
    }
    let opts = ShadingOptions::default();
    let samples = white_samples(&cam, &cam_from_board, &board, None, &opts).unwrap();
    assert!(samples.len() > 1000, "{} white samples", samples.len());
    let fit = fit_point_light(&samples, &img, &img, &opts).unwrap();
    let err = (fit.pos_board - light).norm();
    let dist = (light - Vector3::new(0.08, 0.05, 0.0)).norm();
    eprintln!(
        "shading error {:.3} mm at {dist:.3} m, sigma {:.3} mm",
        err * 1e3,
        fit.cov_board.trace().sqrt() * 1e3
    );
    // Measured: error 0.28 mm at 0.35 m (0.08 %), reported sigma 1.7 mm; 1 % of the distance
    // leaves room without hiding a broken fit (a wrong model is off by centimetres).
    assert!(err < 0.01 * dist, "error {err} m at {dist} m, fit {:?}", fit.pos_board);
    assert!(fit.cov_board.trace().sqrt() > 0.0);
}
